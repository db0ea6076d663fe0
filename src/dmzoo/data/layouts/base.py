"""The frame-source interface every capture layout implements, and what they share.

A layout subclasses :class:`CaptureSource` with two methods: ``_index()`` lists the frames
(reading only lists, headers and file names, never pixels) and ``_read(entry)`` decodes one
frame in the recorder's native form (:class:`NativeFrame`). The shared :meth:`CaptureSource.read`
then applies the confidence threshold, puts colour and depth on one grid, optionally resizes,
and carries the intrinsics along.
"""
from __future__ import annotations

import abc
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from dmzoo.data import sources
from dmzoo.data.io import DataError, open_image, check_sizes, require_dir, resize_rgb
from dmzoo.data.registration import register_color, register_depth, resize_depth_nearest, scale_intrinsics
from dmzoo.data.sources import FrameSource, Problem, RawSample
from dmzoo.deprecation import renamed

Grid = Literal["depth", "rgb"]
GRIDS: tuple[str, ...] = ("depth", "rgb")
MILLIMETRES = 1000.0
"""Stored units per metre of millimetre depth PNGs."""


@dataclass
class NativeFrame:
    """One frame as the recorder stored it; ``*_file`` name the files for error messages.

    ``depth`` float32 metres (0 = missing) on its own grid; ``confidence`` uint8 on the depth grid
    (higher = more reliable) or None; ``K_rgb`` / ``K_depth`` 3x3 intrinsics of each grid, None
    when the layout does not give them (one of them is derived from the other by scaling).
    ``T_rgb_from_depth`` is the 4x4 rigid transform (metres) from the depth camera to a separate
    colour camera, for cameras whose depth is not registered to colour (RealSense, Azure Kinect,
    robots' bags); then :meth:`CaptureSource.register` reprojects instead of resizing.
    """

    rgb: np.ndarray
    depth: np.ndarray
    rgb_file: str
    depth_file: str
    confidence: np.ndarray | None = None
    confidence_file: str = ""
    K_rgb: np.ndarray | None = None
    K_depth: np.ndarray | None = None
    T_rgb_from_depth: np.ndarray | None = None


