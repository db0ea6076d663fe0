"""Reading checkpoint files safely: weights only, with errors that name the file.

Every file a user hands to dmzoo (a Lightning checkpoint, the authors' release files, encoder
weights) is read through :func:`read_checkpoint`. It never unpickles arbitrary objects, so a
crafted file cannot run code, and each way a file can be unusable gets one clear message.
Lightning checkpoints go through :func:`read_lightning_checkpoint`, which also refuses one that
names a class outside dmzoo, and :func:`newest_intact_checkpoint` picks what a resume starts
from. Writing goes through :mod:`dmzoo.atomic` (``write_atomically`` here is a deprecated alias of
:func:`dmzoo.atomic.write_atomically`). Nothing here needs Lightning.
"""
from __future__ import annotations

import pickle
import re
import struct
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from dmzoo.deprecation import moved


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message names the file and the fix."""


class UnsafeCheckpointError(CheckpointError):
    """A file that only a full unpickle could read (it names a class, e.g. a pickled ``nn.Module``)."""


def read_checkpoint(path: str | Path, what: str = "checkpoint") -> Any:
    """Load ``path`` with ``torch.load(weights_only=True)`` onto the CPU.

    Args:
        path: the file to read.
        what: what the file is meant to be, for the error messages (``"checkpoint"``,
            ``"encoder weights"``, ...).

    Raises:
        CheckpointError: the path is missing, a directory, empty, truncated, or not a torch
            file; :class:`UnsafeCheckpointError` (a subclass) where it holds objects other than
            tensors and plain containers.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{what} {str(path)!r} does not exist; check the path")
    if path.is_dir():
        raise CheckpointError(f"{what} {str(path)!r} is a directory; pass the .ckpt/.pth file "
                              "inside it (for a training run: <run>/checkpoints/last.ckpt)")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{what} {str(path)!r} is empty (0 bytes); it was probably "
                              "interrupted while being written: use an earlier checkpoint")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        unsafe = re.search(r"(?:unsupported GLOBAL|Unsupported global: GLOBAL) (\S+)", str(error))
        if unsafe is None:
            raise CheckpointError(f"{what} {str(path)!r} is not a torch file (it could not be "
                                  f"unpickled); pass a file written by torch.save or by a "
                                  f"Lightning Trainer") from error
        raise UnsafeCheckpointError(
            f"{what} {str(path)!r} was not loaded: it refers to {unsafe.group(1)}, which is not a "
            f"tensor or plain container, and dmzoo reads checkpoints weights-only so that no file "
            f"can run code. If you trust the file, load it with torch.load(weights_only=False) "
            f"yourself and re-save its state_dict.") from error
    except (EOFError, zipfile.BadZipFile, RuntimeError, OSError, KeyError, IndexError, ValueError, TypeError,
            AttributeError, OverflowError, MemoryError, struct.error, AssertionError) as error:  # a crafted file's
        raise CheckpointError(
            f"{what} {str(path)!r} is not a readable torch file ({type(error).__name__}); it is "
            f"truncated, corrupt or of another format: re-download it or use an earlier "
            f"checkpoint") from error


#: The package whose classes a checkpoint may name (``hyper_parameters["_class_path"]``).
TRUSTED_CLASS_PREFIX = "dmzoo."


def read_lightning_checkpoint(path: str | Path) -> dict[str, Any]:
    """:func:`read_checkpoint`, then check that the file is a Lightning checkpoint of a dmzoo class.

    Raises:
        CheckpointError: as :func:`read_checkpoint`; or the file holds no Lightning checkpoint
            (no ``state_dict`` / ``pytorch-lightning_version``); or its ``_class_path`` names a
            class outside dmzoo, which the command line would import.
    """
    checkpoint = read_checkpoint(path)
    if not isinstance(checkpoint, Mapping) or "state_dict" not in checkpoint \
            or "pytorch-lightning_version" not in checkpoint:
        found = ", ".join(map(repr, list(checkpoint)[:5])) if isinstance(checkpoint, Mapping) else \
            type(checkpoint).__name__
        raise CheckpointError(f"checkpoint {str(path)!r} is a torch file but not a Lightning checkpoint "
                              f"(found {found or 'an empty dict'}, expected 'state_dict' and "
                              f"'pytorch-lightning_version'); pass a .ckpt written by `dmzoo fit` or "
                              f"Trainer.save_checkpoint (a bare state dict loads with model.load_state_dict)")
    class_path = (checkpoint.get("hyper_parameters") or {}).get("_class_path")
    if class_path is not None and not (isinstance(class_path, str) and class_path.startswith(TRUSTED_CLASS_PREFIX)):
        raise CheckpointError(f"checkpoint {str(path)!r} names the class {class_path!r}, which is not one of "
                              f"dmzoo's; dmzoo imports only {TRUSTED_CLASS_PREFIX}* classes named by a file. "
                              f"Use a checkpoint of dmzoo.module.DepthCompletionSystem")
    return dict(checkpoint)


def newest_intact_checkpoint(folder: str | Path) -> Path | None:
    """The checkpoint in ``folder`` that a resume should start from, or None if there is none.

    Every ``*.ckpt`` is read (weights-only); the one furthest in training (``global_step``, then
    ``epoch``) wins, ``last.ckpt`` on a tie. When that is not ``last.ckpt`` (it is unreadable, or
    older than an epoch checkpoint, after a kill between the two saves) a warning names both.

    Raises:
        CheckpointError: checkpoints exist but none is readable; the message gives each reason.
    """
    folder = Path(folder)
    files = sorted(folder.glob("*.ckpt")) if folder.is_dir() else []
    if not files:
        return None
    progress: dict[Path, tuple[int, int, bool]] = {}
    reasons: dict[Path, str] = {}
    for path in files:
        try:
            checkpoint = read_lightning_checkpoint(path)
        except CheckpointError as error:
            reasons[path] = str(error)
            continue
        progress[path] = (int(checkpoint.get("global_step", 0)), int(checkpoint.get("epoch", 0)),
                          path.name == "last.ckpt")
    if not progress:
        raise CheckpointError(f"no readable checkpoint in {str(folder)!r} to resume from:\n  "
                              + "\n  ".join(reasons.values()) + "\nstart a new run or restore a backup")
    chosen = max(progress, key=progress.__getitem__)
    last = folder / "last.ckpt"
    if last.exists() and chosen != last:
        why = (f"is unreadable ({reasons[last]})" if last in reasons else
               f"is older (step {progress[last][0]}) than {chosen.name} (step {progress[chosen][0]})")
        warnings.warn(f"{last} {why}; resuming from {chosen} instead", stacklevel=2)
    return chosen


__getattr__ = moved(__name__, {"write_atomically": "dmzoo.atomic"})
