"""Old names that still import: a module's ``__getattr__`` that warns and returns the new object."""
from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Mapping
from typing import Any


def renamed(module: str, namespace: Mapping[str, Any], renames: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__``: ``old`` (a key of ``renames``) gives ``namespace[new]`` with a
    ``DeprecationWarning``; other unknown names raise ``AttributeError`` as usual."""
    def __getattr__(name: str) -> Any:
        if name not in renames:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        warnings.warn(f"{module}.{name} is deprecated; use {module}.{renames[name]}", DeprecationWarning,
                      stacklevel=2)
        return namespace[renames[name]]
    return __getattr__


def moved(module: str, moves: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__``: ``name`` (a key of ``moves``) gives the object of that name in the
    module ``moves[name]`` (imported on first use) with a ``DeprecationWarning``; other unknown names
    raise ``AttributeError`` as usual. Class paths in saved configs resolve through it too."""
    def __getattr__(name: str) -> Any:
        if name not in moves:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        warnings.warn(f"{module}.{name} is deprecated; use {moves[name]}.{name}", DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(moves[name]), name)
    return __getattr__
