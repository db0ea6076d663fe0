"""NYUv2 raw frames: synchronisation, the Kinect PGM and metres, registration, splits, test set."""
from __future__ import annotations

import io
import multiprocessing
import os
import random
import re

import cv2
import numpy as np
import pytest
from PIL import Image

from fixtures import datasets as F
from fixtures import nyuv2_raw as RF
from dmzoo.data import NYUv2DataModule, NYUv2RawDataModule, read_raw_pair, register_depth
from dmzoo.data import nyuv2_raw as R
from dmzoo.data.io import DataError
from dmzoo.data.nyuv2 import PAPER_CROP, crop_and_resize
from dmzoo.data.registry import get_datamodule
from dmzoo.data.verify import main as verify_main

# camera_params.m of the NYU Depth V2 toolbox, as written there (independent of the module's copy).
TOOLBOX = dict(fx_rgb=5.1885790117450188e+02, fy_rgb=5.1946961112127485e+02, cx_rgb=3.2558244941119034e+02,
               cy_rgb=2.5373616633400465e+02, fx_d=5.8262448167737955e+02, fy_d=5.8269103270988637e+02,
               cx_d=3.1304475870804731e+02, cy_d=2.3844389626620386e+02, t_x=2.5031875059141302e-02,
               t_z=-2.9342312935846411e-04, t_y=6.6238747008330102e-04)
KC_RGB = [2.0796615318809061e-01, -5.8613825163911781e-01, 7.2231363135888329e-04, 1.0479627195765181e-03,
          4.9856986684705107e-01]
KC_D = [-9.9897236553084481e-02, 3.9065324602765344e-01, 1.9290592870229277e-03, -1.9422022475975055e-03,
        -5.1031725053400578e-01]
R_WRITTEN = [9.9997798940829263e-01, 5.0518419386157446e-03, 4.3011152014118693e-03, -5.0359919480810989e-03,
             9.9998051861143999e-01, -3.6879781309514218e-03, -4.3196624923060242e-03, 3.6662365748484798e-03,
             9.9998394948385538e-01]


@pytest.fixture(scope="module")
def raw_root(tmp_path_factory):
    return RF.write_nyuv2_raw(tmp_path_factory.mktemp("nyu_raw") / "raw")


def _labelled(root, scenes=("kitchen_0003", "bedroom_0001", "kitchen_0003", "bedroom_0001")):
    fixture = F.write_nyuv2_labeled(root, count=4, train=(1, 3), test=(2, 4))
    if scenes is not None:
        RF.write_labeled_scenes(root / "nyu_depth_v2_labeled.mat", list(scenes))
    return fixture


def test_synchronisation_keeps_exactly_the_pairs_nearer_than_max_time_diff(raw_root):
    kept = []
    for scene, pairs in RF.KEPT.items():
        frames, problems = R.synchronised_frames(raw_root.root / scene)
        assert problems == []
        assert [(f.depth, f.rgb) for f in frames] == [(raw_root.depth[_depth_name(raw_root, scene, d)],
                                                       raw_root.rgb[scene][c]) for d, c in pairs]
        kept += [f.name for f in frames]
    assert sorted(kept) == raw_root.kept and len(kept) == 7
    frames, _ = R.synchronised_frames(raw_root.root / "bedroom_0001", max_time_diff=0.013)
    assert len(frames) == 3 and frames[1].time_diff == pytest.approx(0.012, abs=1e-6)  # depth 1 now in


def _depth_name(fixture, scene, index):
    return sorted((k for k in fixture.depth if k.startswith(scene + "/")), key=lambda k: float(k.split("-")[1]))[index]


def test_match_nearest_moves_forward_and_ties_go_to_the_later_colour_frame():
    assert R.match_nearest([0.0, 0.5, 0.9, 2.0], [0.1, 0.4, 0.6, 1.0]) == [
        (0, pytest.approx(0.1)), (2, pytest.approx(0.1)), (3, pytest.approx(0.1)), (3, pytest.approx(1.0))]


