"""The one resolver of model references: what every entry point of dmzoo takes as "a model".

A model reference is one of:

- ``name``: a registered name (``dm_lrn_b0``): the network as :func:`~dmzoo.models.create_model`
  builds it (random weights);
- ``tag``: a pretrained tag of any family: the authors' release (``dm_lrn_b4.mp3d``), a hub
  checkpoint (``prompt_da_vits.hf``) or a Google-Drive release (``msg_chn.kitti``), downloaded
  once into the torch hub cache;
- ``checkpoint``: a dmzoo Lightning checkpoint file (``.ckpt``), with its median alignment;
- ``graph``: an exported ONNX graph (``.onnx``), which only an exported runtime runs
  (:class:`~dmzoo.runtimes.CompletionSession`); where a torch model is needed it is refused;
- ``system``: a :class:`~dmzoo.module.DepthCompletionSystem` in memory, with its median alignment;
- ``network``: a :class:`~dmzoo.models.base.DepthCompletionNet` in memory, not aligned.

:func:`parse_reference` tells which without loading anything; :func:`load_system` and
:func:`load_network` load it; :func:`lightning_arguments` is what ``dmzoo fit|validate|test
--model`` stands for. ``create_model``, ``load_module``, ``complete``, ``CompletionSession``,
``predict_folder``/``predict_capture``, the exporters and the ``zoo_compare`` recipe all take
their model through here. Every failure of a reference, a tag's download offline included, is a
:class:`ModelReferenceError` whose message is one line naming the reference and the fix (a file
that exists but cannot be read raises :class:`~dmzoo.checkpoint_io.CheckpointError`, also one
line). The text kinds are told apart in :mod:`dmzoo.models.registry`, beside the names, because
``create_model`` takes them too.
"""
from __future__ import annotations

import json
import os
import warnings

import torch

from dmzoo.checkpoint_io import read_lightning_checkpoint
from dmzoo.models.base import DepthCompletionNet
from dmzoo.models.registry import (ModelDownloadError, ModelReference, ModelReferenceError, ReferenceKind,
                                   list_models, parse_name_or_path)
from dmzoo.module import DepthCompletionSystem

__all__ = ["ModelDownloadError", "ModelLike", "ModelReference", "ModelReferenceError", "ReferenceKind",
           "lightning_arguments", "load_network", "load_system", "parse_reference"]

#: What the entry points take as a model.
ModelLike = DepthCompletionSystem | DepthCompletionNet | ModelReference | str | os.PathLike


def parse_reference(reference: ModelLike) -> ModelReference:
    """What ``reference`` names (see the module doc), without loading it; a ``ModelReference`` is returned as is.

    Raises:
        ModelReferenceError: an object that is no reference, an unknown name (with the closest
            known one), a folder, a file suffix other than ``.ckpt`` and ``.onnx``, a missing file.
    """
    if isinstance(reference, ModelReference):
        return reference
    if isinstance(reference, DepthCompletionSystem):
        return ModelReference("system", reference)
    if isinstance(reference, DepthCompletionNet):
        return ModelReference("network", reference)
    return parse_name_or_path(reference)


def load_system(reference: ModelLike, map_location: str | torch.device = "cpu") -> DepthCompletionSystem:
    """The ``DepthCompletionSystem`` of ``reference``, in eval mode on ``map_location``.

    A name builds the system of that model (random weights), a tag with its trained weights, a
    checkpoint as it was saved; a system in memory is returned as it is (not moved, its mode
    kept). A network in memory and a graph are refused: neither has a system.
    """
    reference = parse_reference(reference).require_torch("load_system")
    if reference.kind == "system":
        return reference.value
    if reference.kind == "network":
        raise ModelReferenceError(f"{reference.label} has no DepthCompletionSystem around it; pass the system, or "
                                  "take the network as it is with dmzoo.reference.load_network")
    if reference.kind == "checkpoint":
        return DepthCompletionSystem.load_from_checkpoint(reference.path, map_location=map_location).eval()
    if reference.kind == "name":
        tags = ", ".join(list_models(f"{reference.value}.*", pretrained=True))
        trained = f"pass a pretrained tag ({tags}) or a checkpoint" if tags else "pass a checkpoint of dmzoo fit"
        warnings.warn(f"{reference.value} is a registered name, so its weights are random; for trained weights "
                      f"{trained}", UserWarning, stacklevel=2)
    return DepthCompletionSystem(model=reference.value, pretrained=reference.kind == "tag").to(map_location).eval()


def load_network(reference: ModelLike, map_location: str | torch.device = "cpu") -> tuple[DepthCompletionNet, bool]:
    """``(network, align_median)`` of ``reference``: a system's (or a checkpoint's) setting, ``False``
    for a bare network; a network in memory is returned as it is. A graph is refused."""
    reference = parse_reference(reference).require_torch("load_network")
    if reference.kind == "network":
        return reference.value, False
    system = load_system(reference, map_location)
    return system.model, bool(system.hparams.align_median)


def lightning_arguments(reference: ModelLike) -> list[str]:
    """The LightningCLI arguments that ``--model REFERENCE`` of ``dmzoo fit|validate|test`` stands for.

    A name is ``--model.model NAME``; a tag adds ``--model.pretrained true`` (its trained
    weights); a checkpoint starts from its weights: ``--model.model`` and ``--model.model_kwargs``
    as saved, ``--model.init_weights FILE`` and its ``--model.align_median``. Later ``--model.*``
    arguments override them. A graph and a model in memory are refused.
    """
    reference = parse_reference(reference).require_torch("dmzoo fit, validate and test")
    if reference.kind in ("system", "network"):
        raise ModelReferenceError(f"{reference.label} cannot be a command-line argument; pass a registered name, a "
                                  "pretrained tag or a .ckpt file")
    if reference.kind == "name":
        return ["--model.model", reference.value]
    if reference.kind == "tag":
        return ["--model.model", reference.value, "--model.pretrained", "true"]
    saved = read_lightning_checkpoint(reference.path).get("hyper_parameters") or {}
    if not isinstance(saved.get("model"), str):
        raise ModelReferenceError(f"{reference.label} does not say which model it holds (no hyper_parameters.model); "
                                  "pass --model NAME and --model.init_weights with the file")
    arguments = ["--model.model", saved["model"], "--model.init_weights", reference.label,
                 "--model.align_median", "true" if saved.get("align_median") else "false"]
    if saved.get("model_kwargs"):
        arguments += ["--model.model_kwargs", json.dumps(dict(saved["model_kwargs"]))]
    return arguments
