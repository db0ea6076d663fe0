"""Writers of capture folders in each recorder's real on-disk format (see dmzoo.data.layouts).

Every writer makes ``frames`` frames whose depth map holds ``probe_metres(i)`` at ``PROBE`` (on
the depth grid; the rest is a smooth ramp with a hole lattice) and whose colour is one flat
grey level ``grey(i)``, so a test can tell which colour was paired with which depth. The sizes
default to tiny; the benchmark passes the real ones and ``textured=True``.
"""
from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

PROBE = (5, 7)
"""(row, col) of the probe pixel on the depth grid."""
TUM_BASE_STAMP = 1305031102.175304


def probe_metres(index: int) -> float:
    return 1.0 + 0.25 * index


def grey(index: int) -> int:
    return 40 + 30 * index


@dataclass
class Capture:
    """A written capture: its root, layout name, frame names in order and the 3x3 intrinsics of
    the depth grid (None when the layout stores none)."""

    root: Path
    layout: str
    names: list[str]
    K_depth: np.ndarray | None


def depth_metres(index: int, size: tuple[int, int]) -> np.ndarray:
    """A ramp between 0.8 and 3 m with a hole every 9th pixel and the probe value at PROBE."""
    rows, cols = np.mgrid[0:size[0], 0:size[1]]
    depth = 0.8 + 2.2 * (rows + cols) / (size[0] + size[1])
    depth[(rows * size[1] + cols) % 9 == 4] = 0.0
    depth[PROBE] = probe_metres(index)
    return depth


