"""Dataset DataModules: layouts, units, splits, crops, augmentation alignment and errors."""
from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from fixtures import datasets as F
from dmzoo.data.augment import AugmentationConfig, JointAugmentation, crop_origin
from dmzoo.data.datamodule import holdout_indices
from dmzoo.data.dataset import collate_batch
from dmzoo.data.folder import RGBDFolderDataModule
from dmzoo.data.io import DataError, read_depth_png, resize_depth
from dmzoo.data.kitti import KittiDepthCompletionDataModule
from dmzoo.data.matterport import MatterportDataModule
from dmzoo.data.nyuv2 import NYUv2DataModule, is_matlab_v73, read_splits
from dmzoo.data.emulation import (BlurredNoiseCorruption, ComposeEmulators, FelzenszwalbSegmenter,
                                UniformPointSampling, seeded_rng)
from dmzoo.data.scannet import (ScanNetDataModule, read_test_list, select_test_frames, split_scenes,
                                write_test_list)
from dmzoo.data.sources import aspect_window


class DropHalf:
    """Test emulator: zero each pixel with probability 1/2 (picklable, rng-driven)."""

    def __call__(self, rgb, depth, rng, key=None):
        return np.where(rng.random(depth.shape) < 0.5, 0.0, depth).astype(np.float32)


def stored(path: Path) -> np.ndarray:
    """Raw stored PNG values, read independently of dmzoo."""
    return np.asarray(Image.open(path)).astype(np.float64)


# --------------------------------------------------------------------------------------------
# Matterport3D
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def matterport(tmp_path_factory):
    return F.write_matterport(tmp_path_factory.mktemp("mp"))


def test_matterport_png_4000_is_one_metre_and_maps_match_the_files(matterport):
    dm = MatterportDataModule(matterport.root, augment=False)
    item = dm.build_dataset("test")[0]
    files = matterport.files[matterport.frames["test"][0]]
    assert item["depth"].shape == (1, 256, 320) and item["rgb"].shape == (3, 256, 320)
    assert item["depth"][0, 0, 0].item() == 1.0 and item["gt"][0, 0, 0].item() == 2.0
    assert item["depth"][0, 1, 1].item() == 0.0
    np.testing.assert_array_equal(item["depth"][0].numpy(), (stored(files["sensor"]) / 4000).astype(np.float32))
    np.testing.assert_array_equal(item["gt"][0].numpy(), (stored(files["gt"]) / 4000).astype(np.float32))
    rgb = np.asarray(Image.open(files["rgb"])).transpose(2, 0, 1) / 255.0
    np.testing.assert_allclose(item["rgb"].numpy(), rgb, atol=1e-6)
    house, uuid, camera, yaw = matterport.frames["test"][0]
    assert item["name"] == f"{house}/{uuid}_d{camera}_{yaw}"


def test_matterport_keeps_65535_as_16_38_m_like_the_authors_unless_told(tmp_path):
    fixture = F.write_matterport(tmp_path)
    files = fixture.files[fixture.frames["test"][0]]
    for key in ("sensor", "gt"):
        values = stored(files[key]).astype(np.uint16)
        values[2, 3] = 65535
        F.write_png16(files[key], values)
    kept = MatterportDataModule(tmp_path).build_dataset("test")[0]
    dropped = MatterportDataModule(tmp_path, invalid_value=65535).build_dataset("test")[0]
    for key, tensor_key in (("sensor", "depth"), ("gt", "gt")):
        assert kept[tensor_key][0, 2, 3].item() == np.float32(65535 / 4000)
        assert dropped[tensor_key][0, 2, 3].item() == 0.0
        assert torch.equal(kept[tensor_key][0, :2], dropped[tensor_key][0, :2])


def test_benchmark_datamodules_train_without_augmentation_by_default(matterport, tmp_path):
    """The paper and the authors' runs augment neither Matterport3D, ScanNet nor NYUv2; KITTI flips."""
    F.write_scannet(tmp_path / "scannet", {"scene0000_00": 1})
    assert MatterportDataModule(matterport.root).augmentation is None
    assert ScanNetDataModule(tmp_path / "scannet").augmentation is None
    assert MatterportDataModule(matterport.root, augment=True).augmentation == AugmentationConfig()
    F.write_rgbd_folder(tmp_path / "folder")
    assert RGBDFolderDataModule(tmp_path / "folder").augmentation == AugmentationConfig()  # the user's own data


def test_matterport_splits_follow_the_lists_and_val_falls_back_to_test(matterport):
    dm = MatterportDataModule(matterport.root, augment=False)
    names = {split: [dm.build_dataset(split).source.name(i) for i in range(len(dm.build_dataset(split)))]
             for split in ("train", "val", "test")}
    expected = {split: [f"{h}/{u}_d{c}_{y}" for h, u, c, y in frames] for split, frames in matterport.frames.items()}
    assert names["train"] == expected["train"]
    assert names["test"] == expected["test"]
    assert names["val"] == expected["test"]


def test_matterport_val_list_and_resize_prefixed_lines(tmp_path):
    fixture = F.write_matterport(tmp_path, write_val=True)
    house, uuid, camera, yaw = fixture.frames["train"][2]
    custom = tmp_path / "mine.txt"
    custom.write_text(f"\n{house}/undistorted_color_images/resize_{uuid}_i{camera}_{yaw}.jpg\n\n")
    dm = MatterportDataModule(tmp_path, train_list=custom)
    assert [dm.build_dataset("train").source.name(0)] == [f"{house}/{uuid}_d{camera}_{yaw}"]
    assert len(dm.build_dataset("train")) == 1
    h, u, c, y = fixture.frames["val"][0]
    assert dm.build_dataset("val").source.name(0) == f"{h}/{u}_d{c}_{y}"


