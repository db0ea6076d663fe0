"""``dmzoo convert``: turn an authors' release file into a dmzoo checkpoint.

The written file is what a finished ``dmzoo fit`` leaves: ``DepthCompletionSystem``'s
hyper-parameters and state dict in Lightning's layout, so ``dmzoo test|predict|export
--checkpoint``, ``dmzoo.complete`` and ``DepthCompletionSystem.load_from_checkpoint`` all take it.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import lightning
import torch

from dmzoo.atomic import write_atomically
from dmzoo.checkpoint_io import CheckpointError
from dmzoo.models import read_model_weights
from dmzoo.module import DepthCompletionSystem

def convert_checkpoint(source: str | Path, destination: str | Path, model: str | None = None,
                       loss: str = "log_l1") -> Path:
    """Write ``source`` (an authors' file) as a dmzoo checkpoint at ``destination``.

    Args:
        model: the dmzoo model name; by default recognised from the file's keys.
        loss: the loss recorded in the module's hyper-parameters (``log_l1`` for the authors'
            main checkpoints, ``berhu`` for the ``_berhu`` ones).
    """
    weights = read_model_weights(source, model)
    if weights.source != "authors":
        raise CheckpointError(f"{str(source)!r} is not an authors' release file "
                              "({'model': state_dict} with model.-prefixed keys); a dmzoo "
                              "checkpoint needs no conversion")
    name = model or weights.model
    system = DepthCompletionSystem(model=name, loss=loss, init_weights=str(source))
    checkpoint = {"state_dict": system.state_dict(),
                  "hyper_parameters": dict(system.hparams, init_weights=None),
                  "epoch": 0, "global_step": 0,
                  "pytorch-lightning_version": lightning.__version__,
                  "dmzoo_converted_from": str(source)}
    destination = Path(destination)
    destination.parent.mkdir(parents=True, exist_ok=True)
    return write_atomically(destination, lambda handle: torch.save(checkpoint, handle))


def main(argv: Sequence[str]) -> int:
    """``dmzoo convert SOURCE DESTINATION [--model NAME] [--loss NAME]``; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog="dmzoo convert", description="Convert an authors' release file (e.g. dm-lrn_b4.pth) "
                                          "into a dmzoo checkpoint.")
    parser.add_argument("source", type=Path, help="the authors' .pth file")
    parser.add_argument("destination", type=Path, help="the .ckpt file to write")
    parser.add_argument("--model", default=None, help="dmzoo model name (default: from the file)")
    parser.add_argument("--loss", default="log_l1",
                        help="loss recorded in the checkpoint (berhu for the *_berhu files)")
    args = parser.parse_args(argv)
    try:
        path = convert_checkpoint(args.source, args.destination, args.model, args.loss)
    except (CheckpointError, ValueError) as error:
        print(f"dmzoo convert: error: {error}", file=sys.stderr)
        return 2
    print(f"dmzoo convert: wrote {path}")
    return 0
