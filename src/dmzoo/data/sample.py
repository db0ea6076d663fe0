"""The embedded real sample: Middlebury 2014 "Motorcycle", shipped with scikit-image.

``skimage.data.stereo_motorcycle()`` gives the left RGB view (500 x 741) and its dense
ground-truth disparity, both downsampled x4 from the full-size set; non-finite disparity marks
pixels without ground truth (about 7 %). Depth follows from the calibration scaled by the same
factor: ``depth_mm = baseline * focal / (disparity + doffs)``.

:class:`MotorcycleDataModule` serves it for training and evaluation. Training crops come from the
left part of the image; validation and test use the right part, which no training crop overlaps.
The sensor input is emulated from the ground truth (the paper's Felzenszwalb strategy by default);
evaluation corruptions are fixed by a seed per view, training draws a fresh one on every visit.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import lru_cache
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from dmzoo.data.sampling import build_emulator, seeded_rng

#: Calibration of Middlebury 2014 Motorcycle at scikit-image's x4-downsampled resolution.
FOCAL_PX = 994.978
DOFFS_PX = 31.086
BASELINE_MM = 193.001

Emulator = Callable[..., np.ndarray]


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


def as_item(rgb: np.ndarray, sensor: np.ndarray, gt: np.ndarray, name: str) -> dict[str, Any]:
    """One sample in the batch convention: CHW float tensors, RGB in [0, 1], depths in metres."""
    return {"rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).float() / 255.0,
            "depth": torch.from_numpy(np.ascontiguousarray(sensor, dtype=np.float32))[None],
            "gt": torch.from_numpy(np.ascontiguousarray(gt, dtype=np.float32))[None],
            "name": name}


class MotorcycleRegion(Dataset):
    """Samples from one region of the Motorcycle image.

    Training (``crop_size`` set): each item is a fresh sensor emulation of the whole region (its
    segmentation cached under ``key``), then a random crop and horizontal flip. Evaluation
    (``crop_size`` None): item ``i`` is the whole region with the corruption drawn from
    ``seeded_rng(seed, i)``, identical on every run.
    """

    def __init__(self, rgb: np.ndarray, gt: np.ndarray, emulator: Emulator, length: int,
                 key: str, crop_size: tuple[int, int] | None = None, seed: int = 0) -> None:
        if crop_size is not None and (crop_size[0] > rgb.shape[0] or crop_size[1] > rgb.shape[1]):
            raise ValueError(f"crop_size {crop_size} (H, W) is larger than the {key} region "
                             f"{rgb.shape[:2]}; choose a smaller crop_size")
        self.rgb, self.gt, self.emulator = rgb, gt, emulator
        self.length, self.key, self.crop_size, self.seed = length, key, crop_size, seed

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, Any]:
        if self.crop_size is None:
            sensor = self.emulator(self.rgb, self.gt, seeded_rng(self.seed, index), key=self.key)
            return as_item(self.rgb, sensor, self.gt, f"{self.key}/{index}")
        # Seeded from torch so that lightning.seed_everything and worker seeding apply.
        rng = np.random.default_rng(int(torch.randint(0, 2**62, ())))
        sensor = self.emulator(self.rgb, self.gt, rng, key=self.key)
        h, w = self.crop_size
        y = int(rng.integers(0, self.rgb.shape[0] - h + 1))
        x = int(rng.integers(0, self.rgb.shape[1] - w + 1))
        crop = (slice(y, y + h), slice(x, x + w))
        rgb, sensor, gt = self.rgb[crop], sensor[crop], self.gt[crop]
        if rng.random() < 0.5:
            rgb, sensor, gt = rgb[:, ::-1], sensor[:, ::-1], gt[:, ::-1]
        return as_item(rgb, sensor, gt, f"{self.key}/{index}@{y},{x}")


class MotorcycleDataModule(L.LightningDataModule):
    """The embedded Middlebury sample as a LightningDataModule.

    Args:
        crop_size: training crop (H, W) in pixels.
        batch_size: training batch size (evaluation uses batch 1: its images are whole regions).
        samples_per_epoch: training crops per epoch.
        eval_views: evaluation samples: the held-out region under this many fixed corruptions.
        holdout_fraction: share of the image width, on the right, kept for validation and test.
        gap: columns between the two regions, so that no training crop touches the held-out one.
        emulator: sensor emulation name (see ``dmzoo.data.sampling.list_emulators``) or callable.
        emulator_kwargs: its parameters.
        seed: base seed of the evaluation corruptions (validation uses ``seed``, test ``seed + 1``).
        num_workers: DataLoader workers.
    """

    metric_kind = "indoor"

    def __init__(self, crop_size: tuple[int, int] = (128, 160), batch_size: int = 4,
                 samples_per_epoch: int = 64, eval_views: int = 4, holdout_fraction: float = 0.25,
                 gap: int = 16, emulator: str | Emulator = "felzenszwalb",
                 emulator_kwargs: Mapping[str, Any] | None = None, seed: int = 0,
                 num_workers: int = 0) -> None:
        super().__init__()
        if not 0.05 <= holdout_fraction <= 0.5:
            raise ValueError(f"holdout_fraction must be in [0.05, 0.5], got {holdout_fraction}")
        if len(crop_size) != 2 or min(crop_size) < 1:
            raise ValueError(f"crop_size must be (height, width) with positive ints, got {tuple(crop_size)}")
        self.save_hyperparameters(ignore=["emulator"] if callable(emulator) else None)
        self.emulator = (build_emulator(emulator, **dict(emulator_kwargs or {}))
                         if isinstance(emulator, str) else emulator)
        rgb, gt = load_motorcycle()
        width = rgb.shape[1]
        split = int(round(width * (1 - holdout_fraction)))
        self.train_region = (rgb[:, : split - gap], gt[:, : split - gap])
        self.eval_region = (rgb[:, split:], gt[:, split:])
        self.split_column = split

    def _eval_set(self, seed: int) -> MotorcycleRegion:
        return MotorcycleRegion(*self.eval_region, self.emulator, self.hparams.eval_views,
                                key="motorcycle-heldout", seed=seed)

    def train_dataloader(self) -> DataLoader:
        data = MotorcycleRegion(*self.train_region, self.emulator, self.hparams.samples_per_epoch,
                                key="motorcycle-train", crop_size=tuple(self.hparams.crop_size))
        return DataLoader(data, batch_size=self.hparams.batch_size, shuffle=True, drop_last=True,
                          num_workers=self.hparams.num_workers,
                          persistent_workers=self.hparams.num_workers > 0)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(self._eval_set(self.hparams.seed), batch_size=1,
                          num_workers=self.hparams.num_workers)

    def test_dataloader(self) -> DataLoader:
        return DataLoader(self._eval_set(self.hparams.seed + 1), batch_size=1,
                          num_workers=self.hparams.num_workers)

    def predict_dataloader(self) -> DataLoader:
        return self.test_dataloader()
