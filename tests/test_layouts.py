"""Capture layouts: probe metres, intrinsics, pairing, confidence, stride and bad captures."""
from __future__ import annotations

import io
import re

import numpy as np
import pytest

from fixtures import captures as F
from dmzoo.data.folder import RGBDFolderDataModule
from dmzoo.data.io import DataError
from dmzoo.data.layouts import open_capture
from dmzoo.data.layouts.tum import associate
from dmzoo.data.verify import main as verify_main


def write(layout: str, tmp_path, **kwargs) -> F.Capture:
    return F.WRITERS[layout](tmp_path, **kwargs)


@pytest.mark.parametrize("layout", sorted(F.WRITERS))
def test_each_layout_reads_probe_metres_intrinsics_and_pairs(tmp_path, layout):
    capture = write(layout, tmp_path)
    source = open_capture(layout, capture.root, confidence_threshold=0, **capture.options)
    assert [source.name(i) for i in range(len(source))] == capture.names
    assert source.problems == []
    for i in range(len(source)):
        frame = source.read(i)
        assert frame.rgb.shape == (48, 64, 3) and frame.rgb.dtype == np.uint8
        assert frame.depth.shape == (48, 64) and frame.depth.dtype == np.float32
        assert frame.depth[F.PROBE] == pytest.approx(F.probe_metres(i), abs=1e-6)
        assert abs(int(np.median(frame.rgb)) - F.grey(i)) <= 3  # the colour of the same frame
        np.testing.assert_allclose(frame.intrinsics, capture.K_depth, rtol=1e-6)


@pytest.mark.parametrize("layout", sorted(F.WRITERS))
def test_every_layout_serves_the_no_ground_truth_training_of_the_fine_tune_config(tmp_path, layout):
    capture = write(layout, tmp_path, frames=3)
    datamodule = RGBDFolderDataModule(capture.root, layout=layout, emulator="felzenszwalb", batch_size=2,
                                      val_fraction=0.34)
    assert datamodule.input_mode == "emulate_from_sensor"
    batch = next(iter(datamodule.train_dataloader()))
    assert batch["rgb"].shape == (2, 3, 48, 64) and batch["gt"].shape == (2, 1, 48, 64)
    emulated, target = batch["depth"], batch["gt"]
    assert bool(((emulated == 0) | (emulated == target)).all())  # holes punched into the sensor depth
    assert 0 < int((emulated > 0).sum()) < int((target > 0).sum())


def test_tum_pairs_like_associate_py_and_skips_the_unpaired_depth(tmp_path):
    assert associate([1.0, 1.03], [1.015, 1.02, 1.06]) == [(1.0, 1.015), (1.03, 1.02)]
    assert associate([1.0, 1.03], [1.115, 1.12], offset=-0.1) == [(1.0, 1.115), (1.03, 1.12)]
    capture = F.write_tum(tmp_path, frames=2)
    source = open_capture("tum", capture.root)
    assert len(source) == 2  # depth.txt's extra stamp 0.5 s later has no colour partner


def test_tum_intrinsics_from_a_camera_name_or_a_file(tmp_path):
    capture = F.write_tum(tmp_path, frames=1, name="my_sequence")
    assert open_capture("tum", capture.root).read(0).intrinsics is None
    K = open_capture("tum", capture.root, camera="freiburg1").read(0).intrinsics
    np.testing.assert_allclose(K, F.pinhole(517.3, 516.5, 318.6, 255.3))
    calibration = tmp_path / "calibration.txt"
    calibration.write_text("# fx fy cx cy d0 d1 d2 d3 d4\n525.0 525.0 319.5 239.5 0.1 0 0 0 0\n")
    K = open_capture("tum", capture.root, intrinsics_file=calibration).read(0).intrinsics
    np.testing.assert_allclose(K, F.pinhole(525.0, 525.0, 319.5, 239.5))


