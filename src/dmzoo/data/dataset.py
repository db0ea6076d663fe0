"""The dataset: frames of a source as training or evaluation items, by input mode.

Items and batches
-----------------
Every dataset yields dicts with these keys (a batch adds the leading B axis; ``name`` becomes a
list):

``rgb``    float32 (3, H, W), colour in [0, 1].
``depth``  float32 (1, H, W), the model's input depth in metres; 0 = no reading.
``gt``     float32 (1, H, W), the target depth in metres; 0 = invalid. In the paper's
           no-ground-truth mode (``emulate_from_sensor``) this is the real sensor depth.
``name``   str, the frame's id inside its dataset (e.g. ``house/uuid_d1_2``).

Input modes (``input_mode`` for training, ``eval_input_mode`` for val/test/predict)
-----------------------------------------------------------------------------------
``"sensor"``               input = the real sensor depth, target = the ground truth.
``"emulate_from_gt"``      input = an emulated sensor made from the ground truth, target = gt.
``"emulate_from_sensor"``  input = an emulated sensor made from the real sensor depth, target =
                           the real sensor depth (the paper's strategy for data without dense
                           ground truth: the network learns to fill the emulated holes).
``"emulate_from_sensor_with_gt"``  input = an emulated sensor made from the real sensor depth,
                           target = the ground truth: the evaluation of a model trained with
                           ``emulate_from_sensor`` on inputs of the same kind (e.g. 500 points
                           of the real sensor depth, scored against the dense ground truth).

Emulated holes come from :mod:`dmzoo.data.emulation` (``emulator`` is a name for
``build_emulator`` plus ``emulator_kwargs``, or any callable with the emulator signature). The
training split draws a fresh corruption on every visit of a frame; val/test/predict draw
``seeded_rng(seed, index)``, so an evaluation sees the same corruption on every run.

Each frame read is checked: a depth map the mode uses must have valid readings whose median lies
in ``depth_range`` metres (a wrong depth scale fails here, naming the file). ``verify_on_setup``
reads every frame once before training (what ``dmzoo verify-data`` does), so a corrupt frame
fails at start-up rather than in epoch 2; ``skip_bad_frames`` leaves such frames out instead and
logs each one.

Per frame the order is: read (dataset-specific crop/resize to its working resolution) -> build
input and target for the mode (emulation sees the unaugmented frame, so the segmentation cache
keyed by the frame's file stays valid) -> optional crop -> training augmentation -> tensors.
"""
from __future__ import annotations

import logging
import os
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import Dataset

from dmzoo.data.augment import AugmentationConfig, CropAnchor, JointAugmentation, crop_origin
from dmzoo.data.emulation import Emulator, build_emulator, seeded_rng
from dmzoo.data.io import PLAUSIBLE_DEPTH_M, DataError, check_depth_plausible
from dmzoo.data.sources import FrameSource, RawSample

__all__ = ["INPUT_MODES", "SENSOR_INPUT_MODES", "DepthCompletionDataset", "InputMode", "check_emulator",
           "check_input_mode", "check_mode_possible", "collate_batch", "mode_uses_gt", "resolve_emulator",
           "rgb_to_tensor"]

InputMode = Literal["sensor", "emulate_from_gt", "emulate_from_sensor", "emulate_from_sensor_with_gt"]
INPUT_MODES: tuple[str, ...] = ("sensor", "emulate_from_gt", "emulate_from_sensor", "emulate_from_sensor_with_gt")
SENSOR_INPUT_MODES: tuple[str, ...] = ("sensor", "emulate_from_sensor", "emulate_from_sensor_with_gt")
"""The input modes that read the real sensor depth."""

log = logging.getLogger(__name__)


def check_emulator(emulator: str | Emulator, emulator_kwargs: Mapping[str, Any] | None) -> dict[str, Any]:
    """Check an emulator given as a name (+ kwargs) or as a callable, without building it; returns the kwargs."""
    kwargs = dict(emulator_kwargs or {})
    if callable(emulator):
        if kwargs:
            raise ValueError("emulator_kwargs are only used with an emulator name; got a callable "
                             f"emulator together with emulator_kwargs={kwargs}. Bind them into the "
                             "callable or pass the emulator by name")
    elif not isinstance(emulator, str):
        raise ValueError(f"emulator must be a name for dmzoo.data.emulation.build_emulator or a "
                         f"callable, got {type(emulator).__name__}")
    return kwargs


def resolve_emulator(emulator: str | Emulator, emulator_kwargs: Mapping[str, Any] | None) -> Emulator:
    """Turn an emulator name (+ kwargs) into the callable, or check a given callable (:func:`check_emulator`)."""
    kwargs = check_emulator(emulator, emulator_kwargs)
    return emulator if callable(emulator) else build_emulator(emulator, **kwargs)


