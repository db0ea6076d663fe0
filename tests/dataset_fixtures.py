"""Writers of tiny dataset fixtures in the exact on-disk layouts and file formats of the real data.

Formats: 16-bit PNG depth, JPEG / PNG colour, MATLAB v7.3 ``.mat`` (HDF5 with the 512-byte MATLAB
userblock header and MATLAB's reversed axis order), MATLAB v5 ``splits.mat``, Ma & Karaman ``.h5``.
Every writer returns the paths it wrote and the stored values the tests check against.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from PIL import Image
from scipy.io import savemat

# --------------------------------------------------------------------------------------------
# Primitive writers
# --------------------------------------------------------------------------------------------


def write_png16(path: Path, values: np.ndarray) -> Path:
    """Write a uint16 single-channel PNG."""
    values = np.asarray(values)
    assert values.dtype == np.uint16 and values.ndim == 2
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(values).save(path)
    return path


def write_jpeg(path: Path, rgb: np.ndarray, quality: int = 95, comment: bytes | None = None) -> Path:
    """Write an 8-bit RGB JPEG; ``comment`` adds a COM segment (inflates the file, not the pixels)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = {"comment": comment} if comment else {}
    Image.fromarray(np.asarray(rgb, np.uint8)).save(path, quality=quality, **extra)
    return path


def write_png_rgb(path: Path, rgb: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.asarray(rgb, np.uint8)).save(path)
    return path


