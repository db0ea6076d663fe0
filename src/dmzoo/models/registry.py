"""A timm-style registry of model names: ``create_model`` and ``list_models``."""
from __future__ import annotations

import fnmatch
from collections.abc import Callable
from pathlib import Path

from torch import nn

from dmzoo.models.hub import HUB_TAGS, HubTag
from dmzoo.models.pretrained import DRIVE_TAGS, PRETRAINED, DriveTag, PretrainedTag, download_drive, download_pretrained
from dmzoo.models.weights import load_weights, read_model_weights

_MODELS: dict[str, Callable[..., nn.Module]] = {}


def register_model(name: str) -> Callable[[Callable[..., nn.Module]], Callable[..., nn.Module]]:
    """Decorator registering a builder ``fn(pretrained=False, **overrides) -> nn.Module``."""
    def decorator(fn: Callable[..., nn.Module]) -> Callable[..., nn.Module]:
        if name in _MODELS:
            raise ValueError(f"model {name!r} is already registered")
        _MODELS[name] = fn
        return fn
    return decorator


def _tags() -> dict[str, PretrainedTag | HubTag | DriveTag]:
    """Every pretrained tag: the authors' release files, hub checkpoints and Google-Drive releases."""
    return {**PRETRAINED, **HUB_TAGS, **DRIVE_TAGS}


def list_models(pattern: str = "*", pretrained: bool = False,
                licences: bool = False) -> list[str] | dict[str, str]:
    """Registered names matching a shell-style ``pattern``, sorted.

    With ``pretrained=True``, the names with trained weights, with their tags: the authors'
    release files (``dm_lrn_b4.mp3d``, ...), hub checkpoints of other models
    (``prompt_da_vitl.hf``, ...) and the comparison models' Google-Drive releases
    (``msg_chn.kitti``, ...). With ``licences=True`` as well, a dict from each of those names
    to the licence of its weights (see :func:`pretrained_info` for the rest of a tag).
    """
    if licences and not pretrained:
        raise ValueError("licences=True lists the licences of trained weights: pass pretrained=True too")
    names = _tags() if pretrained else _MODELS
    matching = sorted(n for n in names if fnmatch.fnmatch(n, pattern))
    if licences:
        return {n: names[n].licence for n in matching}
    return matching


def pretrained_info(name: str) -> PretrainedTag | HubTag | DriveTag:
    """The pretrained tag ``name`` (``dm_lrn_b4.mp3d``): its source (``url``), ``licence``, ``trained_on``."""
    tags = _tags()
    if name not in tags:
        raise ValueError(f"unknown pretrained tag {name!r}; tags: {', '.join(sorted(tags))}")
    return tags[name]


def create_model(name: str, pretrained: bool | str = False,
                 checkpoint_path: str | Path | None = None, **overrides) -> nn.Module:
    """Build a registered model, optionally with trained weights.

    Args:
        name: e.g. ``dm_lrn_b4`` (see :func:`list_models`), or a pretrained tag such as
            ``dm_lrn_b4.mp3d`` (see ``list_models(pretrained=True)``).
        pretrained: for a tag, ``True`` loads its trained weights, downloaded once into the torch
            hub cache (see :func:`~dmzoo.models.pretrained.download_pretrained`; a Google-Drive
            tag such as ``msg_chn.kitti`` through gdown, :func:`~dmzoo.models.pretrained.download_drive`;
            a hub tag such as ``prompt_da_vitl.hf`` passes its hub id to the model). For a plain DM-LRN name,
            encoder weights: ``True`` loads the ImageNet start of the build (the authors':
            EfficientNet-PyTorch's release file; ``build="timm"``: timm's hub weights), ``"timm"``
            or ``"timm:<name>.<tag>"`` timm's hub weights, and a path a local EfficientNet-PyTorch
            or timm state dict (see ``docs/models.md``); other models say what theirs takes.
        checkpoint_path: weights for the whole model: the authors' release file, a dmzoo
            Lightning checkpoint, another project's training checkpoint (``{"state_dict": ...}``,
            ``{"net": ...}``, ...) or a plain state dict (read weights-only; see
            :func:`dmzoo.models.weights.load_weights`).
        **overrides: constructor arguments of the model (e.g. ``decoder_width``, ``build``).
    """
    base, _, tag = name.partition(".")
    if base not in _MODELS:
        raise ValueError(f"unknown model {base!r}; registered models: {', '.join(list_models())}")
    if tag and name not in _tags():
        tags = ", ".join(list_models(f"{base}.*", pretrained=True)) or "none"
        raise ValueError(f"unknown pretrained tag {name!r}; tags of {base}: {tags}")
    if tag and pretrained is True and checkpoint_path is None:
        if name in HUB_TAGS:
            pretrained = HUB_TAGS[name].repo_id
        else:
            def verify(path: Path) -> None:  # a download must load strictly into the tag's own model
                weights = read_model_weights(path, base)
                load_weights(_MODELS[base](pretrained=False, **weights.model_kwargs), weights)

            download = download_drive(DRIVE_TAGS[name], verify) if name in DRIVE_TAGS else \
                download_pretrained(PRETRAINED[name], verify)
            checkpoint_path, pretrained = download, False
    if checkpoint_path is None:
        return _MODELS[base](pretrained=pretrained, **overrides)
    weights = read_model_weights(checkpoint_path, base)
    model = _MODELS[base](pretrained=False, **dict(weights.model_kwargs, **overrides))
    load_weights(model, weights)
    return model
