"""Shared machinery of the dataset DataModules: frame sources, input modes, the Dataset, loaders.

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

import abc
import dataclasses
import logging
import math
import os
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from dmzoo.data.augment import AugmentationConfig, CropAnchor, JointAugmentation, crop_origin
from dmzoo.data.emulation import Emulator, build_emulator, seeded_rng
from dmzoo.data.io import (PLAUSIBLE_DEPTH_M, DataError, check_depth_plausible, check_sizes, read_depth_array,
                           read_rgb, require_dir, resize_depth, resize_rgb)

InputMode = Literal["sensor", "emulate_from_gt", "emulate_from_sensor", "emulate_from_sensor_with_gt"]
INPUT_MODES: tuple[str, ...] = ("sensor", "emulate_from_gt", "emulate_from_sensor", "emulate_from_sensor_with_gt")
SENSOR_INPUT_MODES: tuple[str, ...] = ("sensor", "emulate_from_sensor", "emulate_from_sensor_with_gt")
"""The input modes that read the real sensor depth."""
MetricKind = Literal["indoor", "kitti"]
Split = Literal["train", "val", "test", "predict"]

MAX_LISTED_PROBLEMS = 5
log = logging.getLogger(__name__)


@dataclass
class RawSample:
    """One frame as read from disk, at the dataset's working resolution.

    ``rgb`` (H, W, 3) uint8; ``sensor`` and ``gt`` (H, W) float32 metres with 0 = missing, or
    None when the dataset has no such map; ``key`` identifies the frame for caches (its file).
    ``extra``: further maps a model takes as keyword inputs (C, H, W) float32 by batch key
    (Huang et al.'s ``normals`` and ``boundary``); they are cropped with the frame but not
    augmented, so a source that gives them refuses augmentation.
    """

    name: str
    rgb: np.ndarray
    sensor: np.ndarray | None
    gt: np.ndarray | None
    key: Hashable
    extra: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class Problem:
    """A defect found while indexing or reading a dataset, tied to the file it concerns."""

    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message


class FrameSource(abc.ABC):
    """An indexed list of the frames of one split.

    ``has_sensor`` / ``has_gt`` say whether :meth:`load` returns real sensor depth and ground
    truth. :meth:`load` raises :class:`~dmzoo.data.io.DataError` naming the file on any defect.
    Implementations must be picklable (open file handles lazily, per process).
    """

    has_sensor: bool = True
    has_gt: bool = True

    @abc.abstractmethod
    def __len__(self) -> int: ...

    @abc.abstractmethod
    def name(self, index: int) -> str:
        """The id of frame ``index`` (without reading it)."""

    @abc.abstractmethod
    def load(self, index: int) -> RawSample:
        """Read frame ``index``."""


class SubsetSource(FrameSource):
    """The frames ``indices`` of another source (the good ones, after a pre-scan)."""

    def __init__(self, source: FrameSource, indices: Sequence[int]) -> None:
        self.source, self.indices = source, list(indices)
        self.has_sensor, self.has_gt = source.has_sensor, source.has_gt

    def __len__(self) -> int:
        return len(self.indices)

    def name(self, index: int) -> str:
        return self.source.name(self.indices[index])

    def load(self, index: int) -> RawSample:
        return self.source.load(self.indices[index])


class FrameListSource(FrameSource):
    """A :class:`FrameSource` over a list of per-frame records that each have a ``name``."""

    def __init__(self, frames: Sequence[Any]) -> None:
        self.frames = list(frames)

    def __len__(self) -> int:
        return len(self.frames)

    def name(self, index: int) -> str:
        return self.frames[index].name


@dataclass(frozen=True)
class PairedFrame:
    """The files of one frame: colour, sensor depth and (optionally) ground-truth depth.

    ``exact``: None takes the source's size rules; True or False overrides both for this frame.
    """

    name: str
    rgb: Path
    sensor: Path
    gt: Path | None = None
    exact: bool | None = None


class PairedFileSource(FrameListSource):
    """Frames stored as files (:class:`PairedFrame`): the reader every file-based dataset shares.

    Args:
        frames: the frames of the split.
        has_gt: whether ground truth is read (frames without a ``gt`` file get None).
        depth_scale, gt_scale: stored units per metre of the sensor and ground-truth files
            (None: the reader's default, see :func:`~dmzoo.data.io.read_depth_array`).
        read_depth: ``(path, scale) -> (H, W) float32 metres``; PNG-only datasets pass
            :func:`~dmzoo.data.io.read_depth_png`.
        image_size: (H, W) working size every map is resized to; None: the sensor's grid.
        exact_rgb: colour must have the sensor's size (else the same aspect ratio suffices).
        exact_gt: ground truth must have the size of ``gt_beside`` (else the same aspect ratio).
        gt_beside: ``"sensor"`` or ``"rgb"``: the map the ground truth is checked against.
        resize_mode: how a frame of another aspect ratio than ``image_size`` gets there:
            ``"stretch"`` resizes it whole, ``"crop"`` first cuts the centred largest window of
            ``image_size``'s aspect ratio (so nothing is distorted, and the borders are lost).
    """

    def __init__(self, frames: Sequence[PairedFrame], *, has_gt: bool, depth_scale: float | None,
                 gt_scale: float | None, read_depth: Callable[[Path, float | None], np.ndarray] = read_depth_array,
                 image_size: tuple[int, int] | None = None, exact_rgb: bool = True, exact_gt: bool = True,
                 gt_beside: Literal["sensor", "rgb"] = "sensor",
                 resize_mode: Literal["stretch", "crop"] = "stretch") -> None:
        super().__init__(frames)
        if resize_mode not in ("stretch", "crop"):
            raise ValueError(f"resize_mode must be 'stretch' or 'crop', got {resize_mode!r}")
        self.has_gt, self.depth_scale, self.gt_scale = has_gt, depth_scale, gt_scale
        self.read_depth, self.image_size, self.resize_mode = read_depth, image_size, resize_mode
        self.exact_rgb, self.exact_gt, self.gt_beside = exact_rgb, exact_gt, gt_beside

    def _to_grid(self, image: np.ndarray, grid: tuple[int, int], resize: Callable) -> np.ndarray:
        if self.resize_mode == "crop" and self.image_size is not None:
            image = image[aspect_window(image.shape[:2], grid)]
        return resize(image, grid)

    def load(self, index: int) -> RawSample:
        frame = self.frames[index]
        rgb = read_rgb(frame.rgb)
        sensor = self.read_depth(frame.sensor, self.depth_scale)
        check_sizes(frame.rgb, rgb.shape, frame.sensor, sensor.shape,
                    exact=self.exact_rgb if frame.exact is None else frame.exact)
        grid = self.image_size or sensor.shape
        gt = None
        if self.has_gt and frame.gt is not None:
            gt = self.read_depth(frame.gt, self.gt_scale)
            beside = (frame.rgb, rgb.shape) if self.gt_beside == "rgb" else (frame.sensor, sensor.shape)
            check_sizes(*beside, frame.gt, gt.shape, exact=self.exact_gt if frame.exact is None else frame.exact)
            gt = self._to_grid(gt, grid, resize_depth)
        return RawSample(name=frame.name, rgb=self._to_grid(rgb, grid, resize_rgb),
                         sensor=self._to_grid(sensor, grid, resize_depth), gt=gt, key=os.fspath(frame.rgb))


def aspect_window(shape: tuple[int, int], target: tuple[int, int]) -> tuple[slice, slice]:
    """The centred largest window of ``shape`` (H, W) with the aspect ratio of ``target`` (H, W).

    480x640 to 256x320 keeps rows 0..479 and columns 20..619 (480x600, the ratio 4:5).
    """
    height, width = shape
    crop_h = min(height, round(width * target[0] / target[1]))
    crop_w = min(width, round(height * target[1] / target[0]))
    top, left = (height - crop_h) // 2, (width - crop_w) // 2
    return slice(top, top + crop_h), slice(left, left + crop_w)


@dataclass
class Discovery:
    """The result of indexing one split: the frames found and what was wrong on the way."""

    source: FrameSource
    problems: list[Problem] = field(default_factory=list)


def resolve_emulator(emulator: str | Emulator, emulator_kwargs: Mapping[str, Any] | None) -> Emulator:
    """Turn an emulator name (+ kwargs) into the callable, or check a given callable."""
    kwargs = dict(emulator_kwargs or {})
    if callable(emulator):
        if kwargs:
            raise ValueError("emulator_kwargs are only used with an emulator name; got a callable "
                             f"emulator together with emulator_kwargs={kwargs}. Bind them into the "
                             "callable or pass the emulator by name")
        return emulator
    if not isinstance(emulator, str):
        raise ValueError(f"emulator must be a name for dmzoo.data.emulation.build_emulator or a "
                         f"callable, got {type(emulator).__name__}")
    return build_emulator(emulator, **kwargs)


def mode_uses_gt(mode: str, require_gt: bool = True) -> bool:
    """Whether input mode ``mode`` reads the ground truth (``require_gt``: see the Dataset)."""
    return mode == "emulate_from_gt" or (mode in ("sensor", "emulate_from_sensor_with_gt") and require_gt)


def check_input_mode(mode: str, field_name: str = "input_mode") -> str:
    """Validate an input mode name."""
    if mode not in INPUT_MODES:
        raise ValueError(f"{field_name} must be one of {', '.join(map(repr, INPUT_MODES))}, got {mode!r}")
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
        check_input_mode(input_mode)
        if input_mode in SENSOR_INPUT_MODES and not source.has_sensor:
            hint = "use input_mode='emulate_from_gt'" if source.has_gt else "this split cannot be used"
            raise ValueError(f"{dataset_name} has no real sensor depth, so input_mode={input_mode!r} "
                             f"is impossible; {hint}")
        if mode_uses_gt(input_mode, require_gt) and not source.has_gt:
            raise ValueError(f"{dataset_name} has no ground truth here, so input_mode={input_mode!r} "
                             "is impossible; use input_mode='emulate_from_sensor' (the paper's "
                             "no-ground-truth training: the sensor depth becomes the target)")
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


def holdout_indices(count: int, fraction: float) -> list[int]:
    """Positions held out from ``count`` sorted items: ``round(count * fraction)``, evenly spread.

    Position ``i`` is held out when ``floor((i + 1) * f + 1/2) > floor(i * f + 1/2)``
    (f = fraction): for f = 0.2 every fifth item, starting with the third (2, 7, 12, ...); a
    small folder with f = 0.1 still holds out one item from 5 items up. Deterministic, no seed.
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"holdout fraction must be in [0, 1), got {fraction}")
    return [i for i in range(count)
            if math.floor((i + 1) * fraction + 0.5 + 1e-9) > math.floor(i * fraction + 0.5 + 1e-9)]


class DepthDataModule(L.LightningDataModule):
    """Base of all dataset DataModules: modes, emulation, augmentation and loaders.

    Subclasses set ``dataset_name`` and ``metric_kind`` and implement :meth:`discover`.

    Args:
        root: the dataset folder; it must exist.
        input_mode: input/target mode for training (see the module doc).
        eval_input_mode: mode for val/test/predict; None = same as ``input_mode``.
        emulator: emulator name for ``dmzoo.data.emulation.build_emulator`` or a callable.
        emulator_kwargs: keyword arguments for ``build_emulator``.
        augment: True = default :class:`AugmentationConfig`, False = off, a config or a mapping of its fields.
        train_crop: (H, W) crop of training frames, or None.
        eval_crop: (H, W) crop of val/test/predict frames (centred or bottom), or None.
        crop_anchor: ``"bottom"``, ``"center"`` or ``"random"`` (random only when training).
        batch_size: training batch size. eval_batch_size: val/test/predict (None = batch_size).
        num_workers, pin_memory: DataLoader settings.
        persistent_workers: keep workers between epochs; only applied when num_workers > 0.
        seed: seed of the evaluation corruption (``seeded_rng(seed, index)``).
        drop_last: drop the last incomplete training batch (BatchNorm dislikes batches of 1).
        depth_range: (low, high) metres the median valid depth of every frame must lie in
            (default :data:`~dmzoo.data.io.PLAUSIBLE_DEPTH_M`); None disables the unit check.
        verify_on_setup: read and check every frame of a split when it is set up, and stop with
            the list of bad files before training starts.
        skip_bad_frames: leave bad frames out (found by ``verify_on_setup``, or when read) and log
            each one, instead of stopping.
    """

    dataset_name: ClassVar[str] = "dataset"
    metric_kind: ClassVar[MetricKind] = "indoor"
    cli_name: ClassVar[str] = "dataset"
    """The name ``dmzoo verify-data`` knows this dataset by (set by ``register_datamodule``)."""
    needs_root: ClassVar[bool] = True
    """False for data shipped with a package (the embedded sample): ``root`` is then None."""

    def _require_root(self, root: str | os.PathLike | None) -> Path:
        """``root`` as a Path: an existing folder (a DataModule that also reads one-file recordings
        overrides this)."""
        return require_dir(root, f"{self.dataset_name} root",
                           f"pass the folder that holds the {self.dataset_name} data")

    def __init__(self, root: str | os.PathLike | None, *, input_mode: InputMode = "sensor",
                 eval_input_mode: InputMode | None = None, emulator: str | Emulator = "felzenszwalb",
                 emulator_kwargs: Mapping[str, Any] | None = None,
                 augment: bool | AugmentationConfig | Mapping[str, Any] = True, train_crop: Sequence[int] | None = None,
                 eval_crop: Sequence[int] | None = None, crop_anchor: CropAnchor = "random",
                 batch_size: int = 8, eval_batch_size: int | None = None, num_workers: int = 0,
                 pin_memory: bool = False, persistent_workers: bool = True, seed: int = 0,
                 drop_last: bool = True, depth_range: tuple[float, float] | None = PLAUSIBLE_DEPTH_M,
                 verify_on_setup: bool = False, skip_bad_frames: bool = False) -> None:
        super().__init__()
        # Records the subclass's constructor arguments too (Lightning walks the __init__ frames),
        # so checkpoints and CLI configs say which data a model was trained on; only plain values,
        # so that checkpoints load weights-only (an augmentation config as a dict, no callable).
        self.save_hyperparameters(ignore=["emulator"] if callable(emulator) else None)
        if isinstance(augment, Mapping):
            augment = AugmentationConfig(**augment)
        if isinstance(augment, AugmentationConfig):
            self.hparams["augment"] = dataclasses.asdict(augment)
        self.root = self._require_root(root) if self.needs_root else None
        self.input_mode = check_input_mode(input_mode)
        self.eval_input_mode = check_input_mode(eval_input_mode or input_mode, "eval_input_mode")
        if callable(emulator) and emulator_kwargs:
            raise ValueError("emulator_kwargs are only used with an emulator name; got a callable emulator "
                             f"together with emulator_kwargs={dict(emulator_kwargs)}. Bind them into the "
                             "callable or pass the emulator by name")
        self.emulator_spec = emulator
        self.emulator_kwargs = dict(emulator_kwargs or {})
        if augment is True:
            augment = AugmentationConfig()
        if augment is not False and not isinstance(augment, AugmentationConfig):
            raise ValueError(f"augment must be True, False, an AugmentationConfig or a mapping of its fields, "
                             f"got {augment!r}")
        self.augmentation: AugmentationConfig | None = augment or None
        self.train_crop = _check_size(train_crop, "train_crop")
        self.eval_crop = _check_size(eval_crop, "eval_crop")
        if crop_anchor not in ("bottom", "center", "random"):
            raise ValueError(f"crop_anchor must be 'bottom', 'center' or 'random', got {crop_anchor!r}")
        self.crop_anchor = crop_anchor
        for name, value in (("batch_size", batch_size), ("eval_batch_size", eval_batch_size or 1)):
            if int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if num_workers < 0:
            raise ValueError(f"num_workers must be >= 0, got {num_workers}")
        if seed < 0:
            raise ValueError(f"seed must be a non-negative integer (seeded_rng needs one), got {seed}")
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size or batch_size)
        self.num_workers = int(num_workers)
        self.pin_memory = bool(pin_memory)
        self.persistent_workers = bool(persistent_workers)
        self.seed = int(seed)
        self.drop_last = bool(drop_last)
        if depth_range is not None and not 0 <= depth_range[0] < depth_range[1]:
            raise ValueError(f"depth_range must be (low, high) metres with 0 <= low < high, or None, got {depth_range}")
        self.depth_range = None if depth_range is None else (float(depth_range[0]), float(depth_range[1]))
        self.verify_on_setup = bool(verify_on_setup)
        self.skip_bad_frames = bool(skip_bad_frames)
        self._emulator: Emulator | None = None
        self.datasets: dict[str, DepthCompletionDataset] = {}

    # --- to implement -------------------------------------------------------------------------
    @abc.abstractmethod
    def discover(self, split: Split) -> Discovery:
        """Index the frames of ``split``; missing files become problems, not exceptions.

        Raises :class:`DataError` only when the split cannot be indexed at all (e.g. a missing
        split file).
        """
        raise NotImplementedError(f"{type(self).__name__} must implement discover(split)")

    @property
    def splits(self) -> tuple[str, ...]:
        """The splits this DataModule serves (``dmzoo verify-data`` checks each)."""
        return ("train", "val", "test")

    def requires_gt(self, split: str) -> bool:
        """Whether ``"sensor"`` and ``"emulate_from_sensor_with_gt"`` need ground truth on ``split`` (False for
        benchmark test sets)."""
        return True

    # --- shared ---------------------------------------------------------------------------------
    def _check_modes_possible(self, *, has_sensor: bool, has_gt: bool) -> None:
        """Reject, at construction, input modes the dataset's files cannot serve."""
        for field_name, mode in (("input_mode", self.input_mode), ("eval_input_mode", self.eval_input_mode)):
            if mode in SENSOR_INPUT_MODES and not has_sensor:
                raise ValueError(f"{self.dataset_name} has no real sensor depth, so {field_name}={mode!r} "
                                 "is impossible; use 'emulate_from_gt'")
            if mode_uses_gt(mode) and not has_gt:
                raise ValueError(f"{self.dataset_name} has no ground truth, so {field_name}={mode!r} is "
                                 "impossible; use 'emulate_from_sensor' (sensor depth as the target)")

    def evaluation_seed(self, split: str) -> int:
        """The seed of ``split``'s corruptions: ``seeded_rng(seed, index)`` per evaluation frame."""
        return self.seed

    def mode_for(self, split: str) -> str:
        """The input mode used on ``split``."""
        return self.input_mode if split == "train" else self.eval_input_mode

    @property
    def emulator(self) -> Emulator:
        """The resolved emulator (built on first use, so sensor-only runs never need it)."""
        if self._emulator is None:
            self._emulator = resolve_emulator(self.emulator_spec, self.emulator_kwargs)
        return self._emulator

    def build_dataset(self, split: Split) -> DepthCompletionDataset:
        """Index ``split`` and wrap it; raises :class:`DataError` listing problems if any."""
        discovery = self.discover(split)
        raise_for_problems(discovery.problems, f"{type(self).__name__} split {split!r}",
                           f"dmzoo verify-data {self.cli_name} {self.root}")
        if len(discovery.source) == 0:
            raise DataError(f"{self.root}: {type(self).__name__} found no frames for split {split!r}; "
                            f"check the layout with `dmzoo verify-data {self.cli_name} {self.root}`")
        mode = self.mode_for(split)
        train = split == "train"
        dataset = DepthCompletionDataset(
            discovery.source, input_mode=mode,
            emulator=self.emulator if mode.startswith("emulate") else None, train=train,
            seed=self.evaluation_seed(split), augmentation=self.augmentation if train else None,
            crop=self.train_crop if train else self.eval_crop, crop_anchor=self.crop_anchor,
            require_gt=self.requires_gt(split), dataset_name=f"{self.dataset_name} ({split})",
            depth_range=self.depth_range, skip_bad_frames=self.skip_bad_frames)
        if self.verify_on_setup:
            self._prescan(dataset, split)
        return dataset

    def _prescan(self, dataset: DepthCompletionDataset, split: str) -> None:
        """Read every frame of ``dataset``; raise listing the bad ones, or drop them with ``skip_bad_frames``."""
        good, problems = [], []
        for index in range(len(dataset.source)):
            try:
                dataset.load_checked(index)
                good.append(index)
            except (DataError, OSError) as error:
                problems.append(Problem("", str(error)))
        if not self.skip_bad_frames:
            raise_for_problems(problems, f"{type(self).__name__} split {split!r} (verify_on_setup)",
                               f"dmzoo verify-data {self.cli_name} {self.root}")
        for problem in problems:
            log.warning("skip_bad_frames: left out of split %r: %s", split, problem)
        if not good:
            raise DataError(f"{self.root}: every frame of split {split!r} is bad; see the warnings above")
        dataset.source = SubsetSource(dataset.source, good)

    def setup(self, stage: str | None = None) -> None:
        wanted = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",),
                  "predict": ("predict",), None: ("train", "val", "test")}[stage]
        for split in wanted:
            if split not in self.datasets:
                self.datasets[split] = self.build_dataset(split)

    def _dataset(self, split: Split) -> DepthCompletionDataset:
        if split not in self.datasets:
            self.datasets[split] = self.build_dataset(split)
        return self.datasets[split]

    def _loader(self, split: Split, *, shuffle: bool, batch_size: int, drop_last: bool) -> DataLoader:
        dataset = self._dataset(split)
        return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle, num_workers=self.num_workers,
                          collate_fn=collate_batch, pin_memory=self.pin_memory,
                          drop_last=drop_last and len(dataset) > batch_size,
                          persistent_workers=self.persistent_workers and self.num_workers > 0)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True, batch_size=self.batch_size, drop_last=self.drop_last)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False, batch_size=self.eval_batch_size, drop_last=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False, batch_size=self.eval_batch_size, drop_last=False)

    def predict_dataloader(self) -> DataLoader:
        return self._loader("predict", shuffle=False, batch_size=self.eval_batch_size, drop_last=False)


def _check_size(size: Sequence[int] | None, field_name: str) -> tuple[int, int] | None:
    if size is None:
        return None
    values = tuple(int(v) for v in size)
    if len(values) != 2 or min(values) < 1:
        raise ValueError(f"{field_name} must be (height, width) with positive ints, got {size!r}")
    return values  # type: ignore[return-value]


def raise_for_problems(problems: Sequence[Problem], context: str, verify_command: str) -> None:
    """Raise one :class:`DataError` listing the first problems, or return if there are none."""
    if not problems:
        return
    listed = "\n".join(f"  {problem}" for problem in problems[:MAX_LISTED_PROBLEMS])
    more = f"\n  ... and {len(problems) - MAX_LISTED_PROBLEMS} more" if len(problems) > MAX_LISTED_PROBLEMS else ""
    raise DataError(f"{context}: {len(problems)} problem(s) in the data:\n{listed}{more}\n"
                    f"Fix or remove these files; `{verify_command}` prints a full report.")

