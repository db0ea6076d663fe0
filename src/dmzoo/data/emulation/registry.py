"""Emulators by name: :func:`build_emulator`, :func:`list_emulators`, :func:`register_emulator`."""
from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from typing import Any

from dmzoo.data.emulation.cache import SegmentationCache
from dmzoo.data.emulation.common import (FELZENSZWALB_AREA_THRESHOLD, NOISE_RATE, QUICKSHIFT_AREA_THRESHOLD,
                                         SLIC_AREA_THRESHOLD, Emulator, ValueOrRange)
from dmzoo.data.emulation.emulators import (BlurredNoiseCorruption, ComposeEmulators, IdentityEmulator,
                                            SegmentAreaMasking, UniformPointSampling, UniformSpatter)
from dmzoo.data.emulation.segmenters import FelzenszwalbSegmenter, QuickshiftSegmenter, Segmenter, SlicSegmenter

CacheSpec = SegmentationCache | str | os.PathLike | None
"""A segmenting emulator's ``cache``: a :class:`SegmentationCache`, a folder (a cache with that
on-disk tier, which every DataLoader worker, rank and later run shares: a plain value that a
config file can give), or None (the process-wide memory cache)."""


def segment_then_spatter(segmenter: Segmenter, area_threshold: ValueOrRange, noise_rate: ValueOrRange,
                         cache: CacheSpec) -> ComposeEmulators:
    """The paper's ``z_n(z_g(t))`` with ``segmenter`` for ``z_g``."""
    if isinstance(cache, (str, os.PathLike)):
        cache = SegmentationCache(directory=cache)
    return ComposeEmulators(SegmentAreaMasking(segmenter, area_threshold, cache), UniformSpatter(noise_rate))


def _felzenszwalb(scale: float = 100.0, sigma: float = 0.8, min_size: int = 20,
                  area_threshold: ValueOrRange = FELZENSZWALB_AREA_THRESHOLD,
                  noise_rate: ValueOrRange = NOISE_RATE,
                  cache: CacheSpec = None) -> ComposeEmulators:
    return segment_then_spatter(FelzenszwalbSegmenter(scale=scale, sigma=sigma, min_size=min_size),
                                area_threshold, noise_rate, cache)


def _quickshift(ratio: float = 1.0, kernel_size: float = 5.0, max_dist: float = 10.0,
                sigma: float = 0.0, area_threshold: ValueOrRange = QUICKSHIFT_AREA_THRESHOLD,
                noise_rate: ValueOrRange = NOISE_RATE,
                cache: CacheSpec = None) -> ComposeEmulators:
    segmenter = QuickshiftSegmenter(ratio=ratio, kernel_size=kernel_size, max_dist=max_dist, sigma=sigma)
    return segment_then_spatter(segmenter, area_threshold, noise_rate, cache)


def _slic(n_segments: int = 400, compactness: float = 10.0, sigma: float = 0.0,
          area_threshold: ValueOrRange = SLIC_AREA_THRESHOLD, noise_rate: ValueOrRange = NOISE_RATE,
          cache: CacheSpec = None) -> ComposeEmulators:
    return segment_then_spatter(SlicSegmenter(n_segments=n_segments, compactness=compactness, sigma=sigma),
                                area_threshold, noise_rate, cache)


_BUILDERS: dict[str, Callable[..., Emulator]] = {
    "felzenszwalb": _felzenszwalb,
    "quickshift": _quickshift,
    "slic": _slic,
    "uniform": UniformPointSampling,
    "blurred_noise": BlurredNoiseCorruption,
    "none": IdentityEmulator,
}


def register_emulator(name: str, builder: Callable[..., Emulator]) -> Callable[..., Emulator]:
    """Make ``build_emulator(name, **kwargs)`` call ``builder(**kwargs)``; returns ``builder``.

    ``builder`` (a class or function) returns an :class:`~dmzoo.data.emulation.common.Emulator`;
    its keyword parameters are the ones ``build_emulator`` accepts. A name is registered once.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"an emulator name must be a non-empty string, got {name!r}")
    if name in _BUILDERS:
        raise ValueError(f"emulator {name!r} is already registered; choose another name")
    if not callable(builder):
        raise ValueError(f"register_emulator({name!r}) needs a callable builder, got {type(builder).__name__}")
    _BUILDERS[name] = builder
    return builder


def list_emulators() -> list[str]:
    """Names accepted by :func:`build_emulator`."""
    return list(_BUILDERS)


def build_emulator(name: str, **kwargs: Any) -> Emulator:
    """Build an emulator by name; keyword arguments set its documented parameters.

    * ``felzenszwalb`` (paper default): ``z_n(z_g)`` with Felzenszwalb segments; kwargs
      ``scale, sigma, min_size`` (:class:`FelzenszwalbSegmenter`), ``area_threshold``
      (fraction of the image), ``noise_rate``, ``cache`` (a :class:`SegmentationCache` or a
      folder for its on-disk tier, :data:`CacheSpec`).
    * ``quickshift``: kwargs ``ratio, kernel_size, max_dist, sigma, area_threshold, noise_rate,
      cache``.
    * ``slic``: kwargs ``n_segments, compactness, sigma, area_threshold, noise_rate, cache``.
    * ``uniform``: ``num_points`` (500) random valid points.
    * ``blurred_noise``: the authors' released corruption, exactly (:class:`BlurredNoiseCorruption`);
      kwargs ``sigma, void_fraction, deform_fraction, deform_log2_range, range_cut, seeding``
      (``"frame_index"`` for the release's ``np.random.seed(index)``).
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