def mode_uses_gt(mode: str, require_gt: bool = True) -> bool:
    """Whether input mode ``mode`` reads the ground truth (``require_gt``: see the Dataset)."""
    return mode == "emulate_from_gt" or (mode in ("sensor", "emulate_from_sensor_with_gt") and require_gt)


def check_input_mode(mode: str, field_name: str = "input_mode") -> str:
    """Validate an input mode name."""
    if mode not in INPUT_MODES:
        raise ValueError(f"{field_name} must be one of {', '.join(map(repr, INPUT_MODES))}, got {mode!r}")
    return mode


def check_mode_possible(mode: str, *, has_sensor: bool, has_gt: bool, require_gt: bool = True,
                        dataset_name: str = "dataset", field_name: str = "input_mode") -> str:
    """Validate input mode ``mode`` and check that data with (or without) sensor depth and ground truth
    can serve it; the DataModules check at construction, the Dataset per split."""
    check_input_mode(mode, field_name)
    if mode in SENSOR_INPUT_MODES and not has_sensor:
        hint = f"use {field_name}='emulate_from_gt'" if has_gt else "this split cannot be used"
        raise ValueError(f"{dataset_name} has no real sensor depth, so {field_name}={mode!r} is impossible; {hint}")
    if mode_uses_gt(mode, require_gt) and not has_gt:
        raise ValueError(f"{dataset_name} has no ground truth, so {field_name}={mode!r} is impossible; use "
                         f"{field_name}='emulate_from_sensor' (the paper's no-ground-truth training: the "
                         "sensor depth becomes the target)")
    return mode