def write_png(path: Path, values: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(values).save(path)


def flat_rgb(index: int, size: tuple[int, int], textured: bool = False) -> np.ndarray:
    """Grey level ``grey(index)``; ``textured`` adds diagonal stripes of +-10 (median kept) so that
    image and video decoding cost what a real picture costs."""
    rgb = np.full((*size, 3), grey(index), np.int16)
    if textured:
        rows, cols = np.mgrid[0:size[0], 0:size[1]]
        rgb += (((rows * 7 + cols * 3 + index * 5) % 21) - 10)[..., None].astype(np.int16)
    return rgb.astype(np.uint8)


def pinhole(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------------------------------ tum
TUM_JITTER_S = (0.011, -0.007, 0.013, 0.004, -0.012, 0.009)


def write_tum(parent: Path, frames: int = 3, size: tuple[int, int] = (48, 64),
              name: str = "rgbd_dataset_freiburg2_desk", textured: bool = False) -> Capture:
    """A TUM sequence: rgb.txt/depth.txt with the benchmark's comment header, depth x5000.

    Depth stamps are the colour stamps plus a jitter under 0.02 s; depth.txt also lists one
    extra depth stamp 0.5 s after the last colour frame, which has no colour partner.
    """
    root = parent / name
    rgb_lines = ["# color images", f"# file: '{name}.bag'", "# timestamp filename"]
    depth_lines = ["# depth maps", f"# file: '{name}.bag'", "# timestamp filename"]
    names = []
    for i in range(frames):
        rgb_stamp = f"{TUM_BASE_STAMP + i / 30:.6f}"
        depth_stamp = f"{TUM_BASE_STAMP + i / 30 + TUM_JITTER_S[i % len(TUM_JITTER_S)]:.6f}"
        write_png(root / "rgb" / f"{rgb_stamp}.png", flat_rgb(i, size, textured))
        write_png(root / "depth" / f"{depth_stamp}.png",
                  np.rint(depth_metres(i, size) * 5000).astype(np.uint16))
        rgb_lines.append(f"{rgb_stamp} rgb/{rgb_stamp}.png")
        depth_lines.append(f"{depth_stamp} depth/{depth_stamp}.png")
        names.append(rgb_stamp)
    extra = f"{TUM_BASE_STAMP + (frames - 1) / 30 + 0.5:.6f}"
    write_png(root / "depth" / f"{extra}.png", np.zeros(size, np.uint16))
    depth_lines.append(f"{extra} depth/{extra}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    return Capture(root, "tum", names, pinhole(520.9, 521.0, 325.1, 249.7))


# -------------------------------------------------------------------------------------- redwood
def write_redwood(root: Path, frames: int = 3, size: tuple[int, int] = (48, 64), textured: bool = False) -> Capture:
    """color/000000.jpg, depth/000000.png (mm) and Open3D's camera_intrinsic.json."""
    for i in range(frames):
        write_png(root / "color" / f"{i:06d}.jpg", flat_rgb(i, size, textured))
        write_png(root / "depth" / f"{i:06d}.png", np.rint(depth_metres(i, size) * 1000).astype(np.uint16))
    fx, fy, cx, cy = 57.5, 58.0, 31.5, 23.5
    (root / "camera_intrinsic.json").write_text(json.dumps(
        {"width": size[1], "height": size[0], "intrinsic_matrix": [fx, 0, 0, 0, fy, 0, cx, cy, 1]}, indent=4))
    return Capture(root, "redwood", [f"{i:06d}" for i in range(frames)], pinhole(fx, fy, cx, cy))


# ---------------------------------------------------------------------------------------- stray
def write_video(path: Path, images: list[np.ndarray], fps: int = 60, gop: int = 2) -> None:
    """An HEVC mp4 with PyAV, as Stray Scanner records (a keyframe every ``gop`` frames, so
    reading must seek)."""
    import av

    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx265", rate=fps)
        stream.height, stream.width = images[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "10", "preset": "ultrafast",
                          "x265-params": f"keyint={gop}:min-keyint={gop}:bframes=0:log-level=error"}
        for image in images:
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def confidence_levels(size: tuple[int, int]) -> np.ndarray:
    """2 (high) everywhere except a column band of 0 (low) and one of 1 (medium)."""
    levels = np.full(size, 2, np.uint8)
    levels[:, -3] = 0
    levels[:, -2] = 1
    return levels


STRAY_K_VIDEO = (144.0, 144.0, 79.5, 59.5)


def write_stray(root: Path, frames: int = 4, video_size: tuple[int, int] = (120, 160),
                depth_size: tuple[int, int] = (48, 64), textured: bool = False, gop: int = 2) -> Capture:
    """rgb.mp4 (a keyframe every ``gop`` frames), depth/000000.png (mm), confidence/000000.png,
    camera_matrix.csv, odometry.csv."""
    root.mkdir(parents=True, exist_ok=True)
    write_video(root / "rgb.mp4", [flat_rgb(i, video_size, textured) for i in range(frames)], gop=gop)
    odometry = ["timestamp, frame, x, y, z, qx, qy, qz, qw"]
    for i in range(frames):
        write_png(root / "depth" / f"{i:06d}.png", np.rint(depth_metres(i, depth_size) * 1000).astype(np.uint16))
        write_png(root / "confidence" / f"{i:06d}.png", confidence_levels(depth_size))
        odometry.append(f"{1000.5 + i / 60:.6f}, {i}, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0")
    fx, fy, cx, cy = STRAY_K_VIDEO
    (root / "camera_matrix.csv").write_text(f"{fx},0.0,{cx}\n0.0,{fy},{cy}\n0.0,0.0,1.0\n")
    (root / "odometry.csv").write_text("\n".join(odometry) + "\n")
    sx, sy = depth_size[1] / video_size[1], depth_size[0] / video_size[0]
    K_depth = pinhole(fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5)
    return Capture(root, "stray", [f"{i:06d}" for i in range(frames)], K_depth)


# ---------------------------------------------------------------------------------- arkitscenes
ARKIT_VIDEO_ID = "41069025"


def arkit_stamp(index: int) -> str:
    """ARKitScenes-style seconds with three decimals, 10 frames per second from 98.111."""
    return f"{98.111 + 0.1 * index:.3f}"


def write_arkitscenes(parent: Path, frames: int = 3, size: tuple[int, int] = (48, 64),
                      textured: bool = False) -> Capture:
    """``<id>/<id>_frames/`` with lowres_wide/, lowres_depth/, confidence/ and .pincam files."""
    root = parent / ARKIT_VIDEO_ID
    frames_dir = root / f"{ARKIT_VIDEO_ID}_frames"
    names = []
    fx, fy, cx, cy = 53.0, 53.0, 31.7, 23.9
    for i in range(frames):
        stem = f"{ARKIT_VIDEO_ID}_{arkit_stamp(i)}"
        write_png(frames_dir / "lowres_wide" / f"{stem}.png", flat_rgb(i, size, textured))
        write_png(frames_dir / "lowres_depth" / f"{stem}.png", np.rint(depth_metres(i, size) * 1000).astype(np.uint16))
        write_png(frames_dir / "confidence" / f"{stem}.png", confidence_levels(size))
        pincam = frames_dir / "lowres_wide_intrinsics" / f"{stem}.pincam"
        pincam.parent.mkdir(parents=True, exist_ok=True)
        pincam.write_text(f"{size[1]} {size[0]} {fx} {fy} {cx} {cy}\n")
        names.append(stem)
    return Capture(root, "arkitscenes", names, pinhole(fx, fy, cx, cy))


# ------------------------------------------------------------------------------- scannet .sens
def write_sens(root: Path, frames: int = 3, color_size: tuple[int, int] = (72, 96),
               depth_size: tuple[int, int] = (48, 64), scene: str = "scene0000_00",
               textured: bool = False) -> Capture:
    """``<scene>/<scene>.sens`` in SensReader version 4: JPEG colour, zlib uint16 mm depth."""
    import cv2

    K_color, K_depth = pinhole(87.0, 87.5, 47.5, 35.5), pinhole(58.0, 58.3, 31.6, 23.6)
    header = struct.pack("<I", 4) + struct.pack("<Q", 19) + b"StructureSensor0001"
    for matrix in (K_color, np.eye(3), K_depth, np.eye(3)):
        square = np.eye(4)
        square[:3, :3] = matrix
        header += struct.pack("<16f", *square.ravel())
    header += struct.pack("<ii", 2, 1)
    header += struct.pack("<4I", color_size[1], color_size[0], depth_size[1], depth_size[0])
    header += struct.pack("<f", 1000.0) + struct.pack("<Q", frames)
    body = b""
    for i in range(frames):
        ok, jpeg = cv2.imencode(".jpg", flat_rgb(i, color_size, textured)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        assert ok
        depth = np.rint(depth_metres(i, depth_size) * 1000).astype("<u2")
        packed = zlib.compress(depth.tobytes())
        body += struct.pack("<16f", *np.eye(4).ravel()) + struct.pack("<4Q", 1000 * i, 1000 * i + 3,
                                                                       len(jpeg), len(packed))
        body += jpeg.tobytes() + packed
    path = root / scene / f"{scene}.sens"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + body + struct.pack("<Q", 0))  # zero IMU frames follow the images
    return Capture(root, "scannet_sens", [f"{scene}/{i}" for i in range(frames)], K_depth)


WRITERS = {"tum": write_tum, "redwood": write_redwood, "stray": write_stray, "arkitscenes": write_arkitscenes,
           "scannet_sens": write_sens}
