"""``folder``: your own frames as ``rgb/`` and ``depth/`` files with matching stems.

Layout::

    rgb/<stem>.jpg|.jpeg|.png         colour
    depth/<stem>.png|.tif|.tiff|.npy  sensor depth; metres = stored value / depth_scale, 0 = missing
                                      (default: integer files in millimetres, float files in metres)
    gt/<stem>.png|.tif|.tiff|.npy     optional, read with ``with_gt``: dense ground truth on the
                                      depth grid, metres = stored value / gt_scale

A stem is the file's path inside its folder without the suffix, so sub-folders pair too
(``rgb/seq1/000010.jpg`` with ``depth/seq1/000010.png``). Frames come in sorted stem order, or
in the order of ``stems``. A colour image without a depth map, a depth map without a colour
image, two files of one stem and (``with_gt``) a frame without ground truth are problems that
name the file; the other frames are read. Colour of another resolution than the depth, with the
same aspect ratio, is resized onto the depth grid (``grid="depth"``, the default) unless
``exact_sizes``. The folder holds no intrinsics: ``intrinsics`` gives those of the depth grid.
No confidence; ``confidence_threshold`` does nothing.

This is the layout of :class:`~dmzoo.data.folder.RGBDFolderDataModule`,
:func:`~dmzoo.inference.predict_folder` and :func:`~dmzoo.runtimes.quantize_int8`'s calibration
frames.
"""
from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dmzoo.data.sources import Problem, RawSample
from dmzoo.data.io import check_intrinsics, check_sizes, read_depth_array, read_rgb, require_dir
from dmzoo.data.layouts.base import CaptureSource, NativeFrame, pinhole
from dmzoo.data.layouts.tum import read_intrinsics_file
from dmzoo.data.registration import resize_depth_nearest

RGB_SUFFIXES = (".jpg", ".jpeg", ".png")
DEPTH_SUFFIXES = (".png", ".tif", ".tiff", ".npy")


def _choices(suffixes: tuple[str, ...]) -> str:
    """``.(png|tif|...)``: the suffixes a stem may take, for messages."""
    return f".({'|'.join(suffix.lstrip('.') for suffix in suffixes)})"


def index_folder(folder: Path, suffixes: tuple[str, ...]) -> tuple[dict[str, Path], list[Problem]]:
    """Map stem (relative path without suffix) -> file; two files with one stem are a problem."""
    files: dict[str, Path] = {}
    problems: list[Problem] = []
    for path in sorted(folder.rglob("*")):
        if not path.is_file() or path.suffix.lower() not in suffixes:
            continue
        stem = path.relative_to(folder).with_suffix("").as_posix()
        if stem in files:
            problems.append(Problem(os.fspath(path), f"same stem as {files[stem]}; keep one file per frame"))
            continue
        files[stem] = path
    return files, problems


def camera_matrix(intrinsics: Sequence[float] | np.ndarray | str | os.PathLike | None) -> np.ndarray | None:
    """The checked 3x3 matrix of ``(fx, fy, cx, cy)``, a 3x3 matrix, or a text file holding either
    (``fx fy cx cy`` on its first line or three lines of three numbers); None stays None."""
    if intrinsics is None:
        return None
    if isinstance(intrinsics, (str, os.PathLike)):
        return read_intrinsics_file(Path(intrinsics))
    try:
        values = np.asarray(intrinsics, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"intrinsics must be (fx, fy, cx, cy), a 3x3 matrix or a file, got {intrinsics!r}") from error
    if values.shape == (4,):
        values = pinhole(*values)
    if values.shape != (3, 3):
        raise ValueError(f"intrinsics must be (fx, fy, cx, cy), a 3x3 matrix or a file, got shape {values.shape}")
    return check_intrinsics(values, "intrinsics", "the matrix given")


@dataclass(frozen=True)
class _FolderFrame:
    name: str
    rgb: Path
    depth: Path
    gt: Path | None


