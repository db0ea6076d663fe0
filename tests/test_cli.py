"""The dmzoo command line: shipped configs, parse-time errors, a real fit, interrupt and resume."""
import signal
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch

import dmzoo
from dmzoo import DepthCompletionModule
from dmzoo.cli import main
from dmzoo.data.sample import MotorcycleDataModule

CONFIGS = Path(__file__).resolve().parents[1] / "recipes" / "configs"
SAMPLE = str(CONFIGS / "sample.yaml")
RESUMED: list[dict] = []


class InterruptAt(L.Callback):
    """Raises KeyboardInterrupt (what Ctrl+C does) at a given batch of a given epoch."""

    def __init__(self, epoch: int = 1, batch: int = 1):
        self.epoch, self.batch = epoch, batch

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.current_epoch == self.epoch and batch_idx == self.batch:
            raise KeyboardInterrupt


class RecordStart(L.Callback):
    """Records the loop counters and the Adam state when a (resumed) fit starts training."""

    def on_train_start(self, trainer, pl_module):
        optimizer = trainer.optimizers[0]
        parameter = next(pl_module.model.parameters())
        state = optimizer.state[parameter]
        RESUMED.append({"epoch": trainer.current_epoch, "step": trainer.global_step,
                        "adam_step": float(state["step"]), "exp_avg": state["exp_avg"].clone()})


#: The comparison models' official losses: their configs train the official way.
OFFICIAL_LOSSES = ("gansbeke_mse", "msg_chn_mse", "huang_boundary_consistency")


def test_every_shipped_config_parses_with_print_config(capsys):
    names = sorted(p.name for p in CONFIGS.glob("*.yaml"))
    assert len(names) >= 8
    for name in names:
        with pytest.raises(SystemExit) as exit_info:
            main(["fit", "--config", str(CONFIGS / name), "--print_config"])
        assert exit_info.value.code in (0, None), name
        printed = capsys.readouterr().out
        assert "class_path: dmzoo.module.DepthCompletionSystem" in printed, name
        # The paper's schedule is on in every DM-LRN pipeline config (the comparison models' "_ours"
        # too); PromptDA has no batch norm to schedule, and the official comparison runs train theirs.
        official = any(f"loss: {loss}" in printed for loss in OFFICIAL_LOSSES)
        assert ("BatchNormSchedule" in printed) != ("prompt_da" in printed or official), name
        # Every config states its nodes and synchronises batch norm; the global batch's group is always there.
        assert "  num_nodes: 1\n" in printed and "  sync_batchnorm: true\n" in printed, name
        assert "global_batch:\n  max_per_device: null\n" in printed, name
    matterport = (CONFIGS / "matterport_dm_lrn_b4.yaml").read_text()
    assert "model: dm_lrn_b4" in matterport and "loss: pairwise_log_l1" in matterport
    assert "loss: log_l2" in (CONFIGS / "kitti_log_l2.yaml").read_text()


@pytest.mark.parametrize("override, expected", [
    (["--model.init_args.model", "dm_lrn_b9"], "unknown model 'dm_lrn_b9'; valid choices: dm_lrn_b0"),
    (["--model.init_args.loss", "pairwise_l3"], "unknown loss 'pairwise_l3'; valid choices: berhu"),
    (["--model.init_args.loss", "{log_l1: 1.0, huber: 0.1}"], "unknown loss 'huber'"),
    (["--data", "dmzoo.data.NoSuchDataModule"], "dmzoo.data.matterport.MatterportDataModule"),
])
def test_unknown_model_loss_or_dataset_fails_at_parse_time_listing_choices(override, expected, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--config", SAMPLE, *override, "--print_config"])
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    assert expected in captured.err and "class_path" not in captured.out


def test_fit_is_interrupted_and_resumes_from_last_without_losing_an_epoch(tmp_path):
    common = ["fit", "--config", SAMPLE, "--trainer.default_root_dir", str(tmp_path),
              "--trainer.max_epochs", "3", "--trainer.enable_progress_bar", "false"]
    try:
        with pytest.raises(SystemExit) as exit_info:
            main([*common, "--trainer.callbacks+=test_cli.InterruptAt"])
        assert exit_info.value.code == 1  # Lightning's exit status after a KeyboardInterrupt
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)  # Lightning ignores SIGINT afterwards
    last = tmp_path / "checkpoints" / "last.ckpt"
    saved = torch.load(last, weights_only=False)
    steps_per_epoch = 2  # samples_per_epoch 4 / batch_size 2
    assert saved["epoch"] == 0 and saved["global_step"] == steps_per_epoch  # epoch 1 done, 2 interrupted
    log_dir = tmp_path / "lightning_logs" / "version_0"
    assert "model: lrn_b0" in (log_dir / "config.yaml").read_text()  # resolved config beside the logs
    assert (log_dir / "val_panels" / "epoch=0-0.png").is_file()

    RESUMED.clear()
    assert main([*common, "--trainer.callbacks+=test_cli.RecordStart", "--ckpt_path", "last"]) == 0
    (start,) = RESUMED
    assert start["epoch"] == 1 and start["step"] == steps_per_epoch
    adam = next(iter(saved["optimizer_states"][0]["state"].values()))
    assert start["adam_step"] == float(adam["step"]) == steps_per_epoch
    torch.testing.assert_close(start["exp_avg"], adam["exp_avg"], rtol=0, atol=0)
    final = torch.load(last, weights_only=False)
    assert final["epoch"] == 2 and final["global_step"] == 3 * steps_per_epoch

    with pytest.raises(ValueError, match="checkpoint is of model 'lrn_b0' but this module is 'dm_lrn_b0'"):
        DepthCompletionModule.load_from_checkpoint(last, model="dm_lrn_b0")
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, default_root_dir=tmp_path)
    with pytest.raises(ValueError, match="checkpoint is of model 'lrn_b0' but this module is 'dm_lrn_b4'"):
        trainer.validate(DepthCompletionModule(model="dm_lrn_b4"),
                         MotorcycleDataModule(eval_views=1, emulator="uniform"), ckpt_path=last)