def test_arkitscenes_takes_the_video_folder_or_its_frames_folder(tmp_path):
    capture = F.write_arkitscenes(tmp_path, frames=2)
    inner = open_capture("arkitscenes", capture.root / f"{F.ARKIT_VIDEO_ID}_frames")
    assert [inner.name(i) for i in range(len(inner))] == capture.names


def test_stride_and_seeking_read_the_right_video_frames(tmp_path):
    capture = F.write_stray(tmp_path, frames=6)
    strided = open_capture("stray", capture.root, stride=2)
    assert [strided.name(i) for i in range(len(strided))] == ["000000", "000002", "000004"]
    source = open_capture("stray", capture.root)
    for i in (5, 0, 3, 4, 1, 2):  # backwards seeks, forward decoding and a skip
        frame = source.read(i)
        assert abs(int(np.median(frame.rgb)) - F.grey(i)) <= 3
        assert frame.depth[F.PROBE] == pytest.approx(F.probe_metres(i))


def test_confidence_threshold_masks_depth_per_layout_default(tmp_path):
    capture = F.write_stray(tmp_path, frames=1)
    native = F.depth_metres(0, (48, 64))
    low, medium = native[:, -3] > 0, native[:, -2] > 0
    default = open_capture("stray", capture.root).read(0).depth  # threshold 1 drops level 0
    assert not default[:, -3].any() and np.array_equal(default[:, -2] > 0, medium)
    strict = open_capture("stray", capture.root, confidence_threshold=2).read(0).depth
    assert not strict[:, -2].any()
    everything = open_capture("stray", capture.root, confidence_threshold=0).read(0).depth
    assert np.array_equal(everything[:, -3] > 0, low)


def test_low_confidence_is_missing_in_the_input_and_the_training_target(tmp_path):
    capture = F.write_arkitscenes(tmp_path, frames=3)
    datamodule = RGBDFolderDataModule(capture.root, layout="arkitscenes", augment=False, val_fraction=0.34,
                                      emulator="uniform", emulator_kwargs={"num_points": 500})
    assert datamodule.input_mode == "emulate_from_sensor"
    datamodule.setup("fit")
    assert len(datamodule.datasets["train"]) == 2 and len(datamodule.datasets["val"]) == 1
    item = datamodule.datasets["train"][0]
    assert not item["gt"][0, :, -3].any() and not item["depth"][0, :, -3].any()
    assert item["gt"][0, :, -2].count_nonzero() > 0


def test_rgb_grid_upsamples_depth_without_new_values(tmp_path):
    capture = F.write_stray(tmp_path, frames=1)
    frame = open_capture("stray", capture.root, grid="rgb", confidence_threshold=0).read(0)
    assert frame.depth.shape == (120, 160) and frame.confidence.shape == (120, 160)
    stored = np.rint(F.depth_metres(0, (48, 64)) * 1000).astype(np.float32) / np.float32(1000)
    assert set(np.unique(frame.depth)) <= set(np.unique(stored))
    np.testing.assert_allclose(frame.intrinsics, F.pinhole(*F.STRAY_K_VIDEO))


def test_missing_depth_txt_names_the_file(tmp_path):
    capture = F.write_tum(tmp_path, frames=1)
    (capture.root / "depth.txt").unlink()
    with pytest.raises(DataError, match=rf"{capture.root / 'depth.txt'}: TUM file list does not exist"):
        RGBDFolderDataModule(capture.root, layout="tum").setup("fit")


def test_timestamps_beyond_the_tolerance_name_the_lists(tmp_path):
    capture = F.write_tum(tmp_path, frames=2)
    lines = (capture.root / "depth.txt").read_text().splitlines()
    shifted = [line if line.startswith("#") else f"{float(line.split()[0]) + 100:.6f} {line.split()[1]}"
               for line in lines]
    (capture.root / "depth.txt").write_text("\n".join(shifted) + "\n")
    with pytest.raises(DataError, match=r"depth.txt: no depth timestamp lies within 0.02 s of a colour "
                                        r"timestamp in .*rgb.txt \(the closest pair is 99.9\d\d s apart\)"):
        len(open_capture("tum", capture.root))


