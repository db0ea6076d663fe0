"""The ``rosbag`` layout: ROS 1 .bag, ROS 2 .db3 and .mcap image topics (REP 118 depth), topics,
registration through /tf_static or extrinsics=, pairing, compressed images and the empty-read trap."""
from __future__ import annotations

import io
import re

import cv2
import numpy as np
import pytest

from dmzoo.data.io import DataError
from dmzoo.data.layouts import open_capture
from dmzoo.data.registration import register_depth
from dmzoo.data.verify import main as verify_main
from fixtures import rosbags as R

STORAGES = {"ros1": "scene.bag", "sqlite3": "scene_db3", "mcap": "scene_mcap"}


def bag(tmp_path, storage="ros1", **kwargs) -> R.Bag:
    return R.write_bag(tmp_path / STORAGES[storage], storage, **kwargs)


def colour_from_depth(translation, quaternion) -> np.ndarray:
    """T_color_from_depth for a /tf_static edge parent = depth frame, child = colour frame."""
    x, y, z, w = quaternion
    rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    depth_from_color = np.eye(4)
    depth_from_color[:3, :3], depth_from_color[:3, 3] = rotation, translation
    return np.linalg.inv(depth_from_color)


@pytest.mark.parametrize("storage", list(STORAGES))
def test_each_storage_reads_16uc1_millimetres_with_intrinsics_stamps_and_pairs(tmp_path, storage):
    recorded = bag(tmp_path, storage)
    source = open_capture("rosbag", recorded.path, grid="depth")
    assert len(source) == 3 and source.problems == []
    for index in range(3):
        stamp = R.START_NS + index * R.PERIOD_NS
        assert source.name(index) == str(stamp) and source.time(index) == stamp / 1e9
        frame = source.read(index)
        assert np.array_equal(frame.depth, R.depth_metres(index).astype(np.float32))
        assert frame.depth[0, 0] == 0  # 0 mm is no reading
        assert np.array_equal(frame.intrinsics, R.K_DEPTH)
        assert frame.rgb.shape == (*R.DEPTH_SIZE, 3) and frame.rgb.dtype == np.uint8


@pytest.mark.parametrize("storage", ["ros1", "mcap"])
def test_32fc1_metres_with_nan_and_infinities_are_missing(tmp_path, storage):
    recorded = bag(tmp_path, storage, depth_encoding="32FC1", frames=1)
    depth = open_capture("rosbag", recorded.path, grid="depth").read(0).depth
    assert np.array_equal(depth, R.depth_metres(0).astype(np.float32))  # NaN in the bag -> 0
    # +Inf (too far) and -Inf (too near) are no reading either.
    from dmzoo.data.layouts.rosbag import RosbagSource

    pixels = np.full((2, 3), np.inf, np.float32)
    pixels[0, 0], pixels[1, 2], pixels[0, 1] = -np.inf, 1.25, np.nan
    store = R._typestore(False)
    other = R.write_bag(tmp_path / "inf.bag", "ros1", frames=0, camera_info=False, tf=None, extra_topics={
        "/d/image": [("sensor_msgs/msg/Image", R.image_message(store, R.START_NS, "f", pixels, "32FC1"), R.START_NS)],
        "/c/image": [("sensor_msgs/msg/Image", R.image_message(store, R.START_NS, "f", R.color_image(0, (2, 3)), "rgb8"),
                      R.START_NS)]})
    depth = RosbagSource(other.path).read(0).depth
    assert depth.tolist() == [[0, 0, 0], [0, 0, 1.25]]


def test_depth_is_registered_onto_colour_through_tf_static(tmp_path):
    translation, quaternion = (0.05, -0.01, 0.002), (0.0, 0.0087265, 0.0, 0.9999619)  # 1 degree about y
    recorded = bag(tmp_path, tf=(translation, quaternion), frames=2)
    source = open_capture("rosbag", recorded.path)  # grid="rgb" is this layout's default
    frame = source.read(1)
    expected = register_depth(R.depth_metres(1), R.K_DEPTH, R.K_COLOR, colour_from_depth(translation, quaternion),
                              R.COLOR_SIZE)
    assert np.array_equal(frame.depth, expected) and np.count_nonzero(expected) > 100
    assert np.array_equal(frame.intrinsics, R.K_COLOR) and np.array_equal(frame.rgb, R.color_image(1))


def test_separate_cameras_without_a_transform_need_extrinsics(tmp_path):
    recorded = bag(tmp_path, tf=None, frames=1)
    with pytest.raises(DataError, match=r"separate cameras and the bag holds no transform between their frames "
                                         r"\(/tf_static, /tf\); pass the colour-from-depth transform with "
                                         r"extrinsics=FILE"):
        open_capture("rosbag", recorded.path).read(0)
    T = np.eye(4)
    T[0, 3] = -0.02
    np.savetxt(tmp_path / "T.txt", T)
    with_file = open_capture("rosbag", recorded.path, extrinsics=tmp_path / "T.txt").read(0)
    assert np.array_equal(with_file.depth, register_depth(R.depth_metres(0), R.K_DEPTH, R.K_COLOR, T, R.COLOR_SIZE))
    np.savetxt(tmp_path / "bad.txt", np.eye(3))
    with pytest.raises(DataError, match=r"bad.txt: extrinsics must be 16 finite numbers"):
        open_capture("rosbag", recorded.path, extrinsics=tmp_path / "bad.txt")


