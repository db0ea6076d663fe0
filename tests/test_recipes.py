"""The recipes, in smoke mode on the embedded sample: tables, completeness, resumption."""
import csv
import importlib.util
import json
import math
import os
from pathlib import Path

import lightning as L
import pytest
import torch
import yaml

import dmzoo
from dmzoo.data.sample import MotorcycleDataModule
from dmzoo.cli import main as dmzoo_main
from dmzoo.precision import default_precision
from dmzoo.recipes import PAPER_RESULTS
from dmzoo.reproduce import (SMOKE_DATA, SMOKE_HEADER, Experiment, recipe_parser, resolve_budget, run_experiment,
                             write_table)

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
PAPER = yaml.safe_load(PAPER_RESULTS.read_text())


def load(name):
    spec = importlib.util.spec_from_file_location(name, RECIPES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_table(out: Path, table_key: str, run_rows: list[str], missing: dict[str, list[str]] | None = None):
    """``missing``: run -> the paper's columns it has no figure for (printed as ``--``)."""
    text = (out / "results.md").read_text()
    assert SMOKE_HEADER in text
    paper = PAPER[table_key]
    header = next(line for line in text.splitlines() if line.startswith("| run |"))
    # Every column of the paper's table, then dmzoo's extra ones, and every one of its rows, appears.
    extras = list(paper.get("extra_metrics") or {})
    assert [c.strip() for c in header.strip("|").split("|")][1:] == paper["columns"] + extras
    protocol = next(line for line in text.splitlines() if line.startswith("protocol: "))
    assert "random start" in protocol and "seed 0" in protocol  # smoke runs start from random weights
    for row in paper["rows"]:
        assert f"| {row} |" in text, row
    with open(out / "results.csv") as handle:
        records = list(csv.DictReader(handle))
    assert [r["run"] for r in records] == run_rows
    for record in records:
        for column in extras:
            if column in (missing or {}).get(record["run"], []):
                assert record[f"{column} (dmzoo)"] == "--", (record["run"], column)
                continue
            assert math.isfinite(float(record[f"{column} (dmzoo)"])), (record["run"], column)
        for column in paper["columns"]:
            if column in (missing or {}).get(record["run"], []):
                assert record[f"{column} (dmzoo)"] == "--", (record["run"], column)
                continue
            assert math.isfinite(float(record[f"{column} (dmzoo)"])), (record["run"], column)
            reported = PAPER[table_key]["rows"][record["paper row"]][paper["columns"].index(column)]
            if reported is not None:
                assert float(record[f"{column} (paper)"]) == pytest.approx(reported)
                assert float(record[f"{column} (diff)"]) == pytest.approx(
                    float(record[f"{column} (dmzoo)"]) - reported, abs=1e-5)


#: The comparison rows of Table 1 -> (model, official loss or the DM-LRN pipeline's).
COMPARISON_ROWS = {"Gansbeke et al.": ("van_gansbeke2019", "gansbeke_mse"), "Li et al.": ("msg_chn", "msg_chn_mse"),
                   "Gansbeke et al. (ours)": ("van_gansbeke2019", "pairwise_log_l1"),
                   "Li et al. (ours)": ("msg_chn", "pairwise_log_l1")}


def test_mp3d_table_smoke_and_rerun_skips(tmp_path, capsys, precision):
    out = tmp_path / "mp3d"
    load("mp3d_table").main(["--out", str(out)])
    check_table(out, "mp3d_test", ["DM-LRN", "LRN", "LRN + mask", *COMPARISON_ROWS])
    for run, smoke_model in (("DM-LRN", "dm_lrn_b0"), ("LRN", "lrn_b0"), ("LRN_+_mask", "lrn_mask_b0")):
        assert (out / run / "checkpoints" / "last.ckpt").is_file()
        config = yaml.safe_load((out / run / "config.yaml").read_text())
        model = config["model"]["init_args"]
        assert model["model"] == smoke_model  # the config's variant (B4 in the paper) on B0
        assert model["loss"] == "pairwise_log_l1" and model["align_median"]
        assert config["seed_everything"] == 0 and model["channels_last"]  # the config's, not drifted
        assert config["trainer"]["precision"] == default_precision() == precision
    for run, (name, loss) in COMPARISON_ROWS.items():  # every trainable row trains, each its own way
        directory = out / Experiment(run, "").dirname
        assert (directory / "checkpoints" / "last.ckpt").is_file()
        model = yaml.safe_load((directory / "config.yaml").read_text())["model"]["init_args"]
        assert (model["model"], model["loss"]) == (name, loss)
        assert model["align_median"] == (loss == "pairwise_log_l1")
        assert model["lr_schedule"] == (None if "(ours)" in run else "plateau" if name == "van_gansbeke2019"
                                        else "multistep")
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("metrics.json")}
    capsys.readouterr()
    load("mp3d_table").main(["--out", str(out)])
    assert capsys.readouterr().out.count("finished earlier") == 7
    assert stamps == {p: p.stat().st_mtime_ns for p in out.rglob("metrics.json")}