def test_truncated_video_names_the_file(tmp_path):
    capture = F.write_stray(tmp_path, frames=3)
    video = capture.root / "rgb.mp4"
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    out = io.StringIO()
    assert verify_main(["stray", str(capture.root)], out=out) == 1
    assert f"{video}: not a readable video" in out.getvalue() and "truncated" in out.getvalue()


def test_confidence_of_the_wrong_size_names_the_file(tmp_path):
    capture = F.write_stray(tmp_path, frames=1)
    bad = capture.root / "confidence" / "000000.png"
    F.write_png(bad, np.full((24, 32), 2, np.uint8))
    with pytest.raises(DataError, match=rf"{bad}: confidence map is 24x32 but its depth map .*000000.png is 48x64"):
        open_capture("stray", capture.root).read(0)


def test_unpaired_and_truncated_files_are_problems_with_their_paths(tmp_path):
    arkit = F.write_arkitscenes(tmp_path / "a", frames=2)
    pincam = next((arkit.root / f"{F.ARKIT_VIDEO_ID}_frames" / "lowres_wide_intrinsics").iterdir())
    pincam.unlink()
    source = open_capture("arkitscenes", arkit.root)
    assert len(source) == 1 and f"no intrinsics {pincam}" in str(source.problems[0])
    sens = F.write_sens(tmp_path / "s", frames=3)
    path = sens.root / "scene0000_00" / "scene0000_00.sens"
    path.write_bytes(path.read_bytes()[:-300])
    source = open_capture("scannet_sens", sens.root)
    assert len(source) == 2
    assert str(source.problems[0]) == (f"{path}: file ends inside frame 2 of 3; the .sens file is truncated, "
                                       "download it again")


def test_stride_applies_to_the_folder_layout_too(tmp_path):
    from fixtures import datasets

    datasets.write_rgbd_folder(tmp_path, count=10)
    datamodule = RGBDFolderDataModule(tmp_path, stride=2, val_fraction=0.2)
    names = []
    for split in ("train", "val"):
        source = datamodule.discover(split).source
        names += [source.name(i) for i in range(len(source))]
    assert sorted(names) == [f"frame_{n:04d}" for n in (0, 2, 4, 6, 8)]


def test_verify_data_knows_every_layout_by_name(tmp_path):
    capture = F.write_redwood(tmp_path, frames=5)
    out = io.StringIO()
    assert verify_main(["redwood", str(capture.root)], out=out) == 0, out.getvalue()
    assert "usable: no problems found." in out.getvalue()


def test_fine_tune_config_trains_on_a_capture_and_predict_writes_ply_with_its_intrinsics(tmp_path, capsys):
    from dmzoo.cli import main

    capture = F.write_tum(tmp_path, frames=6)
    runs = tmp_path / "runs"
    assert main(["fit", "--config", "recipes/configs/folder_finetune.yaml", "--data.init_args.root",
                 str(capture.root), "--data.init_args.layout", "tum", "--data.init_args.num_workers", "0",
                 "--data.init_args.batch_size", "2", "--model.init_args.model", "dm_lrn_b0",
                 "--model.init_args.pretrained", "false", "--trainer.max_epochs", "1",
                 "--trainer.accelerator", "cpu", "--trainer.enable_progress_bar", "false",
                 "--trainer.default_root_dir", str(runs)]) == 0
    checkpoint = runs / "checkpoints" / "last.ckpt"
    assert checkpoint.is_file()
    out = tmp_path / "predicted"
    assert main(["complete", "--checkpoint", str(checkpoint), "--input", str(capture.root), "--layout", "tum",
                 "--stride", "3", "--output", str(out)]) == 0
    assert f"wrote 2 frame(s) to {out}" in capsys.readouterr().out
    header = (out / f"{capture.names[3]}.ply").read_bytes()[:200]
    assert header.startswith(b"ply\n") and (out / f"{capture.names[0]}_depth.png").is_file()
    # Without intrinsics (no camera_intrinsic.json) the PNGs are written, and the missing PLY
    # files are said, with the fix.
    redwood = F.write_redwood(tmp_path / "redwood", frames=2)
    (redwood.root / "camera_intrinsic.json").unlink()
    bare = tmp_path / "bare"
    assert main(["complete", "--checkpoint", str(checkpoint), "--input", str(redwood.root),
                 "--layout", "redwood", "--output", str(bare)]) == 0
    assert "no PLY for 2 frame(s): the capture gives no intrinsics" in capsys.readouterr().err
    assert (bare / "000000_depth.png").is_file() and not list(bare.glob("*.ply"))


