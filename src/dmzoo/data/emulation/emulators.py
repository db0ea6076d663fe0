"""The emulators: ``z_g`` (:class:`SegmentAreaMasking`), ``z_n`` (:class:`UniformSpatter`), their
composition, the baselines, and :func:`calibrate_area_threshold` for ``z_g``'s threshold.
"""
from __future__ import annotations

from collections.abc import Hashable, Iterable

import numpy as np
from scipy import ndimage

from dmzoo.data.emulation.cache import Segments, SegmentationCache, shared_cache
from dmzoo.data.emulation.common import (FELZENSZWALB_AREA_THRESHOLD, NOISE_RATE, Emulator, ValueOrRange,
                                         check_range, check_rgbd, check_rng, describe, draw, format_range)
from dmzoo.data.emulation.segmenters import Segmenter

class SegmentAreaMasking:
    """``z_g``: zero the depth in every image segment whose area is below a threshold.

    Args:
        segmenter: e.g. :class:`FelzenszwalbSegmenter` (paper default), :class:`QuickshiftSegmenter`,
            :class:`SlicSegmenter`, or any deterministic, hashable ``rgb -> labels`` callable.
        area_threshold: as a fraction of the image area (so one value works at any resolution);
            segments with ``area < area_threshold * H * W`` pixels are zeroed, the others kept.
            A ``(low, high)`` pair draws a new threshold uniformly on every call, which varies
            the masks between epochs even though the segmentation is cached.
        cache: the :class:`SegmentationCache` to use; by default the process-wide
            :func:`~dmzoo.data.emulation.cache.shared_cache`. Pass ``SegmentationCache()`` for a
            private one, ``SegmentationCache(max_bytes=0)`` to disable.
    """

    def __init__(self, segmenter: Segmenter, area_threshold: ValueOrRange = FELZENSZWALB_AREA_THRESHOLD,
                 cache: SegmentationCache | None = None) -> None:
        if not callable(segmenter):
            raise ValueError(f"segmenter must be a callable rgb -> labels (e.g. "
                             f"FelzenszwalbSegmenter()), got {describe(segmenter)}")
        if cache is not None and not isinstance(cache, SegmentationCache):
            raise ValueError(f"cache must be a SegmentationCache or None, got {describe(cache)}")
        self.segmenter = segmenter
        self.area_threshold = check_range("area_threshold", area_threshold, 0.0, 1.0)
        self.cache = shared_cache() if cache is None else cache

    def __repr__(self) -> str:
        return (f"SegmentAreaMasking({self.segmenter!r}, "
                f"area_threshold={format_range(self.area_threshold)})")

    def segments(self, rgb: np.ndarray, key: Hashable | None = None) -> Segments:
        """The (cached when ``key`` is given) segmentation of ``rgb``."""
        return self.cache.segments(self.segmenter, rgb, key)

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                 key: Hashable | None = None) -> np.ndarray:
        check_rgbd(rgb, depth)
        check_rng(rng)
        threshold = draw(self.area_threshold, rng)
        segments = self.segments(rgb, key)
        # Compared as fractions, exactly as calibrate_area_threshold computes them.
        keep = segments.areas / depth.size >= threshold
        return np.where(keep[segments.labels], depth, np.float32(0.0))


class UniformSpatter:
    """``z_n``: zero every pixel independently with probability ``rate`` (uniform spattering).

    Args:
        rate: probability in [0, 1] that a pixel is zeroed, i.e. the expected share of the
            valid depth that is lost; a ``(low, high)`` pair draws a new rate every call.
    """

    def __init__(self, rate: ValueOrRange = NOISE_RATE) -> None:
        self.rate = check_range("rate", rate, 0.0, 1.0)

    def __repr__(self) -> str:
        return f"UniformSpatter(rate={format_range(self.rate)})"

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                 key: Hashable | None = None) -> np.ndarray:
        check_rgbd(rgb, depth)
        check_rng(rng)
        rate = draw(self.rate, rng)
        hit = rng.random(depth.shape) < rate
        return np.where(hit, np.float32(0.0), depth)


class ComposeEmulators:
    """Apply emulators in order: ``ComposeEmulators(z_g, z_n)`` is the paper's ``z_n(z_g(t))``.

    Every stage sees the original RGB image and the previous stage's depth; ``key`` and ``rng``
    are passed to each (the stages draw from ``rng`` in order).
    """

    def __init__(self, *stages: Emulator) -> None:
        if not stages:
            raise ValueError("ComposeEmulators needs at least one emulator stage")
        for position, stage in enumerate(stages):
            if not callable(stage):
                raise ValueError(f"ComposeEmulators stage {position} must be an emulator "
                                 f"callable, got {describe(stage)}")
        self.stages = tuple(stages)

    def __repr__(self) -> str:
        return f"ComposeEmulators({', '.join(repr(stage) for stage in self.stages)})"

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                 key: Hashable | None = None) -> np.ndarray:
        for stage in self.stages:
            depth = stage(rgb, depth, rng, key)
        return depth


class UniformPointSampling:
    """Keep ``num_points`` valid pixels drawn uniformly without replacement, zero the rest.

    The "sparse" baseline of the paper's Table (Ma & Karaman; 500 points on NYUv2). An image
    with fewer valid pixels keeps them all.
    """

    def __init__(self, num_points: int = 500) -> None:
        if isinstance(num_points, bool) or not isinstance(num_points, (int, np.integer)) or num_points < 0:
            raise ValueError(f"num_points must be a non-negative integer, got {num_points!r}")
        self.num_points = int(num_points)

    def __repr__(self) -> str:
        return f"UniformPointSampling(num_points={self.num_points})"

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                 key: Hashable | None = None) -> np.ndarray:
        check_rgbd(rgb, depth)
        check_rng(rng)
        valid = np.flatnonzero(depth > 0)
        chosen = rng.choice(valid, size=min(self.num_points, valid.size), replace=False)
        sparse = np.zeros_like(depth)
        sparse.flat[chosen] = depth.flat[chosen]
        return sparse