def smooth_rgb(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A smooth colour image (JPEG-friendly): gradients plus a seed-dependent offset."""
    rows, cols = np.mgrid[0:height, 0:width]
    offset = (seed * 37) % 100
    rgb = np.stack([(cols * 200 // max(width - 1, 1)) + offset // 2,
                    (rows * 200 // max(height - 1, 1)) + offset // 3,
                    np.full_like(rows, 60 + offset)], axis=-1)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def depth_units(height: int, width: int, low: int, high: int, seed: int = 0, hole_every: int = 7,
                smooth: bool = False) -> np.ndarray:
    """uint16 depth in stored units between ``low`` and ``high`` with a lattice of holes (0).

    ``smooth=False``: independent random values (worst case for PNG compression);
    ``smooth=True``: smooth surfaces with +-4 units of noise, closer to real depth maps.
    """
    rng = np.random.default_rng(seed)
    if smooth:
        rows, cols = np.mgrid[0:height, 0:width]
        wave = 0.5 + 0.5 * np.sin(rows / 23.0 + seed) * np.cos(cols / 31.0)
        values = low + (high - 1 - low - 8) * wave + rng.integers(0, 9, size=(height, width))
        values = values.astype(np.uint16)
    else:
        values = rng.integers(low, high, size=(height, width)).astype(np.uint16)
    values[::hole_every, ::hole_every] = 0
    return values


def truncate_file(path: Path) -> Path:
    """Cut a file to half its bytes (a broken download)."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


# --------------------------------------------------------------------------------------------
# Matterport3D
# --------------------------------------------------------------------------------------------


@dataclass
class MatterportFixture:
    root: Path
    frames: dict[str, list[tuple[str, str, str, str]]]
    """split -> (house, uuid, camera, yaw) in list order."""
    files: dict[tuple[str, str, str, str], dict[str, Path]] = field(default_factory=dict)
    """frame -> {"rgb", "sensor", "gt"}."""


def write_matterport(root: Path, *, layout: str = "huang", size: tuple[int, int] = (256, 320),
                     write_val: bool = False, extra_train: int = 0, smooth: bool = False) -> MatterportFixture:
    """Two houses, 3 (+ ``extra_train``) train frames, 2 test frames (+1 val frame with ``write_val``).

    Stored values: sensor pixel (0, 0) = 4000 (1.0 m), gt pixel (0, 0) = 8000 (2.0 m); sensor
    (1, 1) = 0 (hole). Split lines use the published format (no ``resize_`` prefix).
    ``smooth`` writes smooth depth surfaces (see :func:`depth_units`).
    """
    houses = ("17DRP5sb8fy", "2t7WUuJeko7")
    uuids = [f"{i:04d}bbf3782c64d74aaf7dd39cd56{i:03d}" for i in range(6 + extra_train)]
    frames = {
        "train": [(houses[0], uuids[0], "1", "0"), (houses[0], uuids[1], "0", "3"), (houses[1], uuids[2], "2", "5")]
        + [(houses[i % 2], uuids[6 + i], str(i % 3), str(i % 6)) for i in range(extra_train)],
        "test": [(houses[1], uuids[3], "1", "2"), (houses[1], uuids[4], "1", "4")],
    }
    if write_val:
        frames["val"] = [(houses[0], uuids[5], "1", "1")]
    fixture = MatterportFixture(root, frames)
    prefix, gt_dir = ("resize_", "render_depth") if layout == "huang" else ("", "mesh_images")
    height, width = size
    seed = 0
    for split, listed in frames.items():
        for frame in listed:
            house, uuid, camera, yaw = frame
            seed += 2
            sensor = depth_units(height, width, 2000, 20000, seed, smooth=smooth)
            gt = depth_units(height, width, 2000, 20000, seed + 1, hole_every=50, smooth=smooth)
            sensor[0, 0], gt[0, 0], sensor[1, 1] = 4000, 8000, 0
            base = root / house
            files = {
                "rgb": write_jpeg(base / "undistorted_color_images" / f"{prefix}{uuid}_i{camera}_{yaw}.jpg",
                                  smooth_rgb(height, width, seed)),
                "sensor": write_png16(base / "undistorted_depth_images" / f"{prefix}{uuid}_d{camera}_{yaw}.png",
                                      sensor),
                "gt": write_png16(base / gt_dir / f"{prefix}{uuid}_d{camera}_{yaw}_mesh_depth.png", gt),
            }
            fixture.files[frame] = files
        lines = [f"{h}/undistorted_color_images/{u}_i{c}_{y}.jpg" for h, u, c, y in listed]
        (root / "splits").mkdir(parents=True, exist_ok=True)
        (root / "splits" / f"{split}.txt").write_text("\n".join(lines) + "\n")
    return fixture


# --------------------------------------------------------------------------------------------
# ScanNet
# --------------------------------------------------------------------------------------------


@dataclass
class ScanNetFixture:
    root: Path
    scenes: list[str]
    files: dict[tuple[str, int], dict[str, Path]] = field(default_factory=dict)


def write_scannet(root: Path, scenes: dict[str, int], *, color_size: tuple[int, int] = (968, 1296),
                  depth_size: tuple[int, int] = (480, 640), gt_size: tuple[int, int] | None = None,
                  with_gt: bool = True) -> ScanNetFixture:
    """SensReader exports: ``<scene>/color/<n>.jpg``, ``depth/<n>.png`` (mm), ``pose/<n>.txt``,
    ``intrinsic/``, and Zhang's ``mesh_images/<n:09d>_mesh_depth.png`` (/4000).

    Stored values per frame: depth pixel (0, 0) = 1000 mm (1.0 m), mesh pixel (0, 0) = 6000 (1.5 m).
    """
    fixture = ScanNetFixture(root, sorted(scenes))
    gt_size = gt_size or depth_size
    for scene, count in scenes.items():
        base = root / scene
        (base / "intrinsic").mkdir(parents=True, exist_ok=True)
        for name in ("intrinsic_color.txt", "intrinsic_depth.txt"):
            (base / "intrinsic" / name).write_text("577.6 0 319.5 0\n0 577.6 239.5 0\n0 0 1 0\n0 0 0 1\n")
        for number in range(count):
            seed = number + 100 * len(fixture.files)
            depth = depth_units(*depth_size, 500, 6000, seed)
            depth[0, 0] = 1000
            files = {"rgb": write_jpeg(base / "color" / f"{number}.jpg", smooth_rgb(*color_size, seed)),
                     "sensor": write_png16(base / "depth" / f"{number}.png", depth)}
            (base / "pose").mkdir(exist_ok=True)
            (base / "pose" / f"{number}.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
            if with_gt:
                gt = depth_units(*gt_size, 2000, 24000, seed + 1, hole_every=40)
                gt[0, 0] = 6000
                files["gt"] = write_png16(base / "mesh_images" / f"{number:09d}_mesh_depth.png", gt)
            fixture.files[(scene, number)] = files
    return fixture


# --------------------------------------------------------------------------------------------
# NYU Depth v2
# --------------------------------------------------------------------------------------------


def _matlab_header() -> bytes:
    """The 512-byte userblock MATLAB writes before the HDF5 data of a v7.3 MAT-file."""
    text = ("MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: "
            + time.strftime("%a %b %d %H:%M:%S %Y", time.gmtime(0)) + " HDF5 schema 1.00 .").encode("ascii")
    header = text.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02" + b"IM"
    return header.ljust(512, b"\x00")


def write_matlab_v73(path: Path, variables: dict[str, np.ndarray]) -> Path:
    """Write arrays as MATLAB v7.3 does: HDF5 datasets with axes reversed, a ``MATLAB_class``
    attribute each, and the 512-byte MATLAB header in the userblock."""
    classes = {np.dtype(np.uint8): "uint8", np.dtype(np.uint16): "uint16", np.dtype(np.float32): "single",
               np.dtype(np.float64): "double"}
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w", userblock_size=512) as handle:
        for name, array in variables.items():
            array = np.asarray(array)
            dataset = handle.create_dataset(name, data=np.ascontiguousarray(array.transpose()))
            dataset.attrs["MATLAB_class"] = np.bytes_(classes[array.dtype])
    with open(path, "r+b") as handle:
        handle.write(_matlab_header())
    return path


@dataclass
class NYUFixture:
    root: Path
    rgb: np.ndarray      # (N, 480, 640, 3) as MATLAB sees images (H x W x 3 x N, frame-first here)
    depths: np.ndarray   # (N, 480, 640) metres
    raw: np.ndarray      # (N, 480, 640) metres, 0 = no reading
    train: list[int]     # 1-based
    test: list[int]


def nyu_ramp_depths(count: int) -> tuple[np.ndarray, np.ndarray]:
    """``depths[n, r, c] = 1 + c / 1000 + n / 10`` (a column ramp) and ``rawDepths`` as a row
    ramp ``2 + r / 1000 + n / 10`` with a 10x10 hole at rows 200-209, cols 300-309."""
    rows, cols = np.mgrid[0:480, 0:640].astype(np.float32)
    depths = np.stack([1 + cols / 1000 + n / 10 for n in range(count)]).astype(np.float32)
    raw = np.stack([2 + rows / 1000 + n / 10 for n in range(count)]).astype(np.float32)
    raw[:, 200:210, 300:310] = 0
    return depths, raw


def write_nyuv2_labeled(root: Path, *, count: int = 4, train: tuple[int, ...] = (1, 3),
                        test: tuple[int, ...] = (2, 4)) -> NYUFixture:
    """``nyu_depth_v2_labeled.mat`` (v7.3) with ``images``, ``depths``, ``rawDepths``, ``labels``
    and a MATLAB v5 ``splits.mat`` with 1-based ``trainNdxs``/``testNdxs`` column vectors."""
    rgb = np.stack([smooth_rgb(480, 640, n) for n in range(count)])
    depths, raw = nyu_ramp_depths(count)
    # MATLAB arrays: images H x W x 3 x N, depths H x W x N.
    write_matlab_v73(root / "nyu_depth_v2_labeled.mat", {
        "images": rgb.transpose(1, 2, 3, 0),
        "depths": depths.transpose(1, 2, 0),
        "rawDepths": raw.transpose(1, 2, 0),
        "labels": np.zeros((480, 640, count), np.uint16),
    })
    savemat(root / "splits.mat", {"trainNdxs": np.array(train, np.float64)[:, None],
                                  "testNdxs": np.array(test, np.float64)[:, None]})
    return NYUFixture(root, rgb, depths, raw, list(train), list(test))


def sparse_block_depth(seed: int) -> np.ndarray:
    """480x640 metres, constant on 2x2 blocks: ``1 + (c // 2) / 1000 + (r // 2) / 100 + seed``."""
    rows, cols = np.mgrid[0:480, 0:640]
    return (1 + (cols // 2) / 1000 + (rows // 2) / 100 + seed).astype(np.float32)


def write_nyuv2_sparse(root: Path, *, train: dict[str, int] | None = None, val: int = 2) -> list[Path]:
    """Ma & Karaman layout: ``train/<scene>/<n:05d>.h5`` and ``val/official/<n:05d>.h5`` with
    ``rgb`` (3, 480, 640) uint8 and ``depth`` (480, 640) float32 metres."""
    train = train if train is not None else {"bedroom_0001": 2, "kitchen_0003": 1}
    written = []
    jobs = [(root / "train" / scene / f"{n + 1:05d}.h5", seed)
            for seed, (scene, count) in enumerate(train.items()) for n in range(count)]
    jobs += [(root / "val" / "official" / f"{n + 1:05d}.h5", 10 + n) for n in range(val)]
    for path, seed in jobs:
        path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(path, "w") as handle:
            handle.create_dataset("rgb", data=smooth_rgb(480, 640, seed).transpose(2, 0, 1))
            handle.create_dataset("depth", data=sparse_block_depth(seed))
        written.append(path)
    return written


# --------------------------------------------------------------------------------------------
# KITTI depth completion
# --------------------------------------------------------------------------------------------


@dataclass
class KittiFixture:
    root: Path
    raw_root: Path
    train: list[dict[str, Path]]
    val: list[dict[str, Path]]
    selection: list[dict[str, Path]]
    anonymous: list[dict[str, Path]]


def kitti_row_depth(height: int, width: int) -> np.ndarray:
    """uint16 ``256 + 16 * row`` (``1 + row / 16`` metres) on even columns, 0 on odd columns."""
    values = np.repeat((256 + 16 * np.arange(height)).astype(np.uint16)[:, None], width, axis=1)
    values[:, 1::2] = 0
    return values


def write_kitti(root: Path, raw_root: Path, *, frame_size: tuple[int, int] = (375, 1242),
                selection: int = 2, anonymous: int = 1,
                cameras: tuple[str, ...] = ("image_02", "image_03")) -> KittiFixture:
    """Depth-completion layout with one train and one val drive (2 frames per camera),
    KITTI raw colour, ``depth_selection/val_selection_cropped`` and the anonymous test set
    (352x1216). Sensor = :func:`kitti_row_depth`; ground truth = twice the sensor (0 kept)."""
    drives = {"train": "2011_09_26_drive_0001_sync", "val": "2011_09_26_drive_0002_sync"}
    out: dict[str, list[dict[str, Path]]] = {"train": [], "val": []}
    height, width = frame_size
    sensor = kitti_row_depth(height, width)
    for split, drive in drives.items():
        for camera in cameras:
            for number in (5, 6):
                name = f"{number:010d}.png"
                base = root / split / drive / "proj_depth"
                out[split].append({
                    "sensor": write_png16(base / "velodyne_raw" / camera / name, sensor),
                    "gt": write_png16(base / "groundtruth" / camera / name, sensor * 2),
                    "rgb": write_png_rgb(raw_root / drive[:10] / drive / camera / "data" / name,
                                         smooth_rgb(height, width, number)),
                })
    cropped = kitti_row_depth(352, 1216)
    sel_base = root / "depth_selection" / "val_selection_cropped"
    selected = []
    for number in range(selection):
        drive, frame = "2011_09_26_drive_0002_sync", f"{number + 5:010d}"
        selected.append({
            "rgb": write_png_rgb(sel_base / "image" / f"{drive}_image_{frame}_image_02.png", smooth_rgb(352, 1216)),
            "sensor": write_png16(sel_base / "velodyne_raw" / f"{drive}_velodyne_raw_{frame}_image_02.png", cropped),
            "gt": write_png16(sel_base / "groundtruth_depth" / f"{drive}_groundtruth_depth_{frame}_image_02.png",
                              cropped * 2),
        })
        (sel_base / "intrinsics").mkdir(exist_ok=True)
        (sel_base / "intrinsics" / f"{drive}_image_{frame}_image_02.txt").write_text(
            "721.5 0 596.5 0 721.5 149.9 0 0 1\n")
    anon_base = root / "depth_selection" / "test_depth_completion_anonymous"
    anonymous_files = []
    for number in range(anonymous):
        name = f"{number:010d}.png"
        anonymous_files.append({"rgb": write_png_rgb(anon_base / "image" / name, smooth_rgb(352, 1216)),
                                "sensor": write_png16(anon_base / "velodyne_raw" / name, cropped)})
    return KittiFixture(root, raw_root, out["train"], out["val"], selected, anonymous_files)


# --------------------------------------------------------------------------------------------
# RGB-D folder
# --------------------------------------------------------------------------------------------


def write_rgbd_folder(root: Path, count: int = 5, *, size: tuple[int, int] = (48, 64), with_gt: bool = False,
                      rgb_suffix: str = ".jpg") -> dict[str, dict[str, Path]]:
    """``rgb/<stem>.jpg``, ``depth/<stem>.png`` in millimetres (pixel (0, 0) = 1500 mm = 1.5 m),
    optional ``gt/<stem>.png`` (pixel (0, 0) = 2500 mm)."""
    files: dict[str, dict[str, Path]] = {}
    for number in range(count):
        stem = f"frame_{number:04d}"
        depth = depth_units(*size, 400, 5000, number)
        depth[0, 0] = 1500
        rgb = smooth_rgb(*size, number)
        entry = {"rgb": (write_jpeg if rgb_suffix == ".jpg" else write_png_rgb)(root / "rgb" / f"{stem}{rgb_suffix}", rgb),
                 "depth": write_png16(root / "depth" / f"{stem}.png", depth)}
        if with_gt:
            gt = depth_units(*size, 400, 5000, number + 50, hole_every=1000)
            gt[0, 0] = 2500
            entry["gt"] = write_png16(root / "gt" / f"{stem}.png", gt)
        files[stem] = entry
    return files