@pytest.mark.parametrize("layout", ["folder", "redwood", "folder_with_splits"])
def test_predict_takes_every_frame_while_validation_keeps_the_hold_out(tmp_path, layout):
    import lightning as L

    from fixtures import datasets
    from dmzoo.module import DepthCompletionSystem

    if layout == "redwood":
        F.write_redwood(tmp_path, frames=5)
        names = [f"{i:06d}" for i in range(5)]
    else:
        datasets.write_rgbd_folder(tmp_path, count=5)
        names = [f"frame_{i:04d}" for i in range(5)]
    if layout == "folder_with_splits":
        (tmp_path / "splits").mkdir()
        (tmp_path / "splits" / "train.txt").write_text("\n".join(names[:3]))
        (tmp_path / "splits" / "val.txt").write_text(names[3])
    dm = RGBDFolderDataModule(tmp_path, layout="redwood" if layout == "redwood" else "folder", emulator="uniform",
                              emulator_kwargs={"num_points": 50}, eval_batch_size=2)
    dm.setup("validate")
    assert [name for batch in dm.val_dataloader() for name in batch["name"]] == (
        [names[3]] if layout == "folder_with_splits" else [names[4]])  # 10 % of 5 frames: the fifth
    dm.setup("predict")
    assert [name for batch in dm.predict_dataloader() for name in batch["name"]] == names
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False)
    predicted = trainer.predict(DepthCompletionSystem(model="lrn_b0"), datamodule=dm)
    assert [name for batch in predicted for name in batch["name"]] == names
    assert all(batch["depth"].shape[-2:] == (48, 64) for batch in predicted)


# ------------------------------------------------------------------------------ folder layout
def _folder_frames(root):
    """rgb/a.png + depth/a.png (mm); rgb/seq/b.png at twice the depth's resolution + depth/seq/b.npy
    (metres); rgb/seq/c.png + depth/seq/c.tif (float metres). Returns the stored colour and depth."""
    import cv2

    from fixtures import datasets

    rng = np.random.default_rng(0)
    colour = {stem: rng.integers(0, 256, (12, 16, 3), dtype=np.uint8) for stem in ("a", "seq/b", "seq/c")}
    stored = {"a": datasets.depth_units(12, 16, 400, 5000), "seq/b": rng.uniform(0.5, 4.0, (12, 16)).astype(np.float32),
              "seq/c": rng.uniform(0.5, 4.0, (12, 16)).astype(np.float32)}
    stored["seq/b"][3, 4] = 0.0
    datasets.write_png_rgb(root / "rgb" / "a.png", colour["a"])
    datasets.write_png_rgb(root / "rgb" / "seq" / "b.png", colour["seq/b"].repeat(2, axis=0).repeat(2, axis=1))
    datasets.write_png_rgb(root / "rgb" / "seq" / "c.png", colour["seq/c"])
    datasets.write_png16(root / "depth" / "a.png", stored["a"])
    (root / "depth" / "seq").mkdir()
    np.save(root / "depth" / "seq" / "b.npy", stored["seq/b"])
    cv2.imwrite(str(root / "depth" / "seq" / "c.tif"), stored["seq/c"])
    return colour, stored


