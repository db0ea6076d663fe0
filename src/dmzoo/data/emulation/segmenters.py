"""Segmenters for ``z_g``: HxWx3 uint8 RGB -> HxW non-negative integer labels.

Felzenszwalb-Huttenlocher (the paper's best), quickshift and SLIC, as frozen dataclasses: the
segmentation cache keys its entries by the segmenter, so each is deterministic and hashable.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from skimage import segmentation

class Segmenter(Protocol):
    """An image segmenter: HxWx3 uint8 -> HxW non-negative integer labels.

    It must be deterministic, hashable and have a stable ``repr`` (a frozen dataclass is): the
    segmentation cache keys its entries by it.
    """

    def __call__(self, rgb: np.ndarray) -> np.ndarray: ...


def _require(segmenter: object, field: str, ok: bool, rule: str) -> None:
    """Raise ``ValueError`` naming ``segmenter``'s ``field`` and the ``rule`` it breaks, unless ``ok``."""
    if not ok:
        raise ValueError(f"{type(segmenter).__name__}.{field} must {rule}, got {getattr(segmenter, field)!r}")


@dataclass(frozen=True)
class FelzenszwalbSegmenter:
    """Felzenszwalb-Huttenlocher graph segmentation (``skimage.segmentation.felzenszwalb``).

    The paper's best ``z_g``: its segments follow colour edges, so the small ones trace the
    boundaries and thin structures where real sensors lose depth.

    Attributes:
        scale: the merge threshold's scale (scikit-image units); larger gives larger segments.
        sigma: Gaussian pre-smoothing in pixels.
        min_size: smallest segment in pixels (smaller ones are merged into a neighbour).
    Defaults: ``sigma`` and ``min_size`` are scikit-image's; ``scale`` = 100 gives about 600
    segments on a 256x320 indoor-like image.
    """

    scale: float = 100.0
    sigma: float = 0.8
    min_size: int = 20

    def __post_init__(self) -> None:
        _require(self, "scale", self.scale > 0, "be > 0")
        _require(self, "sigma", self.sigma >= 0, "be >= 0 pixels")
        _require(self, "min_size", isinstance(self.min_size, (int, np.integer)) and self.min_size >= 1,
                 "be an integer >= 1 pixel")

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return segmentation.felzenszwalb(rgb, scale=self.scale, sigma=self.sigma,
                                         min_size=int(self.min_size), channel_axis=-1)


@dataclass(frozen=True)
class QuickshiftSegmenter:
    """Quickshift mode seeking in (colour, position) space (``skimage.segmentation.quickshift``).

    Attributes:
        ratio: colour versus position weight in [0, 1] (lower favours position).
        kernel_size: width in pixels of the Gaussian density kernel.
        max_dist: cut-off distance for linking pixels (larger gives fewer segments).
        sigma: Gaussian pre-smoothing in pixels.
        tie_break_seed: seed of the tiny noise quickshift adds to break ties; fixed so the
            segmentation is deterministic (which the cache requires).
    Defaults are scikit-image's.
    """

    ratio: float = 1.0
    kernel_size: float = 5.0
    max_dist: float = 10.0
    sigma: float = 0.0
    tie_break_seed: int = 42

    def __post_init__(self) -> None:
        _require(self, "ratio", 0.0 <= self.ratio <= 1.0, "lie in [0, 1]")
        _require(self, "kernel_size", self.kernel_size > 0, "be > 0 pixels")
        _require(self, "max_dist", self.max_dist > 0, "be > 0")
        _require(self, "sigma", self.sigma >= 0, "be >= 0 pixels")

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return segmentation.quickshift(rgb, ratio=self.ratio, kernel_size=self.kernel_size,
                                       max_dist=self.max_dist, sigma=self.sigma,
                                       rng=self.tie_break_seed, channel_axis=-1)


@dataclass(frozen=True)
class SlicSegmenter:
    """SLIC superpixels, k-means in (Lab colour, position) space (``skimage.segmentation.slic``).

    Attributes:
        n_segments: approximate number of superpixels in the image.
        compactness: colour versus position weight; larger gives squarer superpixels.
        sigma: Gaussian pre-smoothing in pixels.
    Default ``n_segments`` = 400 gives superpixels of about 200 pixels at 256x320, the scale of
    real sensor holes; ``compactness`` is scikit-image's default.
    """

    n_segments: int = 400
    compactness: float = 10.0
    sigma: float = 0.0

    def __post_init__(self) -> None:
        _require(self, "n_segments", isinstance(self.n_segments, (int, np.integer)) and self.n_segments >= 1,
                 "be an integer >= 1")
        _require(self, "compactness", self.compactness > 0, "be > 0")
        _require(self, "sigma", self.sigma >= 0, "be >= 0 pixels")

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return segmentation.slic(rgb, n_segments=int(self.n_segments),
                                 compactness=self.compactness, sigma=self.sigma, start_label=0,
                                 channel_axis=-1)
