"""Sensor emulation: turn dense (or sensor) depth into pseudo-sensor depth for training.

The paper (Sec. 3, "Training strategy"; DESIGN.md section 3) factorises the corruption as
``h = z_n(z_g(t | rgb))``:

* ``z_g`` (:class:`SegmentAreaMasking`) segments the RGB image and zeroes the depth in every
  segment whose area is below a threshold. Small segments gather at object boundaries, thin
  structures and fine texture: where ToF and structured-light sensors lose their readings.
  Segmenters: Felzenszwalb-Huttenlocher (the paper's best), quickshift and SLIC.
* ``z_n`` (:class:`UniformSpatter`) zeroes pixels by random spattering, uniform over the image.

Baselines: :class:`UniformPointSampling` (keep N random valid points, the "sparse" setting, 500
on NYUv2) and :class:`BlurredNoiseCorruption` (the corruption of the authors' first code
release). :func:`build_emulator` builds any of them by name.

Every emulator is a picklable callable ``emulator(rgb, depth, rng, key=None) -> depth`` on
HxWx3 uint8 RGB and HxW float32 depth in metres (0 = missing); it returns a new array and never
writes into its input. ``key`` names the image (a sample index or path) for the segmentation
cache; ``None`` means no caching.

Randomness: training passes a fresh generator draw every visit; evaluation passes
``seeded_rng(seed, index)`` so that sample ``index`` is corrupted identically on every run.

Speed: segmentation (0.06-0.15 s per 256x320 image on one core for Felzenszwalb and SLIC, up
to 1.5 s for quickshift) depends only on the image and the segmenter's parameters, so
:class:`SegmentationCache` keeps the label map and segment areas per (key, segmenter); a later
epoch then costs one comparison per segment, one gather per pixel and
the noise draw. Cached entries are checked against a fingerprint of the image, so a cached call
returns exactly what an uncached one would even if a key is reused for a different image.

Defaults where the paper gives no value (segmenter parameters, area thresholds, noise rate)
were chosen by measurement on the embedded Middlebury "Motorcycle" sample at 256x320: each
segmenter's area threshold is the one :func:`calibrate_area_threshold` finds to keep 80 % of the
valid depth, and the noise rate removes 1 % more; on that sample (itself 93 % valid) the result
is about 74 % valid, in the 60-85 % range of real indoor ToF / structured-light sensors.
``recipes/sampling_strategies.py`` reruns that measurement.
"""
from __future__ import annotations

import hashlib
import inspect
import os
import tempfile
import zipfile
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from albumentations.core.transforms_interface import BasicTransform
from scipy import ndimage
from skimage import segmentation

__all__ = [
    "BlurredNoiseCorruption",
    "ComposeEmulators",
    "EmulateSensor",
    "Emulator",
    "FelzenszwalbSegmenter",
    "IdentityEmulator",
    "QuickshiftSegmenter",
    "SegmentAreaMasking",
    "SegmentationCache",
    "Segmenter",
    "Segments",
    "SlicSegmenter",
    "UniformPointSampling",
    "UniformSpatter",
    "build_emulator",
    "calibrate_area_threshold",
    "list_emulators",
    "seeded_rng",
]

ValueOrRange = float | tuple[float, float]
"""A fixed value, or ``(low, high)``: a value drawn uniformly from that range on every call."""

FELZENSZWALB_AREA_THRESHOLD = 0.0011
"""Default Felzenszwalb threshold as a fraction of the image (90 px at 256x320): the value
:func:`calibrate_area_threshold` finds to keep 80 % of the valid depth of the embedded sample."""
QUICKSHIFT_AREA_THRESHOLD = 0.0025
"""Default quickshift threshold (fraction of the image), calibrated like the Felzenszwalb one."""
SLIC_AREA_THRESHOLD = 0.0026
"""Default SLIC threshold (fraction of the image), calibrated like the Felzenszwalb one."""
NOISE_RATE = 0.01
"""Default ``z_n`` rate: 1 % of the pixels."""


class Emulator(Protocol):
    """What every sensor emulator is: ``(rgb, depth, rng, key) -> new sensor-like depth``."""

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                 key: Hashable | None = None) -> np.ndarray: ...


