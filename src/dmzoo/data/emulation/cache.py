"""The segmentation cache: one image's segments, kept per (image key, segmenter).

Segmentation depends only on the image and the segmenter's parameters, so
:class:`SegmentationCache` keeps the label map and segment areas; a later epoch then costs one
comparison per segment, one gather per pixel and the noise draw. Cached entries are checked
against a fingerprint of the image, so a cached call returns exactly what an uncached one would
even if a key is reused for a different image.
"""
from __future__ import annotations

import hashlib
import os
import zipfile
from collections import OrderedDict
from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dmzoo.atomic import write_atomically
from dmzoo.data.emulation.common import describe
from dmzoo.data.emulation.segmenters import Segmenter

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
                             f"{describe(labels)}")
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
    """A 128-bit digest of the image's shape and pixels."""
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
    DataLoader worker starts empty instead of copying the parent's entries; the process-wide
    :func:`shared_cache` unpickles as the receiving process's own.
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

    def __reduce_ex__(self, protocol: Any) -> Any:
        if self is _SHARED:
            return shared_cache, ()
        return super().__reduce_ex__(protocol)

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
                             f"string, a tuple), got {describe(key)}") from error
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
        write_atomically(path, lambda handle: np.savez_compressed(
            handle, labels=result.labels, areas=result.areas, fingerprint=np.frombuffer(fingerprint, dtype=np.uint8)))


_SHARED: SegmentationCache | None = None


def shared_cache() -> SegmentationCache:
    """The process's default :class:`SegmentationCache`, used by every emulator not given its own.

    One memory bound per process, and a frame segmented for one run is served to the next run
    in the same process (a recipe's several fits, a fit and its test), since entries are keyed
    by the segmenter's parameters and checked against the image.
    """
    global _SHARED
    if _SHARED is None:
        _SHARED = SegmentationCache()
    return _SHARED
