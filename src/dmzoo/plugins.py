"""Lightning plugins of dmzoo's Trainers."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from lightning.fabric.plugins import TorchCheckpointIO

from dmzoo.atomic import write_atomically
from dmzoo.checkpoint_io import read_lightning_checkpoint


class SafeCheckpointIO(TorchCheckpointIO):
    """Lightning checkpoint I/O that writes atomically in the destination folder and reads weights-only.

    dmzoo's Trainers (``dmzoo fit``, the recipes, the demo) use it: a kill during a save leaves
    the previous checkpoint intact, and ``Trainer.fit(ckpt_path=...)`` reads through
    :func:`read_lightning_checkpoint`.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: str | os.PathLike,
                        storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__}.save_checkpoint takes no storage_options, got {storage_options!r}")
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        write_atomically(path, lambda handle: torch.save(checkpoint, handle))

    def load_checkpoint(self, path: str | os.PathLike, map_location: Any = None,
                        weights_only: bool | None = None) -> dict[str, Any]:
        return read_lightning_checkpoint(path)