class Segmenter(Protocol):
    """An image segmenter: HxWx3 uint8 -> HxW non-negative integer labels.

    It must be deterministic, hashable and have a stable ``repr`` (a frozen dataclass is): the
    segmentation cache keys its entries by it.
    """

    def __call__(self, rgb: np.ndarray) -> np.ndarray: ...


# --------------------------------------------------------------------------------------------
# Input checks and small helpers
# --------------------------------------------------------------------------------------------

def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape} and dtype {value.dtype}"
    return f"{type(value).__name__}"


def _check_rgbd(rgb: Any, depth: Any) -> None:
    """Raise ValueError unless rgb is HxWx3 uint8 and depth a finite, non-negative HxW float32."""
    if not (isinstance(rgb, np.ndarray) and rgb.ndim == 3 and rgb.shape[2] == 3
            and rgb.dtype == np.uint8):
        raise ValueError(f"rgb must be an HxWx3 uint8 array, got {_describe(rgb)}; convert a "
                         f"float image in [0, 1] with (rgb * 255).round().astype(np.uint8)")
    if not (isinstance(depth, np.ndarray) and depth.ndim == 2 and depth.dtype == np.float32):
        raise ValueError(f"depth must be an HxW float32 array in metres (0 = missing), got "
                         f"{_describe(depth)}; drop a channel axis with depth[..., 0] and cast "
                         f"with depth.astype(np.float32)")
    if depth.shape != rgb.shape[:2]:
        raise ValueError(f"rgb is {rgb.shape[0]}x{rgb.shape[1]} but depth is "
                         f"{depth.shape[0]}x{depth.shape[1]}: sensor emulation needs them "
                         f"pixel-aligned at one size; resize depth to the image with "
                         f"nearest-neighbour interpolation")
    finite = np.isfinite(depth)
    if not finite.all():
        raise ValueError(f"depth has {int(depth.size - finite.sum())} non-finite values (NaN or "
                         f"inf); store missing depth as 0, e.g. with "
                         f"np.nan_to_num(depth, nan=0.0, posinf=0.0, neginf=0.0)")
    if depth.size and float(depth.min()) < 0.0:
        raise ValueError(f"depth has negative values (min {float(depth.min()):.4g}); depth is a "
                         f"distance in metres, store missing readings as 0")


def _check_range(name: str, value: ValueOrRange, low: float, high: float,
                 low_inclusive: bool = True) -> tuple[float, float]:
    """Validate a fixed value or a (low, high) range inside [low, high]; return it as a pair."""
    if isinstance(value, (tuple, list)):
        if len(value) != 2:
            raise ValueError(f"{name} must be a number or a (low, high) pair, got {value!r}")
        bounds = (float(value[0]), float(value[1]))
    elif isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        bounds = (float(value), float(value))
    else:
        raise ValueError(f"{name} must be a number or a (low, high) pair, got {value!r}")
    low_ok = (bounds[0] >= low) if low_inclusive else (bounds[0] > low)
    if not (low_ok and bounds[1] <= high and bounds[0] <= bounds[1]):
        interval = f"{'[' if low_inclusive else '('}{low}, {high}]"
        raise ValueError(f"{name} must lie in {interval} (a range needs low <= high), got {value!r}")
    return bounds


def _draw(bounds: tuple[float, float], rng: np.random.Generator) -> float:
    """The fixed value, or a uniform draw from the range (no draw for a fixed value)."""
    low, high = bounds
    return low if low == high else float(rng.uniform(low, high))


def _format_range(bounds: tuple[float, float]) -> str:
    return repr(bounds[0]) if bounds[0] == bounds[1] else repr(bounds)


def _check_rng(rng: Any) -> None:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator (np.random.default_rng(seed) or "
                         f"dmzoo.data.sampling.seeded_rng(seed, index)), got {_describe(rng)}")


def seeded_rng(seed: int, index: int, epoch: int | None = None) -> np.random.Generator:
    """A generator fixed by ``(seed, index)``, optionally also by ``epoch``.

    Evaluation uses ``seeded_rng(seed, index)``: sample ``index`` gets the same corruption on
    every run, on any machine and in any DataLoader worker. Training can use
    ``seeded_rng(seed, index, epoch)``: a new corruption every epoch that still reproduces
    run to run. The epoch streams are distinct from the evaluation stream (the epoch is a
    :class:`numpy.random.SeedSequence` spawn key, not more entropy).
    """
    for name, value in (("seed", seed), ("index", index), ("epoch", epoch)):
        if value is None and name == "epoch":
            continue
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"seeded_rng: {name} must be a non-negative integer, got {value!r}")
    spawn_key = () if epoch is None else (int(epoch),)
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)], spawn_key=spawn_key))