def test_mp3d_table_tests_released_and_own_weights_row_by_row(tmp_path, release_folder, capsys):
    """``--checkpoint FOLDER`` fits the DM-LRN rows; ``ROW=FILE`` gives a comparison row a release-format file."""
    li = dmzoo.create_model("msg_chn")
    li_file = tmp_path / "final.pth.tar"  # MSG-CHN's trainer checkpoint: {"net": DataParallel state dict, ...}
    torch.save({"net": {f"module.{k}": v for k, v in li.state_dict().items()}, "epoch": 28}, li_file)
    out = tmp_path / "mp3d"
    table = load("mp3d_table").main(["--out", str(out), "--checkpoint", str(release_folder),
                                     "--checkpoint", f"Li et al.={li_file}"])
    printed = capsys.readouterr().out
    for left_out in ("Gansbeke et al.", "Gansbeke et al. (ours)", "Li et al. (ours)", "Huang et al."):
        assert f"[{left_out}] left out: no --checkpoint fits" in printed
    with open(out / "results.csv") as handle:
        assert [r["run"] for r in csv.DictReader(handle)] == ["DM-LRN", "LRN", "LRN + mask", "Li et al."]
    assert not (out / "Li_et_al." / "checkpoints" / "last.ckpt").exists()  # tested, never trained
    config = yaml.safe_load((out / "Li_et_al." / "config.yaml").read_text())["model"]["init_args"]
    assert config["init_weights"] == str(li_file) and config["model"] == "msg_chn"
    recorded = json.loads((out / "Li_et_al." / "metrics.json").read_text())
    module = dmzoo.DepthCompletionSystem(model="msg_chn", init_weights=str(li_file))
    trainer = L.Trainer(logger=False, enable_progress_bar=False, enable_model_summary=False)
    expected = trainer.test(module, MotorcycleDataModule(**SMOKE_DATA["init_args"]), verbose=False)[0]
    assert recorded["rmse"] == pytest.approx(float(expected["test/rmse"]), rel=1e-6)
    assert "| Li et al. |" in table


@pytest.mark.parametrize("dataset,table,precision", [("matterport", "mp3d_loss_ablation", "32-true"),
                                                     ("kitti", "kitti_loss_ablation", "bf16-mixed")],
                         indirect=["precision"])
def test_loss_ablation_smoke(tmp_path, dataset, table, precision):
    out = tmp_path / dataset
    load("loss_ablation").main(["--dataset", dataset, "--out", str(out)])
    check_table(out, table, list(PAPER[table]["rows"]))


# fp32: bf16 on a CPU without it took this test 285 s of a 16-minute suite; the bf16 training of the
# comparison models is checked by test_mp3d_table_smoke_and_rerun_skips (both precisions).
@pytest.mark.parametrize("precision", ["32-true"], indirect=True)
def test_nyu_sampling_smoke(tmp_path, precision):
    load("nyu_sampling").main(["--out", str(tmp_path)])
    sparse = [c for c in [*PAPER["nyu_test"]["columns"], *PAPER["nyu_test"]["extra_metrics"]] if c.startswith("sparse")]
    check_table(tmp_path, "nyu_test", ["DM-LRN", "Huang et al.", "Gansbeke et al.", "Li et al."],
                missing={"Huang et al.": sparse})  # the paper trains Huang et al. semi-dense only
    semi = json.loads((tmp_path / "semi-dense" / "metrics.json").read_text())
    with open(tmp_path / "results.csv") as handle:
        row = next(csv.DictReader(handle))
    # NYUv2's table prints delta in percent.
    assert float(row["semi-dense delta_1.25 (dmzoo)"]) == pytest.approx(100 * semi["delta_1.25"], rel=1e-5)
    for run, loss in (("Huang_et_al._semi-dense", "huang_boundary_consistency"),
                      ("Gansbeke_et_al._sparse", "gansbeke_mse"), ("Li_et_al._semi-dense", "msg_chn_mse")):
        config = yaml.safe_load((tmp_path / run / "config.yaml").read_text())
        assert config["model"]["init_args"]["loss"] == loss  # the official training procedure
    assert not (tmp_path / "Huang_et_al._sparse").exists()


