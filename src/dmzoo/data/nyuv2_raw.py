"""NYU Depth v2 raw video frames: the training set of the paper's semi-dense NYUv2 run (Table 3).

Layout read under ``root``, the official raw distribution with each scene archive extracted::

    <scene>/INDEX.txt                    (not read: frames are found by their file names)
    <scene>/r-<timestamp>-<n>.ppm        640x480 colour, binary PPM
    <scene>/d-<timestamp>-<n>.pgm        640x480 Kinect raw 11-bit values, 16-bit PGM
    <scene>/a-<timestamp>-<n>.dump       accelerometer (ignored)

``<timestamp>`` is in seconds. As the NYU toolbox's ``get_synched_frames`` does, every depth
frame is paired with the colour frame nearest in time; as the authors do, pairs more than
``max_time_diff`` (0.01 s) apart are dropped. :func:`read_raw_pair` turns a pair into colour and
depth in metres on the colour camera's grid, the way the toolbox's ``project_depth_map`` does;
the frames are then cropped and resized like the labeled set's semi-dense protocol
(:func:`dmzoo.data.nyuv2.crop_and_resize`).

Training is the paper's no-ground-truth way: input = an emulated sensor made from the raw
depth, target = the raw depth. Validation holds out a seeded share of the synchronised frames.
The test set stays the 654 labeled test frames (real ``rawDepths`` in, ``depths`` as ground
truth), read from ``labelled_root``.

Undistortion and registration take far longer per frame than a GPU spends training on it;
``cache_dir`` keeps each frame once processed (:class:`FrameCache`), so later epochs, other
workers, other ranks and later runs read it back instead (``benchmarks/dataloading.py`` times both).
"""
from __future__ import annotations

import functools
import hashlib
import os
import random
import re
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np

from dmzoo.atomic import write_atomically
from dmzoo.data.augment import AugmentationConfig
from dmzoo.data.datamodule import DepthDataModule, Split
from dmzoo.data.io import DataError, DepthInterpolation, read_rgb, require_dir, require_file
from dmzoo.data.hdf5 import read_dataset
from dmzoo.data.nyuv2 import (MAX_SPLIT_INDICES, NYU_FRAME, PAPER_CROP, PAPER_SIZE, crop_and_resize, discover_labeled,
                              read_splits)
from dmzoo.data.registration import register_depth
from dmzoo.data.registry import register_datamodule
from dmzoo.data.sources import Discovery, FrameListSource, Problem, RawSample

# Camera parameters of the NYU Depth V2 toolbox, camera_params.m (calibrated there with RGBDemo).
FX_RGB, FY_RGB = 5.1885790117450188e+02, 5.1946961112127485e+02
CX_RGB, CY_RGB = 3.2558244941119034e+02, 2.5373616633400465e+02
RGB_DISTORTION = (2.0796615318809061e-01, -5.8613825163911781e-01, 7.2231363135888329e-04,
                  1.0479627195765181e-03, 4.9856986684705107e-01)
"""k1, k2, p1, p2, k3 of the colour camera (Bouguet's and OpenCV's model)."""
FX_D, FY_D = 5.8262448167737955e+02, 5.8269103270988637e+02
CX_D, CY_D = 3.1304475870804731e+02, 2.3844389626620386e+02
DEPTH_DISTORTION = (-9.9897236553084481e-02, 3.9065324602765344e-01, 1.9290592870229277e-03,
                    -1.9422022475975055e-03, -5.1031725053400578e-01)
ROTATION_LITERAL = (9.9997798940829263e-01, 5.0518419386157446e-03, 4.3011152014118693e-03,
                    -5.0359919480810989e-03, 9.9998051861143999e-01, -3.6879781309514218e-03,
                    -4.3196624923060242e-03, 3.6662365748484798e-03, 9.9998394948385538e-01)
