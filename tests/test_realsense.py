"""The ``realsense`` layout: a RealSense SDK .bag read without the SDK, checked against the SDK's output.

The SDK's output (pyrealsense2 2.59.1, x86-64) is stored in tests/data/recordings/realsense_d435_reference.npz
by scripts/realsense_reference.py: the real D435 recording and crafted recordings (fixtures.recordings),
so these tests run without pyrealsense2; one test compares with pyrealsense2 live where it imports.
"""
from __future__ import annotations

import hashlib
import io
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from fixtures.captures import PROBE, flat_rgb, grey, probe_metres
from fixtures.recordings import (
    REFERENCE_CASES,
    Camera,
    probe_depth_units,
    ros1_image,
    write_realsense_bag,
    write_realsense_capture,
    write_reference_case,
    yuyv_test_image,
)
from dmzoo.data.io import DataError
from dmzoo.data.layouts import open_capture
from dmzoo.data.layouts.ros_images import image_array

RECORDINGS = Path(__file__).parent / "data" / "recordings"
REAL = RECORDINGS / "realsense_d435_640x480.bag"
REFERENCE = RECORDINGS / "realsense_d435_reference.npz"
MODEL_NAMES = {"none": "None", "brown_conrady": "Brown Conrady", "modified_brown_conrady": "Modified Brown Conrady",
               "inverse_brown_conrady": "Inverse Brown Conrady"}


@pytest.fixture(scope="module")
def reference():
    with np.load(REFERENCE) as stored:
        return {key: stored[key] for key in stored}


def sdk_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """The SDK's extrinsics (rotation column-major) as a 4x4 matrix."""
    transform = np.eye(4)
    transform[:3, :3] = np.asarray(rotation, np.float64).reshape(3, 3).T
    transform[:3, 3] = translation
    return transform


def test_the_real_d435_recording_reads_as_the_sdk_plays_and_aligns_it(reference):
    source = open_capture("realsense", REAL, max_time_difference=0.3)
    assert [source.name(i) for i in range(len(source))] == ["000000", "000001"] and source.problems == []
    assert [source.time(i) for i in range(len(source))] == pytest.approx([360.815089, 360.981765], abs=1e-9)
    entry = source.entries[1]  # depth frame 170 with colour frame 162: the frameset the SDK gives
    assert (entry.depth.seq, entry.color.seq) == (reference["real_depth_number"], reference["real_color_number"])
    native = source._read(entry)
    scale = float(reference["real_depth_scale"])
    raw = np.rint(native.depth / np.float32(scale)).astype(np.uint16)
    assert hashlib.sha256(raw.tobytes()).hexdigest() == str(reference["real_depth_sha256"])
    assert hashlib.sha256(native.rgb.tobytes()).hexdigest() == str(reference["real_color_sha256"])
    for camera, prefix in ((native.depth_camera, "real_depth"), (native.color_camera, "real_color")):
        assert [camera.width, camera.height, camera.fx, camera.fy, camera.ppx, camera.ppy] == \
            reference[f"{prefix}_intrinsics"].tolist()
        assert camera.model == MODEL_NAMES[str(reference[f"{prefix}_model"])]
        assert list(camera.coeffs) == reference[f"{prefix}_coeffs"].tolist()
    assert np.array_equal(native.T_rgb_from_depth,
                          sdk_transform(reference["real_rotation"], reference["real_translation"]))
    frame = source.read(1)  # default grid "rgb": rs.align(rs.stream.color)
    aligned = reference["real_aligned"].astype(np.float32) * np.float32(scale)
    assert frame.depth.shape == (480, 640) and frame.rgb.shape == (480, 640, 3)
    assert np.mean(np.abs(frame.depth - aligned) <= 0.001) >= 0.99
    assert np.array_equal(frame.depth, aligned)  # every pixel equal
    np.testing.assert_array_equal(frame.intrinsics, native.color_camera.K)


def test_pairing_defaults_to_half_a_frame_period_and_says_how_far_apart_the_frames_are():
    with pytest.raises(DataError) as raised:
        open_capture("realsense", REAL).entries  # recorded at 6 fps: 1/12 s, and the colour frame is 0.1 s off
    assert str(raised.value) == (f"{REAL}: no colour frame lies within 0.08333 s of a depth frame (the closest pair "
                                 "is 0.1016 s apart); raise max_time_difference if the clocks of the streams are "
                                 "that far apart")
    nearest_only = open_capture("realsense", REAL, max_time_difference=0.11)
    assert len(nearest_only) == 1 and nearest_only.entries[0].depth.seq == 169
    assert [str(problem) for problem in nearest_only.problems] == [
        f"{REAL}: depth frame 170 at 360.981765 s has no colour frame within 0.11 s (the nearest is 0.2682 s away); "
        "raise max_time_difference if the streams are that far apart"]