# --------------------------------------------------------------------------------------------
# Segmenters
# --------------------------------------------------------------------------------------------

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
        if not self.scale > 0:
            raise ValueError(f"FelzenszwalbSegmenter.scale must be > 0, got {self.scale}")
        if not self.sigma >= 0:
            raise ValueError(f"FelzenszwalbSegmenter.sigma must be >= 0 pixels, got {self.sigma}")
        if not (isinstance(self.min_size, (int, np.integer)) and self.min_size >= 1):
            raise ValueError(f"FelzenszwalbSegmenter.min_size must be an integer >= 1 pixel, "
                             f"got {self.min_size!r}")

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
        if not 0.0 <= self.ratio <= 1.0:
            raise ValueError(f"QuickshiftSegmenter.ratio must lie in [0, 1], got {self.ratio}")
        if not self.kernel_size > 0:
            raise ValueError(f"QuickshiftSegmenter.kernel_size must be > 0 pixels, got "
                             f"{self.kernel_size}")
        if not self.max_dist > 0:
            raise ValueError(f"QuickshiftSegmenter.max_dist must be > 0, got {self.max_dist}")
        if not self.sigma >= 0:
            raise ValueError(f"QuickshiftSegmenter.sigma must be >= 0 pixels, got {self.sigma}")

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
        if not (isinstance(self.n_segments, (int, np.integer)) and self.n_segments >= 1):
            raise ValueError(f"SlicSegmenter.n_segments must be an integer >= 1, got "
                             f"{self.n_segments!r}")
        if not self.compactness > 0:
            raise ValueError(f"SlicSegmenter.compactness must be > 0, got {self.compactness}")
        if not self.sigma >= 0:
            raise ValueError(f"SlicSegmenter.sigma must be >= 0 pixels, got {self.sigma}")

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return segmentation.slic(rgb, n_segments=int(self.n_segments),
                                 compactness=self.compactness, sigma=self.sigma, start_label=0,
                                 channel_axis=-1)


# --------------------------------------------------------------------------------------------
# Segmentation cache
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Segments:
    """One image's segmentation: per-pixel labels and per-label areas in pixels (read-only)."""

    labels: np.ndarray
    """HxW uint16 (or uint32 past 65536 labels) segment ids."""
    areas: np.ndarray
    """int64 area in pixels of each label (``areas[label]``)."""

    @classmethod
    def from_labels(cls, labels: np.ndarray) -> Segments:
        """Compact a segmenter's label map and count each segment's pixels."""
        labels = np.asarray(labels)
        if labels.ndim != 2 or not np.issubdtype(labels.dtype, np.integer):
            raise ValueError(f"a segmenter must return an HxW integer label map, got "
                             f"{_describe(labels)}")
        if labels.size and int(labels.min()) < 0:
            raise ValueError(f"segment labels must be non-negative, got min {int(labels.min())}")
        areas = np.bincount(labels.ravel()).astype(np.int64)
        dtype = np.uint16 if areas.size <= np.iinfo(np.uint16).max + 1 else np.uint32
        compact = labels.astype(dtype)
        compact.setflags(write=False)
        areas.setflags(write=False)
        return cls(labels=compact, areas=areas)

    def area_map(self) -> np.ndarray:
        """HxW map of each pixel's segment area in pixels."""
        return self.areas[self.labels]

    @property
    def nbytes(self) -> int:
        return int(self.labels.nbytes + self.areas.nbytes)


def _fingerprint(rgb: np.ndarray) -> bytes:
    """A 128-bit digest of the image's shape and pixels (about 0.3 ms at 256x320)."""
    digest = hashlib.blake2b(digest_size=16)
    digest.update(repr(rgb.shape).encode())
    digest.update(np.ascontiguousarray(rgb).data)
    return digest.digest()


