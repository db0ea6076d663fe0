"""``arkitscenes``: one ARKitScenes raw video, ``<video_id>/<video_id>_frames/`` (either folder as root).

Layout under ``<video_id>_frames/``::

    lowres_wide/<video_id>_<timestamp>.png              colour, 256x192
    lowres_depth/<video_id>_<timestamp>.png             uint16 millimetres, 256x192, 0 = missing
    confidence/<video_id>_<timestamp>.png               uint8 ARKit confidence 0 / 1 / 2 (optional)
    lowres_wide_intrinsics/<video_id>_<timestamp>.pincam  one line 'width height fx fy cx cy'

Files pair by name (``<video_id>_<timestamp>``, e.g. ``41069025_98.111``); frames are sorted by
timestamp. Every frame carries its own intrinsics, read and checked when indexing (a bad
``.pincam`` is a problem of its frame). ``confidence_threshold`` defaults to 1.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dmzoo.data.io import DataError, check_intrinsics, read_depth_png, read_rgb, require_dir
from dmzoo.data.layouts.base import (MILLIMETRES, CaptureSource, NativeFrame, frames_by_stem, pinhole,
                                     read_confidence_png)
from dmzoo.data.registration import scale_intrinsics
from dmzoo.data.sources import Problem


def read_pincam(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """The checked 3x3 matrix and (H, W) of a ``.pincam`` file ('width height fx fy cx cy')."""
    try:
        values = [float(value) for value in path.read_text().split()]
    except (OSError, ValueError) as error:
        raise DataError(f"{path}: not a readable .pincam file ({error})") from error
    if len(values) != 6:
        raise DataError(f"{path}: expected one line 'width height fx fy cx cy', found {len(values)} values")
    width, height, fx, fy, cx, cy = values
    if not all(value.is_integer() and value >= 1 for value in (width, height)):
        raise DataError(f"{path}: width and height (the first two values) are {width:g} and {height:g}; they must "
                        "be positive whole pixels")
    size = (int(height), int(width))
    return check_intrinsics(pinhole(fx, fy, cx, cy), path, "fx fy cx cy (values 3 to 6)", size), size


def _timestamp(name: str) -> float:
    try:
        return float(name.rsplit("_", 1)[-1])
    except ValueError:
        return float("inf")


@dataclass(frozen=True)
class _ArkitFrame:
    name: str
    rgb: Path
    depth: Path
    confidence: Path | None
    K: np.ndarray
    """The frame's intrinsics on the grid of ``size`` = (H, W), from its ``.pincam``."""
    size: tuple[int, int]


class ArkitScenesSource(CaptureSource):
    """An ARKitScenes video (see the module doc)."""

    layout = "arkitscenes"
    default_confidence_threshold = 1

    def _frames_dir(self) -> Path:
        inner = sorted(self.root.glob("*_frames"))
        return inner[0] if len(inner) == 1 and not (self.root / "lowres_wide").is_dir() else self.root

    def _index(self) -> tuple[list[_ArkitFrame], list[Problem]]:
        frames_dir = self._frames_dir()
        hint = "pass <video_id>/ or <video_id>/<video_id>_frames/ holding lowres_wide/ and lowres_depth/"
        rgb_dir = require_dir(frames_dir / "lowres_wide", "colour folder", hint)
        depth_dir = require_dir(frames_dir / "lowres_depth", "depth folder", hint)
        confidence_dir = frames_dir / "confidence"
        pincam_dir = frames_dir / "lowres_wide_intrinsics"
        depths = frames_by_stem(depth_dir, (".png",))
        confidences = frames_by_stem(confidence_dir, (".png",))
        pincams = frames_by_stem(pincam_dir, (".pincam",))
        frames, problems = [], []
        for stem, rgb in sorted(frames_by_stem(rgb_dir, (".png",)).items(), key=lambda item: _timestamp(item[0])):
            wanted = {"depth map": (depths, depth_dir / f"{stem}.png"),
                      "intrinsics": (pincams, pincam_dir / f"{stem}.pincam")}
            if confidence_dir.is_dir():
                wanted["confidence map"] = (confidences, confidence_dir / f"{stem}.png")
            missing = [f"{what} {path}" for what, (found, path) in wanted.items() if stem not in found]
            if missing:
                problems.append(Problem(os.fspath(rgb), "colour image has no " + " and no ".join(missing)))
                continue
            try:
                K, size = read_pincam(pincams[stem])
            except DataError as error:
                problems.append(Problem("", str(error)))
                continue
            frames.append(_ArkitFrame(stem, rgb, depths[stem], confidences.get(stem), K, size))
        return frames, problems

    def _read(self, entry: _ArkitFrame) -> NativeFrame:
        rgb = read_rgb(entry.rgb)
        return NativeFrame(rgb=rgb, depth=read_depth_png(entry.depth, MILLIMETRES), rgb_file=os.fspath(entry.rgb),
                           depth_file=os.fspath(entry.depth),
                           confidence=None if entry.confidence is None else read_confidence_png(entry.confidence),
                           confidence_file=os.fspath(entry.confidence or ""),
                           K_rgb=scale_intrinsics(entry.K, entry.size, rgb.shape[:2]))