class BlurredNoiseCorruption:
    """The corruption of the authors' first code release (blurred-noise holes), in three steps.

    1. ``range_cut``: draw a depth uniformly between the map's smallest and largest valid
       depth and zero everything farther (a random maximum range).
    2. Deform: blur uniform noise with a Gaussian of ``sigma`` pixels; the pixels above its
       ``1 - deform_fraction`` quantile form blobs whose valid depth is replaced by one value,
       the blobs' mean depth times ``2 ** U(-deform_log2_range, deform_log2_range)``. These
       pixels stay valid but wrong (outliers), so this step, unlike the other emulators,
       changes depth values.
    3. Void: the same with a fresh noise field and ``void_fraction``; those pixels are zeroed.

    Defaults are the release's: sigma 8, 2 % deform, 30 % void, scale 2^U(-1, 1), range cut on.
    Border handling of the blur is an unpublished detail: mirror padding is used here.
    """

    def __init__(self, sigma: float = 8.0, void_fraction: float = 0.3,
                 deform_fraction: float = 0.02, deform_log2_range: float = 1.0,
                 range_cut: bool = True) -> None:
        if not sigma > 0:
            raise ValueError(f"BlurredNoiseCorruption.sigma must be > 0 pixels, got {sigma}")
        self.sigma = float(sigma)
        self.void_fraction = check_range("void_fraction", void_fraction, 0.0, 1.0)[0]
        self.deform_fraction = check_range("deform_fraction", deform_fraction, 0.0, 1.0)[0]
        if not deform_log2_range >= 0:
            raise ValueError(f"deform_log2_range must be >= 0, got {deform_log2_range}")
        self.deform_log2_range = float(deform_log2_range)
        self.range_cut = bool(range_cut)

    def __repr__(self) -> str:
        return (f"BlurredNoiseCorruption(sigma={self.sigma}, void_fraction={self.void_fraction}, "
                f"deform_fraction={self.deform_fraction}, "
                f"deform_log2_range={self.deform_log2_range}, range_cut={self.range_cut})")

    def _blobs(self, shape: tuple[int, ...], fraction: float, rng: np.random.Generator) -> np.ndarray:
        """Boolean map of the top ``fraction`` of a blurred uniform-noise field."""
        field = ndimage.gaussian_filter(rng.random(shape), sigma=self.sigma, mode="mirror")
        return field > np.quantile(field, 1.0 - fraction)

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                 key: Hashable | None = None) -> np.ndarray:
        check_rgbd(rgb, depth)
        check_rng(rng)
        out = depth.copy()
        if self.range_cut and (out > 0).any():
            valid = out[out > 0]
            out[out > rng.uniform(float(valid.min()), float(valid.max()))] = 0.0
        if self.deform_fraction > 0:
            deform = self._blobs(out.shape, self.deform_fraction, rng) & (out > 0)
            factor = 2.0 ** rng.uniform(-self.deform_log2_range, self.deform_log2_range)
            if deform.any():
                out[deform] = np.float32(out[deform].mean(dtype=np.float64) * factor)
        if self.void_fraction > 0:
            out[self._blobs(out.shape, self.void_fraction, rng)] = 0.0
        return out


class IdentityEmulator:
    """No emulation: a copy of the depth (the real-sensor input mode)."""

    def __repr__(self) -> str:
        return "IdentityEmulator()"

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                 key: Hashable | None = None) -> np.ndarray:
        check_rgbd(rgb, depth)
        return depth.copy()


def calibrate_area_threshold(segmenter: Segmenter, samples: Iterable[tuple[np.ndarray, np.ndarray]],
                             target_retained_fraction: float) -> float:
    """The area threshold (fraction of the image) that keeps ``target_retained_fraction`` of the
    valid depth, pooled over ``samples`` (pairs of HxWx3 uint8 RGB, HxW float32 depth).

    Returns the segment-area value whose rule ``area >= threshold`` keeps the share of valid
    pixels closest to the target. Use it to match your own sensor: measure its valid fraction
    with :func:`dmzoo.data.emulation.holes.hole_statistics` and calibrate on its ground truth.
    """
    check_range("target_retained_fraction", target_retained_fraction, 0.0, 1.0)
    area_fractions: list[np.ndarray] = []
    valid_counts: list[np.ndarray] = []
    for rgb, depth in samples:
        check_rgbd(rgb, depth)
        segments = Segments.from_labels(segmenter(rgb))
        valid = np.bincount(segments.labels.ravel(), weights=(depth > 0).ravel(),
                            minlength=segments.areas.size)
        present = segments.areas > 0
        area_fractions.append(segments.areas[present] / depth.size)
        valid_counts.append(valid[present])
    if not area_fractions:
        raise ValueError("calibrate_area_threshold needs at least one (rgb, depth) sample")
    areas = np.concatenate(area_fractions)
    valid = np.concatenate(valid_counts)
    if valid.sum() == 0:
        raise ValueError("calibrate_area_threshold: the samples have no valid depth (all 0)")
    order = np.argsort(areas, kind="stable")
    areas, valid = areas[order], valid[order]
    # Keeping every segment with area >= areas[k] retains the valid pixels from k onwards.
    retained = np.cumsum(valid[::-1])[::-1] / valid.sum()
    first_of_value = np.r_[True, areas[1:] != areas[:-1]]
    candidates = np.flatnonzero(first_of_value)
    best = candidates[np.argmin(np.abs(retained[candidates] - target_retained_fraction))]
    return float(areas[best])