@pytest.mark.parametrize("precision", ["bf16-mixed"], indirect=True)
def test_kitti_table_and_scannet_cross_smoke(tmp_path, precision):
    load("kitti_table").main(["--out", str(tmp_path / "kitti")])
    check_table(tmp_path / "kitti", "kitti_test", ["DM-LRN"])
    assert "val_selection_cropped" in (tmp_path / "kitti" / "results.md").read_text()
    metrics = json.loads((tmp_path / "kitti" / "DM-LRN" / "metrics.json").read_text())
    assert {"rmse", "mae", "irmse", "imae"} <= set(metrics)
    load("scannet_cross").main(["--out", str(tmp_path / "scannet")])
    check_table(tmp_path / "scannet", "scannet_test", ["DM-LRN", "Gansbeke et al.", "Li et al."])


def test_backbone_ablation_smoke_writes_the_plot(tmp_path):
    load("backbone_ablation").main(["--out", str(tmp_path)])
    text = (tmp_path / "results.md").read_text()
    assert SMOKE_HEADER in text
    for b in ("B0", "B1", "B2", "B3", "B4"):
        assert f"| {b} |" in text
    png = (tmp_path / "rmse_vs_backbone.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


class CrashAfterFirstEpoch(L.Callback):
    """A crash (power cut, out of memory, Ctrl-C) at the end of the first epoch."""

    def on_train_epoch_end(self, trainer, pl_module):
        if trainer.current_epoch == 0:
            raise RuntimeError("simulated crash")


def test_interrupted_run_resumes_from_its_checkpoint(tmp_path, capsys):
    parser = recipe_parser("t")
    args = resolve_budget(parser.parse_args(["--epochs", "2", "--accelerator", "cpu"]), "interrupted")
    experiment = Experiment("interrupted", "sample", callbacks=[CrashAfterFirstEpoch()])
    with pytest.raises(RuntimeError, match="simulated crash"):
        run_experiment(experiment, tmp_path, args)
    last = tmp_path / "interrupted" / "checkpoints" / "last.ckpt"
    assert last.is_file()
    assert not (tmp_path / "interrupted" / "metrics.json").exists()
    crashed = torch.load(last, weights_only=False)
    assert crashed["global_step"] == 2  # one epoch of 2 steps (4 crops, batch 2)
    experiment.callbacks = []
    metrics, best = run_experiment(experiment, tmp_path, args)
    assert best is None  # the sample config monitors no validation metric
    assert "resuming from" in capsys.readouterr().out
    assert math.isfinite(metrics["rmse"])
    final = torch.load(last, weights_only=False)
    # The second epoch ran once, and the first was not repeated: no epoch lost, none done twice.
    assert final["global_step"] == 4
    assert final["loops"]["fit_loop"]["epoch_progress"]["total"]["completed"] == 2


def test_a_monitored_run_also_tests_its_best_epoch_on_validation(tmp_path, precision):
    """The best epoch's figures are float32 whatever the run's precision (``eval_fp32``): a plain
    32-true re-test of its checkpoint prints them again."""
    args = resolve_budget(recipe_parser("t").parse_args(["--epochs", "2", "--accelerator", "cpu"]), "best")
    validated = {"trainer.limit_val_batches": 1.0, "checkpoint.monitor": "val/rmse", "checkpoint.mode": "min"}
    metrics, best = run_experiment(Experiment("best", "sample", validated), tmp_path, args)
    (path,) = (tmp_path / "best" / "checkpoints").glob("best-epoch=*.ckpt")
    assert best["epoch"] == int(path.stem.split("=")[1]) + 1 in (1, 2)
    assert json.loads((tmp_path / "best" / "metrics_best_val.json").read_text()) == best
    module = dmzoo.DepthCompletionSystem.load_from_checkpoint(path)
    data = MotorcycleDataModule(**SMOKE_DATA["init_args"])
    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False)
    retested = trainer.test(module, data, verbose=False)[0]
    assert retested["test/rmse"] == pytest.approx(best["rmse"], rel=1e-6)
    assert set(metrics) == set(best) - {"epoch"}
    text = write_table(tmp_path, "mp3d_test", {"DM-LRN": metrics}, paper_rows={"DM-LRN": "DM-LRN"}, smoke=True,
                       best={"DM-LRN": best}, protocol="protocol: test")
    assert f"| DM-LRN (best val, epoch {int(best['epoch'])}) |" in text and "\nprotocol: test\n" in text


