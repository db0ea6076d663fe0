"""The dmzoo command table, `dmzoo complete` and the deprecated `dmzoo predict --input`, one-line model
errors, Lightning's banner behind --verbose, and DmzooCLI's public LightningCLI hooks."""
import importlib
import logging
import re
from pathlib import Path

import pytest
from lightning.fabric.plugins import TorchCheckpointIO
from lightning.pytorch.cli import LightningCLI

from dmzoo import cli, lightning_cli
from dmzoo.cli import COMMANDS, main
from dmzoo.cli.train import PREDICT_INPUT_DEPRECATED
from dmzoo.models import pretrained_info
from dmzoo.plugins import SafeCheckpointIO
from fixtures import captures, datasets

SAMPLE = str(Path(__file__).resolve().parents[1] / "recipes" / "configs" / "sample.yaml")
#: A fit of one batch on the embedded sample, without validation, panels or progress bar.
TINY_FIT = ["fit", "--config", SAMPLE, "--trainer.max_epochs", "1", "--trainer.limit_train_batches", "1",
            "--trainer.limit_val_batches", "0", "--trainer.enable_progress_bar", "false", "--trainer.callbacks", "[]"]


# ------------------------------------------------------------------------------------ the table
def test_every_command_of_the_table_dispatches_to_its_function(monkeypatch):
    calls = []
    for command in COMMANDS:
        module, function = command.target.split(":")
        monkeypatch.setattr(importlib.import_module(module), function,
                            lambda argv, name=command.name: calls.append((name, argv)) or 7)
    for command in COMMANDS:
        assert main([command.name, "--flag", "value"]) == 7
    assert calls == [(command.name, ["--flag", "value"]) for command in COMMANDS]