class DepthCompletionDataset(Dataset):
    """Turns a :class:`FrameSource` into training or evaluation items (see the module doc).

    Args:
        source: the frames.
        input_mode: how input and target depth are formed.
        emulator: the sensor emulator; required for the ``emulate_*`` modes.
        train: True draws fresh corruptions/crops/augmentations; False uses
            ``seeded_rng(seed, index)`` and centred crops, no augmentation.
        seed: the evaluation seed (and a component of the training streams).
        augmentation: training augmentation (ignored when ``train`` is False); None = off.
        crop: (height, width) crop applied after emulation, or None.
        crop_anchor: where the crop sits (see :func:`~dmzoo.data.augment.crop_origin`).
        require_gt: False lets ``"sensor"`` mode run on frames without ground truth (prediction
            on benchmark test sets); their ``gt`` is all zeros (invalid).
        dataset_name: used in error messages.
        depth_range: (low, high) metres for the median of each used depth map; None: no check.
        skip_bad_frames: a frame that fails to read or check is logged and replaced by the next
            good one instead of stopping the run.
    """

    def __init__(self, source: FrameSource, *, input_mode: str, emulator: Emulator | None, train: bool,
                 seed: int = 0, augmentation: AugmentationConfig | None = None,
                 crop: tuple[int, int] | None = None, crop_anchor: CropAnchor = "random",
                 require_gt: bool = True, dataset_name: str = "dataset",
                 depth_range: tuple[float, float] | None = PLAUSIBLE_DEPTH_M, skip_bad_frames: bool = False) -> None:
        check_mode_possible(input_mode, has_sensor=source.has_sensor, has_gt=source.has_gt, require_gt=require_gt,
                            dataset_name=dataset_name)
        if input_mode.startswith("emulate") and emulator is None:
            raise ValueError(f"input_mode={input_mode!r} needs an emulator")
        self.source = source
        self.checked_maps = (("sensor",) if input_mode in SENSOR_INPUT_MODES else ()) + \
            (("gt",) if mode_uses_gt(input_mode, require_gt) else ())
        self.depth_range = depth_range
        self.skip_bad_frames = bool(skip_bad_frames)
        self.input_mode = input_mode
        self.emulator = emulator
        self.train = train
        self.seed = int(seed)
        self.crop = tuple(crop) if crop is not None else None
        self.crop_anchor = crop_anchor
        self.augmentation = JointAugmentation(augmentation) if (train and augmentation) else None
        self._rng: np.random.Generator | None = None
        self._rng_pid: int | None = None

    def __len__(self) -> int:
        return len(self.source)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_rng"], state["_rng_pid"] = None, None  # each process starts its own stream
        return state

    def _training_rng(self) -> np.random.Generator:
        """This process's training stream, created on first use in each (worker) process.

        ``torch.initial_seed()`` differs per DataLoader worker and per epoch (non-persistent
        workers), and the stream keeps advancing inside a process, so every visit of a frame
        draws anew; ``lightning.seed_everything`` makes the whole run reproducible.
        """
        pid = os.getpid()
        if self._rng is None or self._rng_pid != pid:
            sequence = np.random.SeedSequence([self.seed, torch.initial_seed()])
            self._rng = np.random.default_rng(sequence)
            if self.augmentation is not None:
                self.augmentation.reseed(int(sequence.generate_state(1)[0]))
            self._rng_pid = pid
        return self._rng

    def _input_and_target(self, raw: RawSample, rng: np.random.Generator,
                          index: int) -> tuple[np.ndarray, np.ndarray]:
        gt = raw.gt if raw.gt is not None else np.zeros(raw.rgb.shape[:2], np.float32)
        if self.input_mode == "sensor":
            return raw.sensor, gt
        source = raw.gt if self.input_mode == "emulate_from_gt" else raw.sensor
        key = index if getattr(self.emulator, "keyed_by_frame_index", False) else raw.key
        emulated = self.emulator(raw.rgb, source, rng, key=key)
        emulated = np.asarray(emulated, dtype=np.float32)
        if emulated.shape != source.shape:
            raise ValueError(f"emulator returned shape {emulated.shape} for depth of shape "
                             f"{source.shape} (frame {raw.name})")
        return emulated, gt if self.input_mode == "emulate_from_sensor_with_gt" else source

    def load_checked(self, index: int) -> RawSample:
        """Read frame ``index`` and check the depth maps its mode uses (see the module doc)."""
        raw = self.source.load(index)
        for key in self.checked_maps:
            check_depth_plausible(getattr(raw, key), f"{raw.key} ({key})", self.depth_range)
        return raw

    def _load_or_skip(self, index: int) -> tuple[int, RawSample]:
        """The frame at ``index``, or with ``skip_bad_frames`` the next one that reads and checks."""
        for offset in range(len(self.source) if self.skip_bad_frames else 1):
            position = (index + offset) % len(self.source)
            try:
                return position, self.load_checked(position)
            except DataError as error:
                if not self.skip_bad_frames:
                    raise
                log.warning("skip_bad_frames: skipped frame %s: %s", self.source.name(position), error)
        raise DataError(f"skip_bad_frames: no frame of {len(self.source)} could be read; see the warnings above")

    def __getitem__(self, index: int) -> dict[str, Any]:
        index, raw = self._load_or_skip(index)
        rng = self._training_rng() if self.train else seeded_rng(self.seed, index)
        depth, target = self._input_and_target(raw, rng, index)
        rgb, extra = raw.rgb, raw.extra
        if self.crop is not None:
            try:
                row, col = crop_origin(rgb.shape[:2], self.crop, self.crop_anchor,
                                       rng if self.train else None)
            except ValueError as error:
                raise DataError(f"{raw.key}: {error}; lower the crop size") from error
            rows, cols = slice(row, row + self.crop[0]), slice(col, col + self.crop[1])
            rgb, depth, target = rgb[rows, cols], depth[rows, cols], target[rows, cols]
            extra = {key: value[:, rows, cols] for key, value in extra.items()}
        if self.augmentation is not None:
            rgb, depth, target = self.augmentation(np.ascontiguousarray(rgb), np.ascontiguousarray(depth),
                                                   np.ascontiguousarray(target))
        return {"rgb": rgb_to_tensor(rgb),
                "depth": torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[None],
                "gt": torch.from_numpy(np.ascontiguousarray(target, dtype=np.float32))[None],
                **{key: torch.from_numpy(np.ascontiguousarray(value, dtype=np.float32))
                   for key, value in extra.items()},
                "name": raw.name}


def collate_batch(items: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Stack items into a batch: tensors along a new axis 0, ``name`` as a list of str.

    Equal to ``torch.utils.data.default_collate`` for these items, but stacks in NumPy: with
    ``num_workers=0`` torch's multi-threaded ``stack`` is much slower on a busy CPU.
    """
    batch: dict[str, Any] = {}
    for key in items[0]:
        values = [item[key] for item in items]
        if isinstance(values[0], torch.Tensor):
            batch[key] = torch.from_numpy(np.stack([value.numpy() for value in values]))
        else:
            batch[key] = values
    return batch


def rgb_to_tensor(rgb: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H, W) float32 in [0, 1].

    Converted in NumPy: in the main process (``num_workers=0``) a torch element-wise op would
    start its intra-op thread pool for every image. The one RGB converter of dmzoo (datasets and
    :func:`dmzoo.inference.complete`).
    """
    out = np.empty((3, *rgb.shape[:2]), np.float32)
    np.divide(rgb.transpose(2, 0, 1), np.float32(255.0), out=out)
    return torch.from_numpy(out)