def test_an_aligned_depth_topic_is_chosen_and_only_resized(tmp_path):
    store = R._typestore(False)
    aligned = "/camera/aligned_depth_to_color/image_raw"
    entries = [("sensor_msgs/msg/Image", R.image_message(store, R.START_NS + i * R.PERIOD_NS, "camera_color_optical_frame",
                                                        (R.depth_metres(i) * 1000).round().astype(np.uint16), "16UC1"),
                R.START_NS + i * R.PERIOD_NS) for i in range(2)]
    recorded = bag(tmp_path, frames=2, tf=None, extra_topics={aligned: entries})
    source = open_capture("rosbag", recorded.path)
    assert source.read(1).depth.tolist() == R.depth_metres(1).astype(np.float32).tolist()
    # Two raw depth topics and no aligned one: the error lists both and says how to choose.
    second = R.image_message(store, R.START_NS, "second_depth_frame", np.ones(R.DEPTH_SIZE, np.uint16), "16UC1")
    other = R.write_bag(tmp_path / "two.bag", frames=1, extra_topics={
        "/second/depth/image_raw": [("sensor_msgs/msg/Image", second, R.START_NS)]})
    with pytest.raises(DataError, match=r"cannot tell which topic holds the depth images \(candidates: "
                                         r"/camera/depth/image_rect_raw, /second/depth/image_raw\); pass depth_topic="):
        len(open_capture("rosbag", other.path))
    chosen = open_capture("rosbag", other.path, depth_topic="/camera/depth/image_rect_raw", grid="depth")
    assert np.array_equal(chosen.read(0).depth, R.depth_metres(0).astype(np.float32))
    with pytest.raises(DataError, match=r"has no topic '/nope' \(color_topic\); its image topics: "):
        len(open_capture("rosbag", other.path, color_topic="/nope"))


def test_pairing_keeps_depth_with_colour_within_the_tolerance(tmp_path):
    recorded = bag(tmp_path, color_lag=0.012)
    source = open_capture("rosbag", recorded.path, max_time_difference=0.01)
    assert len(source) == 0 and len(source.problems) == 3
    assert "has no colour image within 0.01 s (nearest 0.012 s away); raise max_time_difference" in str(
        source.problems[0])
    assert len(open_capture("rosbag", recorded.path)) == 3  # the default: 0.02 s


def test_compressed_colour_and_compressed_depth(tmp_path):
    store = R._typestore(True)
    entries_c, entries_d = [], []
    for i in range(2):
        stamp = R.START_NS + i * R.PERIOD_NS
        png = cv2.imencode(".png", cv2.cvtColor(R.color_image(i), cv2.COLOR_RGB2BGR))[1].tobytes()
        entries_c.append(("sensor_msgs/msg/CompressedImage", R.compressed_message(store, stamp, "cam", png, "png"),
                          stamp))
        depth_png = cv2.imencode(".png", (R.depth_metres(i) * 1000).round().astype(np.uint16))[1].tobytes()
        entries_d.append(("sensor_msgs/msg/CompressedImage", R.compressed_message(
            store, stamp, "cam", bytes(12) + depth_png, "16UC1; compressedDepth png"), stamp))
    recorded = R.write_bag(tmp_path / "c", "mcap", frames=0, camera_info=False, tf=None, extra_topics={
        "/cam/color/image_raw/compressed": entries_c, "/cam/depth/image_raw/compressedDepth": entries_d})
    frame = open_capture("rosbag", recorded.path).read(1)
    assert np.array_equal(frame.rgb, R.color_image(1))
    assert np.array_equal(frame.depth, R.depth_metres(1).astype(np.float32)) and frame.intrinsics is None


def test_the_empty_read_trap_is_avoided_and_counts_that_disagree_are_said(tmp_path):
    from rosbags.rosbag2 import Reader

    recorded = bag(tmp_path, "sqlite3")
    metadata = recorded.path / "metadata.yaml"
    # A metadata.yaml written by another ROS distribution: other type hashes, one count wrong.
    text = re.sub(r"RIHS01_[0-9a-f]+", "RIHS01_" + "0" * 64, metadata.read_text())
    metadata.write_text(text.replace("message_count: 3", "message_count: 5", 1))
    with Reader(recorded.path) as trusting:
        assert trusting.message_count > 0 and sum(1 for _ in trusting.messages()) == 0  # the trap
    source = open_capture("rosbag", recorded.path, grid="depth")
    assert len(source) == 3 and np.array_equal(source.read(2).depth, R.depth_metres(2).astype(np.float32))
    assert [str(problem) for problem in source.problems] == [
        f"{metadata}: says 5 messages on /camera/depth/image_rect_raw, the storage files hold 3; dmzoo reads the "
        f"storage files"]
    # The storage file alone (no metadata.yaml) reads the same.
    assert len(open_capture("rosbag", recorded.path / "scene_db3.db3")) == 3


