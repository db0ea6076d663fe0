"""dmzoo: DM-LRN depth completion (Senushkin et al., arXiv 2005.08607) as a PyTorch Lightning zoo.

The names below are imported on first use, so ``import dmzoo`` stays cheap: timm loads with the
first model, Lightning with the first module or callback. Before any of them, ``import dmzoo``
turns off its dependencies' telemetry unless the user chose (:mod:`dmzoo.privacy`).
"""
from __future__ import annotations

import importlib
import pkgutil
from typing import Any

from dmzoo import privacy

privacy.set_opt_outs()

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_LAZY = {
    "BatchNormSchedule": "dmzoo.callbacks",
    "ValidationImagePanels": "dmzoo.callbacks",
    "GlobalBatch": "dmzoo.distributed",
    "complete": "dmzoo.inference",
    "predict_folder": "dmzoo.inference",
    "create_model": "dmzoo.models",
    "list_models": "dmzoo.models",
    "pretrained_info": "dmzoo.models",
    "register_model": "dmzoo.models",
    "DepthCompletionSystem": "dmzoo.module",
    "DepthCompletionModule": "dmzoo.module",  # deprecated: DepthCompletionSystem
    "run": "dmzoo.reproduce",
}
#: Every module and subpackage of dmzoo, reachable as an attribute (``dmzoo.runtimes``) without an
#: import of its own (imported on first use).
_SUBMODULES = tuple(sorted(module.name for module in pkgutil.iter_modules(__path__)))
__all__ = sorted(set(_LAZY) - {"DepthCompletionModule"})


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        return importlib.import_module(f"dmzoo.{name}")
    if name not in _LAZY:
        raise AttributeError(f"module 'dmzoo' has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_SUBMODULES))
