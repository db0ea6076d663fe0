"""Reading checkpoint files safely: weights only, with errors that name the file.

Every file a user hands to dmzoo (a Lightning checkpoint, the authors' release files, encoder
weights) is read through :func:`read_checkpoint`. It never unpickles arbitrary objects, so a
crafted file cannot run code, and each way a file can be unusable gets one clear message.
"""
from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import torch


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used; the message names the file and the fix."""


def read_checkpoint(path: str | Path, what: str = "checkpoint") -> Any:
    """Load ``path`` with ``torch.load(weights_only=True)`` onto the CPU.

    Args:
        path: the file to read.
        what: what the file is meant to be, for the error messages (``"checkpoint"``,
            ``"encoder weights"``, ...).

    Raises:
        CheckpointError: the path is missing, a directory, empty, truncated, not a torch file,
            or holds objects other than tensors and plain containers.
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
        raise CheckpointError(
            f"{what} {str(path)!r} was not loaded: it refers to {unsafe.group(1)}, which is not a "
            f"tensor or plain container, and dmzoo reads checkpoints weights-only so that no file "
            f"can run code. If you trust the file, load it with torch.load(weights_only=False) "
            f"yourself and re-save its state_dict.") from error
    except (EOFError, zipfile.BadZipFile, RuntimeError, OSError) as error:
        raise CheckpointError(
            f"{what} {str(path)!r} is not a readable torch file ({type(error).__name__}); it is "
            f"truncated, corrupt or of another format: re-download it or use an earlier "
            f"checkpoint") from error
