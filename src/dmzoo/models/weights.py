"""Whole-model weights from a file: the authors' release files, dmzoo checkpoints, other
projects' training checkpoints, state dicts.

The format is detected from the file's content, every file is read weights-only, and a file
of another model is refused with a message that names both models. A file that only a full
unpickle could read (a pickled ``nn.Module``) is refused with the name of the released file to
use instead (:func:`dmzoo.models.pretrained.release_hint`).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dmzoo.checkpoint_io import CheckpointError, UnsafeCheckpointError, read_checkpoint
from dmzoo.models.authors import convert_authors_state_dict, is_authors_checkpoint
from dmzoo.models.pretrained import release_hint

#: Stride-32 tap channels -> backbones with that width, for naming an authors' file.
_WIDTH_TO_BACKBONES = {320: (0, 1), 352: (2,), 384: (3,), 448: (4,)}
#: Keys under which other projects' training checkpoints keep the model's state dict, beside the
#: rest of the training state (``epoch``, ``optimizer``, ``best_prec``, ...): ``state_dict`` (Van
#: Gansbeke et al., and most PyTorch code), ``model_state_dict`` (Huang et al.; a list, one state
#: dict per network trained together, of which the first is the model) and ``net`` (MSG-CHN's
#: training framework).
STATE_DICT_KEYS = ("state_dict", "model_state_dict", "net")
#: What ``nn.DataParallel`` puts before every key of the state dict it saves.
DATA_PARALLEL_PREFIX = "module."


@dataclass
class ModelWeights:
    """A state dict read from ``path``, with the format it came in.

    ``source`` is ``"authors"`` (keys still in the authors' naming), ``"lightning"`` (a dmzoo
    checkpoint; ``model_kwargs`` are the constructor overrides it was trained with),
    ``"release"`` (another project's training checkpoint: the state dict under one of
    :data:`STATE_DICT_KEYS`) or ``"state_dict"``; a ``module.`` prefix on every key of the last
    two (saved from ``nn.DataParallel``) is removed. ``model`` is the model the file declares or was recognised as, if known.
    """

    path: Path
    source: str
    state_dict: dict[str, torch.Tensor]
    model: str | None = None
    model_kwargs: dict[str, Any] = field(default_factory=dict)


def identify_authors_model(state_dict: Mapping[str, torch.Tensor]) -> str:
    """The dmzoo name of an authors' state dict (``dm_lrn_b4``, ...), from its keys and shapes."""
    keys = set(state_dict)
    variant = "dm_lrn" if any(k.startswith("model.modulation32.") for k in keys) else "lrn"
    stem = state_dict.get("model.stem.0.weight")
    if variant == "lrn" and stem is not None and stem.shape[1] == 5:
        variant = "lrn_mask"
    adapt = state_dict.get("model.adapt1.weight")
    candidates = _WIDTH_TO_BACKBONES.get(adapt.shape[1], ()) if adapt is not None else ()
    blocks = {k.split(".")[3] for k in keys if k.startswith("model.backbone._blocks.")}
    if candidates == (0, 1):
        candidates = (0,) if len(blocks) == 16 else (1,)
    if len(candidates) != 1:
        raise CheckpointError("the authors' checkpoint has an unknown encoder "
                              f"(stride-32 width {None if adapt is None else adapt.shape[1]})")
    return f"{variant}_b{candidates[0]}"


def read_model_weights(path: str | Path, expected_model: str | None = None) -> ModelWeights:
    """Read ``path`` and detect its format; refuse a file of another model than ``expected_model``."""
    path = Path(path)
    hint = f" {text}" if expected_model and (text := release_hint(expected_model)) else ""
    try:
        obj = read_checkpoint(path, what="model checkpoint")
    except UnsafeCheckpointError as error:
        if not hint:
            raise
        raise UnsafeCheckpointError(f"{error}{hint}") from error
    if is_authors_checkpoint(obj):
        weights = ModelWeights(path, "authors", dict(obj["model"]),
                               identify_authors_model(obj["model"]))
    elif isinstance(obj, Mapping) and isinstance(obj.get("state_dict"), Mapping) \
            and ("hyper_parameters" in obj or "pytorch-lightning_version" in obj):
        hparams = obj.get("hyper_parameters") or {}
        model = hparams.get("model")
        prefix = "model."
        state = {k[len(prefix):]: v for k, v in obj["state_dict"].items() if k.startswith(prefix)}
        weights = ModelWeights(path, "lightning", state,
                               model.partition(".")[0] if isinstance(model, str) else None,
                               dict(hparams.get("model_kwargs") or {}))
    elif (release := _release_state_dict(obj)) is not None:
        weights = ModelWeights(path, "release", strip_data_parallel(release))
    elif _is_state_dict(obj):
        weights = ModelWeights(path, "state_dict", strip_data_parallel(dict(obj)))
    else:
        raise CheckpointError(
            f"model checkpoint {str(path)!r} is neither the authors' release format "
            "({'model': state_dict}), a dmzoo Lightning checkpoint, a training checkpoint with the "
            f"state dict under {' / '.join(map(repr, STATE_DICT_KEYS))} nor a plain state dict "
            f"(it holds {_describe(obj)}); pass one of those.{hint}")
    if expected_model is not None and weights.model is not None and weights.model != expected_model:
        raise CheckpointError(
            f"{str(path)!r} holds {weights.model} weights, not {expected_model}; build "
            f"create_model({weights.model!r}, checkpoint_path=...) instead, or pass the "
            f"{expected_model} file")
    return weights


def _is_state_dict(obj: object) -> bool:
    return isinstance(obj, Mapping) and bool(obj) and all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items())


def _release_state_dict(obj: object) -> dict[str, torch.Tensor] | None:
    """The state dict of another project's training checkpoint (see :data:`STATE_DICT_KEYS`), or None."""
    if not isinstance(obj, Mapping):
        return None
    for key in STATE_DICT_KEYS:
        value = obj.get(key)
        if isinstance(value, list) and value:
            value = value[0]
        if _is_state_dict(value):
            return dict(value)
    return None


def strip_data_parallel(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``state`` without the ``module.`` prefix, where every key has it (saved from ``nn.DataParallel``)."""
    if all(k.startswith(DATA_PARALLEL_PREFIX) for k in state):
        return {k[len(DATA_PARALLEL_PREFIX):]: v for k, v in state.items()}
    return state


def _describe(obj: object) -> str:
    if isinstance(obj, Mapping):
        return f"a mapping with keys {list(obj)[:5]}"
    return f"a {type(obj).__name__}"


def load_weights(model: nn.Module, weights: ModelWeights) -> None:
    """Load ``weights`` into ``model`` strictly, converting the authors' naming if needed."""
    state = weights.state_dict
    if weights.source == "authors":
        try:
            state = convert_authors_state_dict(state, model)
        except ValueError as error:
            raise CheckpointError(f"{str(weights.path)!r}: {error}") from error
    expected = model.state_dict()
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    wrong = [k for k in state if k in expected and state[k].shape != expected[k].shape]
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"{str(weights.path)!r} does not fit this {type(model).__name__}: {len(missing)} "
            f"keys missing (e.g. {missing[:2]}), {len(unexpected)} unexpected (e.g. "
            f"{unexpected[:2]}), {len(wrong)} of another shape (e.g. {wrong[:2]}); was it saved "
            "from another model, or with other construction options (build=...)?")
    model.load_state_dict(state)