def test_kinect_pgm_is_read_with_its_bytes_swapped_and_metres_are_exact(tmp_path):
    values = np.full((480, 640), 258, np.uint16)  # 0x0102: a standard (big-endian) reader sees 513
    values[0, :6] = [600, 1000, 1090, 2047, 1093, 0]
    path = RF.write_kinect_pgm(tmp_path / "d-1.000000-1.pgm", values)
    raw = R.read_kinect_pgm(path)
    assert raw.dtype == np.uint16 and raw.shape == (480, 640)
    np.testing.assert_array_equal(raw, values)
    assert np.asarray(Image.open(path))[1, 0] == 513  # the file really is non-standard
    metres = R.raw_to_metres(raw[0, :6])
    assert metres.dtype == np.float32
    assert metres[0] == np.float32(351.3 / (1092.5 - 600)) and metres[1] == np.float32(351.3 / 92.5)
    assert metres[2] == 10.0                         # 351.3 / 2.5 = 140.5 m, capped at 10 m
    assert metres[3] == 0.0 and metres[4] == 0.0     # 2047 (no reading) and 1093: not positive
    assert metres[5] == np.float32(351.3 / 1092.5)


def _distorted(u, v, fx, fy, cx, cy, kc):
    """Bouguet's model by hand: the distorted pixel of undistorted pixel (u, v), 0-based."""
    x, y = (u - cx) / fx, (v - cy) / fy
    r2 = x * x + y * y
    radial = 1 + kc[0] * r2 + kc[1] * r2 ** 2 + kc[4] * r2 ** 3
    xd = x * radial + 2 * kc[2] * x * y + kc[3] * (r2 + 2 * x * x)
    yd = y * radial + kc[2] * (r2 + 2 * y * y) + 2 * kc[3] * x * y
    return fx * xd + cx, fy * yd + cy


def test_depth_undistortion_samples_the_distorted_position_and_drops_holes():
    rows, cols = np.mgrid[0:480, 0:640].astype(np.float64)
    xd, yd = _distorted(cols, rows, TOOLBOX["fx_d"], TOOLBOX["fy_d"], TOOLBOX["cx_d"], TOOLBOX["cy_d"], KC_D)
    interior = (xd > 1) & (xd < 638) & (yd > 1) & (yd < 478)
    ramp = 700 + 0.3 * cols + 0.2 * rows  # bilinear interpolation of a plane is exact
    ramp[240, 320] = 2047
    out = R.undistort_raw_depth(ramp)
    near_hole = (np.abs(xd - 320) < 1) & (np.abs(yd - 240) < 1)
    assert 1 <= near_hole.sum() <= 4
    np.testing.assert_array_equal(out[near_hole], 2047.0)
    good = interior & ~near_hole
    np.testing.assert_allclose(out[good], (700 + 0.3 * xd + 0.2 * yd)[good], atol=2e-4)
    assert (R.undistort_raw_depth(np.full((480, 640), 599.0)) == 2047).all()  # below 600: dropped


def _toolbox_registration():
    """K_depth, K_rgb, T_rgb_from_depth for register_depth, built from camera_params.m as MATLAB reads it.

    ``R = inv(R')`` of ``-[...]`` reshaped column-major; points move by ``R p + [t_x; t_z; t_y]``
    and project with 1-based pixels (``meshgrid(1:W)``), i.e. principal points - 1 on a 0-based
    grid. The toolbox's transform sends points to z < 0; -T projects the same, with z > 0.
    """
    written = -np.reshape(R_WRITTEN, (3, 3), order="F")
    rotation = np.linalg.inv(written.T)
    transform = np.eye(4)
    transform[:3, :3] = -rotation
    transform[:3, 3] = -np.array([TOOLBOX["t_x"], TOOLBOX["t_z"], TOOLBOX["t_y"]])
    k_depth = np.array([[TOOLBOX["fx_d"], 0, TOOLBOX["cx_d"] - 1], [0, TOOLBOX["fy_d"], TOOLBOX["cy_d"] - 1],
                        [0, 0, 1]])
    k_rgb = np.array([[TOOLBOX["fx_rgb"], 0, TOOLBOX["cx_rgb"] - 1], [0, TOOLBOX["fy_rgb"], TOOLBOX["cy_rgb"] - 1],
                      [0, 0, 1]])
    return k_depth, k_rgb, transform