def test_distortion_in_camera_info_is_said(tmp_path):
    store = R._typestore(False)
    info = R.camera_info_message(store, "camera_color_optical_frame", R.K_COLOR, R.COLOR_SIZE,
                                 D=(0.1, -0.02, 0.0, 0.0, 0.0))
    depth_info = R.camera_info_message(store, "camera_depth_optical_frame", R.K_DEPTH, R.DEPTH_SIZE)
    recorded = R.write_bag(tmp_path / "d.bag", frames=1, camera_info=False, extra_topics={
        "/camera/color/camera_info": [("sensor_msgs/msg/CameraInfo", info, R.START_NS)],
        "/camera/depth/camera_info": [("sensor_msgs/msg/CameraInfo", depth_info, R.START_NS)]})
    source = open_capture("rosbag", recorded.path, extrinsics="identity")
    assert [str(p) for p in source.problems] == [
        f"{recorded.path}: /camera/color/camera_info gives plumb_bob distortion, which dmzoo does not model: "
        f"registration and point clouds use K alone; use a rectified topic (image_rect) for exact geometry"]


def test_corrupt_bags_are_one_line_problems(tmp_path):
    recorded = bag(tmp_path, frames=2)
    data = recorded.path.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.raises(DataError) as error:
        len(open_capture("rosbag", cut))
    assert str(error.value).startswith(f"{cut}: ") and "\n" not in str(error.value)
    not_a_bag = tmp_path / "x.bag"
    not_a_bag.write_bytes(b"#ROSBAG V2.0\n" + bytes(100))
    with pytest.raises(DataError, match=r"x.bag: the bag.s header and index cannot be read"):
        len(open_capture("rosbag", not_a_bag))
    # An image whose data is shorter than its header says.
    store = R._typestore(False)
    short = R.image_message(store, R.START_NS, "f", np.zeros((4, 6), np.uint16), "16UC1")
    short.data = short.data[:-2]
    lying = R.write_bag(tmp_path / "short.bag", frames=0, camera_info=False, tf=None, extra_topics={
        "/d/image": [("sensor_msgs/msg/Image", short, R.START_NS)],
        "/c/image": [("sensor_msgs/msg/Image", R.image_message(store, R.START_NS, "f", R.color_image(0, (4, 6)), "rgb8"),
                      R.START_NS)]})
    with pytest.raises(DataError, match=r"image data has 46 bytes but height x step = 4 x 12 = 48"):
        open_capture("rosbag", lying.path).read(0)
    with pytest.raises(DataError, match=r"not a ROS bag \(expected .bag, .db3 or .mcap\)"):
        open_capture("rosbag", tmp_path / "T.txt" if (tmp_path / "T.txt").write_text("1") else None)


def test_verify_data_and_predict_read_a_bag(tmp_path, capsys, planted_cache):
    from dmzoo.cli import main

    recorded = bag(tmp_path, "mcap", frames=3)
    out = io.StringIO()
    assert verify_main(["rosbag", str(recorded.path)], out=out) == 0, out.getvalue()
    assert "usable for predict (not fit, test): no problems found." in out.getvalue()  # 3 frames: no val split
    written = tmp_path / "predicted"
    assert main(["complete", "--model", "dm_lrn_b0.mp3d", "--input", str(recorded.path), "--layout", "rosbag",
                 "-o", "max_time_difference=0.01", "--png-scale", "1", "--output", str(written)]) == 0
    assert "wrote 3 frame(s)" in capsys.readouterr().out
    assert (written / f"{R.START_NS}_depth.png").is_file() and (written / f"{R.START_NS}.ply").is_file()
    # Separate cameras without a transform: the error says to pass --extrinsics, which then works.
    bare = R.write_bag(tmp_path / "bare.bag", frames=1, tf=None)
    assert main(["complete", "--model", "dm_lrn_b0.mp3d", "--input", str(bare.path), "--layout", "rosbag",
                 "--output", str(tmp_path / "bare_out")]) == 2
    assert "--extrinsics FILE on the command line" in capsys.readouterr().err
    assert main(["complete", "--model", "dm_lrn_b0.mp3d", "--input", str(bare.path), "--layout", "rosbag",
                 "--extrinsics", "identity", "--png-scale", "1", "--output", str(tmp_path / "bare_out")]) == 0
    assert cv2.imread(str(tmp_path / "bare_out" / f"{R.START_NS}_depth.png"), cv2.IMREAD_UNCHANGED).shape == R.COLOR_SIZE
