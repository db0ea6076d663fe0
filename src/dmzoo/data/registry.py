"""DataModules by short name: the one list that ``dmzoo fit --data`` and ``dmzoo verify-data`` read.

A dataset file registers its DataModule with ``@register_datamodule("name")``; importing
:mod:`dmzoo.data` imports (and so registers) the built-in ones.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable

import lightning as L

_DATAMODULES: dict[str, type[L.LightningDataModule]] = {}

DataModuleType = type[L.LightningDataModule]


def register_datamodule(name: str) -> Callable[[DataModuleType], DataModuleType]:
    """Class decorator: make the DataModule known as ``name`` (its ``cli_name``)."""
    def decorator(cls: DataModuleType) -> DataModuleType:
        if name in _DATAMODULES and _DATAMODULES[name] is not cls:
            raise ValueError(f"DataModule {name!r} is already registered ({class_path(_DATAMODULES[name])})")
        if not (isinstance(cls, type) and issubclass(cls, L.LightningDataModule)):
            raise ValueError(f"register_datamodule({name!r}) needs a LightningDataModule subclass, got {cls!r}")
        cls.cli_name = name
        _DATAMODULES[name] = cls
        return cls
    return decorator


def _registered() -> dict[str, DataModuleType]:
    importlib.import_module("dmzoo.data")  # registers the built-in DataModules
    return _DATAMODULES


def list_datamodules() -> list[str]:
    """The registered short names, sorted."""
    return sorted(_registered())


def get_datamodule(name: str) -> DataModuleType:
    """The DataModule class registered as ``name``; raises ``ValueError`` listing the names."""
    registered = _registered()
    if name not in registered:
        raise ValueError(f"unknown DataModule {name!r}; valid choices: {', '.join(sorted(registered))}")
    return registered[name]


def class_path(cls: type) -> str:
    """``module.Class``, the form a config's ``class_path`` takes."""
    return f"{cls.__module__}.{cls.__qualname__}"


def datamodule_class_paths() -> dict[str, str]:
    """Short name -> ``class_path`` of every registered DataModule."""
    return {name: class_path(cls) for name, cls in sorted(_registered().items())}