def test_read_raw_pair_registers_with_the_toolbox_parameters(raw_root):
    name = raw_root.kept[0]
    scene = name.split("/")[0]
    frame = next(f for f in R.synchronised_frames(raw_root.root / scene)[0] if f.name == name)
    rgb, depth = read_raw_pair(frame.rgb, frame.depth)
    k_depth, k_rgb, transform = _toolbox_registration()
    metres = R.raw_to_metres(R.undistort_raw_depth(raw_root.raw[name]))
    expected = np.minimum(register_depth(metres, k_depth, k_rgb, transform, (480, 640)), 10)
    assert depth.dtype == np.float32 and depth.shape == (480, 640)
    np.testing.assert_array_equal(depth, expected)
    assert 0.7 < (depth > 0).mean() < 0.95   # the undistorted border and the hole block are empty
    assert depth[depth > 0].min() >= R.raw_to_metres(np.array([700]))[0] * 0.99
    stored = np.asarray(Image.open(frame.rgb))
    camera = np.array([[TOOLBOX["fx_rgb"], 0, TOOLBOX["cx_rgb"]], [0, TOOLBOX["fy_rgb"], TOOLBOX["cy_rgb"]], [0, 0, 1]])
    reference = cv2.undistort(stored, camera, np.array(KC_RGB)).astype(int)
    rows, cols = np.mgrid[0:480, 0:640].astype(np.float64)
    xd, yd = _distorted(cols, rows, TOOLBOX["fx_rgb"], TOOLBOX["fy_rgb"], TOOLBOX["cx_rgb"], TOOLBOX["cy_rgb"], KC_RGB)
    inside = (xd >= 0) & (xd <= 639) & (yd >= 0) & (yd <= 479)  # OpenCV blends the border with black
    assert rgb.dtype == np.uint8 and np.abs(rgb.astype(int) - reference)[inside].max() <= 1
    outside = (xd < -1) | (xd > 640) | (yd < -1) | (yd > 480)
    assert outside.any() and (rgb[outside] == 0).all()
    assert np.abs(rgb.astype(int) - stored.astype(int)).max() > 10  # it was undistorted


def test_corrupt_raw_files_name_the_file_and_the_fix(tmp_path):
    values = RF.kinect_raw_depth(0)
    truncated = F.truncate_file(RF.write_kinect_pgm(tmp_path / "d-1.0-1.pgm", values))
    with pytest.raises(DataError, match=rf"{truncated}: truncated, .* re-extract this scene"):
        R.read_kinect_pgm(truncated)
    eight_bit = RF.write_kinect_pgm(tmp_path / "d-2.0-2.pgm", values.astype(np.uint8).astype(np.uint16), maxval=255)
    with pytest.raises(DataError, match="8-bit PGM"):
        R.read_kinect_pgm(eight_bit)
    with pytest.raises(DataError, match="does not exist"):
        R.read_kinect_pgm(tmp_path / "d-3.0-3.pgm")
    (tmp_path / "d-4.0-4.pgm").write_bytes(b"P6\n640 480\n255\n")
    with pytest.raises(DataError, match="not a binary PGM"):
        R.read_kinect_pgm(tmp_path / "d-4.0-4.pgm")
    ppm = F.truncate_file(RF.write_ppm(tmp_path / "r-1.0-1.ppm", np.zeros((480, 640, 3), np.uint8)))
    with pytest.raises(DataError, match=rf"{ppm}: corrupt or truncated image"):
        read_raw_pair(ppm, RF.write_kinect_pgm(tmp_path / "d-5.0-5.pgm", values))