def test_matterport_bad_split_line_names_file_and_line(matterport, tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("17DRP5sb8fy/undistorted_color_images/abc_i1_0.jpg\n17DRP5sb8fy/depth/abc.png\n")
    dm = MatterportDataModule(matterport.root, train_list=bad)
    with pytest.raises(DataError, match=rf"{re.escape(str(bad))}:2: expected a line like"):
        dm.build_dataset("train")


def test_matterport_zhang_layout_is_resized_to_256x320_without_blending(tmp_path):
    fixture = F.write_matterport(tmp_path, layout="zhang", size=(512, 640))
    item = MatterportDataModule(tmp_path, augment=False).build_dataset("test")[0]
    files = fixture.files[fixture.frames["test"][0]]
    assert item["depth"].shape == (1, 256, 320) and item["rgb"].shape == (3, 256, 320)
    assert item["depth"][0, 0, 0].item() == 1.0 and item["gt"][0, 0, 0].item() == 2.0
    allowed = set((stored(files["sensor"]) / 4000).astype(np.float32).ravel().tolist())
    assert set(item["depth"].numpy().ravel().tolist()) <= allowed  # nearest neighbour: no new values


def test_matterport_errors_name_the_path(tmp_path):
    missing_root = tmp_path / "nowhere"
    with pytest.raises(ValueError, match=rf"{re.escape(str(missing_root))}: Matterport3D root does not exist"):
        MatterportDataModule(missing_root)
    fixture = F.write_matterport(tmp_path / "mp")
    (tmp_path / "mp" / "splits" / "train.txt").unlink()
    with pytest.raises(DataError, match=r"splits/train\.txt: Matterport3D split file does not exist"):
        MatterportDataModule(tmp_path / "mp").build_dataset("train")
    frame0, frame1 = fixture.frames["test"]
    F.truncate_file(fixture.files[frame0]["sensor"])
    dataset = MatterportDataModule(tmp_path / "mp").build_dataset("test")
    with pytest.raises(DataError, match=rf"{re.escape(str(fixture.files[frame0]['sensor']))}: corrupt or truncated image"):
        dataset[0]
    F.write_png16(fixture.files[frame1]["gt"], np.full((240, 320), 4000, np.uint16))
    with pytest.raises(DataError, match=rf"{re.escape(str(fixture.files[frame1]['gt']))}: depth is 240x320 but its colour "
                                        rf"image {re.escape(str(fixture.files[frame1]['rgb']))} is 256x320"):
        dataset[1]
    Image.fromarray(np.zeros((256, 320), np.uint8)).save(fixture.files[frame1]["gt"])
    with pytest.raises(DataError, match="expected a 16-bit single-channel depth PNG"):
        dataset[1]
    fixture.files[frame1]["sensor"].unlink()
    with pytest.raises(DataError, match=rf"{re.escape(str(fixture.files[frame1]['sensor']))}: sensor depth is missing for "
                                        rf"colour image {re.escape(str(fixture.files[frame1]['rgb']))}"):
        MatterportDataModule(tmp_path / "mp").build_dataset("test")


# --------------------------------------------------------------------------------------------
# ScanNet
# --------------------------------------------------------------------------------------------


def test_scannet_millimetres_colour_on_depth_grid_and_rendered_gt(tmp_path):
    fixture = F.write_scannet(tmp_path, {"scene0000_00": 1, "scene0001_00": 1, "scene0002_00": 1,
                                         "scene0003_00": 1, "scene0004_00": 1})
    dm = ScanNetDataModule(tmp_path, augment=False)
    test = dm.build_dataset("test")
    assert [test.source.name(i) for i in range(len(test))] == ["scene0002_00/0"]
    item = test[0]
    assert item["rgb"].shape == (3, 480, 640) and item["depth"].shape == (1, 480, 640)
    assert item["depth"][0, 0, 0].item() == 1.0 and item["gt"][0, 0, 0].item() == 1.5
    files = fixture.files[("scene0002_00", 0)]
    np.testing.assert_array_equal(item["depth"][0].numpy(), (stored(files["sensor"]) / 1000).astype(np.float32))
    np.testing.assert_array_equal(item["gt"][0].numpy(), (stored(files["gt"]) / 4000).astype(np.float32))
    colour = cv2.resize(np.asarray(Image.open(files["rgb"])), (640, 480), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(item["rgb"].numpy(), colour.transpose(2, 0, 1) / 255.0, atol=1e-6)


def test_scannet_crop_mode_cuts_the_centred_4_to_5_window_before_resizing(tmp_path):
    fixture = F.write_scannet(tmp_path, {f"scene000{i}_00": 1 for i in range(5)})
    stretched = ScanNetDataModule(tmp_path, image_size=(256, 320)).build_dataset("test")[0]
    cropped = ScanNetDataModule(tmp_path, image_size=(256, 320), resize_mode="crop").build_dataset("test")[0]
    assert aspect_window((480, 640), (256, 320)) == (slice(0, 480), slice(20, 620))
    assert aspect_window((480, 600), (480, 640)) == (slice(15, 465), slice(0, 600))
    sensor = stored(fixture.files[("scene0002_00", 0)]["sensor"]) / 1000
    expected = resize_depth(np.ascontiguousarray(sensor[:, 20:620]).astype(np.float32), (256, 320))
    np.testing.assert_array_equal(cropped["depth"][0].numpy(), expected)
    assert stretched["depth"].shape == cropped["depth"].shape == (1, 256, 320)
    assert not torch.equal(stretched["depth"], cropped["depth"])
    with pytest.raises(ValueError, match="resize_mode must be 'stretch' or 'crop'"):
        ScanNetDataModule(tmp_path, resize_mode="pad")


def test_scannet_scene_split_keeps_rescans_together_and_holds_out_a_fifth():
    scenes = [f"scene{space:04d}_{scan:02d}" for space in range(10) for scan in range(1 + space % 3)]
    train, test = split_scenes(scenes)
    assert test == ["scene0002_00", "scene0002_01", "scene0002_02", "scene0007_00", "scene0007_01"]
    assert sorted(train + test) == sorted(scenes) and not set(train) & set(test)


def _write_selection_scene(root: Path) -> None:
    """45 smooth frames; checkerboards (sharp) at 3, 27, 44; big JPEG comments at 11, 27, 40."""
    scene = root / "scene0000_00"
    board = ((np.indices((60, 80)).sum(axis=0) % 2) * 255).astype(np.uint8)
    for number in range(45):
        rgb = np.repeat(board[..., None], 3, axis=2) if number in (3, 27, 44) else F.smooth_rgb(60, 80, 0)
        comment = b"x" * 60000 if number in (11, 27, 40) else None
        F.write_jpeg(scene / "color" / f"{number}.jpg", rgb, comment=comment)
        F.write_png16(scene / "depth" / f"{number}.png", np.full((30, 40), 1000, np.uint16))


def test_scannet_test_selection_takes_sharpest_and_largest_per_run_of_20(tmp_path):
    _write_selection_scene(tmp_path)
    # runs 0-19, 20-39, 40-44: sharpest 3 / 27 / 44, largest file 11 / 27 / 40
    assert select_test_frames(tmp_path / "scene0000_00") == [3, 11, 27, 40, 44]
    # one run: the three equally sharp boards tie to the earliest (3); 27 has board + comment
    assert select_test_frames(tmp_path / "scene0000_00", run_length=45) == [3, 27]
    (tmp_path / "scene0000_00" / "depth" / "44.png").unlink()  # frames without depth do not count
    # last run is now 40-43: 40 is both the largest file and (all tied) the earliest sharpest
    assert select_test_frames(tmp_path / "scene0000_00") == [3, 11, 27, 40]


def test_scannet_identical_frames_tie_to_the_earliest(tmp_path):
    scene = tmp_path / "scene0000_00"
    for number in range(25):
        F.write_jpeg(scene / "color" / f"{number}.jpg", F.smooth_rgb(30, 40, 0))
        F.write_png16(scene / "depth" / f"{number}.png", np.full((30, 40), 1000, np.uint16))
    assert select_test_frames(scene) == [0, 20]


def test_scannet_test_list_round_trip_and_no_gt_mode(tmp_path):
    F.write_scannet(tmp_path, {f"scene{s:04d}_00": 2 for s in range(5)}, color_size=(96, 128),
                    depth_size=(48, 64), with_gt=False)
    count = write_test_list(tmp_path, tmp_path / "test_frames.txt")
    entries = read_test_list(tmp_path / "test_frames.txt")
    assert count == len(entries) and {scene for scene, _ in entries} == {"scene0002_00"}
    with pytest.raises(DataError, match=r"scene0002_00/mesh_images/000000000_mesh_depth\.png: rendered ground "
                                        r"truth is missing"):
        ScanNetDataModule(tmp_path, test_list=tmp_path / "test_frames.txt").build_dataset("test")
    dm = ScanNetDataModule(tmp_path, test_list=tmp_path / "test_frames.txt", input_mode="emulate_from_sensor",
                           emulator=DropHalf(), augment=False)
    item = dm.build_dataset("test")[0]
    assert item["name"] == f"{entries[0][0]}/{entries[0][1]}"
    sensor = read_depth_png(tmp_path / "scene0002_00" / "depth" / f"{entries[0][1]}.png", 1000.0)
    np.testing.assert_array_equal(item["gt"][0].numpy(), sensor)
    assert len(dm.build_dataset("train")) == 8


# --------------------------------------------------------------------------------------------
# NYUv2
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nyu(tmp_path_factory):
    return F.write_nyuv2_labeled(tmp_path_factory.mktemp("nyu"))


def test_nyu_files_are_matlab_v73_and_splits_are_made_zero_based(nyu):
    mat = nyu.root / "nyu_depth_v2_labeled.mat"
    assert mat.read_bytes()[:19] == b"MATLAB 7.3 MAT-file" and is_matlab_v73(mat)
    assert not is_matlab_v73(nyu.root / "splits.mat")
    splits = read_splits(nyu.root / "splits.mat")
    assert splits["train"].tolist() == [0, 2] and splits["test"].tolist() == [1, 3]


def test_nyu_test_protocol_crop_45_15_45_40_then_bilinear_320x256(nyu):
    dm = NYUv2DataModule(nyu.root)
    assert dm.mode_for("train") == "emulate_from_sensor" and dm.mode_for("test") == "sensor"
    test = dm.build_dataset("test")
    assert [test.source.name(i) for i in range(len(test))] == ["labeled/0002", "labeled/0004"]
    item = test[0]
    frame = 1  # labeled/0002
    assert item["rgb"].shape == (3, 256, 320) and item["gt"].shape == (1, 256, 320)
    # depths = 1 + col / 1000 + n / 10: a column ramp survives bilinear resizing exactly.
    # cv2 maps output column j to input column (j + 0.5) * 555 / 320 - 0.5 of the crop, + 45 crop offset.
    cols = np.arange(1, 319)
    expected_gt = 1 + (45 + (cols + 0.5) * 555 / 320 - 0.5) / 1000 + frame / 10
    np.testing.assert_allclose(item["gt"][0, 10, 1:319].numpy(), expected_gt, rtol=2e-6)
    rows = np.arange(1, 80)
    expected_raw = 2 + (45 + (rows + 0.5) * 420 / 256 - 0.5) / 1000 + frame / 10
    np.testing.assert_allclose(item["depth"][0, 1:80, 20].numpy(), expected_raw, rtol=2e-6)
    # the raw hole (rows 200-209, cols 300-309 of 640x480) stays a hole and is never blended
    assert item["depth"][0, 97, 150].item() == 0.0
    valid = item["depth"][item["depth"] > 0]
    assert valid.min().item() >= 2 + 45 / 1000 + frame / 10 - 1e-6
    reference = cv2.resize(nyu.rgb[frame][45:465, 45:600], (320, 256), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(item["rgb"].numpy(), reference.transpose(2, 0, 1) / 255.0, atol=1e-6)


def test_nyu_training_uses_sensor_depth_as_target(nyu):
    dm = NYUv2DataModule(nyu.root, emulator=DropHalf())
    train = dm.build_dataset("train")
    assert [train.source.name(i) for i in range(len(train))] == ["labeled/0001", "labeled/0003"]
    train.augmentation = None  # compare pixel positions directly
    item = train[1]  # labeled/0003, n = 2
    reference = NYUv2DataModule(nyu.root).build_dataset("test").source.load(0).sensor  # labeled/0002, n = 1
    expected = np.where(reference > 0, reference + 0.1, 0.0)  # rawDepths ramp is n / 10 higher
    target = item["gt"][0].numpy()
    np.testing.assert_allclose(target, expected, rtol=1e-6, atol=1e-6)
    depth = item["depth"][0].numpy()
    assert np.all((depth == 0) | (depth == target))
    assert 0.4 < (depth > 0).mean() / (target > 0).mean() < 0.6


def test_nyu_semi_dense_trains_on_the_papers_or_the_released_corruption_by_name(nyu):
    paper = NYUv2DataModule(nyu.root).emulator
    assert isinstance(paper, ComposeEmulators) and isinstance(paper.stages[0].segmenter, FelzenszwalbSegmenter)
    assert isinstance(NYUv2DataModule(nyu.root, emulator="blurred_noise").emulator, BlurredNoiseCorruption)
    dm = NYUv2DataModule(nyu.root, emulator="blurred_noise", emulator_kwargs={"seeding": "frame_index"},
                         augment=False)
    train = dm.build_dataset("train")
    for index in range(len(train)):
        raw = train.source.load(index)
        first, second = train[index], train[index]
        # Seeded by the frame's index, as the authors' loader: the same holes on every visit.
        expected = BlurredNoiseCorruption(seeding="frame_index")(raw.rgb, raw.sensor, None, key=index)
        np.testing.assert_array_equal(first["depth"][0].numpy(), expected)
        np.testing.assert_array_equal(second["depth"].numpy(), first["depth"].numpy())
        np.testing.assert_array_equal(first["gt"][0].numpy(), raw.sensor)
    assert not torch.equal(train[0]["depth"] > 0, train[1]["depth"] > 0)  # other frames, other holes


def points_and_visits(dataset, index):
    """Item ``index`` twice: the two draws of a training set (or the fixed one of an evaluation)."""
    return dataset[index], dataset[index]


def test_nyu_sparse_from_sensor_is_the_default_points_of_rawdepths_trained_on_rawdepths(nyu):
    dm = NYUv2DataModule(nyu.root, protocol="sparse", augment=False)
    assert dm.sparse_source == "sensor"
    assert dm.mode_for("train") == "emulate_from_sensor" and dm.mode_for("test") == "emulate_from_sensor_with_gt"
    train, test = dm.build_dataset("train"), dm.build_dataset("test")
    assert [test.source.name(i) for i in range(len(test))] == ["labeled/0002", "labeled/0004"]
    for dataset, target in ((train, "sensor"), (test, "gt")):
        for index in range(len(dataset)):
            raw = dataset.source.load(index)
            item, again = points_and_visits(dataset, index)
            assert item["depth"].shape == (1, 256, 320)
            depth = item["depth"][0].numpy()
            points = depth > 0
            assert points.sum() == 500 and (raw.sensor[points] > 0).all()
            # Every point is the sensor reading (rawDepths, a row ramp), not the filled depths.
            np.testing.assert_array_equal(depth[points], raw.sensor[points])
            assert not np.isclose(depth[points], raw.gt[points]).any()
            # Training target: the sensor depth itself (no densified map); test: the filled depths.
            np.testing.assert_array_equal(item["gt"][0].numpy(), getattr(raw, target))
            fixed = np.array_equal(again["depth"].numpy(), item["depth"].numpy())
            assert fixed == (dataset is test)  # new points on every training visit
    # The evaluation points are seeded_rng(seed, index) draws: the same in another DataModule.
    other = NYUv2DataModule(nyu.root, protocol="sparse", augment=False).build_dataset("test")
    for index in range(len(test)):
        np.testing.assert_array_equal(other[index]["depth"].numpy(), test[index]["depth"].numpy())
        raw = test.source.load(index)
        expected = UniformPointSampling(500)(raw.rgb, raw.sensor, seeded_rng(0, index))
        np.testing.assert_array_equal(test[index]["depth"][0].numpy(), expected)


def test_nyu_sparse_from_sensor_keeps_every_reading_when_fewer_than_500(nyu):
    test = NYUv2DataModule(nyu.root, protocol="sparse", image_size=(16, 20)).build_dataset("test")
    raw, item = test.source.load(0), test[0]
    assert 0 < (raw.sensor > 0).sum() < 500
    np.testing.assert_array_equal(item["depth"][0].numpy(), raw.sensor)


def test_nyu_sparse_500_points_on_ma_karaman_h5(tmp_path):
    F.write_nyuv2_sparse(tmp_path)
    dm = NYUv2DataModule(tmp_path, protocol="sparse", sparse_source="ma_karaman", augment=False)
    assert dm.mode_for("train") == "emulate_from_gt" and dm.mode_for("test") == "emulate_from_gt"
    train = dm.build_dataset("train")
    assert [train.source.name(i) for i in range(len(train))] == [
        "train/bedroom_0001/00001", "train/bedroom_0001/00002", "train/kitchen_0003/00001"]
    first, second = points_and_visits(train, 0)
    assert (first["depth"] > 0).sum() == 500 and not torch.equal(first["depth"], second["depth"])
    np.testing.assert_array_equal(first["gt"][0].numpy(), train.source.load(0).gt)
    item = dm.build_dataset("test")[1]
    assert item["name"] == "val/official/00002" and item["gt"].shape == (1, 228, 304)
    rows, cols = np.mgrid[0:228, 0:304]
    expected = (1 + (cols + 8) / 1000 + (rows + 6) / 100 + 11).astype(np.float32)  # seed 11, crop offsets 8, 6
    np.testing.assert_allclose(item["gt"][0].numpy(), expected, rtol=1e-6)
    depth = item["depth"][0].numpy()
    assert (depth > 0).sum() == 500
    np.testing.assert_array_equal(depth[depth > 0], item["gt"][0].numpy()[depth > 0])  # points of the dense depth
    again = NYUv2DataModule(tmp_path, protocol="sparse", sparse_source="ma_karaman").build_dataset("test")[1]
    np.testing.assert_array_equal(again["depth"].numpy(), item["depth"].numpy())  # seeded evaluation
    small = NYUv2DataModule(tmp_path, protocol="sparse", sparse_source="ma_karaman",
                            image_size=(16, 20)).build_dataset("test")[1]
    np.testing.assert_array_equal(small["depth"].numpy(), small["gt"].numpy())  # 320 < 500 pixels: all kept
    with pytest.raises(ValueError, match="NYUv2 has no real sensor depth, so input_mode='sensor' is impossible"):
        NYUv2DataModule(tmp_path, protocol="sparse", sparse_source="ma_karaman", input_mode="sensor")
    with pytest.raises(DataError, match="pass sparse_source='ma_karaman'"):
        NYUv2DataModule(tmp_path, protocol="sparse").build_dataset("test")  # the default reads the .mat


def test_nyu_sparse_source_must_be_sensor_or_ma_karaman(nyu):
    with pytest.raises(ValueError, match=r"sparse_source must be 'sensor' \(the paper.*'ma_karaman'.*got 'raw'"):
        NYUv2DataModule(nyu.root, protocol="sparse", sparse_source="raw")


def test_nyu_split_index_beyond_the_file_and_missing_file(nyu, tmp_path):
    from scipy.io import savemat

    savemat(tmp_path / "splits.mat", {"trainNdxs": np.array([[1.0], [9.0]]), "testNdxs": np.array([[2.0]])})
    os.symlink(nyu.root / "nyu_depth_v2_labeled.mat", tmp_path / "nyu_depth_v2_labeled.mat")
    with pytest.raises(DataError, match=r"splits\.mat: index 9 is beyond the 4 frames"):
        NYUv2DataModule(tmp_path).build_dataset("train")
    (tmp_path / "nyu_depth_v2_labeled.mat").unlink()
    with pytest.raises(DataError, match=r"nyu_depth_v2_labeled\.mat: NYUv2 labeled dataset does not exist"):
        NYUv2DataModule(tmp_path).build_dataset("train")


# --------------------------------------------------------------------------------------------
# KITTI
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def kitti(tmp_path_factory):
    base = tmp_path_factory.mktemp("kitti")
    return F.write_kitti(base / "depth", base / "raw")


def test_kitti_training_crops_256x1216_from_the_bottom_and_flips(kitti):
    dm = KittiDepthCompletionDataModule(kitti.root, kitti.raw_root)
    train = dm.build_dataset("train")
    assert len(train) == 4  # 2 frames x 2 cameras
    assert train.source.name(0) == "train/2011_09_26_drive_0001_sync/image_02/0000000005"
    orientations = set()
    for _ in range(10):
        item = train[0]
        depth, gt, rgb = item["depth"][0].numpy(), item["gt"][0].numpy(), item["rgb"][0].numpy()
        assert depth.shape == (256, 1216)
        # row k of the crop is row 375 - 256 + k of the frame: 1 + row / 16 metres (256 -> 1 m at row 0)
        np.testing.assert_array_equal(depth.max(axis=1), 1 + (119 + np.arange(256)) / 16)
        np.testing.assert_array_equal(gt, 2 * depth)
        orientations.add(bool(rgb[0, -1] > rgb[0, 0]))  # red grows left to right unless flipped
    assert orientations == {True, False}


def test_kitti_evaluation_uses_full_frames(kitti):
    val = KittiDepthCompletionDataModule(kitti.root, kitti.raw_root).build_dataset("val")
    item = val[0]
    assert item["depth"].shape == (1, 352, 1216) and item["depth"][0, 0, 0].item() == 1.0
    assert item["name"] == "val_selection_cropped/2011_09_26_drive_0002_sync_image_0000000005_image_02"
    drives = KittiDepthCompletionDataModule(kitti.root, kitti.raw_root, val_set="drives").build_dataset("val")
    assert len(drives) == 4 and drives[0]["depth"].shape == (1, 375, 1242)
    cropped = KittiDepthCompletionDataModule(kitti.root, kitti.raw_root, eval_crop=(256, 1216)).build_dataset("test")
    assert cropped[0]["depth"][0, 0, 0].item() == 1 + 96 / 16


def test_kitti_anonymous_test_set_has_no_ground_truth(kitti):
    dm = KittiDepthCompletionDataModule(kitti.root, kitti.raw_root)
    assert dm.metric_kind == "kitti" and "predict" in dm.splits
    item = dm.build_dataset("predict")[0]
    assert item["name"] == "test_depth_completion_anonymous/0000000000"
    assert item["gt"].abs().sum().item() == 0 and item["depth"][0, 0, 0].item() == 1.0
    dm = KittiDepthCompletionDataModule(kitti.root, kitti.raw_root, test_set="anonymous",
                                        eval_input_mode="emulate_from_gt", emulator=DropHalf())
    with pytest.raises(ValueError, match=r"^KITTI depth completion \(test\) has no ground truth, so "
                                         r"input_mode='emulate_from_gt' is impossible; use "
                                         r"input_mode='emulate_from_sensor' \(the paper's"):
        dm.build_dataset("test")


def test_kitti_missing_raw_colour_names_the_path(tmp_path):
    fixture = F.write_kitti(tmp_path / "depth", tmp_path / "raw", selection=1, cameras=("image_02",))
    fixture.train[1]["rgb"].unlink()
    dm = KittiDepthCompletionDataModule(fixture.root, fixture.raw_root, cameras=("image_02",))
    with pytest.raises(DataError, match=rf"{re.escape(str(fixture.train[1]['rgb']))}: colour image \(KITTI raw\) is missing"):
        dm.build_dataset("train")


# --------------------------------------------------------------------------------------------
# RGB-D folder
# --------------------------------------------------------------------------------------------


def test_folder_without_gt_trains_on_sensor_depth_as_target(tmp_path):
    files = F.write_rgbd_folder(tmp_path, 5)
    dm = RGBDFolderDataModule(tmp_path, emulator=DropHalf(), augment=False)
    assert dm.input_mode == "emulate_from_sensor" and dm.eval_input_mode == "emulate_from_sensor"
    val = dm.build_dataset("val")
    assert [val.source.name(i) for i in range(len(val))] == ["frame_0004"]
    assert len(dm.build_dataset("train")) == 4
    item = val[0]
    np.testing.assert_array_equal(item["gt"][0].numpy(), (stored(files["frame_0004"]["depth"]) / 1000).astype(np.float32))
    assert item["gt"][0, 0, 0].item() == 1.5
    depth = item["depth"][0].numpy()
    assert np.all((depth == 0) | (depth == item["gt"][0].numpy())) and (depth == 0).mean() > 0.3


def test_folder_layout_options_the_datamodule_sets_are_refused_by_name(tmp_path):
    F.write_rgbd_folder(tmp_path, 2)
    with pytest.raises(ValueError, match=r"^layout_options exact_sizes, stems: the DataModule sets these for the "
                                         r"folder layout .*drop them from layout_options$"):
        RGBDFolderDataModule(tmp_path, layout_options={"stems": ["frame_0000"], "exact_sizes": True})


def test_folder_with_gt_uses_sensor_mode_and_resizes(tmp_path):
    files = F.write_rgbd_folder(tmp_path, 5, with_gt=True, rgb_suffix=".png")
    dm = RGBDFolderDataModule(tmp_path, image_size=(24, 32), augment=False)
    assert dm.input_mode == "sensor"
    item = dm.build_dataset("val")[0]
    assert item["name"] == "frame_0004" and item["rgb"].shape == (3, 24, 32)
    # Depth and ground truth are sampled alike, at the centre of each 2 x 2 block (as every capture layout).
    centres = np.ix_(2 * np.arange(24) + 1, 2 * np.arange(32) + 1)
    for key in ("depth", "gt"):
        expected = (stored(files["frame_0004"][key]) / 1000).astype(np.float32)
        np.testing.assert_array_equal(item[key][0].numpy(), expected[centres])


def test_folder_split_files_and_missing_depth(tmp_path):
    files = F.write_rgbd_folder(tmp_path, 4)
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "train.txt").write_text("frame_0000\nframe_0001\n")
    (tmp_path / "splits" / "val.txt").write_text("frame_0003\n")
    dm = RGBDFolderDataModule(tmp_path, emulator=DropHalf())
    assert len(dm.build_dataset("train")) == 2
    assert dm.build_dataset("test").source.name(0) == "frame_0003"  # no test.txt: the val list
    files["frame_0001"]["depth"].unlink()
    with pytest.raises(DataError, match=rf"{re.escape(str(files['frame_0001']['rgb']))}: colour image has no depth map"):
        dm.build_dataset("train")


def test_folder_non_finite_depth_and_size_mismatch_are_reported(tmp_path):
    F.write_rgbd_folder(tmp_path, 5)
    bad = np.ones((48, 64), np.float32)
    bad[3, 4] = np.nan
    (tmp_path / "depth" / "frame_0004.png").unlink()
    np.save(tmp_path / "depth" / "frame_0004.npy", bad)
    val = RGBDFolderDataModule(tmp_path, depth_scale=1.0, emulator=DropHalf()).build_dataset("val")
    with pytest.raises(DataError, match=r"frame_0004\.npy: depth has 1 non-finite values"):
        val[0]
    np.save(tmp_path / "depth" / "frame_0004.npy", np.ones((40, 64), np.float32))
    with pytest.raises(DataError, match=r"frame_0004\.npy: depth is 40x64 but its colour image .*frame_0004\.jpg is 48x64"):
        val[0]


# --------------------------------------------------------------------------------------------
# Augmentation, corruption streams, loaders
# --------------------------------------------------------------------------------------------


def _coordinate_frame(size: int = 64):
    rows, cols = np.mgrid[0:size, 0:size]
    rgb = np.stack([cols * 4, rows * 4, np.full_like(rows, 128)], axis=-1).astype(np.uint8)
    full = (1 + rows + cols / 100).astype(np.float32)  # decodable source position, never 0
    holes = (rows + cols) % 5 == 0
    return rgb, np.where(holes, 0, full).astype(np.float32), (2 * full).astype(np.float32)


def _decode(depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rows = np.floor(depth - 1 + 1e-4)
    return rows, np.round((depth - 1 - rows) * 100)


def test_augmentation_moves_rgb_depth_and_mask_together():
    rgb, depth, gt = _coordinate_frame()
    config = AugmentationConfig(hflip_p=1.0, rotate_deg=25.0, rotate_p=1.0, color_p=0.0)
    augment = JointAugmentation(config, seed=5)
    out_rgb, out_depth, out_gt = augment(rgb, depth, gt)
    inside = out_gt > 0
    src_rows, src_cols = _decode(out_gt / 2)
    # the input depth and its validity mask follow the same warp as the target, pixel for pixel
    hole_at_source = (src_rows + src_cols) % 5 == 0
    np.testing.assert_array_equal(out_depth > 0, inside & ~hole_at_source)
    np.testing.assert_allclose(out_depth[out_depth > 0], out_gt[out_depth > 0] / 2, rtol=1e-6)
    # the colour at each pixel comes from the same source position (bilinear: within a pixel)
    interior = inside & (src_rows > 1) & (src_rows < 62) & (src_cols > 1) & (src_cols < 62)
    assert interior.sum() > 1500
    assert np.abs(out_rgb[..., 0][interior] / 4.0 - src_cols[interior]).max() <= 1.5
    assert np.abs(out_rgb[..., 1][interior] / 4.0 - src_rows[interior]).max() <= 1.5
    flipped, _, _ = JointAugmentation(AugmentationConfig(hflip_p=1.0, color_p=0.0), seed=0)(rgb, depth, gt)
    np.testing.assert_array_equal(flipped, rgb[:, ::-1])


def test_colour_jitter_changes_rgb_only():
    rgb, depth, gt = _coordinate_frame()
    augment = JointAugmentation(AugmentationConfig(hflip_p=0.0, brightness=0.5, contrast=0.5, saturation=0.5,
                                                   hue=0.1, color_p=1.0), seed=1)
    out_rgb, out_depth, out_gt = augment(rgb, depth, gt)
    np.testing.assert_array_equal(out_depth, depth)
    np.testing.assert_array_equal(out_gt, gt)
    assert np.abs(out_rgb.astype(int) - rgb).mean() > 2


def test_crop_origin_anchors():
    assert crop_origin((375, 1242), (256, 1216), "bottom", None) == (119, 13)
    assert crop_origin((10, 10), (4, 4), "center", np.random.default_rng(0)) == (3, 3)
    rows = {crop_origin((10, 10), (4, 4), "random", np.random.default_rng(s))[0] for s in range(50)}
    assert rows == set(range(7))
    with pytest.raises(ValueError, match="crop 400x1216 is larger than the image 375x1242"):
        crop_origin((375, 1242), (400, 1216), "bottom", None)


def test_training_draws_a_fresh_corruption_evaluation_is_seeded(tmp_path):
    files = F.write_rgbd_folder(tmp_path, 5)
    dm = RGBDFolderDataModule(tmp_path, emulator=DropHalf(), seed=3, augment=False)
    train, val = dm.build_dataset("train"), dm.build_dataset("val")
    first, second = train[0]["depth"], train[0]["depth"]
    assert not torch.equal(first, second)
    sensor = (stored(files["frame_0004"]["depth"]) / 1000).astype(np.float32)
    expected = np.where(seeded_rng(3, 0).random(sensor.shape) < 0.5, 0.0, sensor)
    np.testing.assert_array_equal(val[0]["depth"][0].numpy(), expected)
    np.testing.assert_array_equal(val[0]["depth"][0].numpy(), expected)


def test_loader_batches_and_workers_draw_distinct_streams(tmp_path):
    F.write_rgbd_folder(tmp_path, 1)
    for number in range(1, 4):  # four identical frames: only the random streams can tell them apart
        for folder, suffix in (("rgb", ".jpg"), ("depth", ".png")):
            source = tmp_path / folder / f"frame_0000{suffix}"
            (tmp_path / folder / f"frame_000{number}{suffix}").write_bytes(source.read_bytes())
    (tmp_path / "splits").mkdir()
    (tmp_path / "splits" / "train.txt").write_text("frame_0000\nframe_0001\nframe_0002\nframe_0003\n")
    (tmp_path / "splits" / "val.txt").write_text("frame_0000\n")
    dm = RGBDFolderDataModule(tmp_path, emulator=DropHalf(), batch_size=2, num_workers=0)
    batch = next(iter(dm.train_dataloader()))
    assert batch["rgb"].shape == (2, 3, 48, 64) and batch["rgb"].dtype == torch.float32
    assert batch["depth"].shape == (2, 1, 48, 64) and batch["gt"].shape == (2, 1, 48, 64)
    assert 0.0 <= batch["rgb"].min() and batch["rgb"].max() <= 1.0 and len(batch["name"]) == 2
    assert dm.train_dataloader().persistent_workers is False
    dm = RGBDFolderDataModule(tmp_path, emulator=DropHalf(), batch_size=1, num_workers=2, augment=False)
    loader = dm.train_dataloader()
    assert loader.persistent_workers is True and loader.num_workers == 2
    masks = [batch["depth"][0, 0] > 0 for batch in loader]
    assert len(masks) == 4
    assert all(not torch.equal(masks[i], masks[j]) for i in range(4) for j in range(i + 1, 4))


def test_input_mode_and_emulator_errors(tmp_path):
    F.write_rgbd_folder(tmp_path, 5)
    with pytest.raises(ValueError, match="input_mode must be one of 'sensor', 'emulate_from_gt', "
                                         "'emulate_from_sensor', 'emulate_from_sensor_with_gt', got 'gt'"):
        RGBDFolderDataModule(tmp_path, input_mode="gt")
    for mode in ("sensor", "emulate_from_sensor_with_gt"):
        with pytest.raises(ValueError, match=f"RGB-D folder has no ground truth, so input_mode='{mode}' is impossible"):
            RGBDFolderDataModule(tmp_path, input_mode=mode)
    with pytest.raises(ValueError, match="emulator_kwargs are only used with an emulator name"):
        RGBDFolderDataModule(tmp_path, emulator=DropHalf(), emulator_kwargs={"rate": 0.1})
    with pytest.raises(ValueError, match="emulator must be a name for dmzoo.data.emulation.build_emulator or a "
                                         "callable, got int"):
        RGBDFolderDataModule(tmp_path, emulator=3)  # refused when built, before any split is read
    assert {cls.metric_kind for cls in (MatterportDataModule, ScanNetDataModule, NYUv2DataModule,
                                        RGBDFolderDataModule)} == {"indoor"}


def test_holdout_and_masked_bilinear_resize():
    assert holdout_indices(10, 0.2) == [2, 7] and holdout_indices(5, 0.1) == [4]
    assert len(holdout_indices(1000, 0.2)) == 200
    depth = np.array([[1.0, 1.0, 3.0, 3.0], [1.0, 1.0, 3.0, 3.0], [0.0, 0.0, 3.0, 3.0], [0.0, 0.0, 3.0, 3.0]],
                     np.float32)
    up = resize_depth(depth, (8, 8), "bilinear")
    assert set(np.unique(up[:, 7]).tolist()) == {3.0}  # right half: valid throughout
    assert up[7, 0] == 0.0 and up[0, 0] == 1.0  # holes stay holes, valid corners stay exact
    assert up[2, 3] == pytest.approx(0.75 * 1.0 + 0.25 * 3.0)  # footprint all valid: plain bilinear
    assert up[4, 3] == 0.0  # footprint (rows 1-2, cols 1-2) touches a hole: no blend with 0
    assert up[(up > 0) & (up < 1)].size == 0


def test_lightning_trainer_consumes_the_datamodule_and_records_its_arguments(tmp_path):
    import lightning as L

    F.write_rgbd_folder(tmp_path, 5)

    class Recorder(L.LightningModule):
        def __init__(self) -> None:
            super().__init__()
            self.weight = torch.nn.Parameter(torch.ones(()))
            self.seen: list[tuple[str, tuple[int, ...], int]] = []

        def training_step(self, batch, index):
            self.seen.append(("train", tuple(batch["depth"].shape), len(batch["name"])))
            return ((self.weight * batch["depth"] - batch["gt"]) ** 2).mean()

        def validation_step(self, batch, index):
            self.seen.append(("val", tuple(batch["depth"].shape), len(batch["name"])))

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=0.1)

    dm = RGBDFolderDataModule(tmp_path, emulator="uniform", emulator_kwargs={"num_points": 50}, batch_size=2,
                              depth_scale=1000.0)
    model = Recorder()
    trainer = L.Trainer(fast_dev_run=1, accelerator="cpu", logger=False, enable_progress_bar=False,
                        enable_model_summary=False, enable_checkpointing=False)
    trainer.fit(model, datamodule=dm)
    assert model.seen == [("train", (2, 1, 48, 64), 2), ("val", (1, 1, 48, 64), 1)]
    assert dm.hparams["depth_scale"] == 1000.0 and dm.hparams["emulator_kwargs"] == {"num_points": 50}


def test_collate_batch_matches_torch_default_collate():
    items = [{"rgb": torch.rand(3, 4, 5), "depth": torch.rand(1, 4, 5), "gt": torch.rand(1, 4, 5), "name": f"n{i}"}
             for i in range(3)]
    ours, reference = collate_batch(items), torch.utils.data.default_collate(items)
    assert ours.keys() == reference.keys() and ours["name"] == reference["name"] == ["n0", "n1", "n2"]
    for key in ("rgb", "depth", "gt"):
        assert ours[key].dtype == reference[key].dtype and torch.equal(ours[key], reference[key])
