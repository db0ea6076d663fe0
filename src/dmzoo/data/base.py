"""Deprecated: split into :mod:`dmzoo.data.sources` (frame sources), :mod:`dmzoo.data.dataset` (the
Dataset, input modes, emulator resolution, collation) and :mod:`dmzoo.data.datamodule` (the DataModule).

Every name it held still resolves here with a ``DeprecationWarning``, so imports and saved configs
or checkpoints naming ``dmzoo.data.base.DepthDataModule`` keep working.
"""
from __future__ import annotations

from dmzoo.deprecation import moved

_MOVES = {
    **dict.fromkeys(("Discovery", "FrameListSource", "FrameSource", "PairedFileSource", "PairedFrame", "Problem",
                     "RawSample", "SubsetSource", "aspect_window"), "dmzoo.data.sources"),
    **dict.fromkeys(("INPUT_MODES", "SENSOR_INPUT_MODES", "DepthCompletionDataset", "InputMode", "check_input_mode",
                     "collate_batch", "mode_uses_gt", "resolve_emulator", "rgb_to_tensor"), "dmzoo.data.dataset"),
    **dict.fromkeys(("MAX_LISTED_PROBLEMS", "DepthDataModule", "MetricKind", "Split", "holdout_indices",
                     "raise_for_problems"), "dmzoo.data.datamodule"),
}

__getattr__ = moved(__name__, _MOVES)


def __dir__() -> list[str]:
    return sorted(_MOVES)