def test_indexing_reads_file_names_only(raw_root, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("indexing must not read frames")

    monkeypatch.setattr(R, "read_raw_pair", refuse)
    data = NYUv2RawDataModule(raw_root.root, val_fraction=0.3)
    data.setup("fit")
    assert (len(data.datasets["train"]), len(data.datasets["val"])) == (5, 2)
    assert get_datamodule("nyuv2_raw") is NYUv2RawDataModule


def test_validation_holds_out_a_seeded_share_like_the_authors(raw_root):
    def split(seed):
        data = NYUv2RawDataModule(raw_root.root, val_fraction=0.3, split_seed=seed)
        sources = [data.discover(s).source for s in ("train", "val")]
        return [[source.name(i) for i in range(len(source))] for source in sources]

    for seed in (0, 1):
        names = list(raw_root.kept)
        random.Random(seed).shuffle(names)
        expected_val = sorted(names[:2])  # int(0.3 * 7) = 2
        train, val = split(seed)
        assert val == expected_val and train == sorted(set(raw_root.kept) - set(expected_val))
        assert split(seed) == [train, val]  # same seed, same split
    assert len(NYUv2RawDataModule(raw_root.root).discover("val").source) == 0  # int(0.05 * 7)


def test_training_emulates_holes_in_the_raw_depth_which_is_the_target(raw_root):
    data = NYUv2RawDataModule(raw_root.root, val_fraction=0.3, augment=False)
    assert data.emulator_spec == "felzenszwalb"
    assert data.mode_for("train") == data.mode_for("val") == "emulate_from_sensor" and data.mode_for("test") == "sensor"
    data.setup("fit")
    train = data.datasets["train"]
    frame = train.source.frames[0]
    rgb, depth = read_raw_pair(frame.rgb, frame.depth)
    rgb, (target,) = crop_and_resize(rgb, (depth,), PAPER_CROP, (256, 320), "bilinear")
    item = train[0]
    np.testing.assert_array_equal(item["gt"][0].numpy(), target)
    np.testing.assert_array_equal(item["rgb"].numpy(), rgb.transpose(2, 0, 1) / np.float32(255))
    inputs = item["depth"][0].numpy()
    assert ((inputs == 0) | (inputs == target)).all() and (inputs > 0).sum() < (target > 0).sum()
    val = data.datasets["val"]
    np.testing.assert_array_equal(val[0]["depth"].numpy(), val[0]["depth"].numpy())  # seeded corruption


def test_test_split_needs_labelled_root(raw_root):
    data = NYUv2RawDataModule(raw_root.root)
    assert data.splits == ("train", "val")
    with pytest.raises(DataError, match="the test split is the 654 labeled test frames: pass labelled_root"):
        data.setup("test")
    with pytest.raises(ValueError, match="exclude_test_scenes=True needs labelled_root"):
        NYUv2RawDataModule(raw_root.root, exclude_test_scenes=True)
    with pytest.raises(ValueError, match="input_mode must be 'emulate_from_sensor'"):
        NYUv2RawDataModule(raw_root.root, input_mode="sensor")


def test_labelled_test_frames_and_test_scenes_left_out_of_training(raw_root, tmp_path):
    _labelled(tmp_path)
    data = NYUv2RawDataModule(raw_root.root, labelled_root=tmp_path, val_fraction=0.3)
    assert data.splits == ("train", "val", "test") and data.test_scenes() == {"bedroom_0001"}
    data.setup("test")
    test = data.datasets["test"]
    assert [test.source.name(i) for i in range(len(test))] == ["labeled/0002", "labeled/0004"]
    labeled = NYUv2DataModule(tmp_path, protocol="semi_dense")
    labeled.setup("test")
    for index in range(len(test)):
        ours, theirs = test[index], labeled.datasets["test"][index]
        assert all(np.array_equal(ours[key], theirs[key]) for key in ("rgb", "depth", "gt"))
    frames = data.index()[0]
    assert {f.name.split("/")[0] for f in frames} == {"kitchen_0003"} and len(frames) == 5
    everything = NYUv2RawDataModule(raw_root.root, labelled_root=tmp_path, exclude_test_scenes=False)
    assert len(everything.index()[0]) == 7


def test_labelled_file_without_scenes_cannot_exclude_test_scenes(raw_root, tmp_path):
    _labelled(tmp_path, scenes=None)
    data = NYUv2RawDataModule(raw_root.root, labelled_root=tmp_path)
    with pytest.raises(DataError, match="variable 'scenes' is missing; .* pass exclude_test_scenes=False"):
        data.setup("fit")
    assert len(NYUv2RawDataModule(raw_root.root, labelled_root=tmp_path, exclude_test_scenes=False).index()[0]) == 7


def test_scene_parts_count_as_their_scene():
    assert R.scene_of("bookstore_0001d") == "bookstore_0001"
    assert R.scene_of("living_room_0038") == "living_room_0038"


def test_bad_layouts_are_problems_naming_the_file(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no scene folder with d-\\*.pgm and r-\\*.ppm frames"):
        NYUv2RawDataModule(tmp_path).setup("fit")
    scene = tmp_path / "office_0001"
    scene.mkdir()
    RF.write_kinect_pgm(scene / "d-1294886362.000000-1.pgm", RF.kinect_raw_depth(0))
    (scene / "r-12x.ppm").write_bytes(b"")
    with pytest.raises(DataError) as error:
        NYUv2RawDataModule(tmp_path).setup("fit")
    assert f"{scene / 'r-12x.ppm'}: file name is not <d|r>-<timestamp>-<n>.<pgm|ppm>" in str(error.value)
    assert f"{scene}: 1 depth frames but no colour frame r-*.ppm" in str(error.value)


def test_verify_data_reads_the_raw_root(raw_root, tmp_path):
    _labelled(tmp_path)
    out = io.StringIO()
    status = verify_main(["nyuv2_raw", str(raw_root.root), "-o", "val_fraction=0.3", "-o",
                          f"labelled_root={tmp_path}", "-o", f"cache_dir={tmp_path / 'cache'}", "--limit", "1"],
                         out=out)
    text = out.getvalue()
    assert status == 0, text
    rows = {line.split()[0]: line.split()[1:5] for line in text.splitlines()[2:5]}
    assert rows == {"train": ["4", "1", "1", "0"], "val": ["1", "1", "1", "0"], "test": ["2", "1", "1", "0"]}
    assert "frame sizes (H x W) after loading: 256x320" in text
    assert len(_cache_files(tmp_path / "cache")) == 2  # the raw frames read (train and val) are now cached


def _cache_files(folder):
    return sorted(path.relative_to(folder).as_posix() for path in folder.rglob("*") if path.is_file())


def test_cache_dir_serves_each_frame_exactly_as_processed_without_processing_it_again(raw_root, tmp_path, monkeypatch):
    plain = NYUv2RawDataModule(raw_root.root, val_fraction=0.3).discover("train").source
    cached = NYUv2RawDataModule(raw_root.root, val_fraction=0.3, cache_dir=tmp_path / "cache")
    source = cached.discover("train").source
    first = [source.load(i) for i in (0, 1)]
    files = _cache_files(tmp_path / "cache")
    assert len(files) == 2 and all(re.fullmatch(r"([0-9a-f]{2})/\1[0-9a-f]{30}\.npz", f) for f in files)
    references = [plain.load(i) for i in (0, 1)]
    monkeypatch.setattr(R, "read_raw_pair", lambda *args: pytest.fail("a cached frame was processed again"))
    for index, (before, reference) in enumerate(zip(first, references)):
        again = source.load(index)
        assert again.name == reference.name and again.key == reference.key
        assert again.rgb.dtype == np.uint8 and again.sensor.dtype == np.float32
        np.testing.assert_array_equal(again.rgb, reference.rgb)
        np.testing.assert_array_equal(again.sensor, reference.sensor)
        np.testing.assert_array_equal(again.sensor, before.sensor)
    cached.setup("fit")
    np.testing.assert_array_equal(cached.datasets["train"][0]["gt"][0].numpy(), references[0].sensor)


def test_cache_key_holds_the_settings_and_the_source_files(tmp_path):
    fixture = RF.write_nyuv2_raw(tmp_path / "raw")
    cache = tmp_path / "cache"
    source = NYUv2RawDataModule(fixture.root, cache_dir=cache, val_fraction=0).discover("train").source
    small = NYUv2RawDataModule(fixture.root, cache_dir=cache, val_fraction=0,
                               image_size=(128, 160)).discover("train").source
    assert source.load(0).sensor.shape == (256, 320) and small.load(0).sensor.shape == (128, 160)
    assert len(_cache_files(cache)) == 2  # one entry per setting, side by side
    frame = source.frames[0]
    changed = fixture.raw[frame.name].copy()
    changed[changed != 2047] += 40  # every reading farther away
    RF.write_kinect_pgm(frame.depth, changed)
    os.utime(frame.depth, ns=(1, 1))  # a new modification time, whatever the clock's resolution
    reread = source.load(0)
    rgb, depth = read_raw_pair(frame.rgb, frame.depth)
    np.testing.assert_array_equal(reread.sensor, crop_and_resize(rgb, (depth,), PAPER_CROP, (256, 320),
                                                                 "bilinear")[1][0])
    assert len(_cache_files(cache)) == 3


def test_damaged_or_foreign_cache_files_are_recomputed_and_rewritten(raw_root, tmp_path):
    source = NYUv2RawDataModule(raw_root.root, cache_dir=tmp_path, val_fraction=0).discover("train").source
    expected = [source.load(i).sensor for i in (0, 1)]
    first, second = (source.cache.path(source.cache.key(source.frames[i])) for i in (0, 1))
    F.truncate_file(first)
    second.write_bytes(first.read_bytes())  # a file of another frame (and truncated) at this path
    assert source.cache.load(source.frames[0]) is None and source.cache.load(source.frames[1]) is None
    for index in (0, 1):
        np.testing.assert_array_equal(source.load(index).sensor, expected[index])
        np.testing.assert_array_equal(source.cache.load(source.frames[index])[1], expected[index])


def test_cache_is_safe_with_several_workers_writing_at_once(raw_root, tmp_path):
    data = NYUv2RawDataModule(raw_root.root, cache_dir=tmp_path, val_fraction=0, batch_size=2, num_workers=2,
                              persistent_workers=False, emulator="none", drop_last=False)
    loader = data.train_dataloader()
    dataset = data.datasets["train"]
    context = multiprocessing.get_context("fork")
    with context.Pool(2) as pool:  # two processes fill the same empty cache with the same frames
        pool.map(dataset.source.load, [index for index in range(len(dataset)) for _ in range(2)])
    files = _cache_files(tmp_path)
    assert len(files) == len(dataset) == 7 and not any(".partial" in f for f in files)
    plain = NYUv2RawDataModule(raw_root.root, val_fraction=0).discover("train").source
    served = [sample for batch in loader for sample in zip(batch["name"], batch["gt"])]
    assert len(served) == 7
    for name, gt in served:
        index = next(i for i in range(len(plain)) if plain.name(i) == name)
        np.testing.assert_array_equal(gt[0].numpy(), plain.load(index).sensor)


def test_unwritable_cache_dir_names_the_file_and_the_fix(raw_root, tmp_path):
    blocked = tmp_path / "cache"
    blocked.write_text("a file where the cache folder should be")
    source = NYUv2RawDataModule(raw_root.root, cache_dir=blocked, val_fraction=0).discover("train").source
    with pytest.raises(OSError, match=rf"{blocked}/[0-9a-f]{{2}}/.*\.npz: cannot write the NYUv2 raw frame cache "
                                      rf".* free space in cache_dir {blocked}, make it writable, or pass cache_dir=None"):
        source.load(0)