class SegmentationCache:
    """Bounded LRU cache of :class:`Segments`, keyed by (image key, segmenter).

    Each entry also stores a fingerprint of the image it was computed from; a lookup whose
    image differs (say, the key was reused after a random crop) recomputes and replaces the
    entry, so cached and uncached calls always agree.

    Args:
        max_bytes: memory bound of the in-process tier (labels + areas, about 160 KiB per
            256x320 image: the default 256 MiB holds about 1600 images); 0 disables it.
        directory: optional on-disk tier (compressed ``.npz`` files, written atomically) that
            DataLoader workers and later runs share. Without it each worker process has its own
            memory tier, which with a shuffling sampler helps only the indices the worker sees
            again, and only with ``persistent_workers=True``; use a directory for large datasets
            or several workers. Keys must have a stable ``repr`` (ints, strings, tuples).

    Pickling keeps the settings and drops the in-memory entries, so a cache shipped to a
    DataLoader worker starts empty instead of copying the parent's entries.
    """

    def __init__(self, max_bytes: int = 256 * 2**20,
                 directory: str | os.PathLike[str] | None = None) -> None:
        if isinstance(max_bytes, bool) or not isinstance(max_bytes, (int, np.integer)) or max_bytes < 0:
            raise ValueError(f"SegmentationCache.max_bytes must be a non-negative integer number "
                             f"of bytes, got {max_bytes!r}")
        self.max_bytes = int(max_bytes)
        self.directory = None if directory is None else Path(directory)
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
        self._entries: OrderedDict[tuple[Hashable, Hashable], tuple[bytes, Segments]] = OrderedDict()
        self.nbytes = 0
        self.hits = 0
        self.disk_hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def __getstate__(self) -> dict[str, Any]:
        return {"max_bytes": self.max_bytes, "directory": self.directory}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["max_bytes"], state["directory"])  # type: ignore[misc]

    def __repr__(self) -> str:
        return (f"SegmentationCache(max_bytes={self.max_bytes}, directory={self.directory}, "
                f"entries={len(self)}, hits={self.hits}, disk_hits={self.disk_hits}, "
                f"misses={self.misses})")

    def clear(self) -> None:
        """Drop the in-memory entries (files in ``directory`` stay)."""
        self._entries.clear()
        self.nbytes = 0

    def segments(self, segmenter: Segmenter, rgb: np.ndarray, key: Hashable | None) -> Segments:
        """The segmentation of ``rgb`` by ``segmenter``, from the cache when ``key`` has it."""
        if key is None:
            return Segments.from_labels(segmenter(rgb))
        if isinstance(key, np.integer):
            key = int(key)  # one entry (and one file name) for 5 and np.int64(5)
        try:
            hash(key)
        except TypeError as error:
            raise ValueError(f"a segmentation cache key must be hashable (an index, a path "
                             f"string, a tuple), got {_describe(key)}") from error
        fingerprint = _fingerprint(rgb)
        entry_key = (key, segmenter)
        entry = self._entries.get(entry_key)
        if entry is not None and entry[0] == fingerprint:
            self._entries.move_to_end(entry_key)
            self.hits += 1
            return entry[1]
        path = self._path(entry_key)
        result = self._load(path, fingerprint) if path is not None else None
        if result is not None:
            self.disk_hits += 1
        else:
            self.misses += 1
            result = Segments.from_labels(segmenter(rgb))
            if path is not None:
                self._save(path, fingerprint, result)
        self._remember(entry_key, fingerprint, result)
        return result

    def _remember(self, entry_key: tuple[Hashable, Hashable], fingerprint: bytes,
                  result: Segments) -> None:
        old = self._entries.pop(entry_key, None)
        if old is not None:
            self.nbytes -= old[1].nbytes
        if result.nbytes > self.max_bytes:
            return
        self._entries[entry_key] = (fingerprint, result)
        self.nbytes += result.nbytes
        while self.nbytes > self.max_bytes:
            _, (_, evicted) = self._entries.popitem(last=False)
            self.nbytes -= evicted.nbytes

    def _path(self, entry_key: tuple[Hashable, Hashable]) -> Path | None:
        if self.directory is None:
            return None
        name = hashlib.blake2b(repr(entry_key).encode(), digest_size=16).hexdigest()
        return self.directory / f"{name}.npz"

    @staticmethod
    def _load(path: Path, fingerprint: bytes) -> Segments | None:
        try:
            with np.load(path, allow_pickle=False) as stored:
                if stored["fingerprint"].tobytes() != fingerprint:
                    return None
                labels, areas = stored["labels"], stored["areas"]
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
            return None
        labels.setflags(write=False)
        areas.setflags(write=False)
        return Segments(labels=labels, areas=areas)

    @staticmethod
    def _save(path: Path, fingerprint: bytes, result: Segments) -> None:
        handle = tempfile.NamedTemporaryFile(dir=path.parent, prefix=".tmp-", suffix=".npz",
                                             delete=False)
        try:
            with handle:
                np.savez_compressed(handle, labels=result.labels, areas=result.areas,
                                    fingerprint=np.frombuffer(fingerprint, dtype=np.uint8))
            os.replace(handle.name, path)
        except BaseException:
            Path(handle.name).unlink(missing_ok=True)
            raise