"""The nine numbers of ``R = -[...]`` in camera_params.m, in the order written."""
T_X, T_Z, T_Y = 2.5031875059141302e-02, -2.9342312935846411e-04, 6.6238747008330102e-04
"""Metres; the toolbox's ``depth_world2rgb_world`` adds ``[t_x; t_z; t_y]`` to the rotated points."""
DEPTH_PARAM_1, DEPTH_PARAM_2 = 351.3, 1092.5
"""Kinect raw value ``v`` -> metres: ``351.3 / (1092.5 - v)``."""
MAX_DEPTH_M = 10.0
MIN_RAW_VALUE = 600
"""The toolbox drops undistorted raw values below 600 (0.713 m) as artefacts of undistortion."""
MAX_TIME_DIFF_S = 0.01
MAX_SCENE_CELL_BYTES = 8 * MAX_SPLIT_INDICES
"""Bytes the labeled file's ``scenes`` cell may take: one 8-byte reference per frame, for as many
frames as a split may index."""
MAX_SCENE_NAME_BYTES = 8 * 1024
"""Bytes one name of the labeled file's ``scenes`` cell may take (1024 characters stored as
doubles; MATLAB stores them as 2-byte chars, NYUv2's names are about 20)."""

_FRAME_FILE = re.compile(r"^(?P<kind>[dr])-(?P<time>\d+(?:\.\d*)?)-(?P<counter>\d+)\.(?P<ext>pgm|ppm)$")
_SCENE_PART = re.compile(r"^(?P<scene>.*_\d{4})[a-z]?$")


def _intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


K_RGB = _intrinsics(FX_RGB, FY_RGB, CX_RGB, CY_RGB)
K_DEPTH = _intrinsics(FX_D, FY_D, CX_D, CY_D)
"""The matrices as camera_params.m writes them; undistortion (Bouguet's, 0-based pixels) uses them."""
K_RGB_PROJECTION = _intrinsics(FX_RGB, FY_RGB, CX_RGB - 1, CY_RGB - 1)
K_DEPTH_PROJECTION = _intrinsics(FX_D, FY_D, CX_D - 1, CY_D - 1)
"""The toolbox's projection functions index pixels from 1 (``meshgrid(1:W, 1:H)``, 1-based
targets), so on dmzoo's 0-based grid their principal points sit one pixel lower in both cameras;
kept so that registered raw frames match the labeled set's ``rawDepths``."""


def _rgb_from_depth() -> np.ndarray:
    """The 4x4 depth-to-colour transform of the toolbox, with the colour camera's z pointing forward.

    camera_params.m sets ``R = inv(R')`` of ``-[...]`` reshaped column-major, i.e. ``-inv(M)``
    with ``M`` the literal read row by row, and moves points by ``R p + [t_x; t_z; t_y]``. That
    maps points to negative z; projection is the same for ``p`` and ``-p``, so the equivalent
    forward-facing transform is ``inv(M) p - [t_x, t_z, t_y]``.
    """
    transform = np.eye(4)
    transform[:3, :3] = np.linalg.inv(np.reshape(ROTATION_LITERAL, (3, 3)))
    transform[:3, 3] = -np.array([T_X, T_Z, T_Y])
    return transform


T_RGB_FROM_DEPTH = _rgb_from_depth()