class FolderSource(CaptureSource):
    """An ``rgb/`` + ``depth/`` folder (see the module doc).

    Args:
        depth_scale: stored depth units per metre (1000 for millimetre PNGs, 1 for metres); None:
            1000 for integer files, metres for float ``.tif``/``.npy`` files.
        intrinsics: of the depth grid: ``(fx, fy, cx, cy)``, a 3x3 matrix or a text file holding
            either; None: the frames have none.
        exact_sizes: colour and depth must have the same size (else the same aspect ratio).
        with_gt: also read ``gt/`` (:meth:`load` returns it); frames without it are problems.
        gt_scale: ground-truth units per metre; None = ``depth_scale``.
        stems: read only these frames, in this order (a split's list); a stem without a colour
            image is a problem. None: every colour image.
        **kwargs: the options of :class:`~dmzoo.data.layouts.base.CaptureSource`.
    """

    layout = "folder"

    def __init__(self, root: str | os.PathLike, *, depth_scale: float | None = None,
                 intrinsics: Sequence[float] | np.ndarray | str | os.PathLike | None = None,
                 exact_sizes: bool = False, with_gt: bool = False, gt_scale: float | None = None,
                 stems: Sequence[str] | None = None, **kwargs: Any) -> None:
        super().__init__(require_dir(root, "RGB-D folder", "pass the folder holding rgb/ and depth/"), **kwargs)
        if any(scale is not None and not scale > 0 for scale in (depth_scale, gt_scale)):
            raise ValueError(f"depth_scale and gt_scale must be positive (stored units per metre), got "
                             f"{depth_scale}, {gt_scale}")
        self.depth_scale = None if depth_scale is None else float(depth_scale)
        self.gt_scale = self.depth_scale if gt_scale is None else float(gt_scale)
        self.K = camera_matrix(intrinsics)
        self.exact_sizes = bool(exact_sizes)
        self.has_gt = bool(with_gt)
        self.stems = None if stems is None else list(stems)
        self._sensor_shape: tuple[int, int] | None = None  # the last depth map's own grid, for load's gt check

    def _index(self) -> tuple[list[_FolderFrame], list[Problem]]:
        rgb_dir = require_dir(self.root / "rgb", "colour folder", "put the colour images in <root>/rgb/")
        depth_dir = require_dir(self.root / "depth", "depth folder",
                                "put the depth maps in <root>/depth/, each with its colour image's stem")
        rgb_files, problems = index_folder(rgb_dir, RGB_SUFFIXES)
        depth_files, depth_problems = index_folder(depth_dir, DEPTH_SUFFIXES)
        problems += depth_problems
        gt_files: dict[str, Path] = {}
        if self.has_gt:
            gt_dir = require_dir(self.root / "gt", "ground-truth folder", "put the dense depth maps in <root>/gt/")
            gt_files, gt_problems = index_folder(gt_dir, DEPTH_SUFFIXES)
            problems += gt_problems
        frames = []
        for stem in sorted(rgb_files) if self.stems is None else self.stems:
            rgb = rgb_files.get(stem)
            if rgb is None:
                problems.append(Problem(os.fspath(rgb_dir / stem), f"listed stem has no colour image "
                                        f"{_choices(RGB_SUFFIXES)}"))
                continue
            depth, gt = depth_files.get(stem), gt_files.get(stem)
            if depth is None:
                problems.append(Problem(os.fspath(rgb), f"colour image has no depth map {depth_dir / stem}"
                                        f"{_choices(DEPTH_SUFFIXES)}"))
            if self.has_gt and gt is None:
                problems.append(Problem(os.fspath(rgb), f"colour image has no ground truth {self.root / 'gt' / stem}"
                                        f"{_choices(DEPTH_SUFFIXES)}"))
            if depth is not None and (gt is not None or not self.has_gt):
                frames.append(_FolderFrame(stem, rgb, depth, gt))
        if self.stems is None:
            problems += [Problem(os.fspath(depth_files[stem]), f"depth map has no colour image {rgb_dir / stem}"
                                 f"{_choices(RGB_SUFFIXES)}") for stem in sorted(set(depth_files) - set(rgb_files))]
        return frames, problems

    def _read(self, entry: _FolderFrame) -> NativeFrame:
        rgb = read_rgb(entry.rgb)
        depth = read_depth_array(entry.depth, self.depth_scale)
        if self.exact_sizes:
            check_sizes(entry.rgb, rgb.shape, entry.depth, depth.shape, exact=True)
        self._sensor_shape = depth.shape
        return NativeFrame(rgb=rgb, depth=depth, rgb_file=os.fspath(entry.rgb), depth_file=os.fspath(entry.depth),
                           K_depth=self.K)

    def load(self, index: int) -> RawSample:
        """Frame ``index`` with its ground truth (``with_gt``), which is put on the frame's grid as the depth is."""
        frame = self.read(index)
        gt = None
        if self.has_gt:
            entry = self.entries[index]
            gt = read_depth_array(entry.gt, self.gt_scale)
            check_sizes(entry.depth, self._sensor_shape, entry.gt, gt.shape, exact=True)
            if gt.shape != frame.depth.shape:
                gt = resize_depth_nearest(gt, frame.depth.shape)
        return RawSample(name=frame.name, rgb=frame.rgb, sensor=frame.depth, gt=gt, key=frame.key)
