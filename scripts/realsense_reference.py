"""Make ``tests/data/recordings/realsense_d435_reference.npz`` with the RealSense SDK (pyrealsense2).

Usage: ``python scripts/realsense_reference.py [output]`` (``pip install 'dmzoo[realsense]'``;
pyrealsense2 plays a ``.bag`` without a camera). It plays the real D435 recording
(``tests/data/recordings/realsense_d435_640x480.bag``) and stores, for the one frameset the SDK
gives (depth and colour frame numbers):

* ``real_aligned``: ``rs.align(rs.stream.color)``'s depth (uint16 depth units, colour grid);
* ``real_depth_sha256`` / ``real_color_sha256``: the SDK's depth and colour bytes;
* ``real_<stream>_intrinsics`` (width, height, fx, fy, ppx, ppy), ``real_<stream>_model``,
  ``real_<stream>_coeffs``; ``real_rotation`` / ``real_translation``: ``get_extrinsics_to``
  depth -> colour (rotation column-major, as the SDK gives it); ``real_depth_scale``.

Then it writes each crafted recording of ``fixtures.recordings.REFERENCE_CASES`` (each colour
distortion model, a distorted depth camera, a depth grid finer than the colour grid, a depth tf
that is not the identity) and stores ``<case>_aligned``, ``<case>_rotation`` and
``<case>_translation``; and ``yuyv_rgb``, ``rs.yuy_decoder``'s RGB of
``fixtures.recordings.yuyv_test_image((48, 64))``. The tests compare dmzoo's reader with these
without the SDK.
"""
from __future__ import annotations

import hashlib
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT / "tests")]

from fixtures.recordings import (  # noqa: E402
    REFERENCE_CASES,
    write_realsense_bag,
    write_reference_case,
    yuyv_test_image,
)

RECORDING = ROOT / "tests" / "data" / "recordings" / "realsense_d435_640x480.bag"
OUTPUT = ROOT / "tests" / "data" / "recordings" / "realsense_d435_reference.npz"


def play(path: Path) -> list[dict[str, object]]:
    """Every frameset of ``path`` holding depth and colour: the SDK's frames, alignment and calibration."""
    import pyrealsense2 as rs

    config = rs.config()
    config.enable_device_from_file(str(path), repeat_playback=False)
    pipeline = rs.pipeline()
    profile = pipeline.start(config)
    device = profile.get_device()
    playback = device.as_playback()
    playback.set_real_time(False)
    streams = {stream.stream_type(): stream.as_video_stream_profile() for stream in profile.get_streams()}
    depth_profile, color_profile = streams[rs.stream.depth], streams[rs.stream.color]
    extrinsics = depth_profile.get_extrinsics_to(color_profile)
    align = rs.align(rs.stream.color)
    found = []
    try:
        while True:
            ok, frames = pipeline.try_wait_for_frames(200)
            if not ok:
                if playback.current_status() == rs.playback_status.stopped:
                    break
                continue
            depth, color = frames.get_depth_frame(), frames.get_color_frame()
            if not (depth and color):
                continue
            found.append({
                "depth": np.asanyarray(depth.get_data()).copy(), "color": np.asanyarray(color.get_data()).copy(),
                "depth_number": depth.get_frame_number(), "color_number": color.get_frame_number(),
                "aligned": np.asanyarray(align.process(frames).get_depth_frame().get_data()).copy(),
                "depth_intrinsics": depth_profile.get_intrinsics(), "color_intrinsics": color_profile.get_intrinsics(),
                "rotation": np.array(extrinsics.rotation, np.float32),
                "translation": np.array(extrinsics.translation, np.float32),
                "depth_scale": device.first_depth_sensor().get_depth_scale()})
    finally:
        pipeline.stop()
    return found


def intrinsics(prefix: str, value) -> dict[str, np.ndarray]:
    return {f"{prefix}_intrinsics": np.array([value.width, value.height, value.fx, value.fy, value.ppx, value.ppy],
                                             np.float64),
            f"{prefix}_model": np.array(str(value.model).split(".")[1]),
            f"{prefix}_coeffs": np.array(value.coeffs, np.float32)}


def yuyv_decoded(folder: Path) -> np.ndarray:
    """``rs.yuy_decoder``'s RGB of the YUYV test image, played from a crafted recording."""
    import pyrealsense2 as rs

    path = write_realsense_bag(folder / "yuyv.bag", [np.zeros((48, 64), np.uint16)], [yuyv_test_image((48, 64))],
                               color_encoding="yuyv")
    config = rs.config()
    config.enable_device_from_file(str(path), repeat_playback=False)
    pipeline = rs.pipeline()
    pipeline.start(config).get_device().as_playback().set_real_time(False)
    decoder = rs.yuy_decoder()
    try:
        ok, frames = pipeline.try_wait_for_frames(2000)
        assert ok and frames.get_color_frame(), "the SDK gave no colour frame of the YUYV recording"
        return np.asanyarray(decoder.process(frames.get_color_frame()).get_data()).copy()
    finally:
        pipeline.stop()


def main(argv: list[str]) -> int:
    output = Path(argv[0]) if argv else OUTPUT
    real = play(RECORDING)
    if len(real) != 1:
        raise SystemExit(f"{RECORDING}: expected the SDK to give one frameset with depth and colour, got {len(real)}")
    frame = real[0]
    arrays: dict[str, np.ndarray] = {
        "real_aligned": frame["aligned"], "real_depth_number": np.array(frame["depth_number"]),
        "real_color_number": np.array(frame["color_number"]),
        "real_depth_sha256": np.array(hashlib.sha256(frame["depth"].tobytes()).hexdigest()),
        "real_color_sha256": np.array(hashlib.sha256(frame["color"].tobytes()).hexdigest()),
        "real_rotation": frame["rotation"], "real_translation": frame["translation"],
        "real_depth_scale": np.array(frame["depth_scale"], np.float32),
        **intrinsics("real_depth", frame["depth_intrinsics"]), **intrinsics("real_color", frame["color_intrinsics"])}
    with tempfile.TemporaryDirectory() as scratch:
        for name in REFERENCE_CASES:
            (case,) = play(write_reference_case(name, Path(scratch) / f"{name}.bag"))
            arrays.update({f"{name}_aligned": case["aligned"], f"{name}_rotation": case["rotation"],
                           f"{name}_translation": case["translation"]})
        arrays["yuyv_rgb"] = yuyv_decoded(Path(scratch))
    import pyrealsense2 as rs

    arrays["sdk_version"] = np.array(rs.__version__)
    np.savez_compressed(output, **arrays)
    print(f"wrote {output} ({output.stat().st_size} bytes) with pyrealsense2 {rs.__version__}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