# --------------------------------------------------------------------------------------------
# Emulators
# --------------------------------------------------------------------------------------------

class SegmentAreaMasking:
    """``z_g``: zero the depth in every image segment whose area is below a threshold.

    Args:
        segmenter: e.g. :class:`FelzenszwalbSegmenter` (paper default), :class:`QuickshiftSegmenter`,
            :class:`SlicSegmenter`, or any deterministic, hashable ``rgb -> labels`` callable.
        area_threshold: as a fraction of the image area (so one value works at any resolution);
            segments with ``area < area_threshold * H * W`` pixels are zeroed, the others kept.
            A ``(low, high)`` pair draws a new threshold uniformly on every call, which varies
            the masks between epochs even though the segmentation is cached.
        cache: the :class:`SegmentationCache` to use; by default a private one. Pass
            ``SegmentationCache(max_bytes=0)`` to disable, or share one between emulators.
    """

    def __init__(self, segmenter: Segmenter, area_threshold: ValueOrRange = FELZENSZWALB_AREA_THRESHOLD,
                 cache: SegmentationCache | None = None) -> None:
        if not callable(segmenter):
            raise ValueError(f"segmenter must be a callable rgb -> labels (e.g. "
                             f"FelzenszwalbSegmenter()), got {_describe(segmenter)}")
        if cache is not None and not isinstance(cache, SegmentationCache):
            raise ValueError(f"cache must be a SegmentationCache or None, got {_describe(cache)}")
        self.segmenter = segmenter
        self.area_threshold = _check_range("area_threshold", area_threshold, 0.0, 1.0)
        self.cache = SegmentationCache() if cache is None else cache

    def __repr__(self) -> str:
        return (f"SegmentAreaMasking({self.segmenter!r}, "
                f"area_threshold={_format_range(self.area_threshold)})")

    def segments(self, rgb: np.ndarray, key: Hashable | None = None) -> Segments:
        """The (cached when ``key`` is given) segmentation of ``rgb``."""
        return self.cache.segments(self.segmenter, rgb, key)

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                 key: Hashable | None = None) -> np.ndarray:
        _check_rgbd(rgb, depth)
        _check_rng(rng)
        threshold = _draw(self.area_threshold, rng)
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
        self.rate = _check_range("rate", rate, 0.0, 1.0)

    def __repr__(self) -> str:
        return f"UniformSpatter(rate={_format_range(self.rate)})"

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator,
                 key: Hashable | None = None) -> np.ndarray:
        _check_rgbd(rgb, depth)
        _check_rng(rng)
        rate = _draw(self.rate, rng)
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
                                 f"callable, got {_describe(stage)}")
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
        _check_rgbd(rgb, depth)
        _check_rng(rng)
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
        self.void_fraction = _check_range("void_fraction", void_fraction, 0.0, 1.0)[0]
        self.deform_fraction = _check_range("deform_fraction", deform_fraction, 0.0, 1.0)[0]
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
        _check_rgbd(rgb, depth)
        _check_rng(rng)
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
        _check_rgbd(rgb, depth)
        return depth.copy()


# --------------------------------------------------------------------------------------------
# Threshold calibration
# --------------------------------------------------------------------------------------------

