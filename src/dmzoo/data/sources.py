"""Frame sources: the indexed frames of one split, read one at a time.

A dataset's DataModule indexes each split into a :class:`FrameSource` (its ``discover`` returns
a :class:`Discovery`: the source and the :class:`Problem` s found on the way); the
:class:`~dmzoo.data.dataset.DepthCompletionDataset` turns a source's :class:`RawSample` s into
training or evaluation items. File-based datasets list :class:`PairedFrame` s and share the
reader :class:`PairedFileSource`; capture layouts (:mod:`dmzoo.data.layouts`) are sources too.
"""
from __future__ import annotations

import abc
import os
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from dmzoo.data.io import check_sizes, read_depth_array, read_rgb, resize_depth, resize_rgb

__all__ = ["Discovery", "FrameListSource", "FrameSource", "PairedFileSource", "PairedFrame", "Problem",
           "RawSample", "SubsetSource", "aspect_window"]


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

