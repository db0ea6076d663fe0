"""The DataModule every dataset shares: input modes, emulation, augmentation, checks and loaders.

A dataset subclasses :class:`DepthDataModule`, sets ``dataset_name`` and ``metric_kind`` and
implements :meth:`~DepthDataModule.discover`, which indexes one split into a
:class:`~dmzoo.data.sources.Discovery`; the base class wraps each split in a
:class:`~dmzoo.data.dataset.DepthCompletionDataset` (items, batches and input modes are described
there) and serves the loaders.
"""
from __future__ import annotations

import abc
import dataclasses
import logging
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, Literal

import lightning as L
from torch.utils.data import DataLoader

from dmzoo.data.augment import AugmentationConfig, CropAnchor
from dmzoo.data.dataset import (DepthCompletionDataset, InputMode, check_emulator, check_input_mode,
                                check_mode_possible, collate_batch, resolve_emulator)
from dmzoo.data.emulation import Emulator
from dmzoo.data.io import PLAUSIBLE_DEPTH_M, DataError, require_dir
from dmzoo.data.sources import Discovery, Problem, SubsetSource

__all__ = ["DepthDataModule", "MetricKind", "Split", "holdout_indices", "raise_for_problems"]

MetricKind = Literal["indoor", "kitti"]
Split = Literal["train", "val", "test", "predict"]

MAX_LISTED_PROBLEMS = 5
log = logging.getLogger(__name__)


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
        self.emulator_spec = emulator
        self.emulator_kwargs = check_emulator(emulator, emulator_kwargs)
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
        """Reject, at construction, input modes the dataset's files cannot serve (:func:`check_mode_possible`)."""
        for field_name, mode in (("input_mode", self.input_mode), ("eval_input_mode", self.eval_input_mode)):
            check_mode_possible(mode, has_sensor=has_sensor, has_gt=has_gt, dataset_name=self.dataset_name,
                                field_name=field_name)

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