@dataclass
class CaptureFrame:
    """One frame on a single grid: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 metres with
    0 = missing (confidence threshold applied), ``confidence`` (H, W) uint8 or None,
    ``intrinsics`` the 3x3 matrix of this grid or None, ``key`` the frame's file for caches."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    confidence: np.ndarray | None
    intrinsics: np.ndarray | None
    key: str


class CaptureSource(FrameSource):
    """A recorder's capture folder as a :class:`~dmzoo.data.sources.FrameSource` (no ground truth).

    Args:
        root: the capture folder.
        stride: keep every ``stride``-th frame of the capture (consecutive frames are near-duplicates).
        confidence_threshold: depth pixels whose confidence is below it become 0 (missing);
            None = the layout's ``default_confidence_threshold``; 0 keeps every reading.
        grid: ``"depth"`` puts colour onto the depth grid (area averaging: no depth pixel is
            duplicated) or ``"rgb"`` puts depth onto the colour grid (centre-nearest, so depths never
            blend across edges); None: the layout's ``default_grid`` (``"depth"`` unless it says).
        image_size: (H, W) to resize the aligned frame to afterwards, or None.
    """

    layout: ClassVar[str] = "capture"
    default_confidence_threshold: ClassVar[int] = 0
    recording_file: ClassVar[bool] = False
    """True for layouts whose recording is one file (a ``.bag``, an ``.mkv``): the root may be that
    file, or a folder holding it."""
    default_grid: ClassVar[Grid] = "depth"
    """The grid of ``grid=None``: where the recorder's own tools usually put the frames."""
    has_sensor = True
    has_gt = False

    def __init__(self, root: str | os.PathLike, *, stride: int = 1, confidence_threshold: int | None = None,
                 grid: Grid | None = None, image_size: tuple[int, int] | None = None) -> None:
        if self.recording_file:
            self.root = Path(root)
            if not self.root.exists():
                raise DataError(f"{self.root}: {self.layout} recording does not exist; pass the file the recorder "
                                f"wrote, or the folder holding it")
        else:
            self.root = require_dir(root, f"{self.layout} capture folder", "pass the folder the recorder wrote")
        if int(stride) < 1:
            raise ValueError(f"stride must be >= 1 (keep every stride-th frame), got {stride}")
        grid = self.default_grid if grid is None else grid
        if grid not in GRIDS:
            raise ValueError(f"grid must be 'depth' (colour onto the depth grid) or 'rgb' (depth onto the "
                             f"colour grid), got {grid!r}")
        threshold = self.default_confidence_threshold if confidence_threshold is None else confidence_threshold
        if int(threshold) < 0:
            raise ValueError(f"confidence_threshold must be >= 0, got {confidence_threshold}")
        self.stride = int(stride)
        self.confidence_threshold = int(threshold)
        self.grid = grid
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self._entries: list[Any] | None = None
        self._problems: list[Problem] = []

    # --- to implement -------------------------------------------------------------------------
    @abc.abstractmethod
    def _index(self) -> tuple[list[Any], list[Problem]]:
        """All frames in capture order (records with a ``name``) and the defects found on the way."""

    @abc.abstractmethod
    def _read(self, entry: Any) -> NativeFrame:
        """Decode one frame; raise :class:`DataError` naming the file on any defect."""

    # --- shared ---------------------------------------------------------------------------------
    @property
    def entries(self) -> list[Any]:
        """The kept frames (every ``stride``-th), indexed on first use."""
        if self._entries is None:
            entries, self._problems = self._index()
            self._entries = entries[::self.stride]
        return self._entries

    @property
    def problems(self) -> list[Problem]:
        """Defects found while indexing (frames with a missing partner file, ...)."""
        self.entries  # noqa: B018 (indexes on first use)
        return self._problems

    def __len__(self) -> int:
        return len(self.entries)

    def name(self, index: int) -> str:
        return self.entries[index].name

    def time(self, index: int) -> float | None:
        """Frame ``index``'s capture time in seconds (the device clock where the recording has one),
        or None where the layout records no time; playback paces frames by it."""
        value = getattr(self.entries[index], "time", None)
        return None if value is None else float(value)

    def read(self, index: int) -> CaptureFrame:
        """Frame ``index`` on one grid with the confidence threshold applied (see the class doc)."""
        entry = self.entries[index]
        native = self._read(entry)
        depth, confidence = native.depth, native.confidence
        if confidence is not None:
            if confidence.shape != depth.shape:
                raise DataError(f"{native.confidence_file}: confidence map is {confidence.shape[0]}x"
                                f"{confidence.shape[1]} but its depth map {native.depth_file} is "
                                f"{depth.shape[0]}x{depth.shape[1]}; they must come from the same frame")
            if self.confidence_threshold > 0:
                depth = np.where(confidence >= self.confidence_threshold, depth, np.float32(0))
        if native.T_rgb_from_depth is not None:
            rgb, depth, confidence, K = self.register(native, depth, confidence)
        else:
            check_sizes(native.rgb_file, native.rgb.shape, native.depth_file, depth.shape, exact=False)
            rgb_size, depth_size = native.rgb.shape[:2], depth.shape
            K = _intrinsics_on(native.K_rgb, rgb_size, native.K_depth, depth_size, self.grid)
            rgb = native.rgb
            if self.grid == "depth":
                rgb = resize_rgb(rgb, depth_size)
            else:
                depth = resize_depth_nearest(depth, rgb_size)
                confidence = None if confidence is None else resize_depth_nearest(confidence, rgb_size)
        if self.image_size is not None and self.image_size != depth.shape:
            if K is not None:
                K = scale_intrinsics(K, depth.shape, self.image_size)
            rgb = resize_rgb(rgb, self.image_size)
            depth = resize_depth_nearest(depth, self.image_size)
            confidence = None if confidence is None else resize_depth_nearest(confidence, self.image_size)
        return CaptureFrame(entry.name, rgb, depth.astype(np.float32, copy=False), confidence, K,
                            key=native.rgb_file)

    def register(self, native: NativeFrame, depth: np.ndarray, confidence: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """Put a frame of separate depth and colour cameras (``native.T_rgb_from_depth`` set) on one grid.

        ``grid="rgb"``: depth reprojected into the colour camera
        (:func:`~dmzoo.data.registration.register_depth`); ``grid="depth"``: colour sampled where
        each depth pixel lands in the colour image (:func:`~dmzoo.data.registration.register_color`).
        Confidence is dropped on the colour grid. Layouts with lens distortion or a vendor's own
        alignment rule override this. Returns (rgb, depth, confidence, K of the grid).
        """
        if native.K_rgb is None or native.K_depth is None:
            raise DataError(f"{native.depth_file}: depth and colour come from separate cameras, so both "
                            f"intrinsics are needed to register them; the recording gives only one")
        if self.grid == "rgb":
            registered = register_depth(depth, native.K_depth, native.K_rgb, native.T_rgb_from_depth,
                                        native.rgb.shape[:2])
            return native.rgb, registered, None, np.asarray(native.K_rgb, dtype=np.float64)
        rgb = register_color(native.rgb, depth, native.K_depth, native.K_rgb, native.T_rgb_from_depth)
        return rgb, depth, confidence, np.asarray(native.K_depth, dtype=np.float64)

    def load(self, index: int) -> RawSample:
        frame = self.read(index)
        return RawSample(name=frame.name, rgb=frame.rgb, sensor=frame.depth, gt=None, key=frame.key)


def _intrinsics_on(K_rgb: np.ndarray | None, rgb_size: tuple[int, int], K_depth: np.ndarray | None,
                   depth_size: tuple[int, int], grid: Grid) -> np.ndarray | None:
    """The intrinsics of the chosen grid, scaled from the other grid's when only that is known."""
    if grid == "depth":
        return K_depth if K_depth is not None else (
            None if K_rgb is None else scale_intrinsics(K_rgb, rgb_size, depth_size))
    return K_rgb if K_rgb is not None else (
        None if K_depth is None else scale_intrinsics(K_depth, depth_size, rgb_size))


class CaptureSubset(sources.SubsetSource):
    """The frames ``indices`` of a :class:`CaptureSource` (one split of a capture), readable natively too."""

    def read(self, index: int) -> CaptureFrame:
        return self.source.read(self.indices[index])



def pinhole(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The 3x3 intrinsic matrix of focal lengths and principal point in pixels."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def read_confidence_png(path: Path) -> np.ndarray:
    """Read an 8-bit confidence PNG (ARKit levels 0 = low, 1 = medium, 2 = high) as uint8."""
    image = open_image(path)
    if image.mode not in ("L", "P"):
        raise DataError(f"{os.fspath(path)}: expected an 8-bit single-channel confidence PNG (values 0, 1, 2), "
                        f"found Pillow mode {image.mode!r}")
    return np.asarray(image, dtype=np.uint8)


def frames_by_stem(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    """File stem -> file for the files of ``folder`` (not recursive) with one of ``suffixes``."""
    if not folder.is_dir():
        return {}
    return {entry.stem: entry for entry in sorted(folder.iterdir())
            if entry.is_file() and entry.suffix.lower() in suffixes}


__getattr__ = renamed(__name__, globals(), {"SubsetSource": "CaptureSubset"})