def test_verify_data_dispatches_to_the_data_checker(tmp_path, capsys):
    assert main(["verify-data", "folder", str(tmp_path / "absent")]) == 2
    assert "absent" in capsys.readouterr().out


def test_opt_in_compile_keeps_outputs_and_checkpoint_keys():
    torch.manual_seed(0)
    plain = DepthCompletionModule(model="lrn_b0").eval()
    compiled = DepthCompletionModule(model="lrn_b0", compile_model={"backend": "eager"}).eval()
    compiled.load_state_dict(plain.state_dict())
    assert type(compiled.net).__name__ == "OptimizedModule" and plain.net is plain.model
    assert list(compiled.state_dict()) == list(plain.state_dict())
    rgb, depth = torch.rand(1, 3, 32, 48), torch.rand(1, 1, 32, 48) * 3 + 0.5
    with torch.no_grad():
        torch.testing.assert_close(compiled(rgb, depth), plain(rgb, depth))


def test_a_bare_config_name_is_the_shipped_config(capsys):
    printed = {}
    for config in ("sample", SAMPLE):
        with pytest.raises(SystemExit) as exit_info:
            main(["fit", "--config", config, "--print_config"])
        assert exit_info.value.code in (0, None)
        printed[config] = capsys.readouterr().out
    assert printed["sample"] == printed[SAMPLE]
    assert main(["fit", "--config", "no_such_config", "--print_config"]) == 2
    assert ("dmzoo fit: error: config 'no_such_config' is neither a file nor a shipped config; shipped "
            "configs: demo, folder_finetune") in capsys.readouterr().err


