"""A timm-style registry of model names: ``create_model`` and ``list_models``, and what a model
reference written as text names (:func:`parse_name_or_path`).

The text forms of a model reference are a registered name (``dm_lrn_b0``), a pretrained tag
(``dm_lrn_b4.mp3d``, ``prompt_da_vits.hf``, ``msg_chn.kitti``), a dmzoo checkpoint file
(``.ckpt``) and an exported graph (``.onnx``). They are told apart here, beside the names,
because :func:`create_model` takes them too; :mod:`dmzoo.reference` adds the references in
memory and loads every kind. Whatever is wrong with a reference is a
:class:`ModelReferenceError` of one line that names it and the fix.
"""
from __future__ import annotations

import difflib
import fnmatch
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from torch import nn

from dmzoo.models.hub import HUB_TAGS, HubTag
from dmzoo.models.pretrained import (DRIVE_TAGS, PRETRAINED, DownloadError, DriveTag, PretrainedTag, download_drive,
                                     download_pretrained)
from dmzoo.models.weights import ModelWeights, load_weights, read_model_weights

_MODELS: dict[str, Callable[..., nn.Module]] = {}
ReferenceKind = Literal["name", "tag", "checkpoint", "graph", "system", "network"]
#: The file kinds of a reference, by suffix.
FILE_KINDS: dict[str, ReferenceKind] = {".ckpt": "checkpoint", ".onnx": "graph"}


class ModelReferenceError(ValueError):
    """A model reference that names nothing usable here; the message is one line naming it and the fix."""


class ModelDownloadError(ModelReferenceError, RuntimeError):
    """A pretrained tag whose weights could not be fetched; a ``RuntimeError`` too, as download failures were."""


@dataclass(frozen=True)
class ModelReference:
    """What a model reference names, found without loading it: its ``kind``, the reference as given
    (``value``) and, for a file, its ``path``."""

    kind: ReferenceKind
    value: Any
    path: Path | None = None

    @property
    def label(self) -> str:
        """The reference as a message names it: the name, tag or path, or the class of the object."""
        if self.path is not None:
            return os.fspath(self.path)
        return self.value if isinstance(self.value, str) else f"the {type(self.value).__name__} in memory"

    def require_torch(self, purpose: str) -> ModelReference:
        """This reference, unless it is an exported graph, which ``purpose`` cannot take (raises saying what to pass)."""
        if self.kind == "graph":
            raise ModelReferenceError(
                f"{self.label} is an exported ONNX graph, and {purpose} needs a torch model: pass the .ckpt checkpoint "
                "it was exported from, a registered name or a pretrained tag (a graph runs in "
                "dmzoo.runtimes.CompletionSession with runtime='onnxruntime' or 'openvino')")
        return self


def parse_name_or_path(reference: str | os.PathLike) -> ModelReference:
    """Which of a name, a tag, a checkpoint file and a graph file ``reference`` is; nothing is loaded.

    A string that is a registered name or tag is one (a file of that name is ``./NAME``); any
    other string with a path separator or a file suffix, or one that exists, and every
    ``os.PathLike``, is a path. A path must be an existing ``.ckpt`` or ``.onnx`` file.

    Raises:
        ModelReferenceError: not text; an unknown name (with the closest known one); an unknown
            tag of a known model (with its tags); a folder; a suffix that is neither; a missing file.
    """
    if not isinstance(reference, (str, os.PathLike)):
        raise ModelReferenceError(
            f"a {type(reference).__name__} is not a model reference; pass a registered name, a pretrained tag, a .ckpt "
            "checkpoint, an .onnx graph, a DepthCompletionSystem or a dmzoo network (DepthCompletionNet)")
    text = os.fspath(reference)
    if isinstance(reference, str) and text in _MODELS:
        return ModelReference("name", text)
    if isinstance(reference, str) and text in _tags():
        return ModelReference("tag", text)
    path = Path(text)
    if isinstance(reference, str) and not _is_path(text):
        raise ModelReferenceError(_unknown_name(text))
    if path.is_dir():
        raise ModelReferenceError(f"{text!r} is a folder; pass the .ckpt file inside it (for a training run: "
                                  "<run>/checkpoints/last.ckpt)")
    kind = FILE_KINDS.get(path.suffix)
    if kind is None:
        raise ModelReferenceError(
            f"{text!r} is neither a dmzoo checkpoint (.ckpt) nor an exported graph (.onnx); weights of a registered "
            f"model in another format load with dmzoo.create_model(NAME, checkpoint_path={text!r})")
    if not path.is_file():
        made_by = "`dmzoo fit` (e.g. <default_root_dir>/checkpoints/last.ckpt)" if kind == "checkpoint" else \
            "`dmzoo export`"
        raise ModelReferenceError(f"{kind} {text!r} does not exist; pass the {path.suffix} file written by {made_by}, "
                                  "a registered name or a pretrained tag (dmzoo models [--pretrained])")
    return ModelReference(kind, reference, path)


