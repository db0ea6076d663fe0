"""``tum``: a TUM RGB-D benchmark sequence (e.g. ``rgbd_dataset_freiburg1_xyz/``).

Layout::

    rgb.txt, depth.txt     '#' comment lines, then one 'timestamp filename' line per image
    rgb/<timestamp>.png    640x480 colour
    depth/<timestamp>.png  640x480 uint16, value / 5000 = metres, 0 = missing; registered to colour

Colour and depth are paired as the benchmark's ``associate.py`` does: every pair with
``|t_rgb - (t_depth + offset)| < max_difference`` (0.02 s) is a candidate, candidates are taken
closest first, and each timestamp is used once. Intrinsics: ``camera`` (``freiburg1``,
``freiburg2``, ``freiburg3``; by default read from the folder name) or ``intrinsics_file``, a
text file whose first line is ``fx fy cx cy`` (further numbers, e.g. distortion, are ignored)
or three lines of a 3x3 matrix. No confidence; ``confidence_threshold`` does nothing. A frame's
``time`` is its colour image's timestamp.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dmzoo.data.io import DataError, check_intrinsics, read_depth_png, read_rgb, require_file
from dmzoo.data.layouts.base import CaptureSource, NativeFrame, pinhole
from dmzoo.data.sources import Problem

TUM_DEPTH_SCALE = 5000.0
"""TUM depth PNGs store 5000 units per metre."""
MAX_DIFFERENCE_S = 0.02
FREIBURG_INTRINSICS = {"freiburg1": (517.3, 516.5, 318.6, 255.3),
                       "freiburg2": (520.9, 521.0, 325.1, 249.7),
                       "freiburg3": (535.4, 539.2, 320.1, 247.6)}
"""(fx, fy, cx, cy) in pixels of each Kinect the sequences were recorded with (640x480)."""
_CAMERA_IN_NAME = re.compile(r"freiburg[123]")


def read_file_list(path: Path) -> dict[float, str]:
    """Timestamp (seconds) -> file name of a TUM list; '#' lines are comments."""
    path = require_file(path, "TUM file list", "a TUM sequence has rgb.txt and depth.txt next to rgb/ and depth/")
    stamps: dict[float, str] = {}
    for number, line in enumerate(_read_text(path, "TUM file list"), start=1):
        fields = line.replace(",", " ").replace("\t", " ").split()
        if not fields or fields[0].startswith("#"):
            continue
        try:
            stamp = float(fields[0])
        except ValueError as error:
            raise DataError(f"{path}:{number}: expected 'timestamp filename', got {line[:80]!r}") from error
        if not np.isfinite(stamp):
            raise DataError(f"{path}:{number}: timestamp {fields[0]} is not a finite number of seconds")
        stamps[stamp] = " ".join(fields[1:])
        if len(fields) < 2:
            raise DataError(f"{path}:{number}: timestamp {fields[0]} has no file name")
    return stamps


def _read_text(path: Path, what: str) -> list[str]:
    """The lines of a small text file; unreadable or non-text bytes raise naming it."""
    try:
        return path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as error:
        raise DataError(f"{path}: {what} is not readable text ({error})") from error


def associate(first: list[float], second: list[float], offset: float = 0.0,
              max_difference: float = MAX_DIFFERENCE_S) -> list[tuple[float, float]]:
    """``associate.py``'s pairing, sorted by the first stamp; each stamp is used at most once.

    Candidates are found with a sorted search rather than all pairs, so long captures pair fast.
    """
    ordered = np.sort(np.asarray(second, dtype=np.float64))
    shifted = ordered + offset
    stamps = np.asarray(first, dtype=np.float64)
    lows = np.searchsorted(shifted, stamps - max_difference)
    highs = np.searchsorted(shifted, stamps + max_difference)
    candidates = [(abs(a - shifted[j]), a, float(ordered[j])) for a, low, high in zip(first, lows, highs)
                  for j in range(low, high) if abs(a - shifted[j]) < max_difference]
    candidates.sort()
    used_first: set[float] = set()
    used_second: set[float] = set()
    matches = []
    for _, a, b in candidates:
        if a not in used_first and b not in used_second:
            used_first.add(a)
            used_second.add(b)
            matches.append((a, b))
    return sorted(matches)


def _closest_gap(first: list[float], second: list[float], offset: float) -> float:
    """The smallest ``|a - (b + offset)|`` over the two lists, in seconds."""
    shifted = np.sort(np.asarray(second, dtype=np.float64)) + offset
    stamps = np.asarray(first, dtype=np.float64)
    after = np.searchsorted(shifted, stamps).clip(0, len(shifted) - 1)
    before = (after - 1).clip(0, len(shifted) - 1)
    return float(np.minimum(np.abs(stamps - shifted[after]), np.abs(stamps - shifted[before])).min())


def read_intrinsics_file(path: Path) -> np.ndarray:
    """A 3x3 matrix from ``fx fy cx cy [...]`` on the first line or three lines of three numbers."""
    path = require_file(path, "intrinsics file", "write 'fx fy cx cy' in pixels on its first line")
    try:
        rows = [[float(value) for value in line.replace(",", " ").split()]
                for line in _read_text(path, "intrinsics file") if line.strip() and not line.startswith("#")]
    except ValueError as error:
        raise DataError(f"{path}: intrinsics must be numbers ('fx fy cx cy' or a 3x3 matrix)") from error
    if len(rows) == 3 and all(len(row) == 3 for row in rows):
        return check_intrinsics(np.array(rows, dtype=np.float64), path, "the 3x3 matrix")
    if rows and len(rows[0]) >= 4:
        return check_intrinsics(pinhole(*rows[0][:4]), path, "'fx fy cx cy' (the first line)")
    raise DataError(f"{path}: expected 'fx fy cx cy' on the first line or three lines of a 3x3 matrix")


@dataclass(frozen=True)
class _TumFrame:
    name: str
    rgb: Path
    depth: Path
    time: float
    """The colour image's timestamp, seconds (the frame's ``time``)."""


class TumSource(CaptureSource):
    """A TUM RGB-D sequence (see the module doc).

    Args:
        camera: ``freiburg1``, ``freiburg2`` or ``freiburg3``; None = from the folder name.
        intrinsics_file: a file with the intrinsics (overrides ``camera``).
        max_difference: pairing tolerance in seconds (associate.py's default 0.02).
        offset: seconds added to the depth timestamps before pairing.
        **kwargs: the options of :class:`~dmzoo.data.layouts.base.CaptureSource`.
    """

    layout = "tum"

    def __init__(self, root: str | os.PathLike, *, camera: str | None = None,
                 intrinsics_file: str | os.PathLike | None = None, max_difference: float = MAX_DIFFERENCE_S,
                 offset: float = 0.0, **kwargs: Any) -> None:
        super().__init__(root, **kwargs)
        if max_difference <= 0:
            raise ValueError(f"max_difference must be positive seconds, got {max_difference}")
        if intrinsics_file is not None:
            self.K = read_intrinsics_file(Path(intrinsics_file))
        else:
            match = _CAMERA_IN_NAME.search(self.root.resolve().name)
            name = camera or (match.group(0) if match else None)
            if name is not None and name not in FREIBURG_INTRINSICS:
                raise ValueError(f"camera must be one of {', '.join(FREIBURG_INTRINSICS)}, got {name!r}")
            self.K = pinhole(*FREIBURG_INTRINSICS[name]) if name else None
        self.max_difference = float(max_difference)
        self.offset = float(offset)

    def _index(self) -> tuple[list[_TumFrame], list[Problem]]:
        rgb_list, depth_list = self.root / "rgb.txt", self.root / "depth.txt"
        rgb_stamps, depth_stamps = read_file_list(rgb_list), read_file_list(depth_list)
        pairs = associate(list(rgb_stamps), list(depth_stamps), self.offset, self.max_difference)
        if not pairs and rgb_stamps and depth_stamps:
            gap = _closest_gap(list(rgb_stamps), list(depth_stamps), self.offset)
            raise DataError(f"{depth_list}: no depth timestamp lies within {self.max_difference} s of a colour "
                            f"timestamp in {rgb_list} (the closest pair is {gap:.3f} s apart); are both from "
                            "the same sequence? Raise max_difference or set offset if the clocks differ")
        frames, problems = [], []
        for rgb_stamp, depth_stamp in pairs:
            rgb, depth = self.root / rgb_stamps[rgb_stamp], self.root / depth_stamps[depth_stamp]
            missing = [path for path in (rgb, depth) if not path.is_file()]
            for path in missing:
                problems.append(Problem(os.fspath(path), f"listed in {rgb_list if path == rgb else depth_list} "
                                        "but does not exist"))
            if not missing:
                frames.append(_TumFrame(rgb.stem, rgb, depth, rgb_stamp))
        return frames, problems

    def _read(self, entry: _TumFrame) -> NativeFrame:
        return NativeFrame(rgb=read_rgb(entry.rgb), depth=read_depth_png(entry.depth, TUM_DEPTH_SCALE),
                           rgb_file=os.fspath(entry.rgb), depth_file=os.fspath(entry.depth),
                           K_rgb=self.K, K_depth=self.K)