@pytest.mark.parametrize("case", sorted(REFERENCE_CASES))
def test_each_distortion_model_and_grid_ratio_aligns_as_the_sdk_does(tmp_path, reference, case):
    source = open_capture("realsense", write_reference_case(case, tmp_path / f"{case}.bag"))
    native = source._read(source.entries[0])
    assert np.array_equal(native.T_rgb_from_depth,
                          sdk_transform(reference[f"{case}_rotation"], reference[f"{case}_translation"]))
    expected = reference[f"{case}_aligned"].astype(np.float32) * np.float32(0.001)
    assert np.array_equal(source.read(0).depth, expected)


def test_alignment_in_blocks_fills_the_same_pixels(tmp_path, reference, monkeypatch):
    from dmzoo.data import realsense_align

    source = open_capture("realsense", write_reference_case("modified_brown_conrady", tmp_path / "m.bag"))
    monkeypatch.setattr(realsense_align, "_BLOCK", 7)  # hundreds of blocks of a few depth pixels each
    expected = reference["modified_brown_conrady_aligned"].astype(np.float32) * np.float32(0.001)
    assert np.array_equal(source.read(0).depth, expected)


def test_yuyv_colour_decodes_as_the_sdk_decoder_does(tmp_path, reference):
    pixels = yuyv_test_image((48, 64))
    path = write_realsense_bag(tmp_path / "yuyv.bag", [probe_depth_units(0, (48, 64))], [pixels],
                               color_encoding="yuyv")
    source = open_capture("realsense", path)
    rgb = source._read(source.entries[0]).rgb
    assert np.array_equal(rgb, reference["yuyv_rgb"])
    assert rgb[0, 0].tolist() == [0, 0, 0] and rgb[2, 0].tolist() == [254, 254, 254]  # Y 16 and 235, neutral chroma
    uyvy = pixels[..., ::-1]  # the same pixels in U Y0 V Y1 byte order
    assert np.array_equal(image_array("yuv422", 48, 64, 128, uyvy.tobytes(), 0, "x"), rgb)


@pytest.mark.parametrize("encoding", ["bgr8", "rgba8", "bgra8"])
def test_bgr_and_alpha_colour_encodings_give_rgb(tmp_path, encoding):
    rgb = np.random.default_rng(1).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    stored = rgb[..., ::-1] if encoding.startswith("bgr") else rgb
    if encoding.endswith("a8"):
        stored = np.concatenate([stored, np.full((48, 64, 1), 200, np.uint8)], axis=-1)
    path = write_realsense_bag(tmp_path / "c.bag", [probe_depth_units(0, (48, 64))], [stored], color_encoding=encoding)
    assert np.array_equal(open_capture("realsense", path).read(0).rgb, rgb)


@pytest.mark.parametrize(("version", "units", "compression"),
                         [(2, 0.001, "bz2"), (3, 0.0001, None), (4, 0.0001, "lz4")])
def test_depth_units_of_each_file_version_and_chunk_compression(tmp_path, version, units, compression):
    depth = probe_depth_units(0, (48, 64))
    path = write_realsense_bag(tmp_path / "v.bag", [depth], [flat_rgb(0, (48, 64))], file_version=version,
                               depth_units=units, compression=compression)
    frame = open_capture("realsense", path, grid="depth").read(0)
    assert np.array_equal(frame.depth, depth.astype(np.float32) * np.float32(units))


def test_a_frames_own_depth_units_win_over_the_option(tmp_path):
    depth = [probe_depth_units(i, (48, 64)) for i in range(3)]
    path = write_realsense_bag(tmp_path / "u.bag", depth, [flat_rgb(i, (48, 64)) for i in range(3)], file_version=4,
                               depth_units=0.001, frame_depth_units=[0.00025, 0.0005, 0.0])
    source = open_capture("realsense", path, grid="depth")
    assert [source.read(i).depth[PROBE] for i in range(3)] == [
        np.float32(depth[0][PROBE]) * np.float32(0.00025), np.float32(depth[1][PROBE]) * np.float32(0.0005),
        np.float32(depth[2][PROBE]) * np.float32(0.001)]  # a value of 0 falls back to the option, as the SDK does
    overridden = open_capture("realsense", path, grid="depth", depth_units=0.002)
    assert overridden.read(0).depth[PROBE] == np.float32(depth[0][PROBE]) * np.float32(0.002)