def test_protocol_flag_prints_every_card_and_runs_nothing(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        load("mp3d_table").main(["--out", str(tmp_path), "--protocol", "--data-root", str(tmp_path)])
    printed = capsys.readouterr().out
    assert exit_info.value.code == 0 and not any(tmp_path.iterdir())
    assert ("Runs: DM-LRN, LRN, LRN + mask, Gansbeke et al., Li et al., Gansbeke et al. (ours), "
            "Li et al. (ours).") in printed
    assert ("| model | DM-LRN: dm_lrn_b4; LRN: lrn_b4; LRN + mask: lrn_mask_b4; Gansbeke et al.: van_gansbeke2019; "
            "Li et al.: msg_chn; Gansbeke et al. (ours): van_gansbeke2019; Li et al. (ours): msg_chn |") in printed
    auto = "split at launch over the devices found (trainer.devices: auto) x 1 node"
    assert (f"| batch | DM-LRN: global 32, {auto}, at most 32 per device; LRN: global 32, {auto}, at most 32 per device; "
            f"LRN + mask: global 32, {auto}, at most 32 per device; Gansbeke et al.: global 7, {auto}, at most 7 per "
            "device; Li et al.: global 16,") in printed
    assert ("| loss reduction | DM-LRN: mean over every valid pixel of the batch; LRN: mean over every valid pixel of "
            "the batch; LRN + mask: mean over every valid pixel of the batch; Gansbeke et al.: the official loss's own;") \
        in printed
    assert "`model.init_args.align_median`" in printed and "authors' utils/model_zoo.py" in printed
    released = resolve_budget(recipe_parser("t").parse_args(["--loss-setting", "released"]), "t").overrides
    assert released["model.init_args.loss"] == "log_l1" and released["model.init_args.align_median"] is False


def test_protocol_splits_the_global_batch_over_the_devices_and_refuses_a_split_that_does_not_divide(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:  # no --data-root: the cards of the runs on the paper's data
        load("mp3d_table").main(["--out", str(tmp_path), "--protocol", "--devices", "4"])
    printed = capsys.readouterr().out
    assert exit_info.value.code == 0 and not any(tmp_path.iterdir())
    assert "| batch | DM-LRN: global 32 = 8 per device x 4 devices x 1 node; LRN: global 32 = 8 per device" in printed
    assert "Li et al.: global 16 = 4 per device x 4 devices x 1 node" in printed
    assert ("[Gansbeke et al.] left out: the global batch 7 (data.init_args.batch_size x "
            "trainer.accumulate_grad_batches) does not split over 4 devices x 1 node = 4 processes: run 1, 7 "
            "processes") in printed
    with pytest.raises(SystemExit) as exit_info:
        load("mp3d_table").main(["--out", str(tmp_path), "--protocol", "--devices", "3"])
    message = str(exit_info.value.code)
    assert message == ("dmzoo recipe: error: the global batch 32 (data.init_args.batch_size x "
                       "trainer.accumulate_grad_batches) does not split over 3 devices x 1 node = 3 processes: run 1, "
                       "2, 4, 8, 16, 32 processes (trainer.devices x trainer.num_nodes), or change the batch")
    args = resolve_budget(recipe_parser("t").parse_args(["--data-root", "d", "--num-nodes", "2",
                                                          "--max-batch-per-device", "4", "--no-sync-batchnorm"]), "t")
    assert {key: args.overrides[key] for key in ("trainer.num_nodes", "global_batch.max_per_device",
                                                  "trainer.sync_batchnorm")} == {
        "trainer.num_nodes": 2, "global_batch.max_per_device": 4, "trainer.sync_batchnorm": False}


@pytest.mark.parametrize("source", ["sample", "matterport"])
def test_sampling_strategies_figure(tmp_path, capsys, source):
    argv = ["--out", str(tmp_path / "fig"), "--height", "64", "--width", "80"]
    if source == "matterport":
        from fixtures.datasets import write_matterport

        write_matterport(tmp_path / "mp", size=(64, 80))
        argv += ["--dataset", "matterport", "--data-root", str(tmp_path / "mp")]
    load("sampling_strategies").main(argv)
    printed = capsys.readouterr().out
    png = (tmp_path / "fig" / "sampling_strategies.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    rows = {line.split()[0] for line in printed.splitlines() if line.strip()}
    assert {"original", "felzenszwalb", "quickshift", "slic", "uniform"} <= rows
    # The uniform panel keeps 500 points of 64 x 80 = 5120 pixels at most (printed to 0.1 %).
    uniform = next(line for line in printed.splitlines() if line.startswith("uniform"))
    assert float(uniform.split()[1].rstrip("%")) <= 100 * 500 / 5120 + 0.05


def test_recipe_evaluates_trained_weights_without_training(tmp_path, release_folder):
    out = tmp_path / "scannet"
    load("scannet_cross").main(["--out", str(out), "--checkpoint", str(release_folder)])
    run = out / "DM-LRN"
    assert not (run / "checkpoints" / "last.ckpt").exists()  # tested, never trained
    config = yaml.safe_load((run / "config.yaml").read_text())
    assert config["model"]["init_args"]["init_weights"] == str(release_folder / "dm-lrn_b4.pth")
    assert config["model"]["init_args"]["align_median"] is False
    # The recipe's figures are those of the public API on the same weights and data.
    module = dmzoo.DepthCompletionModule(model="dm_lrn_b4", channels_last=True,
                                         init_weights=str(release_folder / "dm-lrn_b4.pth"))
    trainer = L.Trainer(logger=False, enable_progress_bar=False, enable_model_summary=False,
                        precision=default_precision())
    expected = trainer.test(module, MotorcycleDataModule(**SMOKE_DATA["init_args"]), verbose=False)[0]
    recorded = json.loads((run / "metrics.json").read_text())
    assert recorded["rmse"] == pytest.approx(float(expected["test/rmse"]), rel=1e-6)
    with pytest.raises(ValueError, match="neither a file, a folder nor a pretrained tag of "
                                         "dm_lrn_b4 \\(its tags: mp3d, mp3d_berhu\\)"):
        load("scannet_cross").main(["--out", str(tmp_path / "x"), "--checkpoint", "nyu"])


def test_recipe_and_dmzoo_fit_resolve_the_identical_run(tmp_path, capsys):
    from dmzoo.recipes import mp3d_table
    from dmzoo.reproduce import experiment_overrides, run

    args = mp3d_table.parse_args(["--data-root", str(tmp_path), "--pretrained", "false"])
    experiment = mp3d_table.experiments(args)[0]
    cli = run(experiment.config, experiment_overrides(experiment, tmp_path / "run", args), fit=False)
    recipe = yaml.safe_load(cli.parser.dump(cli.config, skip_none=False))
    capsys.readouterr()
    with pytest.raises(SystemExit):
        dmzoo_main(["fit", "--config", str(RECIPES / "configs" / "matterport_dm_lrn_b4.yaml"), "--data.init_args.root",
                    str(tmp_path), "--model.init_args.pretrained", "false", "--print_config"])
    fit = yaml.safe_load(capsys.readouterr().out)
    for config in (recipe, fit):  # output folders differ by design
        config["trainer"].pop("default_root_dir")
        config["checkpoint"].pop("dirpath", None)  # a link target: print_config leaves it out
    # A recipe keeps last.ckpt and the best epoch on validation.
    for key, value in (("enable_version_counter", False), ("save_top_k", 1), ("filename", "best-{epoch}")):
        assert recipe["checkpoint"].pop(key) == value
        fit["checkpoint"].pop(key)
    assert fit.pop("ckpt_path") is None and fit.pop("weights_only") is None
    assert recipe == fit
    assert fit["seed_everything"] == 0 and fit["model"]["init_args"]["channels_last"] is True
    assert fit["trainer"]["precision"] == default_precision()


def test_run_config_yaml_is_a_dmzoo_fit_config(tmp_path, capsys):
    """A recipe's ``config.yaml`` trains the same run again under ``dmzoo fit --config``."""
    parser = recipe_parser("t")
    args = resolve_budget(parser.parse_args(["--accelerator", "cpu"]), "again")
    run_experiment(Experiment("again", "sample"), tmp_path, args)
    written = yaml.safe_load((tmp_path / "again" / "config.yaml").read_text())
    capsys.readouterr()
    with pytest.raises(SystemExit):
        dmzoo_main(["fit", "--config", str(tmp_path / "again" / "config.yaml"), "--print_config"])
    printed = yaml.safe_load(capsys.readouterr().out)
    printed.pop("ckpt_path"), printed.pop("weights_only")
    assert printed == written
    assert written["data"]["init_args"]["crop_size"] == SMOKE_DATA["init_args"]["crop_size"]


@pytest.mark.slow
def test_the_wheel_alone_carries_the_recipes_and_configs(tmp_path):
    """Build the wheel, install it outside the checkout, run a recipe and a shipped config there."""
    import shutil
    import subprocess
    import sys
    import zipfile

    root = Path(__file__).resolve().parents[1]
    source = tmp_path / "source"
    shutil.copytree(root / "src", source / "src", ignore=shutil.ignore_patterns("*.egg-info", "__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        if (root / name).is_file():
            shutil.copy(root / name, source / name)
    pip = [sys.executable, "-m", "pip", "-q"]
    subprocess.run([*pip, "wheel", str(source), "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "dist")],
                   check=True)
    (wheel,) = (tmp_path / "dist").glob("dmzoo-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    configs = {f"dmzoo/recipes/configs/{p.name}" for p in (root / "recipes" / "configs").glob("*.yaml")}
    assert configs and configs <= names
    assert {"dmzoo/recipes/paper_results.yaml", "dmzoo/recipes/loss_ablation.py"} <= names
    subprocess.run([*pip, "install", "--no-deps", "--target", str(tmp_path / "site"), str(wheel)], check=True)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "site")}

    def python(*args):
        return subprocess.run([sys.executable, *args], cwd=work, env=env, capture_output=True, text=True)

    where = python("-c", "import dmzoo; print(dmzoo.__file__)")
    assert where.stdout.strip().startswith(str(tmp_path / "site")), where
    recipe = python("-m", "dmzoo.recipes.kitti_table", "--out", "kitti", "--accelerator", "cpu")
    assert recipe.returncode == 0, recipe.stderr[-2000:]
    assert SMOKE_HEADER in (work / "kitti" / "results.md").read_text()
    fit = python("-m", "dmzoo.cli", "fit", "--config", "sample", "--trainer.max_epochs", "1",
                 "--trainer.default_root_dir", "fit", "--trainer.enable_progress_bar", "false")
    assert fit.returncode == 0, fit.stderr[-2000:]
    assert (work / "fit" / "checkpoints" / "last.ckpt").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["bf16-mixed"], indirect=True)
def test_modulation_cost_trains_the_three_models_under_one_budget(tmp_path, precision):
    table = load("modulation_cost").main(["--out", str(tmp_path), "--steps", "2"])
    with open(tmp_path / "results.csv") as handle:
        rows = {r["model"]: r for r in csv.DictReader(handle)}
    assert list(rows) == ["LRN", "DM-LRN", "DM-LRN lite"]
    # The demo's set-up with the step count replaced: 2 steps each, tested on the held-out region.
    config = yaml.safe_load((tmp_path / "DM-LRN_lite" / "config.yaml").read_text())
    assert config["model"]["init_args"]["model"] == "dm_lrn_lite_b0"
    assert config["data"]["init_args"]["samples_per_epoch"] == 2 * config["data"]["init_args"]["batch_size"]
    assert [float(rows[m]["gflop"]) for m in rows] == pytest.approx([2.7, 13.1, 7.27], abs=0.05)
    assert all(float(r["step_s"]) > 0 and math.isfinite(float(r["rmse"])) for r in rows.values())
    assert "| DM-LRN lite | " in table
    with pytest.raises(SystemExit):
        load("modulation_cost").main(["--out", str(tmp_path), "--checkpoint", "mp3d"])


def test_kitti_table_tests_the_comparison_models_released_weights(tmp_path, capsys):
    files = {}
    for row, name in (("Gansbeke", "van_gansbeke2019"), ("Li et al.", "msg_chn")):
        files[row] = tmp_path / f"{name}.pth.tar"
        torch.save({"state_dict": dmzoo.create_model(name).state_dict()}, files[row])
    out = tmp_path / "kitti"
    load("kitti_table").main(["--out", str(out), *(a for row, f in files.items() for a in ("--checkpoint", f"{row}={f}"))])
    assert "[DM-LRN] left out: no --checkpoint fits dm_lrn_b4" in capsys.readouterr().out
    with open(out / "results.csv") as handle:
        assert [r["run"] for r in csv.DictReader(handle)] == ["Gansbeke", "Li et al."]
    gansbeke = yaml.safe_load((out / "Gansbeke" / "config.yaml").read_text())["model"]["init_args"]
    assert gansbeke["model_kwargs"] == {"max_depth": 85.0} and gansbeke["metrics"] == "kitti"  # the official test clamp
    assert {"rmse", "irmse"} <= set(json.loads((out / "Li_et_al." / "metrics.json").read_text()))
