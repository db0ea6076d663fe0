"""The embedded real sample: Middlebury 2014 "Motorcycle", shipped with scikit-image.

``skimage.data.stereo_motorcycle()`` gives the left RGB view (500 x 741) and its dense
ground-truth disparity, both downsampled x4 from the full-size set; non-finite disparity marks
pixels without ground truth (about 7 %). Depth follows from the calibration scaled by the same
factor: ``depth_mm = baseline * focal / (disparity + doffs)``.

:class:`MotorcycleDataModule` serves it through the shared :class:`~dmzoo.data.datamodule.DepthDataModule`
pipeline like every dataset: its frame source is one region of the image. Training crops come
from the left part; validation and test use the right part, which no training crop overlaps. The
sensor input is emulated from the ground truth (the paper's Felzenszwalb strategy by default);
evaluation corruptions are fixed by a seed per view, training draws a fresh one on every visit.
"""
from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache
from typing import Any

import numpy as np

from dmzoo.data.augment import FLIP_ONLY
from dmzoo.data.datamodule import DepthDataModule, Split
from dmzoo.data.dataset import DepthCompletionDataset
from dmzoo.data.emulation import Emulator
from dmzoo.data.registry import register_datamodule
from dmzoo.data.sources import Discovery, FrameSource, RawSample

#: Calibration of Middlebury 2014 Motorcycle at scikit-image's x4-downsampled resolution.
FOCAL_PX = 994.978
DOFFS_PX = 31.086
BASELINE_MM = 193.001


@lru_cache(maxsize=1)
def _load() -> tuple[np.ndarray, np.ndarray]:
    from skimage.data import stereo_motorcycle

    left, _right, disparity = stereo_motorcycle()
    valid = np.isfinite(disparity)
    depth = np.zeros(disparity.shape, np.float32)
    depth[valid] = BASELINE_MM * FOCAL_PX / (disparity[valid] + DOFFS_PX) / 1000.0
    left.setflags(write=False)
    depth.setflags(write=False)
    return left, depth


def load_motorcycle() -> tuple[np.ndarray, np.ndarray]:
    """Return ``(rgb, depth)``: RGB uint8 (500, 741, 3) and ground-truth depth in metres
    (500, 741) float32, 0 where Middlebury has no ground truth. Read-only arrays."""
    return _load()


class RegionSource(FrameSource):
    """``length`` visits of one image region: every frame is the region, cached under ``key``."""

    has_sensor = False

    def __init__(self, rgb: np.ndarray, gt: np.ndarray, key: str, length: int) -> None:
        self.rgb, self.gt, self.key, self.length = rgb, gt, key, int(length)

    def __len__(self) -> int:
        return self.length

    def name(self, index: int) -> str:
        return f"{self.key}/{index}"

    def load(self, index: int) -> RawSample:
        return RawSample(name=self.name(index), rgb=self.rgb, sensor=None, gt=self.gt, key=self.key)


@register_datamodule("sample")
class MotorcycleDataModule(DepthDataModule):
    """The embedded Middlebury sample as a :class:`~dmzoo.data.datamodule.DepthDataModule`.

    Input mode ``emulate_from_gt``; training items are random crops with a horizontal flip,
    evaluation items the whole held-out region (batch 1).

    Args:
        crop_size: training crop (H, W) in pixels.
        batch_size: training batch size (evaluation uses batch 1: its images are whole regions).
        samples_per_epoch: training crops per epoch.
        eval_views: evaluation samples: the held-out region under this many fixed corruptions.
        holdout_fraction: share of the image width, on the right, kept for validation and test.
        gap: columns between the two regions, so that no training crop touches the held-out one.
        emulator: sensor emulation name (see ``dmzoo.data.emulation.list_emulators``) or callable.
        emulator_kwargs: its parameters.
        seed: base seed of the evaluation corruptions (validation uses ``seed``, test ``seed + 1``).
        num_workers: DataLoader workers.
    """

    dataset_name = "Motorcycle sample"
    metric_kind = "indoor"
    needs_root = False

    def __init__(self, crop_size: tuple[int, int] = (128, 160), batch_size: int = 4,
                 samples_per_epoch: int = 64, eval_views: int = 4, holdout_fraction: float = 0.25,
                 gap: int = 16, emulator: str | Emulator = "felzenszwalb",
                 emulator_kwargs: Mapping[str, Any] | None = None, seed: int = 0,
                 num_workers: int = 0) -> None:
        if not 0.05 <= holdout_fraction <= 0.5:
            raise ValueError(f"holdout_fraction must be in [0.05, 0.5], got {holdout_fraction}")
        if len(crop_size) != 2 or min(crop_size) < 1:
            raise ValueError(f"crop_size must be (height, width) with positive ints, got {tuple(crop_size)}")
        super().__init__(None, input_mode="emulate_from_gt", emulator=emulator, emulator_kwargs=emulator_kwargs,
                         augment=FLIP_ONLY, train_crop=crop_size, batch_size=batch_size, eval_batch_size=1,
                         num_workers=num_workers, seed=seed)
        rgb, gt = load_motorcycle()
        split = int(round(rgb.shape[1] * (1 - holdout_fraction)))
        self.train_region = (rgb[:, : split - gap], gt[:, : split - gap])
        self.eval_region = (rgb[:, split:], gt[:, split:])
        self.split_column = split

    def evaluation_seed(self, split: str) -> int:
        """Validation draws from ``seed``, test and predict from ``seed + 1``."""
        return self.seed + (split in ("test", "predict"))

    def discover(self, split: Split) -> Discovery:
        if split == "train":
            return Discovery(RegionSource(*self.train_region, "motorcycle-train", self.hparams.samples_per_epoch))
        return Discovery(RegionSource(*self.eval_region, "motorcycle-heldout", self.hparams.eval_views))

    def build_dataset(self, split: Split) -> DepthCompletionDataset:
        region = self.train_region[0].shape[:2]
        if split == "train" and (self.train_crop[0] > region[0] or self.train_crop[1] > region[1]):
            raise ValueError(f"crop_size {self.train_crop} (H, W) is larger than the motorcycle-train region "
                             f"{region}; choose a smaller crop_size")
        return super().build_dataset(split)