def test_configs_list_and_copy(tmp_path, capsys):
    assert main(["configs", "list"]) == 0
    listed = [line.split()[0] for line in capsys.readouterr().out.splitlines()]
    assert listed == sorted(p.stem for p in CONFIGS.glob("*.yaml"))
    assert main(["configs", "copy", "matterport_dm_lrn_b4", str(tmp_path)]) == 0
    copied = tmp_path / "matterport_dm_lrn_b4.yaml"
    assert copied.read_text() == (CONFIGS / "matterport_dm_lrn_b4.yaml").read_text()
    assert main(["configs", "copy", "matterport_dm_lrn_b4", str(copied)]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    assert main(["configs", "copy", "nope", str(tmp_path)]) == 2
    assert "no shipped config 'nope'; shipped configs: demo, folder_finetune" in capsys.readouterr().err


def test_recipe_subcommand_runs_a_packaged_recipe(tmp_path, capsys):
    assert main(["recipe", "sampling_strategies", "--out", str(tmp_path), "--height", "64", "--width", "80"]) == 0
    assert (tmp_path / "sampling_strategies.png").is_file()
    assert main(["recipe", "no_such_recipe"]) == 2
    err = capsys.readouterr().err
    assert "unknown recipe 'no_such_recipe'" in err and "mp3d_table" in err


@pytest.mark.slow  # a fresh interpreter imports torch and Lightning
def test_help_lists_every_command_without_lightning_warnings():
    import os
    import subprocess
    import sys

    import dmzoo
    from dmzoo.cli import COMMANDS

    env = dict(os.environ, PYTHONPATH=str(Path(dmzoo.__file__).parents[1]))
    result = subprocess.run([sys.executable, "-m", "dmzoo.cli", "--help"], capture_output=True, text=True, env=env,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    printed = result.stdout + result.stderr
    assert "LightningCLI's args parameter" not in printed and "Warning" not in printed
    lines = result.stdout.splitlines()
    for command in COMMANDS:
        assert f"{command.group}:" in lines
        assert any(line.startswith(f"  {command.name} ") for line in lines), command.name
    assert "dm_lrn_b4.mp3d" in result.stdout  # the trained weights a user can name


def test_complete_help_shows_the_folder_options_and_predict_help_is_lightnings(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["complete", "--help"])
    assert exit_info.value.code == 0
    printed = capsys.readouterr().out
    for option in ("--model REF, --checkpoint REF", "--input", "--output", "--layout", "--intrinsics FX FY CX CY"):
        assert option in printed, option
    assert "dmzoo predict --config FILE --ckpt_path CKPT" in " ".join(printed.split())
    for command in (["predict", "--help"], ["predict", "--config", SAMPLE, "--help"]):
        with pytest.raises(SystemExit):
            main(command)
        printed = capsys.readouterr().out
        assert "--trainer.accelerator" in printed and "--input" not in printed
        assert "--verbose: also print Lightning's accelerator banner and tips." in " ".join(printed.split())


@pytest.mark.slow
def test_training_prints_no_notice_that_does_not_concern_the_user(tmp_path, capfd, recwarn):
    assert main(["fit", "--config", SAMPLE, "--trainer.default_root_dir", str(tmp_path), "--trainer.max_epochs", "1",
                 "--trainer.limit_val_batches", "0", "--trainer.enable_progress_bar", "false",
                 "--trainer.callbacks", "[]"]) == 0
    printed = "".join(capfd.readouterr()) + "\n".join(str(w.message) for w in recwarn)
    assert (tmp_path / "checkpoints" / "last.ckpt").is_file()
    for notice in ("LightningCLI's args parameter", "tensorboardX", "litlogger", "LeafSpec"):
        assert notice not in printed, notice


def test_model_tag_stands_for_the_pretrained_model_in_every_lightning_command(planted_cache):
    from dmzoo.cli import DmzooCLI, resolve_model_references

    assert resolve_model_references(["test", "--config", "x.yaml", "--model", "dm_lrn_b0.mp3d",
                                     "--model=lrn_b4.mp3d", "--model", "lrn_b0"]) == [
        "test", "--config", "x.yaml", "--model.model", "dm_lrn_b0.mp3d", "--model.pretrained", "true",
        "--model.model", "lrn_b4.mp3d", "--model.pretrained", "true", "--model.model", "lrn_b0"]
    for lightnings in ("dmzoo.module.DepthCompletionSystem", "DepthCompletionSystem", "model.yaml",
                       '{"init_args": {"model": "lrn_b0"}}', "init_args:\n  model: lrn_b0"):
        assert resolve_model_references(["--model", lightnings]) == ["--model", lightnings]  # LightningCLI's own
    with pytest.raises(ValueError, match=r"^unknown model 'dm_lrn_b9'.*did you mean"):
        resolve_model_references(["--model", "dm_lrn_b9"])
    with pytest.raises(ValueError, match=r"^checkpoint 'Runs/B4/last.ckpt' does not exist"):  # capitals in a path
        resolve_model_references(["--model", "Runs/B4/last.ckpt"])
    cli = DmzooCLI(args=["--config", SAMPLE, "--model", "dm_lrn_b0.mp3d", "--trainer.logger", "false"], run=False)
    reference = dmzoo.create_model("dm_lrn_b0", checkpoint_path=planted_cache).state_dict()
    assert cli.model.hparams.model == "dm_lrn_b0.mp3d"
    assert all(torch.equal(value, reference[key]) for key, value in cli.model.model.state_dict().items())


def test_complete_takes_a_pretrained_tag(tmp_path, planted_cache, capsys):
    from fixtures import datasets
    from PIL import Image

    from dmzoo.inference import complete, load_module

    files = datasets.write_rgbd_folder(tmp_path / "frames", count=2)
    module = load_module("dm_lrn_b0.mp3d")
    expected = {stem: complete(np.asarray(Image.open(paths["rgb"]).convert("RGB")),
                               np.asarray(Image.open(paths["depth"])), module, depth_scale=1000)
                for stem, paths in files.items()}
    png_scale = 60000 / max(float(depth.max()) for depth in expected.values())  # the reference weights' range
    out = tmp_path / "out"
    assert main(["complete", "--model", "dm_lrn_b0.mp3d", "--input", str(tmp_path / "frames"),
                 "--output", str(out), "--png-scale", str(png_scale)]) == 0
    assert "wrote 2 frame(s)" in capsys.readouterr().out
    for stem, depth in expected.items():
        written = np.asarray(Image.open(out / f"{stem}_depth.png")).astype(np.int64)
        assert np.abs(written - np.rint(depth * png_scale)).max() <= 1, stem
