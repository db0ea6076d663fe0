"""Hostile inputs and faults (#13): crafted checkpoints, kills during saves, wrong units, odd dtypes,
unwritable outputs. Each test pins the behaviour that replaced a silent or dangerous one."""
import errno
import logging
import os
import random
import re
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

from fixtures import datasets as F
from dmzoo import DepthCompletionSystem, complete, create_model
from dmzoo.atomic import atomic_paths, write_atomically
from dmzoo.checkpoint_io import CheckpointError, newest_intact_checkpoint, read_lightning_checkpoint
from dmzoo.cli import main
from dmzoo.data.folder import RGBDFolderDataModule
from dmzoo.data.io import DataError, read_depth_array
from dmzoo.data.sample import MotorcycleDataModule
from dmzoo.inference import predict_folder

CONFIGS = Path(__file__).resolve().parents[1] / "recipes" / "configs"
SAMPLE = str(CONFIGS / "sample.yaml")
SRC = str(Path(__file__).resolve().parents[1] / "src")


class Payload:
    """Unpickling this runs code: it writes ``marker``."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


def write_checkpoint(path: Path, model: str = "lrn_b0", extra: dict | None = None, **hparams) -> Path:
    """A Lightning checkpoint of an untrained ``DepthCompletionSystem`` (no Trainer needed)."""
    torch.manual_seed(0)
    module = DepthCompletionSystem(model=model)
    saved = {"epoch": 0, "global_step": 0, "pytorch-lightning_version": L.__version__,
             "state_dict": module.state_dict(),
             "hyper_parameters": {**dict(module.hparams), "_class_path": "dmzoo.module.DepthCompletionModule",
                                  **hparams}}
    torch.save({**saved, **(extra or {})}, path)
    return path


# ------------------------------------------------------------------------------------- security
def test_a_crafted_checkpoint_runs_no_code_through_any_entry_point(tmp_path, capsys):
    marker = tmp_path / "payload_ran"
    crafted = write_checkpoint(tmp_path / "crafted.ckpt", extra={"payload": Payload(marker)})
    frames = tmp_path / "frames"
    F.write_rgbd_folder(frames, 1)
    rgb, depth = np.zeros((32, 48, 3), np.uint8), np.full((32, 48), 2.0, np.float32)

    for load in (lambda: DepthCompletionSystem.load_from_checkpoint(crafted),
                 lambda: DepthCompletionSystem.load_from_checkpoint(crafted, model="lrn_b0", weights_only=False),
                 lambda: complete(rgb, depth, crafted)):
        with pytest.raises(CheckpointError, match=r"crafted\.ckpt. was not loaded: it refers to \S*exec"):
            load()
    for command in (["complete", "--checkpoint", str(crafted), "--input", str(frames), "--output", str(tmp_path / "o")],
                    ["export", "--checkpoint", str(crafted), "--format", "torchscript"],
                    ["test", "--config", SAMPLE, "--ckpt_path", str(crafted)],
                    ["fit", "--config", SAMPLE, "--ckpt_path", str(crafted)]):
        assert main(command) == 2, command
        assert "crafted.ckpt" in capsys.readouterr().err
    torch.save({"conv_stem.weight": torch.zeros(1), "payload": Payload(marker)}, tmp_path / "encoder.pth")
    authors = tmp_path / "authors.pth"
    torch.save({"model": {"model.stem.0.weight": torch.zeros(1)}, "payload": Payload(marker)}, authors)
    for load in (lambda: create_model("lrn_b0", pretrained=str(tmp_path / "encoder.pth")),
                 lambda: create_model("lrn_b0", checkpoint_path=crafted),
                 lambda: create_model("lrn_b0", checkpoint_path=authors),
                 lambda: DepthCompletionSystem(model="lrn_b0", init_weights=str(authors))):
        with pytest.raises(CheckpointError, match=r"was not loaded: it refers to \S*exec"):
            load()
    assert main(["convert", str(authors), str(tmp_path / "converted.ckpt")]) == 2
    assert "authors.pth" in capsys.readouterr().err
    assert not marker.exists()


def test_a_planted_segmentation_cache_file_runs_no_code(tmp_path):
    from dmzoo.data.emulation import FelzenszwalbSegmenter, SegmentationCache

    marker = tmp_path / "payload_ran"
    cache = SegmentationCache(directory=tmp_path / "cache")
    segmenter, rgb = FelzenszwalbSegmenter(), F.smooth_rgb(24, 32)
    expected = cache.segments(segmenter, rgb, key="frame").labels
    (planted,) = (tmp_path / "cache").glob("*.npz")
    np.savez(planted, labels=np.array([Payload(marker)], dtype=object), areas=np.zeros(1), fingerprint=np.zeros(1))
    np.testing.assert_array_equal(SegmentationCache(directory=tmp_path / "cache").segments(segmenter, rgb, "frame").labels,
                                  expected)  # the planted file is ignored and the segmentation recomputed
    assert not marker.exists()


def test_a_checkpoint_naming_a_foreign_class_is_refused_before_any_import(tmp_path, capsys):
    assert "wave" not in sys.modules
    foreign = write_checkpoint(tmp_path / "foreign.ckpt", _class_path="wave.Wave_read")
    assert main(["test", "--config", SAMPLE, "--ckpt_path", str(foreign)]) == 2
    err = capsys.readouterr().err
    assert "foreign.ckpt" in err and "names the class 'wave.Wave_read', which is not one of dmzoo's" in err
    assert "wave" not in sys.modules
    with pytest.raises(CheckpointError, match="wave.Wave_read"):
        DepthCompletionSystem.load_from_checkpoint(foreign)


def test_a_model_setting_that_contradicts_the_checkpoint_is_an_error(tmp_path, capsys):
    checkpoint = write_checkpoint(tmp_path / "lrn.ckpt")
    command = ["test", "--data", "dmzoo.data.sample.MotorcycleDataModule", "--model.init_args.model", "dm_lrn_b0",
               "--ckpt_path", str(checkpoint)]
    assert main(command) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "lrn.ckpt" in err and "model='dm_lrn_b0' (checkpoint: 'lrn_b0')" in err


@pytest.mark.parametrize("content, expected", [
    (b"", "is empty (0 bytes)"),
    (b"epoch: 3\nthis is a text file\n", "is not a readable torch file"),
    (None, "is a directory"),
    ("state_dict", "is a torch file but not a Lightning checkpoint"),
    ("truncated", "is not a readable torch file"),
])
def test_unusable_checkpoints_name_the_file_and_what_was_expected(tmp_path, content, expected):
    path = tmp_path / "bad.ckpt"
    if content is None:
        path.mkdir()
    elif content == "state_dict":
        torch.save(create_model("lrn_b0").state_dict(), path)
    elif content == "truncated":
        F.truncate_file(write_checkpoint(path))
    else:
        path.write_bytes(content)
    with pytest.raises(CheckpointError, match=re.escape(expected)) as error:
        DepthCompletionSystem.load_from_checkpoint(path)
    assert str(path) in str(error.value)


# ------------------------------------------------------------------------------------ lost work
def test_resume_picks_the_newest_intact_checkpoint_and_names_both_files(tmp_path):
    last = write_checkpoint(tmp_path / "last.ckpt", extra={"epoch": 1, "global_step": 4})
    epoch = write_checkpoint(tmp_path / "epoch=2-step=6.ckpt", extra={"epoch": 2, "global_step": 6})
    with pytest.warns(UserWarning, match=rf"{last} is older \(step 4\) than epoch=2-step=6.ckpt"):
        assert newest_intact_checkpoint(tmp_path) == epoch
    F.truncate_file(write_checkpoint(last, extra={"epoch": 3, "global_step": 8}))
    with pytest.warns(UserWarning, match=rf"{last} is unreadable .*resuming from {epoch}"):
        assert newest_intact_checkpoint(tmp_path) == epoch
    F.truncate_file(epoch)
    with pytest.raises(CheckpointError, match="no readable checkpoint"):
        newest_intact_checkpoint(tmp_path)
    assert newest_intact_checkpoint(tmp_path / "absent") is None


def test_an_interrupted_atomic_write_keeps_the_old_file_and_leaves_no_partial_one(tmp_path):
    target = tmp_path / "last.ckpt"
    target.write_bytes(b"old")

    def fail_halfway(handle):
        handle.write(b"new, but only ha")
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError):
        write_atomically(target, fail_halfway)
    assert target.read_bytes() == b"old" and sorted(os.listdir(tmp_path)) == ["last.ckpt"]


def test_atomic_paths_are_unique_commit_a_pair_and_leave_nothing_on_failure(tmp_path):
    xml, weights = tmp_path / "model.xml", tmp_path / "model.bin"
    with atomic_paths(weights, xml) as first, atomic_paths(weights, xml) as second:
        assert len({*first, *second}) == 4 and all(p.parent == tmp_path for p in (*first, *second))
        # One call's temporaries share a stem (OpenVINO names the .bin after the .xml), and keep the suffix.
        assert first[1].with_suffix(".bin") == first[0] and first[1].suffix == ".xml"
        assert re.fullmatch(r"\.model\.\w+\.partial\.xml", first[1].name)
        first[1].write_text("xml 1")
        first[0].write_bytes(b"bin 1")
        second[1].write_text("xml 2")
        second[0].write_bytes(b"bin 2")
    assert (xml.read_text(), weights.read_bytes()) == ("xml 1", b"bin 1")  # the outer block commits last
    assert sorted(os.listdir(tmp_path)) == ["model.bin", "model.xml"] and oct(xml.stat().st_mode & 0o777) == "0o644"

    with pytest.raises(RuntimeError, match="check failed"), atomic_paths(weights, xml) as (new_weights, new_xml):
        new_weights.write_bytes(b"bin 3")
        new_xml.write_text("xml 3")
        raise RuntimeError("check failed")
    assert (xml.read_text(), weights.read_bytes()) == ("xml 1", b"bin 1")
    assert sorted(os.listdir(tmp_path)) == ["model.bin", "model.xml"]
    with pytest.raises(FileNotFoundError), atomic_paths(tmp_path / "never.onnx") as (temporary,):
        temporary.unlink()  # a writer that wrote nothing fails the commit
    assert sorted(os.listdir(tmp_path)) == ["model.bin", "model.xml"]


KILLABLE_FIT = textwrap.dedent("""
    import sys, time, torch
    from dmzoo.cli import main
    real_save, saves = torch.save, []
    def slow_save(checkpoint, handle):
        # Announce the save; the one numbered sys.argv[1] stops half-written for a minute (the kill).
        saves.append(print(f"SAVE {checkpoint['epoch']} {checkpoint['global_step']}", flush=True))
        real_save(checkpoint, handle)
        if len(saves) == int(sys.argv[1]):
            handle.flush()
            handle.truncate(handle.tell() // 2)
            time.sleep(60)
    torch.save = slow_save
    sys.exit(main(sys.argv[2:]))
""")


@pytest.mark.slow
def test_a_fit_killed_during_a_save_resumes_from_the_newest_epoch_without_redoing_it(tmp_path):
    root = tmp_path / "run"
    script = tmp_path / "fit.py"
    script.write_text(KILLABLE_FIT)
    common = ["fit", "--config", SAMPLE, "--trainer.default_root_dir", str(root), "--trainer.max_epochs", "3",
              "--trainer.enable_progress_bar", "false", "--trainer.limit_val_batches", "0", "--ckpt_path", "last"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([SRC, os.environ.get("PYTHONPATH", "")])}
    # Each epoch saves epoch=N-step=M.ckpt, then last.ckpt; kill inside the 4th save (last.ckpt of epoch 1).
    killed = subprocess.Popen([sys.executable, str(script), "4", *common], stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, text=True, env=env)
    saves = 0
    for line in killed.stdout:
        saves += line.startswith("SAVE")
        if saves == 4:
            killed.send_signal(signal.SIGKILL)
            break
    killed.wait(timeout=60)
    folder = root / "checkpoints"
    assert read_lightning_checkpoint(folder / "last.ckpt")["epoch"] == 0  # intact, but an epoch behind
    assert read_lightning_checkpoint(folder / "epoch=1-step=4.ckpt")["epoch"] == 1

    # The resume starts at epoch 2; kill it again at a random point in or around epoch 2's saves.
    errors = tmp_path / "resumed.err"
    with errors.open("w") as stderr:
        resumed = subprocess.Popen([sys.executable, str(script), "0", *common], stdout=subprocess.PIPE,
                                   stderr=stderr, text=True, env=env)
        first_save = next(line for line in resumed.stdout if line.startswith("SAVE"))
        time.sleep(random.Random(13).uniform(0.0, 0.5))
        resumed.send_signal(signal.SIGKILL)
        resumed.wait(timeout=60)
    assert first_save == "SAVE 2 6\n"  # epoch 1 was not redone
    assert f"{folder / 'last.ckpt'} is older (step 2) than epoch=1-step=4.ckpt" in errors.read_text()

    final = subprocess.run([sys.executable, str(script), "0", *common], capture_output=True, text=True,
                           env=env, timeout=120)
    assert final.returncode == 0, final.stderr[-2000:]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert read_lightning_checkpoint(newest_intact_checkpoint(folder))["global_step"] == 6


def test_complete_never_moves_or_breaks_the_callers_model():
    module = DepthCompletionSystem(model="lrn_b0").eval()
    before = {k: v.clone() for k, v in module.state_dict().items()}
    rgb, depth = np.zeros((32, 48, 3), np.uint8), np.full((32, 48), 2.0, np.float32)
    with pytest.raises(Exception):
        complete(rgb, depth, module, device="meta")
    assert all(p.device.type == "cpu" for p in module.parameters())
    for key, value in module.state_dict().items():
        torch.testing.assert_close(value, before[key], rtol=0, atol=0)


def test_skip_bad_frames_logs_and_verify_on_setup_stops_before_training(tmp_path, caplog):
    files = F.write_rgbd_folder(tmp_path, 5)
    F.truncate_file(files["frame_0001"]["depth"])
    datamodule = RGBDFolderDataModule(tmp_path, val_fraction=0.2, skip_bad_frames=True, augment=False,
                                      emulator="uniform")
    datamodule.setup("fit")
    train = datamodule.datasets["train"]
    with caplog.at_level(logging.WARNING, logger="dmzoo.data.dataset"):
        names = [train[i]["name"] for i in range(len(train))]
    assert "frame_0001" not in names and "skipped frame frame_0001" in caplog.text and "frame_0001.png" in caplog.text
    strict = RGBDFolderDataModule(tmp_path, val_fraction=0.2, verify_on_setup=True, emulator="uniform")
    with pytest.raises(DataError, match=r"(?s)verify_on_setup.*frame_0001\.png"):
        strict.setup("fit")
    prescanned = RGBDFolderDataModule(tmp_path, val_fraction=0.2, verify_on_setup=True, skip_bad_frames=True,
                                      emulator="uniform")
    prescanned.setup("fit")
    assert len(prescanned.datasets["train"]) == 3  # 4 training stems, the truncated one left out


# ----------------------------------------------------------------------------- wrong numbers
def test_uint8_float64_and_half_inputs_work_and_nan_or_0_255_rgb_are_called_out():
    torch.manual_seed(0)
    model = create_model("lrn_b0").eval()
    rgb = torch.randint(0, 256, (1, 3, 32, 48), dtype=torch.uint8)
    depth = torch.rand(1, 1, 32, 48) * 3 + 0.5
    with torch.no_grad():
        reference = model(rgb.float() / 255, depth)
        torch.testing.assert_close(model(rgb, depth), reference, rtol=0, atol=0)
        torch.testing.assert_close(model(rgb.double() / 255, depth.double()), reference)
        assert torch.isfinite(model(rgb.half() / 255, depth.half())).all()
        with pytest.warns(UserWarning, match=r"rgb spans \[0, 255\].*divide 0-255 values by 255"):
            model(rgb.float(), depth)
        with pytest.raises(ValueError, match="rgb has 3 non-finite"):
            model(torch.where(torch.arange(32 * 48).view(1, 1, 32, 48) == 0, float("nan"), rgb.float() / 255), depth)
        with pytest.raises(ValueError, match="mask has 1536 non-finite"):
            model(rgb, depth, torch.full_like(depth, float("nan")))
        with pytest.raises(ValueError, match="depth must be float metres, got torch.int32"):
            model(rgb, (depth * 1000).int())


def test_complete_needs_a_scale_for_integer_depth_and_refuses_implausible_units():
    torch.manual_seed(0)
    module = DepthCompletionSystem(model="lrn_b0").eval()
    rgb = np.random.default_rng(0).integers(0, 256, (32, 48, 3), dtype=np.uint8)
    millimetres = np.full((32, 48), 2000, np.uint16)
    millimetres[:4] = 65535  # the "no reading" marker
    with pytest.raises(ValueError, match="depth is uint16, i.e. in sensor units.*depth_scale=1000"):
        complete(rgb, millimetres, module)
    metres = np.where(millimetres == 65535, 0, 2.0).astype(np.float32)
    np.testing.assert_array_equal(complete(rgb, millimetres, module, depth_scale=1000), complete(rgb, metres, module))
    with pytest.raises(ValueError, match=r"median depth is 0.002 m.*depth scale \(units per metre\) is probably wrong"):
        complete(rgb, metres / 1000, module)
    assert complete(rgb, metres / 1000, module, depth_range=None).shape == (32, 48)
    with pytest.raises(ValueError, match="no valid reading"):
        complete(rgb, np.zeros((32, 48), np.float32), module)


def test_float_depth_files_are_metres_unless_a_scale_is_given(tmp_path):
    values = np.full((8, 8), 2.5, np.float32)
    np.save(tmp_path / "metres.npy", values)
    np.testing.assert_array_equal(read_depth_array(tmp_path / "metres.npy"), values)
    np.testing.assert_array_equal(read_depth_array(tmp_path / "metres.npy", 1000.0), values / 1000)
    np.save(tmp_path / "mm.npy", np.array([[2500, 65535]] * 2, np.uint16))
    np.testing.assert_allclose(read_depth_array(tmp_path / "mm.npy"), [[2.5, 0.0]] * 2)
    np.testing.assert_allclose(read_depth_array(tmp_path / "mm.npy", invalid_value=None), [[2.5, 65.535]] * 2)
    F.write_rgbd_folder(tmp_path / "folder", 5)
    wrong = RGBDFolderDataModule(tmp_path / "folder", depth_scale=1.0, emulator="uniform", val_fraction=0.2)
    wrong.setup("fit")
    with pytest.raises(DataError, match=r"frame_0000\.jpg \(sensor\): median depth is .* m, outside"):
        wrong.datasets["train"][0]


def nan_checkpoint(tmp_path: Path) -> Path:
    path = write_checkpoint(tmp_path / "corrupt.ckpt")
    saved = torch.load(path, weights_only=True)
    saved["state_dict"] = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v
                           for k, v in saved["state_dict"].items()}
    torch.save(saved, path)
    return path


def test_predict_errors_are_one_line_and_leave_no_partial_files(tmp_path, capsys, monkeypatch):
    frames, out = tmp_path / "frames", tmp_path / "out"
    F.write_rgbd_folder(frames, 2)
    good = str(write_checkpoint(tmp_path / "good.ckpt"))
    predict = ["complete", "--input", str(frames), "--output", str(out)]

    assert main([*predict, "--checkpoint", str(nan_checkpoint(tmp_path))]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "frame frame_0000" in err and "non-finite depth" in err
    assert main([*predict, "--checkpoint", good, "--png-scale", "1e9"]) == 2
    assert "png_scale 1e+09 cannot store depth up to" in capsys.readouterr().err
    if not torch.cuda.is_available():
        assert main([*predict, "--checkpoint", good, "--device", "cuda"]) == 2
        assert "device 'cuda' is not available" in capsys.readouterr().err
    (tmp_path / "empty" / "rgb").mkdir(parents=True)
    (tmp_path / "empty" / "depth").mkdir()
    assert main([*predict[:1], "--input", str(tmp_path / "empty"), "--output", str(out), "--checkpoint", good]) == 2
    assert "no frames to predict" in capsys.readouterr().err

    def disk_full(descriptor):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("dmzoo.atomic.os.fsync", disk_full)
    assert main([*predict, "--checkpoint", good, "--intrinsics", "50", "50", "32", "24"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err and "has free space" in err
    assert [p.name for p in out.rglob("*")] == []


def test_all_zero_depth_is_not_usable_and_fails_its_frame_in_predict(tmp_path):
    files = F.write_rgbd_folder(tmp_path / "frames", 5)
    F.write_png16(files["frame_0002"]["depth"], np.zeros((48, 64), np.uint16))
    assert main(["verify-data", "folder", str(tmp_path / "frames")]) == 1
    report = predict_folder(DepthCompletionSystem(model="lrn_b0"), tmp_path / "frames", tmp_path / "out")
    assert len(report.written) == 4 and report.failed[0].startswith("frame_0002: ")
    assert "no valid reading" in report.failed[0]


# ---------------------------------------------------------------------------------- settings
@pytest.mark.parametrize("command, expected", [
    (["fit", "--config", str(CONFIGS / "folder_finetune.yaml"), "--data.init_args.root", "/absent/frames"],
     "/absent/frames: data root does not exist"),
    (["fit", "--config", SAMPLE, "--model.init_args.lr", "-1"], "Adam needs lr > 0"),
    pytest.param(["fit", "--config", SAMPLE, "--trainer.accelerator", "cuda"], "`CUDAAccelerator` can not run",
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without a GPU")),
])
def test_bad_settings_fail_in_one_line_that_starts_with_the_cause(command, expected, capsys):
    assert main(command) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"dmzoo fit: error: {expected}")


def test_bad_crop_and_opset_are_refused(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"crop_size must be \(height, width\) with positive ints, got \(0, 80\)"):
        MotorcycleDataModule(crop_size=(0, 80))
    checkpoint = str(write_checkpoint(tmp_path / "m.ckpt"))
    assert main(["export", "--checkpoint", checkpoint, "--opset", "5", "--output", str(tmp_path / "m.onnx")]) == 2
    assert "ONNX opset 5 is not supported" in capsys.readouterr().err and not (tmp_path / "m.onnx").exists()


def test_predict_step_names_the_frames_whose_depth_is_not_finite(tmp_path):
    module = DepthCompletionSystem.load_from_checkpoint(nan_checkpoint(tmp_path)).eval()
    batch = {"rgb": torch.rand(2, 3, 32, 48), "depth": torch.rand(2, 1, 32, 48) + 1, "name": ["a", "b"]}
    with torch.no_grad(), pytest.raises(ValueError, match=r"frame\(s\) a, b of batch 0.*corrupt"):
        module.predict_step(batch, 0)