def test_help_lists_exactly_the_commands_of_the_table_in_their_groups(capsys):
    assert main(["--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    listed, groups = [], []
    for line in lines:
        if match := re.match(r"  ([a-z][a-z-]*) {2,}\S", line):
            listed.append((groups[-1], match.group(1)))
        elif line.endswith(":") and not line.startswith(" "):
            groups.append(line.removesuffix(":"))
    assert listed == [(command.group, command.name) for command in COMMANDS]
    assert len({command.name for command in COMMANDS}) == len(COMMANDS)


def test_an_unknown_command_is_one_line_naming_the_commands(capsys):
    assert main(["fitt", "--config", SAMPLE]) == 2
    assert capsys.readouterr().err == ("dmzoo: error: unknown command 'fitt'; commands: fit, validate, test, predict, "
                                       "recipe, verify-data, complete, stream, export, convert, configs, models "
                                       "(dmzoo --help)\n")


def test_the_lightning_cli_names_import_from_dmzoo_cli_too():
    for name in ("DmzooCLI", "DmzooArgumentParser", "resolve_config_names", "resolve_model_tags"):
        assert getattr(cli, name) is getattr(lightning_cli, name)
    with pytest.raises(AttributeError, match="module 'dmzoo.cli' has no attribute 'predict_folder_main'"):
        cli.predict_folder_main  # noqa: B018


# ------------------------------------------------------------------- complete, and predict --input
def test_predict_input_runs_complete_after_a_one_line_deprecation_notice(tmp_path, random_b0_checkpoint, capsys):
    frames = tmp_path / "frames"
    datasets.write_rgbd_folder(frames, count=2)
    camera = ["--intrinsics", "500", "500", "16", "12"]
    assert main(["complete", "--model", str(random_b0_checkpoint), "--input", str(frames),
                 "--output", str(tmp_path / "new"), *camera]) == 0
    assert capsys.readouterr().err == ""
    assert main(["predict", "--checkpoint", str(random_b0_checkpoint), f"--input={frames}",
                 "--output", str(tmp_path / "old"), *camera]) == 0
    captured = capsys.readouterr()
    assert captured.err == PREDICT_INPUT_DEPRECATED + "\n"
    assert PREDICT_INPUT_DEPRECATED.startswith("dmzoo predict: warning: ") and "`dmzoo complete`" in \
        PREDICT_INPUT_DEPRECATED
    assert f"wrote 2 frame(s) to {tmp_path / 'old'}" in captured.out
    new = sorted(path.name for path in (tmp_path / "new").iterdir())
    assert new == sorted(path.name for path in (tmp_path / "old").iterdir()) and len(new) >= 4
    assert all((tmp_path / "new" / name).read_bytes() == (tmp_path / "old" / name).read_bytes() for name in new)


# --------------------------------------------------------------------------- one-line model errors
def _model_command(command, tmp_path, reference):
    if command == "complete":
        return ["complete", "--model", reference, "--input", str(tmp_path / "frames"), "--output", str(tmp_path / "o")]
    if command == "stream":
        capture = captures.write_tum(tmp_path, frames=1)
        return ["stream", "--model", reference, "--playback", str(capture.root), "--layout", "tum", "--no-realtime"]
    if command == "export":
        return ["export", "--model", reference, "--output", str(tmp_path / "model.onnx")]
    return [command, "--config", SAMPLE, "--model", reference, "--trainer.logger", "false",
            "--trainer.default_root_dir", str(tmp_path)]


@pytest.mark.parametrize("command", ["complete", "stream", "export", "fit", "validate", "test"])
@pytest.mark.parametrize("kind", ["missing file", "unknown name", "offline tag"])
def test_a_model_reference_that_does_not_load_is_one_line_with_status_2(command, kind, tmp_path, planted_cache,
                                                                       capsys):
    reference = {"missing file": str(tmp_path / "absent.ckpt"), "unknown name": "dm_lrn_b9",
                 "offline tag": "dm_lrn_b4.mp3d"}[kind]  # the planted cache holds dm_lrn_b0.mp3d only
    assert main(_model_command(command, tmp_path, reference)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"dmzoo {command}: error: "), err
    assert (pretrained_info(reference).url if kind == "offline tag" else reference) in err


def test_fit_validate_and_test_take_a_checkpoint_as_their_model(random_b0_checkpoint):
    """``--model FILE.ckpt`` starts the system from the checkpoint's model and weights."""
    import torch

    from dmzoo.checkpoint_io import read_lightning_checkpoint

    saved = read_lightning_checkpoint(random_b0_checkpoint)["state_dict"]
    built = lightning_cli.DmzooCLI(args=["--config", SAMPLE, "--model", str(random_b0_checkpoint),
                                         "--trainer.logger", "false"], run=False)
    state = built.model.state_dict()
    assert built.model.hparams.model == "dm_lrn_b0" and built.model.hparams.init_weights == str(random_b0_checkpoint)
    assert all(torch.equal(state[key], value) for key, value in saved.items())
    for subcommand in ("fit", "validate", "test"):  # every subcommand reads --model the same way
        assert lightning_cli.resolve_model_references([subcommand, "--model", str(random_b0_checkpoint)]) == [
            subcommand, "--model.model", "dm_lrn_b0", "--model.init_weights", str(random_b0_checkpoint),
            "--model.align_median", "false"]


# ----------------------------------------------------------------------------- Lightning's banner
@pytest.mark.slow  # two fits of one batch
def test_fit_opens_without_lightnings_banner_unless_verbose(tmp_path, capfd, caplog):
    caplog.set_level(logging.INFO)
    banner = ("GPU available: ", "TPU available: ", "💡 Tip: ")
    printed = {}
    for verbose in (False, True):
        root = tmp_path / f"verbose_{verbose}"
        assert main([*TINY_FIT, "--trainer.default_root_dir", str(root), *(["--verbose"] * verbose)]) == 0
        assert (root / "checkpoints" / "last.ckpt").is_file()
        printed[verbose] = "".join(capfd.readouterr()) + caplog.text
        caplog.clear()
    assert not any(line in printed[False] for line in banner), printed[False]
    assert all(line in printed[True] for line in banner), printed[True]
    assert "`Trainer.fit` stopped: `max_epochs=1` reached." in printed[False]  # other notices stay


def test_the_gpu_banner_lines_are_quiet_too_and_nothing_else(caplog):
    """What a GPU machine logs (this test runs anywhere): dropped unless verbose; other lines are kept."""
    lines = {"lightning.pytorch.utilities.rank_zero": ["GPU available: True (cuda), used: True",
                                                       "TPU available: False, using: 0 TPU cores",
                                                       "`Trainer.fit` stopped: `max_epochs=1` reached."],
             "lightning.pytorch.accelerators.cuda": ["LOCAL_RANK: 0 - CUDA_VISIBLE_DEVICES: [0]"]}
    caplog.set_level(logging.INFO)
    logged = {}
    try:
        for verbose in (True, False):  # quiet again after a verbose run
            lightning_cli.quiet_lightning_notices(verbose)
            caplog.clear()
            for name, messages in lines.items():
                for message in messages:
                    logging.getLogger(name).info(message)
            logged[verbose] = [record.getMessage() for record in caplog.records]
    finally:
        lightning_cli.quiet_lightning_notices()
    assert logged[False] == ["`Trainer.fit` stopped: `max_epochs=1` reached."]
    assert logged[True] == [message for messages in lines.values() for message in messages]


# --------------------------------------------------------------------------------- DmzooCLI hooks
def test_dmzoo_cli_overrides_no_private_lightning_cli_method():
    private = {name for name in vars(lightning_cli.DmzooCLI)
               if name.startswith("_") and not name.startswith("__") and hasattr(LightningCLI, name)}
    assert private == set()


def test_the_trainer_writes_checkpoints_safely_unless_a_config_names_a_checkpoint_io():
    common = ["--config", SAMPLE, "--trainer.logger", "false"]
    trainer = lightning_cli.DmzooCLI(args=common, run=False).trainer
    assert type(trainer.strategy.checkpoint_io) is SafeCheckpointIO
    named = lightning_cli.DmzooCLI(args=[*common, "--trainer.plugins", "lightning.fabric.plugins.TorchCheckpointIO"],
                                   run=False).trainer
    assert type(named.strategy.checkpoint_io) is TorchCheckpointIO


def test_a_recipe_given_a_model_that_does_not_resolve_is_one_line_with_status_2(tmp_path, capsys):
    assert main(["recipe", "zoo_compare", "--models", "dm_lrn_b9", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == ("dmzoo recipe zoo_compare: error: --models 'dm_lrn_b9': unknown model 'dm_lrn_b9'; did you mean "
                   "'dm_lrn_b4'? (dmzoo models lists the names, dmzoo models --pretrained the tags); or nearest_fill, "
                   "or MODEL=FILE\n")