def test_folder_layout_reads_the_stored_values_of_every_file_type_and_sub_folder(tmp_path):
    colour, stored = _folder_frames(tmp_path)
    source = open_capture("folder", tmp_path, intrinsics=(20.0, 21.0, 7.5, 5.5))
    assert [source.name(i) for i in range(len(source))] == ["a", "seq/b", "seq/c"] and source.problems == []
    metres = {"a": stored["a"].astype(np.float32) / np.float32(1000), "seq/b": stored["seq/b"],
              "seq/c": stored["seq/c"]}  # integer files in millimetres, float files in metres
    for i, stem in enumerate(["a", "seq/b", "seq/c"]):
        frame = source.read(i)
        np.testing.assert_array_equal(frame.depth, metres[stem])
        # b's colour is 24 x 32, each pixel repeated 2 x 2: area averaging onto the depth grid restores it
        np.testing.assert_array_equal(frame.rgb, colour[stem])
        np.testing.assert_array_equal(frame.intrinsics, [[20.0, 0, 7.5], [0, 21.0, 5.5], [0, 0, 1]])
        assert frame.key == str(tmp_path / "rgb" / f"{stem}.png") and frame.confidence is None
    scaled = open_capture("folder", tmp_path, depth_scale=500)  # units per metre, for float files too
    np.testing.assert_array_equal(scaled.read(0).depth, stored["a"].astype(np.float32) / np.float32(500))
    np.testing.assert_array_equal(scaled.read(1).depth, stored["seq/b"] / np.float32(500))
    assert scaled.read(0).intrinsics is None
    on_colour = open_capture("folder", tmp_path, grid="rgb").read(1)  # depth onto the 24 x 32 colour grid
    np.testing.assert_array_equal(on_colour.depth, stored["seq/b"].repeat(2, axis=0).repeat(2, axis=1))
    exact = open_capture("folder", tmp_path, exact_sizes=True)
    with pytest.raises(DataError, match=re.escape(
            f"{tmp_path / 'depth' / 'seq' / 'b.npy'}: depth is 12x16 but its colour image "
            f"{tmp_path / 'rgb' / 'seq' / 'b.png'} is 24x32; they must have the same size")):
        exact.read(1)


def test_folder_layout_lists_unpaired_and_doubled_files_and_reads_the_others(tmp_path):
    from fixtures import datasets

    _folder_frames(tmp_path)
    datasets.write_png_rgb(tmp_path / "rgb" / "lonely.jpg", np.zeros((12, 16, 3), np.uint8))
    datasets.write_png16(tmp_path / "depth" / "orphan.png", np.ones((12, 16), np.uint16))
    datasets.write_png16(tmp_path / "depth" / "a.tif", np.ones((12, 16), np.uint16))
    (tmp_path / "depth" / "notes.txt").write_text("not a depth map")
    source = open_capture("folder", tmp_path)
    assert [source.name(i) for i in range(len(source))] == ["a", "seq/b", "seq/c"]
    depth, rgb = tmp_path / "depth", tmp_path / "rgb"
    assert [str(problem) for problem in source.problems] == [
        f"{depth / 'a.tif'}: same stem as {depth / 'a.png'}; keep one file per frame",
        f"{rgb / 'lonely.jpg'}: colour image has no depth map {depth / 'lonely'}.(png|tif|tiff|npy)",
        f"{depth / 'orphan.png'}: depth map has no colour image {rgb / 'orphan'}.(jpg|jpeg|png)"]
    listed = open_capture("folder", tmp_path, stems=["seq/c", "gone", "a", "seq/b"], stride=2)
    assert [listed.name(i) for i in range(len(listed))] == ["seq/c", "seq/b"]  # the list's order, every 2nd frame
    assert [str(problem) for problem in listed.problems] == [
        f"{depth / 'a.tif'}: same stem as {depth / 'a.png'}; keep one file per frame",
        f"{rgb / 'gone'}: listed stem has no colour image .(jpg|jpeg|png)"]