def _is_path(text: str) -> bool:
    """Whether a string that is no name or tag means a file: it exists, has a path separator, or a
    suffix that is a file kind, or is no tag of a registered model or with a known tag."""
    base, dot, tag = text.partition(".")
    known_tags = {name.partition(".")[2] for name in _tags()}
    return Path(text).exists() or os.sep in text or "/" in text or Path(text).suffix in FILE_KINDS \
        or bool(dot and base not in _MODELS and tag not in known_tags)


def _unknown_name(text: str) -> str:
    """The message for a string that is neither a registered name, a tag nor a path."""
    base, dot, _ = text.partition(".")
    if dot and base in _MODELS:
        tags = ", ".join(list_models(f"{base}.*", pretrained=True)) or "none"
        return f"unknown pretrained tag {text!r}; tags of {base}: {tags}"
    close = difflib.get_close_matches(text, [*_MODELS, *_tags()], n=1)
    if close:
        return (f"unknown model {text!r}; did you mean {close[0]!r}? (dmzoo models lists the names, "
                "dmzoo models --pretrained the tags)")
    return (f"unknown model {text!r}; registered models: {', '.join(list_models())}; pretrained tags: dmzoo models "
            "--pretrained; a file is a .ckpt checkpoint or an .onnx graph")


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


def create_model(name: str | os.PathLike, pretrained: bool | str = False,
                 checkpoint_path: str | Path | None = None, **overrides) -> nn.Module:
    """Build a registered model, optionally with trained weights, or the network of a checkpoint.

    Args:
        name: e.g. ``dm_lrn_b4`` (see :func:`list_models`), a pretrained tag such as
            ``dm_lrn_b4.mp3d`` (see ``list_models(pretrained=True)``), or a dmzoo checkpoint file
            (``.ckpt``): its network, with the weights and constructor options it was saved with.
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

    Raises:
        ModelReferenceError: ``name`` is no name, tag or checkpoint (:func:`parse_name_or_path`),
            is an exported graph, or is a tag whose weights could not be downloaded
            (:class:`ModelDownloadError`, naming the URL or hub id).
    """
    if isinstance(name, nn.Module):
        raise ModelReferenceError(f"create_model builds a network from a name, a tag or a .ckpt file; the "
                                  f"{type(name).__name__} given is built already (a DepthCompletionSystem's network "
                                  "is its .model)")
    reference = parse_name_or_path(name).require_torch("create_model")
    if reference.kind == "checkpoint":
        if pretrained is not False or checkpoint_path is not None:
            raise ModelReferenceError(f"{reference.label} brings its own weights; drop pretrained= and "
                                      "checkpoint_path=, or pass the model's name with checkpoint_path=")
        weights = read_model_weights(reference.path)
        if weights.model not in _MODELS:
            raise ModelReferenceError(f"{reference.label} does not say which model it holds; pass "
                                      f"dmzoo.create_model(NAME, checkpoint_path={reference.label!r})")
        return _with_weights(weights.model, weights, overrides)
    base, _, tag = reference.value.partition(".")
    if tag and pretrained is True and checkpoint_path is None:
        try:
            if name in HUB_TAGS:
                return _MODELS[base](pretrained=HUB_TAGS[name].repo_id, **overrides)

            def verify(path: Path) -> None:  # a download must load strictly into the tag's own model
                weights = read_model_weights(path, base)
                load_weights(_MODELS[base](pretrained=False, **weights.model_kwargs), weights)

            checkpoint_path = download_drive(DRIVE_TAGS[name], verify) if name in DRIVE_TAGS else \
                download_pretrained(PRETRAINED[name], verify)
        except DownloadError as error:
            raise ModelDownloadError(f"{name}: {' '.join(str(error).split())}") from error
        pretrained = False
    if checkpoint_path is None:
        return _MODELS[base](pretrained=pretrained, **overrides)
    return _with_weights(base, read_model_weights(checkpoint_path, base), overrides)


def _with_weights(base: str, weights: ModelWeights, overrides: dict[str, Any]) -> nn.Module:
    """Model ``base`` built with the constructor options of ``weights`` (and ``overrides``), holding them."""
    model = _MODELS[base](pretrained=False, **dict(weights.model_kwargs, **overrides))
    load_weights(model, weights)
    return model
