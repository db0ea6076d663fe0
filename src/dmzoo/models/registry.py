"""A timm-style registry of model names: ``create_model`` and ``list_models``."""
from __future__ import annotations

import fnmatch
from collections.abc import Callable

from torch import nn

_MODELS: dict[str, Callable[..., nn.Module]] = {}


def register_model(name: str) -> Callable[[Callable[..., nn.Module]], Callable[..., nn.Module]]:
    """Decorator registering a builder ``fn(pretrained=False, **overrides) -> nn.Module``."""
    def decorator(fn: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _MODELS:
            raise ValueError(f"model {name!r} is already registered")
        _MODELS[name] = fn
        return fn
    return decorator


def list_models(pattern: str = "*") -> list[str]:
    """Registered model names matching a shell-style ``pattern``, sorted."""
    return sorted(n for n in _MODELS if fnmatch.fnmatch(n, pattern))


def create_model(name: str, pretrained: bool | str = False, **overrides) -> nn.Module:
    """Build a registered model.

    Args:
        name: e.g. ``dm_lrn_b4``; see :func:`list_models`.
        pretrained: ``False``, ``True`` (ImageNet encoder weights via timm) or the path of a local
            timm state dict for the encoder.
        **overrides: constructor arguments of the model (e.g. ``decoder_width``, ``depth_mean``).
    """
    if name not in _MODELS:
        raise ValueError(f"unknown model {name!r}; registered models: {', '.join(list_models())}")
    return _MODELS[name](pretrained=pretrained, **overrides)