def calibrate_area_threshold(segmenter: Segmenter, samples: Iterable[tuple[np.ndarray, np.ndarray]],
                             target_retained_fraction: float) -> float:
    """The area threshold (fraction of the image) that keeps ``target_retained_fraction`` of the
    valid depth, pooled over ``samples`` (pairs of HxWx3 uint8 RGB, HxW float32 depth).

    Returns the segment-area value whose rule ``area >= threshold`` keeps the share of valid
    pixels closest to the target. Use it to match your own sensor: measure its valid fraction
    with :func:`dmzoo.data.holes.hole_statistics` and calibrate on its ground truth.
    """
    _check_range("target_retained_fraction", target_retained_fraction, 0.0, 1.0)
    area_fractions: list[np.ndarray] = []
    valid_counts: list[np.ndarray] = []
    for rgb, depth in samples:
        _check_rgbd(rgb, depth)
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


# --------------------------------------------------------------------------------------------
# Albumentations transform
# --------------------------------------------------------------------------------------------

class EmulateSensor(BasicTransform):
    """Albumentations transform that replaces a depth target by its emulated sensor version.

    It reads ``image`` (HxWx3 uint8) and the depth under ``source_key``, and writes the emulated
    depth under ``depth_key`` (and, if ``mask_key`` is set, its validity mask as HxW uint8 0/1),
    so that geometric transforms after it move RGB, depth, ground truth and mask jointly.
    Depth may be HxW or HxWx1 float32 metres; the output keeps that layout. Example, the
    paper's mode with the ground truth (or, without ground truth, the sensor depth) as target::

        transform = A.Compose(
            [EmulateSensor(build_emulator("felzenszwalb"), source_key="gt"), A.HorizontalFlip()],
            additional_targets={"depth": "mask", "gt": "mask"})
        out = transform(image=rgb, gt=gt, key=index, rng=seeded_rng(seed, index))

    Put it before anything that changes the image: segmentation should see the stored image,
    and a cache key must name one image (a changed image under a reused key is detected and
    recomputed, but then gets no speed-up).

    Args:
        emulator: any emulator (see :func:`build_emulator`).
        depth_key: data key that receives the emulated depth.
        source_key: data key of the depth to corrupt; defaults to ``depth_key``.
        mask_key: data key for the emulated validity mask, or None for none.
        key_field: data key holding the image's cache key (absent: no caching).
        rng_field: data key holding a ``numpy.random.Generator`` for this call, e.g.
            ``seeded_rng(seed, index)`` for a fixed evaluation corruption. Absent: the
            transform's own generator, which ``A.Compose(seed=...)`` seeds; reseed it per
            DataLoader worker (``set_random_seed``), or all workers draw the same stream.
    """

    def __init__(self, emulator: Emulator, depth_key: str = "depth", source_key: str | None = None,
                 mask_key: str | None = None, key_field: str = "key", rng_field: str = "rng") -> None:
        if not callable(emulator):
            raise ValueError(f"EmulateSensor: emulator must be an emulator callable (see "
                             f"build_emulator), got {_describe(emulator)}")
        for name, value in (("depth_key", depth_key), ("key_field", key_field),
                            ("rng_field", rng_field), ("source_key", source_key or depth_key),
                            ("mask_key", mask_key or "mask")):
            if not isinstance(value, str) or not value:
                raise ValueError(f"EmulateSensor: {name} must be a non-empty string, got {value!r}")
        self.emulator = emulator
        self.depth_key = depth_key
        self.source_key = source_key or depth_key
        self.mask_key = mask_key
        self.key_field = key_field
        self.rng_field = rng_field
        super().__init__(p=1.0)

    @property
    def targets(self) -> dict[str, Callable[..., Any]]:
        # The emulation leaves the image and the other targets as they are.
        return {"image": self._unchanged, "mask": self._unchanged}

    @staticmethod
    def _unchanged(array: np.ndarray, **params: Any) -> np.ndarray:
        return array

    @property
    def targets_as_params(self) -> list[str]:
        return ["image", self.source_key]

    @property
    def available_keys(self) -> set[str]:
        # Declared so that A.Compose(strict=True) accepts the key and rng fields.
        return super().available_keys | {self.key_field, self.rng_field, self.depth_key}

    def get_params_dependent_on_data(self, params: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
        source = data[self.source_key]
        if isinstance(source, np.ndarray) and source.ndim == 3 and source.shape[2] == 1:
            emulated = self._emulate(data, source[..., 0])[..., None]
        else:
            emulated = self._emulate(data, source)
        return {"emulated_depth": emulated}

    def _emulate(self, data: dict[str, Any], depth: np.ndarray) -> np.ndarray:
        rng = data.get(self.rng_field)
        if rng is None:
            rng = self.random_generator
        _check_rng(rng)
        return self.emulator(data["image"], depth, rng, data.get(self.key_field))

    def apply_with_params(self, params: dict[str, Any], *args: Any, **kwargs: Any) -> dict[str, Any]:
        result = super().apply_with_params(params, *args, **kwargs)
        emulated = params["emulated_depth"]
        result[self.depth_key] = emulated
        if self.mask_key is not None:
            mask = emulated[..., 0] if emulated.ndim == 3 else emulated
            result[self.mask_key] = (mask > 0).astype(np.uint8)
        return result

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ("emulator", "depth_key", "source_key", "mask_key", "key_field", "rng_field")


# --------------------------------------------------------------------------------------------
# Registry
# --------------------------------------------------------------------------------------------

def _felzenszwalb(scale: float = 100.0, sigma: float = 0.8, min_size: int = 20,
                  area_threshold: ValueOrRange = FELZENSZWALB_AREA_THRESHOLD,
                  noise_rate: ValueOrRange = NOISE_RATE,
                  cache: SegmentationCache | None = None) -> ComposeEmulators:
    segmenter = FelzenszwalbSegmenter(scale=scale, sigma=sigma, min_size=min_size)
    return ComposeEmulators(SegmentAreaMasking(segmenter, area_threshold, cache),
                            UniformSpatter(noise_rate))


def _quickshift(ratio: float = 1.0, kernel_size: float = 5.0, max_dist: float = 10.0,
                sigma: float = 0.0, area_threshold: ValueOrRange = QUICKSHIFT_AREA_THRESHOLD,
                noise_rate: ValueOrRange = NOISE_RATE,
                cache: SegmentationCache | None = None) -> ComposeEmulators:
    segmenter = QuickshiftSegmenter(ratio=ratio, kernel_size=kernel_size, max_dist=max_dist,
                                    sigma=sigma)
    return ComposeEmulators(SegmentAreaMasking(segmenter, area_threshold, cache),
                            UniformSpatter(noise_rate))


def _slic(n_segments: int = 400, compactness: float = 10.0, sigma: float = 0.0,
          area_threshold: ValueOrRange = SLIC_AREA_THRESHOLD, noise_rate: ValueOrRange = NOISE_RATE,
          cache: SegmentationCache | None = None) -> ComposeEmulators:
    segmenter = SlicSegmenter(n_segments=n_segments, compactness=compactness, sigma=sigma)
    return ComposeEmulators(SegmentAreaMasking(segmenter, area_threshold, cache),
                            UniformSpatter(noise_rate))


_BUILDERS: dict[str, Callable[..., Emulator]] = {
    "felzenszwalb": _felzenszwalb,
    "quickshift": _quickshift,
    "slic": _slic,
    "uniform": UniformPointSampling,
    "blurred_noise": BlurredNoiseCorruption,
    "none": IdentityEmulator,
}


def list_emulators() -> list[str]:
    """Names accepted by :func:`build_emulator`."""
    return list(_BUILDERS)


def build_emulator(name: str, **kwargs: Any) -> Emulator:
    """Build an emulator by name; keyword arguments set its documented parameters.

    * ``felzenszwalb`` (paper default): ``z_n(z_g)`` with Felzenszwalb segments; kwargs
      ``scale, sigma, min_size`` (:class:`FelzenszwalbSegmenter`), ``area_threshold``
      (fraction of the image), ``noise_rate``, ``cache``.
    * ``quickshift``: kwargs ``ratio, kernel_size, max_dist, sigma, area_threshold, noise_rate,
      cache``.
    * ``slic``: kwargs ``n_segments, compactness, sigma, area_threshold, noise_rate, cache``.
    * ``uniform``: ``num_points`` (500) random valid points.
    * ``blurred_noise``: the authors' first release (:class:`BlurredNoiseCorruption`).
    * ``none``: identity.
    """
    builder = _BUILDERS.get(name)
    if builder is None:
        raise ValueError(f"unknown sensor emulator {name!r}; choose one of {list_emulators()}")
    accepted = list(inspect.signature(builder).parameters)
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        raise ValueError(f"build_emulator({name!r}) got unknown argument(s) {unknown}; it "
                         f"accepts {accepted}")
    return builder(**kwargs)