def test_each_depth_frame_pairs_with_the_nearest_colour_frame_within_the_tolerance(tmp_path):
    depth_stamps = [10.0, 10.1, 10.2, 10.3]
    color_stamps = [10.004, 10.1 - 0.012, 10.3 + 0.02, 10.45]
    path = write_realsense_bag(tmp_path / "p.bag", [probe_depth_units(i, (48, 64)) for i in range(4)],
                               [flat_rgb(i, (48, 64)) for i in range(4)], depth_stamps=depth_stamps,
                               color_stamps=color_stamps, fps=10)
    source = open_capture("realsense", path, max_time_difference=0.015)
    assert [(e.depth.seq, e.color.seq) for e in source.entries] == [(0, 0), (1, 1)]
    assert [str(problem) for problem in source.problems] == [
        f"{path}: depth frame 2 at 10.200000 s has no colour frame within 0.015 s (the nearest is 0.112 s away); "
        "raise max_time_difference if the streams are that far apart",
        f"{path}: depth frame 3 at 10.300000 s has no colour frame within 0.015 s (the nearest is 0.02 s away); "
        "raise max_time_difference if the streams are that far apart",
        f"{path}: colour frame 2 at 10.320000 s has no depth frame within 0.015 s",
        f"{path}: colour frame 3 at 10.450000 s has no depth frame within 0.015 s"]
    default = open_capture("realsense", path)  # 10 fps: half a frame period, 0.05 s
    assert [(e.depth.seq, e.color.seq) for e in default.entries] == [(0, 0), (1, 1), (3, 2)]
    frame = default.read(2)
    assert frame.depth.shape == (48, 64) and abs(int(np.median(frame.rgb)) - grey(2)) <= 1
    assert default.time(2) == pytest.approx(10.3, abs=1e-9)


