"""``stray``: a Stray Scanner export (iPhone / iPad LiDAR).

Layout::

    rgb.mp4                 HEVC colour video (1920x1440 on current iPhones); frame i pairs with depth i
    depth/<i:06d>.png       uint16 millimetres at 256x192, 0 = missing
    confidence/<i:06d>.png  uint8 ARKit confidence, 0 = low, 1 = medium, 2 = high (optional)
    camera_matrix.csv       3 lines of 3 comma-separated numbers: the 3x3 intrinsics of the
                            full-resolution colour video (optional)
    odometry.csv            camera poses (not read)

``confidence_threshold`` defaults to 1: low-confidence LiDAR readings count as missing. With the
default ``grid="depth"`` frames are 256x192 and the intrinsics are scaled to that grid.
Reading the video needs PyAV (``pip install 'dmzoo[video]'``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dmzoo.data.io import DataError, check_intrinsics, check_sizes, read_depth_png, require_dir
from dmzoo.data.layouts.base import MILLIMETRES, CaptureSource, NativeFrame, frames_by_stem, read_confidence_png
from dmzoo.data.layouts.video import VideoFrames
from dmzoo.data.registration import scale_intrinsics
from dmzoo.data.sources import Problem


def read_camera_matrix_csv(path: Path) -> np.ndarray:
    """The checked 3x3 matrix of a ``camera_matrix.csv`` (three lines of three comma-separated numbers)."""
    try:
        rows = [[float(value) for value in line.split(",")] for line in path.read_text().splitlines() if line.strip()]
    except (OSError, ValueError) as error:
        raise DataError(f"{path}: camera matrix values must be numbers ({error})") from error
    if len(rows) != 3 or any(len(row) != 3 for row in rows):
        raise DataError(f"{path}: expected 3 lines of 3 comma-separated numbers (the 3x3 intrinsic matrix), "
                        f"found {[len(row) for row in rows]} values per line")
    return check_intrinsics(np.array(rows, dtype=np.float64), path, "the camera matrix")


@dataclass(frozen=True)
class _StrayFrame:
    name: str
    video_index: int
    depth: Path
    confidence: Path | None


class StraySource(CaptureSource):
    """A Stray Scanner capture (see the module doc)."""

    layout = "stray"
    default_confidence_threshold = 1
    K_video: np.ndarray | None = None
    """The intrinsics of the colour video, read when indexing."""

    def _index(self) -> tuple[list[_StrayFrame], list[Problem]]:
        depth_dir = require_dir(self.root / "depth", "depth folder", "a Stray Scanner export has depth/ and rgb.mp4")
        confidence_dir = self.root / "confidence"
        self.video = VideoFrames(self.root / "rgb.mp4")
        video_frames = self.video.frame_count
        matrix_path = self.root / "camera_matrix.csv"
        self.K_video = read_camera_matrix_csv(matrix_path) if matrix_path.is_file() else None
        confidences = frames_by_stem(confidence_dir, (".png",))
        frames, problems = [], []
        for stem, path in frames_by_stem(depth_dir, (".png",)).items():
            if not stem.isdigit():
                problems.append(Problem(os.fspath(path), "depth file name is not a frame number like 000012.png"))
                continue
            if video_frames is not None and int(stem) >= video_frames:
                problems.append(Problem(os.fspath(path), f"depth frame {int(stem)} has no colour frame: "
                                        f"{self.video.path} has {video_frames} frames"))
                continue
            if confidence_dir.is_dir() and stem not in confidences:
                problems.append(Problem(os.fspath(path),
                                        f"depth map has no confidence map {confidence_dir / stem}.png"))
                continue
            frames.append(_StrayFrame(stem, int(stem), path, confidences.get(stem)))
        frames.sort(key=lambda frame: frame.video_index)
        return frames, problems

    def _read(self, entry: _StrayFrame) -> NativeFrame:
        depth = read_depth_png(entry.depth, MILLIMETRES)
        confidence = None if entry.confidence is None else read_confidence_png(entry.confidence)
        rgb_file = f"{self.video.path} frame {entry.video_index}"
        K_rgb = self.K_video
        if self.grid == "depth":  # the decoder shrinks colour onto the depth grid itself
            check_sizes(rgb_file, self.video.size, entry.depth, depth.shape, exact=False)
            if K_rgb is not None:
                K_rgb = scale_intrinsics(K_rgb, self.video.size, depth.shape)
            rgb = self.video.frame(entry.video_index, size=depth.shape)
        else:
            rgb = self.video.frame(entry.video_index)
        return NativeFrame(rgb=rgb, depth=depth, rgb_file=rgb_file, depth_file=os.fspath(entry.depth),
                           confidence=confidence, confidence_file=os.fspath(entry.confidence or ""), K_rgb=K_rgb)