def test_folder_layout_ground_truth_is_read_on_the_frames_grid_and_checked_against_the_depth(tmp_path):
    from fixtures import datasets

    _, stored = _folder_frames(tmp_path)
    gt = datasets.depth_units(12, 16, 400, 5000, seed=1)
    datasets.write_png16(tmp_path / "gt" / "a.png", gt)
    (tmp_path / "gt" / "seq").mkdir()
    np.save(tmp_path / "gt" / "seq" / "b.npy", np.ones((12, 16), np.float32))
    source = open_capture("folder", tmp_path, with_gt=True, gt_scale=2000, image_size=(6, 8))
    assert source.has_gt and [source.name(i) for i in range(len(source))] == ["a", "seq/b"]
    assert [str(problem) for problem in source.problems] == [
        f"{tmp_path / 'rgb' / 'seq' / 'c.png'}: colour image has no ground truth {tmp_path / 'gt' / 'seq' / 'c'}"
        ".(png|tif|tiff|npy)"]
    sample = source.load(0)
    centres = np.ix_(2 * np.arange(6) + 1, 2 * np.arange(8) + 1)  # 12 x 16 -> 6 x 8, centre-nearest
    np.testing.assert_array_equal(sample.gt, (gt.astype(np.float32) / np.float32(2000))[centres])
    np.testing.assert_array_equal(sample.sensor, (stored["a"].astype(np.float32) / np.float32(1000))[centres])
    np.save(tmp_path / "gt" / "seq" / "b.npy", np.ones((12, 12), np.float32))
    with pytest.raises(DataError, match=re.escape(f"{tmp_path / 'gt' / 'seq' / 'b.npy'}: depth is 12x12 but its "
                                                  f"colour image {tmp_path / 'depth' / 'seq' / 'b.npy'} is 12x16")):
        source.load(1)
    assert open_capture("folder", tmp_path).load(0).gt is None  # ground truth only when asked for


def test_folder_layout_errors_name_the_folder_or_option_and_the_fix(tmp_path):
    from dmzoo.inference import predict_capture
    from dmzoo.module import DepthCompletionSystem

    with pytest.raises(DataError, match=re.escape(f"{tmp_path / 'absent'}: RGB-D folder does not exist; pass the "
                                                  "folder holding rgb/ and depth/")):
        open_capture("folder", tmp_path / "absent")
    (tmp_path / "rgb").mkdir()
    with pytest.raises(DataError, match=re.escape(f"{tmp_path / 'depth'}: depth folder does not exist; put the depth "
                                                  "maps in <root>/depth/, each with its colour image's stem")):
        len(open_capture("folder", tmp_path))
    (tmp_path / "depth").mkdir()
    with pytest.raises(DataError, match=re.escape(f"{tmp_path / 'gt'}: ground-truth folder does not exist")):
        len(open_capture("folder", tmp_path, with_gt=True))
    with pytest.raises(ValueError, match=re.escape("depth_scale and gt_scale must be positive (stored units per "
                                                   "metre), got -1, None")):
        open_capture("folder", tmp_path, depth_scale=-1)
    with pytest.raises(ValueError, match=re.escape("intrinsics must be (fx, fy, cx, cy), a 3x3 matrix or a file, "
                                                   "got shape (2,)")):
        open_capture("folder", tmp_path, intrinsics=(1.0, 2.0))
    with pytest.raises(DataError, match="intrinsics: the matrix given has focal lengths fx=0, fy=1"):
        open_capture("folder", tmp_path, intrinsics=(0.0, 1.0, 0.0, 0.0))
    (tmp_path / "calib.txt").write_text("525 526 319.5 239.5\n")
    np.testing.assert_array_equal(open_capture("folder", tmp_path, intrinsics=tmp_path / "calib.txt").K,
                                  [[525, 0, 319.5], [0, 526, 239.5], [0, 0, 1]])
    with pytest.raises(DataError, match=re.escape(f"{tmp_path}: no frames to predict in this folder capture")):
        predict_capture(DepthCompletionSystem(model="lrn_b0"), open_capture("folder", tmp_path), tmp_path / "out")