@functools.lru_cache(maxsize=2)
def _undistortion_map(camera: str) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) float32 maps: the distorted source position of every undistorted pixel (H, W)."""
    K, distortion = (K_RGB, RGB_DISTORTION) if camera == "rgb" else (K_DEPTH, DEPTH_DISTORTION)
    return cv2.initUndistortRectifyMap(K, np.array(distortion), None, K, (NYU_FRAME[1], NYU_FRAME[0]),
                                       cv2.CV_32FC1)


def undistort_rgb(rgb: np.ndarray) -> np.ndarray:
    """Undistort a 480x640 colour frame with the toolbox's colour camera (bilinear, black outside)."""
    map_x, map_y = _undistortion_map("rgb")
    return cv2.remap(rgb, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


@functools.lru_cache(maxsize=1)
def _depth_sampling() -> tuple[np.ndarray, np.ndarray]:
    """Bilinear sampling of the depth undistortion: (4, H*W) flat source indices and weights.

    The weights of an undistorted pixel whose distorted position lies outside the frame are 0.
    """
    height, width = NYU_FRAME
    map_x, map_y = (m.astype(np.float64) for m in _undistortion_map("depth"))
    col0 = np.clip(np.floor(map_x).astype(np.intp), 0, width - 2)
    row0 = np.clip(np.floor(map_y).astype(np.intp), 0, height - 2)
    ax, ay = map_x - col0, map_y - row0
    top_left = row0 * width + col0
    indices = np.stack([top_left, top_left + 1, top_left + width, top_left + width + 1]).reshape(4, -1)
    weights = np.stack([(1 - ay) * (1 - ax), (1 - ay) * ax, ay * (1 - ax), ay * ax]).reshape(4, -1)
    inside = (map_x >= 0) & (map_x <= width - 1) & (map_y >= 0) & (map_y <= height - 1)
    weights[:, ~inside.ravel()] = 0.0
    return indices, weights


def undistort_raw_depth(raw: np.ndarray) -> np.ndarray:
    """Undistort 480x640 Kinect raw values with the toolbox's depth camera; float64 raw values.

    Each pixel interpolates bilinearly the raw values around its distorted position, like the
    toolbox; a pixel whose footprint touches a missing reading (a value that gives no positive
    depth, e.g. 2047) or lies outside the frame, or whose value falls below
    :data:`MIN_RAW_VALUE`, becomes 2047 (no reading), as the toolbox's noise mask does.
    """
    values = np.asarray(raw, dtype=np.float64)
    if values.shape != NYU_FRAME:
        raise ValueError(f"raw depth must be 480x640 (H x W), got {values.shape}")
    indices, weights = _depth_sampling()
    corners = values.ravel()[indices]
    weights = np.where(corners < DEPTH_PARAM_2, weights, 0.0)
    blend = (weights * corners).sum(axis=0)
    good = (weights.sum(axis=0) > 1.0 - 1e-9) & (blend >= MIN_RAW_VALUE)
    return np.where(good, blend, 2047.0).reshape(NYU_FRAME)


def raw_to_metres(raw: np.ndarray) -> np.ndarray:
    """Kinect raw values -> float32 metres: ``351.3 / (1092.5 - v)`` capped at 10 m, 0 where not positive."""
    with np.errstate(divide="ignore"):
        depth = DEPTH_PARAM_1 / (DEPTH_PARAM_2 - np.asarray(raw, dtype=np.float64))
    depth = np.minimum(depth, MAX_DEPTH_M)
    depth[~(depth > 0)] = 0.0
    return depth.astype(np.float32)


def _pgm_header(data: bytes, path: Path) -> tuple[int, int, int, int]:
    """(width, height, maxval, offset of the samples) of a binary PGM file."""
    if not data.startswith(b"P5"):
        raise DataError(f"{path}: not a binary PGM file (starts with {data[:2]!r}, expected b'P5'); "
                        "re-extract this scene from its NYU raw archive")
    fields: list[int] = []
    position = 2
    while len(fields) < 3:
        while position < len(data) and data[position:position + 1].isspace():
            position += 1
        if data[position:position + 1] == b"#":
            position = data.find(b"\n", position) + 1 or len(data)
            continue
        start = position
        while position < len(data) and data[position:position + 1].isdigit():
            position += 1
        if start == position:
            raise DataError(f"{path}: truncated or corrupt PGM header; re-extract this scene from its "
                            "NYU raw archive")
        fields.append(int(data[start:position]))
    return fields[0], fields[1], fields[2], position + 1  # one whitespace byte ends the header


def read_kinect_pgm(path: str | os.PathLike) -> np.ndarray:
    """Read a raw NYU depth frame ``d-*.pgm`` as (480, 640) uint16 Kinect raw values.

    The files are 16-bit PGMs whose samples are little-endian, against the PGM standard's
    big-endian (the toolbox reads them with ``imread`` and then ``swapbytes``).
    """
    path = require_file(path, "NYUv2 raw depth frame", "re-extract this scene from its NYU raw archive")
    data = path.read_bytes()
    width, height, maxval, offset = _pgm_header(data, path)
    if maxval < 256:
        raise DataError(f"{path}: 8-bit PGM (maxval {maxval}); expected the Kinect's 16-bit raw depth "
                        "of the NYU raw distribution")
    if (height, width) != NYU_FRAME:
        raise DataError(f"{path}: depth frame is {width}x{height}, expected 640x480 (W x H)")
    expected = width * height * 2
    if len(data) - offset < expected:
        raise DataError(f"{path}: truncated, {len(data) - offset} of {expected} bytes of depth samples; "
                        "re-extract this scene from its NYU raw archive (or pass skip_bad_frames=True)")
    return np.frombuffer(data, dtype="<u2", count=width * height, offset=offset).reshape(height, width)


def read_raw_pair(rgb_path: str | os.PathLike, depth_path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """One raw pair -> (undistorted colour (480, 640, 3) uint8, depth (480, 640) float32 metres).

    The depth is the toolbox's ``project_depth_map``: raw values undistorted
    (:func:`undistort_raw_depth`), turned into metres (:func:`raw_to_metres`) and registered onto
    the colour camera with :func:`~dmzoo.data.registration.register_depth` (nearest surface wins;
    depth along the colour camera's axis), capped at 10 m; 0 = no reading.
    """
    rgb = read_rgb(rgb_path)
    if rgb.shape[:2] != NYU_FRAME:
        raise DataError(f"{rgb_path}: colour frame is {rgb.shape[1]}x{rgb.shape[0]}, expected 640x480 (W x H)")
    depth = raw_to_metres(undistort_raw_depth(read_kinect_pgm(depth_path)))
    depth = register_depth(depth, K_DEPTH_PROJECTION, K_RGB_PROJECTION, T_RGB_FROM_DEPTH, NYU_FRAME)
    return undistort_rgb(rgb), np.minimum(depth, np.float32(MAX_DEPTH_M))


@dataclass(frozen=True)
class RawFrame:
    """One synchronised pair: ``name`` = ``<scene>/<depth file stem>``, ``time_diff`` in seconds."""

    name: str
    rgb: Path
    depth: Path
    time_diff: float


def match_nearest(depth_times: Sequence[float], rgb_times: Sequence[float]) -> list[tuple[int, float]]:
    """For each depth time, (index of the nearest colour time, |difference| in seconds).

    The toolbox's ``get_synched_frames``: both lists sorted by time, one colour pointer that moves
    forward while the next colour frame is at least as near (a tie goes to the later frame).
    """
    matches = []
    current = 0
    for time in depth_times:
        diff = abs(time - rgb_times[current])
        while current + 1 < len(rgb_times) and abs(time - rgb_times[current + 1]) <= diff:
            current += 1
            diff = abs(time - rgb_times[current])
        matches.append((current, diff))
    return matches


def synchronised_frames(scene_dir: str | os.PathLike,
                        max_time_diff: float = MAX_TIME_DIFF_S) -> tuple[list[RawFrame], list[Problem]]:
    """The pairs of one scene folder closer than ``max_time_diff`` seconds, from file names only."""
    scene_dir = Path(scene_dir)
    found: dict[str, list[tuple[float, str]]] = {"d": [], "r": []}
    problems = []
    with os.scandir(scene_dir) as entries:
        for entry in entries:
            match = _FRAME_FILE.match(entry.name)
            if match is not None:
                found[match.group("kind")].append((float(match.group("time")), entry.name))
            elif entry.name[:2] in ("d-", "r-") and entry.name.endswith((".pgm", ".ppm")):
                problems.append(Problem(os.fspath(scene_dir / entry.name), "file name is not "
                                        "<d|r>-<timestamp>-<n>.<pgm|ppm>; rename or remove it"))
    depth, rgb = sorted(found["d"]), sorted(found["r"])
    if depth and not rgb:
        problems.append(Problem(os.fspath(scene_dir), f"{len(depth)} depth frames but no colour frame r-*.ppm; "
                                                      "re-extract this scene from its NYU raw archive"))
        return [], problems
    frames = [RawFrame(f"{scene_dir.name}/{Path(depth_name).stem}", scene_dir / rgb[index][1],
                       scene_dir / depth_name, diff)
              for (_, depth_name), (index, diff) in zip(depth, match_nearest([t for t, _ in depth],
                                                                            [t for t, _ in rgb]))
              if diff < max_time_diff]
    return frames, problems


def scene_of(folder: str) -> str:
    """The scene a raw folder records: ``bookstore_0001d`` (one part of a split dump) -> ``bookstore_0001``."""
    match = _SCENE_PART.match(folder)
    return match.group("scene") if match else folder


def read_labeled_scenes(path: str | os.PathLike) -> list[str]:
    """The ``scenes`` cell of ``nyu_depth_v2_labeled.mat``: the scene name of every labeled frame."""
    path = require_file(path, "NYUv2 labeled dataset", "pass labelled_root, the folder of nyu_depth_v2_labeled.mat")
    fix = "re-download nyu_depth_v2_labeled.mat or pass exclude_test_scenes=False"
    try:
        with h5py.File(path, "r") as handle:
            if "scenes" not in handle:
                raise DataError(f"{path}: variable 'scenes' is missing; use the official nyu_depth_v2_labeled.mat "
                                "or pass exclude_test_scenes=False")
            references = read_dataset(path, handle["scenes"], "scenes", MAX_SCENE_CELL_BYTES, fix, references=True)
            names = []
            for number, reference in enumerate(references.ravel(), 1):
                name = read_dataset(path, handle[reference], f"scenes entry {number}", MAX_SCENE_NAME_BYTES, fix)
                names.append("".join(map(chr, name.ravel())))
            return names
    except OSError as error:
        raise DataError(f"{path}: not a readable MATLAB v7.3 (HDF5) file ({error}); "
                        "re-download nyu_depth_v2_labeled.mat") from error


def split_validation(frames: Sequence[RawFrame], fraction: float, seed: int) -> tuple[list[RawFrame], list[RawFrame]]:
    """(train, val): ``int(fraction * N)`` frames held out after a ``random.Random(seed)`` shuffle.

    The authors' rule (5 %, seed 0) over the frames sorted by name; both lists keep that order.
    """
    names = sorted(frame.name for frame in frames)
    random.Random(seed).shuffle(names)
    held = set(names[:int(fraction * len(names))])
    return [f for f in frames if f.name not in held], [f for f in frames if f.name in held]


CACHE_VERSION = 1
"""Part of every :class:`FrameCache` key: bump it when :func:`read_raw_pair` or the crop and
resize change what they return, so that no cache serves frames made the old way."""


def _file_identity(path: Path) -> tuple[str, int, int]:
    """(absolute path, size in bytes, modification time in ns): a changed or replaced file gets a new key."""
    stat = path.stat()
    return os.path.abspath(path), stat.st_size, stat.st_mtime_ns


class FrameCache:
    """Processed raw frames on disk: one uncompressed ``.npz`` per frame, shared by every process.

    A frame's key is :data:`CACHE_VERSION`, the processing settings (crop, working size, depth
    interpolation) and the path, size and modification time of its two source files (no pixel is
    read to look a frame up). Files are named by a digest of the key under 256 sub-folders and
    hold the key, which a lookup compares, so a stale or foreign file is recomputed, never
    served. Writes are atomic (:func:`dmzoo.atomic.write_atomically`, a unique temporary per
    writer): DataLoader workers and DDP ranks that process one frame at once each write the same
    content, and a reader sees a complete file or none. An unreadable or damaged file counts as
    missing and is rewritten. A cached frame equals the uncached one bit for bit.
    """

    def __init__(self, directory: str | os.PathLike, image_size: tuple[int, int],
                 interpolation: DepthInterpolation) -> None:
        self.directory = Path(directory)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.settings = (CACHE_VERSION, PAPER_CROP, self.image_size, interpolation)

    def key(self, frame: RawFrame) -> bytes:
        return repr((self.settings, _file_identity(frame.rgb), _file_identity(frame.depth))).encode()

    def path(self, key: bytes) -> Path:
        digest = hashlib.blake2b(key, digest_size=16).hexdigest()
        return self.directory / digest[:2] / f"{digest}.npz"

    def load(self, frame: RawFrame) -> tuple[np.ndarray, np.ndarray] | None:
        """The cached (rgb, depth) of ``frame``, or None when it has no valid entry (or a source
        file is missing: reading it then names the file)."""
        try:
            key = self.key(frame)
            with np.load(self.path(key), allow_pickle=False) as stored:
                if stored["key"].tobytes() != key:
                    return None
                rgb, depth = stored["rgb"], stored["depth"]
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
            return None
        if (rgb.shape, rgb.dtype, depth.shape, depth.dtype) != ((*self.image_size, 3), np.uint8,
                                                                self.image_size, np.float32):
            return None
        return rgb, depth

    def save(self, frame: RawFrame, rgb: np.ndarray, depth: np.ndarray) -> None:
        key = self.key(frame)
        path = self.path(key)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_atomically(path, lambda handle: np.savez(handle, key=np.frombuffer(key, np.uint8),
                                                           rgb=rgb, depth=depth))
        except OSError as error:
            raise OSError(f"{path}: cannot write the NYUv2 raw frame cache ({error}); free space in "
                          f"cache_dir {self.directory}, make it writable, or pass cache_dir=None") from error


class NYUv2RawSource(FrameListSource):
    """Synchronised raw pairs, cropped and resized like the labeled semi-dense protocol; no ground truth.

    With ``cache`` each frame is processed once and read back from it afterwards.
    """

    has_gt = False

    def __init__(self, frames: Sequence[RawFrame], image_size: tuple[int, int],
                 interpolation: DepthInterpolation, cache: FrameCache | None = None) -> None:
        super().__init__(frames)
        self.image_size = image_size
        self.interpolation = interpolation
        self.cache = cache

    def load(self, index: int) -> RawSample:
        frame = self.frames[index]
        cached = self.cache.load(frame) if self.cache is not None else None
        if cached is not None:
            rgb, depth = cached
        else:
            rgb, depth = read_raw_pair(frame.rgb, frame.depth)
            rgb, (depth,) = crop_and_resize(rgb, (depth,), PAPER_CROP, self.image_size, self.interpolation)
            if self.cache is not None:
                self.cache.save(frame, rgb, depth)
        return RawSample(name=frame.name, rgb=rgb, sensor=depth, gt=None, key=os.fspath(frame.rgb))


@register_datamodule("nyuv2_raw")
class NYUv2RawDataModule(DepthDataModule):
    """NYU Depth v2 raw video frames for training, the labeled test frames for testing (Table 3).

    ``train``: the synchronised raw pairs, input = emulated sensor from the raw depth, target =
    the raw depth. ``val``: ``val_fraction`` of them held out (same mode, seeded corruptions).
    ``test``: the labeled test frames of ``labelled_root``, ``eval_input_mode`` (default: real
    ``rawDepths`` in, ``depths`` as ground truth).

    Args:
        root: the folder of the extracted raw scene folders (``bedroom_0001/`` ...).
        labelled_root: the folder holding ``nyu_depth_v2_labeled.mat`` and ``splits.mat``;
            without it there is no test split.
        max_time_diff: seconds between a depth frame and its nearest colour frame beyond which
            the pair is dropped (authors: 0.01).
        val_fraction, split_seed: the held-out share and its shuffle seed (authors: 0.05, 0).
        exclude_test_scenes: leave out of train/val the raw folders of the scenes of the labeled
            test frames (``scenes`` of the labeled file; parts ``<scene>a``, ``<scene>b`` count
            as the scene). None: when ``labelled_root`` is given; True requires it.
        image_size: working (H, W) after the 45/15/45/40 px crop (paper: 256x320).
        depth_interpolation: resize of depth maps (default bilinear between valid readings).
        input_mode: training/validation mode; the raw frames have no ground truth, so only
            ``"emulate_from_sensor"``.
        eval_input_mode: mode of the test split (default ``"sensor"``: the real rawDepths in; the
            sparse run takes ``"emulate_from_sensor_with_gt"`` with the uniform emulator: 500
            points of rawDepths in).
        augment: training augmentation; off by default, as in the paper.
        emulator, emulator_kwargs: the sensor emulator (default Felzenszwalb, as the paper).
        cache_dir: a folder for the processed train and val frames (:class:`FrameCache`, about
            0.57 MB per 256x320 frame); None processes every frame on every visit. One folder
            serves every worker, rank and run, and several settings side by side.
            ``dmzoo verify-data nyuv2_raw ROOT -o cache_dir=DIR`` fills it ahead of training.
        **kwargs: shared options of :class:`~dmzoo.data.datamodule.DepthDataModule`.
    """

    dataset_name = "NYUv2 raw"
    metric_kind = "indoor"

    def __init__(self, root: str | os.PathLike, *, labelled_root: str | os.PathLike | None = None,
                 max_time_diff: float = MAX_TIME_DIFF_S, val_fraction: float = 0.05, split_seed: int = 0,
                 exclude_test_scenes: bool | None = None, image_size: Sequence[int] = PAPER_SIZE,
                 depth_interpolation: DepthInterpolation = "bilinear", input_mode: str = "emulate_from_sensor",
                 eval_input_mode: str = "sensor", emulator: Any = "felzenszwalb",
                 emulator_kwargs: dict[str, Any] | None = None,
                 augment: bool | AugmentationConfig | Mapping[str, Any] = False,
                 cache_dir: str | os.PathLike | None = None, **kwargs: Any) -> None:
        super().__init__(root, input_mode=input_mode, eval_input_mode=eval_input_mode, emulator=emulator,
                         emulator_kwargs=emulator_kwargs, augment=augment, **kwargs)
        if self.input_mode != "emulate_from_sensor":
            raise ValueError(f"the NYUv2 raw frames have no ground truth, so input_mode must be "
                             f"'emulate_from_sensor' (the raw depth is the target), got {input_mode!r}")
        if not max_time_diff > 0:
            raise ValueError(f"max_time_diff must be positive seconds, got {max_time_diff}")
        if not 0 <= val_fraction < 1:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        if split_seed < 0:
            raise ValueError(f"split_seed must be a non-negative integer, got {split_seed}")
        size = tuple(int(v) for v in image_size)
        if len(size) != 2 or min(size) < 1:
            raise ValueError(f"image_size must be (height, width) with positive ints, got {image_size!r}")
        if depth_interpolation not in ("nearest", "bilinear"):
            raise ValueError(f"depth_interpolation must be 'nearest' or 'bilinear', got {depth_interpolation!r}")
        if exclude_test_scenes and labelled_root is None:
            raise ValueError("exclude_test_scenes=True needs labelled_root (the folder of nyu_depth_v2_labeled.mat "
                             "and splits.mat), whose 'scenes' name the test scenes")
        self.labelled_root = None if labelled_root is None else require_dir(
            labelled_root, "NYUv2 labelled_root", "pass the folder holding nyu_depth_v2_labeled.mat and splits.mat")
        self.max_time_diff = float(max_time_diff)
        self.val_fraction = float(val_fraction)
        self.split_seed = int(split_seed)
        self.exclude_test_scenes = labelled_root is not None if exclude_test_scenes is None else exclude_test_scenes
        self.image_size: tuple[int, int] = size  # type: ignore[assignment]
        self.depth_interpolation = depth_interpolation
        self.cache = None if cache_dir is None else FrameCache(cache_dir, size, depth_interpolation)
        self._index: tuple[list[RawFrame], list[Problem]] | None = None

    @property
    def splits(self) -> tuple[str, ...]:
        return ("train", "val", "test") if self.labelled_root is not None else ("train", "val")

    def mode_for(self, split: str) -> str:
        """Train and val use ``input_mode`` (raw frames, no ground truth); test ``eval_input_mode``."""
        return self.eval_input_mode if split == "test" else self.input_mode

    def _labelled_files(self) -> tuple[Path, Path]:
        assert self.labelled_root is not None
        return self.labelled_root / "nyu_depth_v2_labeled.mat", self.labelled_root / "splits.mat"

    def test_scenes(self) -> set[str]:
        """The scenes of the labeled test frames (``scenes`` at ``splits.mat``'s ``testNdxs``)."""
        labeled, splits = self._labelled_files()
        scenes = read_labeled_scenes(labeled)
        indices = read_splits(splits)["test"]
        if indices.size and indices.max() >= len(scenes):
            raise DataError(f"{splits}: testNdxs reaches frame {indices.max() + 1}, but {labeled} names the "
                            f"scenes of {len(scenes)} frames")
        return {scene_of(scenes[i]) for i in indices}

    def index(self) -> tuple[list[RawFrame], list[Problem]]:
        """All synchronised pairs of the training scenes and the problems found (file names only)."""
        if self._index is None:
            excluded = self.test_scenes() if self.exclude_test_scenes else set()
            with os.scandir(self.root) as entries:
                folders = sorted(entry.name for entry in entries if entry.is_dir())
            frames: list[RawFrame] = []
            problems: list[Problem] = []
            seen_frames = False
            for folder in folders:
                scene_frames, scene_problems = synchronised_frames(self.root / folder, self.max_time_diff)
                problems.extend(scene_problems)
                seen_frames = seen_frames or bool(scene_frames or scene_problems)
                if scene_of(folder) not in excluded:
                    frames.extend(scene_frames)
            if not seen_frames:
                raise DataError(f"{self.root}: no scene folder with d-*.pgm and r-*.ppm frames; pass the folder "
                                "holding the extracted NYU Depth v2 raw scene folders (bedroom_0001/, ...)")
            self._index = (frames, problems)
        return self._index

    def discover(self, split: Split) -> Discovery:
        if split == "test":
            if self.labelled_root is None:
                raise DataError(f"{self.root}: the NYUv2 raw frames are for training; the test split is the "
                                "654 labeled test frames: pass labelled_root, the folder holding "
                                "nyu_depth_v2_labeled.mat and splits.mat")
            labeled, splits = self._labelled_files()
            require_file(labeled, "NYUv2 labeled dataset", "put nyu_depth_v2_labeled.mat into labelled_root")
            return discover_labeled(labeled, splits, "test", PAPER_CROP, self.image_size, self.depth_interpolation)
        if split not in ("train", "val"):
            raise DataError(f"{type(self).__name__} serves the splits train, val and test, not {split!r}")
        frames, problems = self.index()
        train, val = split_validation(frames, self.val_fraction, self.split_seed)
        return Discovery(NYUv2RawSource(train if split == "train" else val, self.image_size,
                                        self.depth_interpolation, self.cache), list(problems))
