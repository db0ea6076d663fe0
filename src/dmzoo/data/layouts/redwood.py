"""``redwood``: the Open3D / Redwood reconstruction layout.

Layout::

    color/<frame>.jpg|.png     colour (e.g. color/000000.jpg)
    depth/<frame>.png          uint16 millimetres, 0 = missing, registered to colour
    camera_intrinsic.json      optional: Open3D's PinholeCameraIntrinsic JSON,
                               {"width": 640, "height": 480, "intrinsic_matrix": [fx, 0, 0, 0, fy, 0, cx, cy, 1]}
                               (the 3x3 matrix flattened column by column)

Frames pair by file stem. Without the JSON the frames have no intrinsics. No confidence.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dmzoo.data.io import DataError, check_intrinsics, read_depth_png, read_rgb, require_dir
from dmzoo.data.layouts.base import MILLIMETRES, CaptureSource, NativeFrame, frames_by_stem
from dmzoo.data.registration import scale_intrinsics
from dmzoo.data.sources import Problem

COLOUR_SUFFIXES = (".jpg", ".jpeg", ".png")


def read_open3d_intrinsics(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """The checked 3x3 matrix and (H, W) of an Open3D ``PinholeCameraIntrinsic`` JSON file."""
    try:
        fields = json.loads(path.read_text())
        matrix = np.asarray(fields["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
        size = (int(fields["height"]), int(fields["width"]))
    except (OSError, ValueError, KeyError, TypeError, OverflowError, RecursionError) as error:
        raise DataError(f"{path}: not an Open3D PinholeCameraIntrinsic JSON ({type(error).__name__}: {error}); "
                        'expected {"width": W, "height": H, "intrinsic_matrix": [fx, 0, 0, 0, fy, 0, cx, cy, 1]}'
                        ) from error
    return check_intrinsics(matrix, path, 'field "intrinsic_matrix"', size, 'fields "width" and "height"'), size


@dataclass(frozen=True)
class _RedwoodFrame:
    name: str
    rgb: Path
    depth: Path


class RedwoodSource(CaptureSource):
    """An Open3D / Redwood capture (see the module doc)."""

    layout = "redwood"
    intrinsics: tuple[np.ndarray, tuple[int, int]] | None = None
    """The JSON's matrix and (H, W), read when indexing."""

    def _index(self) -> tuple[list[_RedwoodFrame], list[Problem]]:
        color_dir = require_dir(self.root / "color", "colour folder", "the layout has color/ and depth/")
        depth_dir = require_dir(self.root / "depth", "depth folder", "the layout has color/ and depth/")
        colours, depths = frames_by_stem(color_dir, COLOUR_SUFFIXES), frames_by_stem(depth_dir, (".png",))
        problems = [Problem(os.fspath(path), f"colour image has no depth map {depth_dir / stem}.png")
                    for stem, path in colours.items() if stem not in depths]
        problems += [Problem(os.fspath(path), f"depth map has no colour image in {color_dir}")
                     for stem, path in depths.items() if stem not in colours]
        frames = [_RedwoodFrame(stem, colours[stem], depths[stem]) for stem in sorted(colours) if stem in depths]
        json_path = self.root / "camera_intrinsic.json"
        self.intrinsics = read_open3d_intrinsics(json_path) if json_path.is_file() else None
        return frames, problems

    def _read(self, entry: _RedwoodFrame) -> NativeFrame:
        depth = read_depth_png(entry.depth, MILLIMETRES)
        K = None
        if self.intrinsics is not None:
            K = scale_intrinsics(self.intrinsics[0], self.intrinsics[1], depth.shape)
        return NativeFrame(rgb=read_rgb(entry.rgb), depth=depth, rgb_file=os.fspath(entry.rgb),
                           depth_file=os.fspath(entry.depth), K_rgb=K, K_depth=K)