def test_depth_grid_resamples_colour_where_each_depth_pixel_looks(tmp_path):
    camera = Camera(100.0, 100.0, 31.5, 23.5)
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[..., 0] = np.arange(64, dtype=np.uint8)[None, :] * 4
    rgb[..., 1] = np.arange(48, dtype=np.uint8)[:, None] * 4
    depth = np.full((48, 64), 2000, np.uint16)
    same = write_realsense_bag(tmp_path / "same.bag", [depth], [rgb], depth_camera=camera, color_camera=camera,
                               color_tf=((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    frame = open_capture("realsense", same, grid="depth").read(0)
    assert np.array_equal(frame.rgb, rgb) and np.array_equal(frame.intrinsics, camera_matrix(camera))
    # The colour camera 0.1 m to the left of the depth camera sees a wall at 2 m 5 pixels to the right.
    shifted = write_realsense_bag(tmp_path / "shifted.bag", [depth], [rgb], depth_camera=camera, color_camera=camera,
                                  color_tf=((0.1, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)))
    frame = open_capture("realsense", shifted, grid="depth").read(0)
    assert np.array_equal(frame.rgb[:, :59], rgb[:, 5:]) and not frame.rgb[:, 60:].any()
    assert np.array_equal(frame.depth, depth.astype(np.float32) * np.float32(0.001))


def camera_matrix(camera: Camera) -> np.ndarray:
    return np.array([[camera.fx, 0, camera.ppx], [0, camera.fy, camera.ppy], [0, 0, 1]])


def test_the_root_may_be_a_folder_holding_one_recording(tmp_path):
    capture = write_realsense_capture(tmp_path / "one" / "session.bag", frames=2)
    assert len(open_capture("realsense", capture.root.parent)) == 2
    write_realsense_capture(tmp_path / "one" / "other.bag", frames=1)
    with pytest.raises(DataError, match=r"one: holds 2 .bag files \(other.bag, session.bag\); pass the RealSense"):
        open_capture("realsense", tmp_path / "one")


def one_line_error(call) -> str:
    """The message of the DataError ``call()`` raises, checked to be one line."""
    with pytest.raises(DataError) as raised:
        call()
    message = str(raised.value)
    assert "\n" not in message
    return message


def test_a_truncated_or_corrupt_bag_is_one_line_naming_the_file(tmp_path):
    path = write_realsense_capture(tmp_path / "t.bag", frames=3, compression="lz4").root
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])  # the index at the end is gone, as when a recording is cut short
    message = one_line_error(lambda: open_capture("realsense", path).entries)
    assert message.startswith(f"{path}: the bag's header and index cannot be read (")
    assert message.endswith("the bag is truncated or corrupt (a recording cut short has no index: reindex it "
                            "with `rosbag reindex`)")
    corrupt = bytearray(data)
    chunk = data.index(b"\x04\x22\x4d\x18")  # the first LZ4 frame: its compressed blocks follow its header
    corrupt[chunk + 20:chunk + 60] = b"\xff" * 40
    path.write_bytes(bytes(corrupt))
    message = one_line_error(lambda: open_capture("realsense", path).entries)
    assert message.startswith(f"{path}: a lz4 chunk does not decompress (") and message.endswith("the file is corrupt")


def test_an_image_whose_data_disagrees_with_its_size_is_one_line_naming_the_frame(tmp_path):
    short = ros1_image(b"\x00" * (48 * 128 - 2), "mono16", seq=7, height=48, width=64)
    path = write_realsense_bag(tmp_path / "s.bag", [short], [flat_rgb(0, (48, 64))])
    assert one_line_error(lambda: open_capture("realsense", path).read(0)) == (
        f"{path} depth frame 7: image data has 6142 bytes but height x step = 48 x 128 = 6144; the file is "
        "truncated or corrupt")


def test_a_header_claiming_65535x65535_pixels_allocates_nothing(tmp_path):
    huge = ros1_image(b"\x00" * 64, "mono16", seq=3, height=65535, width=65535)
    path = write_realsense_bag(tmp_path / "h.bag", [huge], [flat_rgb(0, (48, 64))],
                               depth_camera=Camera(39.0, 39.0, 31.5, 23.5))
    source = open_capture("realsense", path)
    source.entries  # noqa: B018 (indexes first)
    tracemalloc.start()
    message = one_line_error(lambda: source.read(0))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert message == (f"{path} depth frame 3: header says the image is 65535x65535 pixels (W x H), more than the "
                       "67108864 pixels any camera or depth sensor gives, so the file is corrupt or crafted (a "
                       "decompression bomb); if the image is real, raise the limit (max_pixels, or "
                       "dmzoo.data.io.MAX_IMAGE_PIXELS)")
    assert peak < 8 << 20


def test_a_chunk_decompressing_past_the_bound_stops_there(tmp_path):
    zeros = ros1_image(np.zeros((1024, 1024), np.uint16), "mono16")  # 2 MiB of zeros: a few kB in bz2
    path = write_realsense_bag(tmp_path / "bomb.bag", [zeros], [flat_rgb(0, (48, 64))], compression="bz2")
    assert path.stat().st_size < 64 << 10
    message = one_line_error(lambda: open_capture("realsense", path, max_pixels=1000).entries)
    assert message == (f"{path}: a bz2 chunk decompresses to more than 1056576 bytes, more than its messages can "
                       "hold (a decompression bomb?); if the recording is real, raise max_pixels")


def test_a_recording_without_a_depth_stream_is_one_line(tmp_path):
    path = write_realsense_bag(tmp_path / "c.bag", [], [flat_rgb(0, (48, 64))], with_depth_stream=False)
    assert one_line_error(lambda: open_capture("realsense", path).entries) == (
        f"{path}: no depth stream (no topic /device_0/sensor_<s>/Depth_0/image/data); record the depth stream "
        "too, or is this not a RealSense SDK recording?")


def test_without_rosbags_the_error_names_the_extra(tmp_path, monkeypatch):
    import sys

    capture = write_realsense_capture(tmp_path / "r.bag", frames=1)
    monkeypatch.setitem(sys.modules, "rosbags.rosbag1", None)  # import fails as if rosbags were not installed
    assert one_line_error(lambda: open_capture("realsense", capture.root).entries) == (
        f"{capture.root}: reading a ROS bag needs rosbags; install it with `pip install 'dmzoo[realsense]'` (or "
        "`pip install rosbags`)")


def test_sensors_are_found_by_topic_not_by_number(tmp_path):
    capture = write_realsense_capture(tmp_path / "r.bag", frames=2, sensors=(3, 1))
    frame = open_capture("realsense", capture.root, grid="depth").read(1)
    assert frame.depth[PROBE] == pytest.approx(probe_metres(1), abs=1e-6)


def test_training_on_a_recording_file(tmp_path):
    from dmzoo.data.folder import RGBDFolderDataModule

    capture = write_realsense_capture(tmp_path / "r.bag", frames=3)
    datamodule = RGBDFolderDataModule(capture.root, layout="realsense", emulator="felzenszwalb", batch_size=2,
                                      val_fraction=0.34)
    batch = next(iter(datamodule.train_dataloader()))
    assert batch["rgb"].shape == (2, 3, 48, 64) and batch["gt"].shape == (2, 1, 48, 64)
    assert int((batch["depth"] > 0).sum()) < int((batch["gt"] > 0).sum())


def test_verify_data_reads_a_bag_file(tmp_path):
    from dmzoo.data.verify import main as verify_main

    capture = write_realsense_capture(tmp_path / "r.bag", frames=3)
    out = io.StringIO()
    assert verify_main(["realsense", str(capture.root), "-o", "val_fraction=0.34"], out=out) == 0, out.getvalue()
    assert "frame sizes (H x W) after loading: 48x64" in out.getvalue()
    assert "usable: no problems found." in out.getvalue()
    out = io.StringIO()
    assert verify_main(["realsense", str(REAL), "-o", "max_time_difference=0.11"], out=out) == 1
    assert "depth frame 170 at 360.981765 s has no colour frame within 0.11 s" in out.getvalue()


def test_predict_completes_a_bag_file(tmp_path, planted_cache, capsys):
    from dmzoo.cli import main

    capture = write_realsense_capture(tmp_path / "r.bag", frames=2)
    out = tmp_path / "out"
    assert main(["complete", "--model", "dm_lrn_b0.mp3d", "--input", str(capture.root), "--layout", "realsense",
                 "--output", str(out), "--png-scale", "0.01"]) == 0  # the reference weights' depth range
    assert f"wrote 2 frame(s) to {out}" in capsys.readouterr().out
    assert (out / "000001_depth.png").is_file() and (out / "000001.ply").read_bytes().startswith(b"ply\n")


def test_live_against_pyrealsense2(tmp_path):
    """The reader and the SDK on the real recording and a crafted one, where pyrealsense2 is installed."""
    rs = pytest.importorskip("pyrealsense2")
    import sys

    sys.path.insert(0, str(Path(__file__).parents[1] / "scripts"))
    from realsense_reference import play

    for path, options in ((REAL, {"max_time_difference": 0.3}),
                          (write_reference_case("modified_brown_conrady", tmp_path / "m.bag"), {})):
        (sdk,) = play(path)
        source = open_capture("realsense", path, **options)
        index = next(i for i, entry in enumerate(source.entries) if entry.depth.seq == sdk["depth_number"])
        native = source._read(source.entries[index])
        assert np.array_equal(native.rgb, sdk["color"])
        assert np.array_equal(native.depth, sdk["depth"].astype(np.float32) * np.float32(sdk["depth_scale"]))
        assert np.array_equal(native.T_rgb_from_depth, sdk_transform(sdk["rotation"], sdk["translation"]))
        expected = sdk["aligned"].astype(np.float32) * np.float32(sdk["depth_scale"])
        assert np.array_equal(source.read(index).depth, expected), rs.__version__


def test_ros_image_encodings_decode_to_arrays():
    rgb = np.random.default_rng(0).integers(0, 256, (4, 6, 3), dtype=np.uint8)
    assert np.array_equal(image_array("bgr8", 4, 6, 18, rgb[..., ::-1].tobytes(), 0, "x"), rgb)
    depth = (np.arange(24, dtype=np.uint16) * 1000).reshape(4, 6)
    assert np.array_equal(image_array("16UC1", 4, 6, 12, depth.astype(">u2").tobytes(), 1, "x"), depth)
    padded = np.zeros((4, 16), np.uint8)  # rows padded to 16 bytes
    padded[:, :12] = depth.view(np.uint8).reshape(4, 12)
    assert np.array_equal(image_array("mono16", 4, 6, 16, padded.tobytes(), 0, "x"), depth)
    metres = np.linspace(0, 3, 24, dtype=np.float32).reshape(4, 6)
    assert np.array_equal(image_array("32FC1", 4, 6, 24, metres.tobytes(), 0, "x"), metres)
    assert image_array("mono8", 4, 6, 6, bytes(range(24)), 0, "x")[3, 5] == 23
    with pytest.raises(DataError, match=r"^x: image encoding 'jpeg' is not one dmzoo decodes; it reads rgb8, "):
        image_array("jpeg", 4, 6, 6, bytes(24), 0, "x")
    with pytest.raises(DataError, match=r"^x: yuyv image is 5 pixels wide; YUV 4:2:2 rows hold pixel pairs"):
        image_array("yuyv", 4, 5, 10, bytes(40), 0, "x")
    with pytest.raises(DataError, match=r"^x: step is 10 bytes but a row of 6 mono16 pixels needs 12"):
        image_array("mono16", 4, 6, 10, bytes(40), 0, "x")
