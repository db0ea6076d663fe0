"""One way to run an experiment: a shipped config plus overrides, through ``dmzoo fit``'s CLI.

:func:`run` builds :class:`~dmzoo.lightning_cli.DmzooCLI` (the LightningCLI subclass behind ``dmzoo
fit``) from a config and a few overrides, so a recipe, the demo and ``dmzoo fit --config NAME
--key value ...`` train the identical run from the identical resolved config. A recipe describes
its runs as :class:`Experiment` objects (a config name and overrides) and calls
:func:`run_experiments`, then :func:`write_table`. Each run trains and tests in its own
directory under ``--out``, holding its resolved configuration (``config.yaml``, which ``dmzoo fit
--config`` accepts), its checkpoints (``checkpoints/``) and, once finished, its test metrics
(``metrics.json``). Rerunning a recipe skips finished runs and resumes an interrupted one from its
newest intact checkpoint (checkpoints are written atomically; a truncated ``last.ckpt`` is
skipped with a warning).
"""
from __future__ import annotations

import argparse
import copy
import csv
import json
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning as L
import yaml

from dmzoo.checkpoint_io import newest_intact_checkpoint, read_lightning_checkpoint
from dmzoo.lightning_cli import DmzooCLI
from dmzoo.distributed import BatchSplitError
from dmzoo.protocol import format_card, protocol_card, protocol_line
from dmzoo.recipes import PAPER_RESULTS, config_path

#: The header of every table made on the embedded sample instead of the paper's dataset.
SMOKE_HEADER = "smoke run on the embedded sample: not comparable to the paper"
#: The embedded sample sized for a smoke run: a few small crops, one evaluation view.
SMOKE_DATA = {"class_path": "dmzoo.data.sample.MotorcycleDataModule",
              "init_args": {"crop_size": [64, 96], "batch_size": 2, "samples_per_epoch": 4, "eval_views": 1}}

#: The data root that ``--protocol`` without ``--data-root`` describes: the cards are of the real runs.
PROTOCOL_DATA_ROOT = Path("DATA_ROOT")

#: ``--loss-setting released``: how the authors' released checkpoints were trained.
RELEASED_LOSS = {"model.init_args.loss": "log_l1", "model.init_args.align_median": False}


def resolve_config(config: str | os.PathLike | Mapping[str, Any],
                   overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The settings of a run: ``config`` (a file, a shipped config's name or a mapping) with ``overrides``.

    ``overrides`` maps dotted keys to values, e.g. ``{"trainer.max_epochs": 1,
    "data.init_args.root": "/data/matterport"}``; a value replaces the whole entry, so
    ``{"data": {...}}`` swaps the DataModule. The result is what :func:`run` parses.
    """
    settings = (copy.deepcopy(dict(config)) if isinstance(config, Mapping)
                else yaml.safe_load(config_path(config).read_text()) or {})
    for dotted, value in (overrides or {}).items():
        *parents, leaf = dotted.split(".")
        node = settings
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = copy.deepcopy(value)
    return settings


def run(config: str | os.PathLike | Mapping[str, Any], overrides: Mapping[str, Any] | None = None, *,
        fit: bool = True, ckpt_path: str | os.PathLike | None = None,
        callbacks: Sequence[L.Callback] = ()) -> DmzooCLI:
    """Build the run of ``config`` with ``overrides`` as ``dmzoo fit`` would, and train it.

    Args:
        config: a config file, the name of a shipped config (``dmzoo configs list``) or a mapping.
        overrides: dotted keys to values (see :func:`resolve_config`).
        fit: train; ``False`` only builds the model, DataModule and Trainer.
        ckpt_path: a checkpoint to resume training from.
        callbacks: Trainer callbacks added to the config's.

    Returns:
        The CLI object: ``.model``, ``.datamodule``, ``.trainer`` and the resolved ``.config``
        (``.parser.dump(.config)`` is the YAML that ``dmzoo fit --config`` takes).
    """
    cli = DmzooCLI(args=resolve_config(config, overrides), run=False,
                   trainer_defaults={"callbacks": list(callbacks)})
    if fit:
        cli.trainer.fit(cli.model, cli.datamodule, ckpt_path=None if ckpt_path is None else os.fspath(ckpt_path))
    return cli


@dataclass
class Experiment:
    """One training + test run: a config and the overrides that make it this run.

    Args:
        name: row label and directory name (letters, digits, ``_``, ``-``, ``+`` and spaces).
        config: a shipped config's name or a config file.
        overrides: dotted keys to values (see :func:`resolve_config`).
        test_datamodule: builds the DataModule to test on, when it differs (cross-dataset tests).
        callbacks: Trainer callbacks added to the config's.
        checkpoint: trained weights to test instead of training (set by :func:`run_experiments`
            from ``--checkpoint``; see :func:`trained_weights`).
    """

    name: str
    config: str | os.PathLike
    overrides: dict[str, Any] = field(default_factory=dict)
    test_datamodule: Callable[[], L.LightningDataModule] | None = None
    callbacks: list[L.Callback] = field(default_factory=list)
    checkpoint: str | None = None

    @property
    def dirname(self) -> str:
        return "".join(c if c.isalnum() or c in "_-+." else "_" for c in self.name)


#: File name (without ``.ckpt``) of a run's best checkpoint on its monitored validation metric.
BEST_CHECKPOINT = "best-{epoch}"


class RunResults(dict):
    """Each run's test metrics of its last epoch (name -> metric -> value), and beside them:

    ``best``: name -> the test metrics of the run's best epoch on validation, with ``epoch``
    (runs without a monitored metric have none); ``protocol``: the runs' :func:`~dmzoo.protocol.protocol_line`.
    """

    def __init__(self, last: Mapping[str, Mapping[str, float]], best: Mapping[str, Mapping[str, float]],
                 protocol: str) -> None:
        super().__init__(last)
        self.best, self.protocol = dict(best), protocol


class CheckpointOnException(L.pytorch.callbacks.Checkpoint):
    """Save ``path`` when a fit stops on an exception (a crash, Ctrl-C), mid-epoch included.

    Unlike Lightning's ``OnExceptionCheckpoint``, the file is kept at teardown: it is what the
    next run resumes from.
    """

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = Path(path)

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule,
                     exception: BaseException) -> None:
        trainer.save_checkpoint(self.path)


def recipe_parser(description: str) -> argparse.ArgumentParser:
    """The arguments every recipe takes; left out, a setting is the config's (the paper's)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--data-root", type=Path, default=None,
                        help="the dataset root; without it, a smoke run on the embedded sample")
    parser.add_argument("--out", type=Path, default=None, help="output directory")
    parser.add_argument("--epochs", type=int, default=None,
                        help="training epochs (default: the config's, the paper's; smoke run: 1)")
    parser.add_argument("--batch-size", type=int, default=None,
                        help="the global batch, split over devices x nodes (default: the config's; smoke run: 2)")
    parser.add_argument("--accelerator", default=None, help="Lightning accelerator (default: the config's, or auto)")
    parser.add_argument("--devices", default=None, help="Lightning devices per node (default: the config's, or auto)")
    parser.add_argument("--num-nodes", type=int, default=None,
                        help="nodes (machines) of the run, each with --devices (default: the config's, 1); "
                             "docs/cluster.md launches it with SLURM or torchrun")
    parser.add_argument("--max-batch-per-device", type=int, default=None,
                        help="the most images a device holds at once: the global batch then accumulates "
                             "gradients over several batches (default: the config's global_batch.max_per_device, "
                             "else its data.init_args.batch_size)")
    parser.add_argument("--sync-batchnorm", action=argparse.BooleanOptionalAction, default=None,
                        help="batch-norm statistics over the global batch on several devices (SyncBatchNorm; "
                             "default: the config's trainer.sync_batchnorm, on in the shipped configs)")
    parser.add_argument("--precision", default=None,
                        help="Lightning precision (default: the config's, else dmzoo.precision.default_precision())")
    parser.add_argument("--num-workers", type=int, default=None, help="DataLoader workers (default: the config's)")
    parser.add_argument("--pretrained", default=None,
                        help="encoder weights: 'true' (ImageNet: the authors' start, EfficientNet-PyTorch's "
                             "release file, downloaded), 'false', 'timm' or 'timm:<name>.<tag>' (timm's hub "
                             "weights, e.g. timm:tf_efficientnet_b4.in1k), or a local EfficientNet-PyTorch or "
                             "timm state dict (default: the config's; smoke runs always start from random weights)")
    parser.add_argument("--loss-setting", choices=("paper", "released"), default="paper",
                        help="paper (default): the config's loss, e.g. Table 1's pairwise log L1 with median "
                             "alignment; released: log L1 without alignment, as the authors' released "
                             "checkpoints were trained (recipes that vary the loss keep theirs)")
    parser.add_argument("--protocol", action="store_true",
                        help="print every run's protocol card (each setting, its source and config key) "
                             "and exit without running; without --data-root, the cards of the runs on the "
                             "paper's data (a smoke run is no protocol)")
    parser.add_argument("--checkpoint", action="append", default=None, metavar="WEIGHTS | ROW=WEIGHTS",
                        help="evaluate trained weights instead of training: a pretrained tag ('mp3d': the "
                             "authors' release files, downloaded; 'kitti': the released KITTI weights of the "
                             "comparison models), a folder holding the authors' release files (dm-lrn_b4.pth, "
                             "...) or one checkpoint file (for a recipe of one model); 'ROW=WEIGHTS' gives one "
                             "row its own (e.g. 'Li et al.=runs/li/last.ckpt'); repeatable. Rows that none of "
                             "them fits are left out, with a note")
    return parser


def pretrained_argument(value: str) -> bool | str:
    """A ``--pretrained`` value: ``true`` / ``false`` (any case) as booleans, anything else a file."""
    return {"true": True, "false": False}.get(str(value).lower(), str(value))


def demo_steps(steps: int, batch_size: int | None = None) -> dict[str, int]:
    """The override that makes the shipped ``demo`` config train ``steps`` steps (its one epoch).

    ``batch_size`` defaults to the config's.
    """
    batch_size = batch_size or resolve_config("demo")["data"]["init_args"]["batch_size"]
    return {"data.init_args.samples_per_epoch": steps * batch_size}


def resolve_budget(args: argparse.Namespace, name: str) -> argparse.Namespace:
    """Fill in the run settings from the command line: the config's on real data, a tiny budget on the sample.

    Sets ``smoke`` (no ``--data-root``), ``out`` (default ``runs/<name>``, or ``runs/<name>_smoke``)
    and ``overrides``: the dotted config keys that every run of the recipe takes. ``--protocol``
    without ``--data-root`` describes the runs on real data, under :data:`PROTOCOL_DATA_ROOT`.
    """
    if getattr(args, "protocol", False) and args.data_root is None:
        args.data_root = PROTOCOL_DATA_ROOT
    args.smoke = args.data_root is None
    if args.out is None:
        suffix = ("_smoke" if args.smoke else "") + ("_checkpoint" if args.checkpoint else "")
        args.out = Path("runs") / f"{name}{suffix}"
    overrides: dict[str, Any] = {}
    if args.smoke:
        overrides.update({"data": copy.deepcopy(SMOKE_DATA), "trainer.max_epochs": 1,
                          "trainer.limit_val_batches": 0, "trainer.log_every_n_steps": 1,
                          "checkpoint.monitor": None, "model.init_args.pretrained": False})
    elif args.pretrained is not None:
        overrides["model.init_args.pretrained"] = pretrained_argument(args.pretrained)
    if getattr(args, "loss_setting", "paper") == "released":
        overrides.update(RELEASED_LOSS)
    data = "data.init_args."
    for key, value in (("trainer.max_epochs", args.epochs), (data + "batch_size", args.batch_size),
                       ("trainer.accelerator", args.accelerator), ("trainer.devices", args.devices),
                       ("trainer.num_nodes", args.num_nodes),
                       ("trainer.sync_batchnorm", args.sync_batchnorm),
                       ("global_batch.max_per_device", args.max_batch_per_device),
                       ("trainer.precision", args.precision), (data + "num_workers", args.num_workers)):
        if value is not None:
            overrides[key] = value
    args.overrides = overrides
    return args


def trained_weights(model: str, checkpoint: str) -> dict[str, Any]:
    """``DepthCompletionSystem`` arguments that start ``model`` from ``checkpoint``'s weights.

    ``checkpoint`` is a pretrained tag (``mp3d``, ``kitti``), a folder with the authors' release
    files, or one checkpoint file. Predictions are not median-aligned: the released models were
    trained with losses that fix the scale, and their evaluations do not align.
    """
    from dmzoo.models import PRETRAINED, list_models

    path = Path(checkpoint)
    if path.is_dir():
        tag = next((t for t in PRETRAINED.values() if t.model == model and t.tag == "mp3d"), None)
        if tag is None or not (path / tag.file).is_file():
            expected = tag.file if tag else f"a release file of {model}"
            raise FileNotFoundError(f"{path} has no {expected}: put the authors' release files "
                                    f"there (their names as released), or pass one file")
        return dict(model=model, init_weights=str(path / tag.file), pretrained=False, align_median=False)
    if path.is_file():
        return dict(model=model, init_weights=str(path), pretrained=False, align_median=False)
    tags = [name.partition(".")[2] for name in list_models(f"{model}.*", pretrained=True)]
    if checkpoint not in tags:
        raise ValueError(f"--checkpoint {checkpoint!r} is neither a file, a folder nor a "
                         f"pretrained tag of {model} (its tags: {', '.join(tags) or 'none'})")
    return dict(model=f"{model}.{checkpoint}", pretrained=True, align_median=False)


def experiment_model(experiment: Experiment, args: argparse.Namespace) -> str:
    """The model an experiment's config trains, with the recipe's and the experiment's overrides."""
    overrides = {**getattr(args, "overrides", {}), **experiment.overrides}
    return overrides.get("model.init_args.model") or resolve_config(experiment.config)["model"]["init_args"]["model"]


def experiment_checkpoint(experiment: Experiment, experiments: Sequence[Experiment],
                          args: argparse.Namespace) -> str | None:
    """The ``--checkpoint`` weights of one run: its ``ROW=WEIGHTS`` entry, else the last plain entry
    where it fits the run's model (a file; a folder or tag of that model), else None."""
    given = getattr(args, "checkpoint", None) or []
    given = [given] if isinstance(given, str) else list(given)
    names = {e.name for e in experiments}
    rows = {row: weights for row, sep, weights in (v.partition("=") for v in given) if sep and row in names}
    if experiment.name in rows:
        return rows[experiment.name]
    plain = [v for v in given if v.partition("=")[0] not in names]
    if not plain:
        return None
    value, model = plain[-1], experiment_model(experiment, args)
    from dmzoo.models import PRETRAINED, list_models

    path = Path(value)
    has_release_file = any(t.model == model and t.tag == "mp3d" for t in PRETRAINED.values())
    fits = (path.is_file() or (path.is_dir() and has_release_file)
            or f"{model}.{value}" in list_models(pretrained=True))
    return value if fits else None


def experiment_overrides(experiment: Experiment, run_dir: Path, args: argparse.Namespace) -> dict[str, Any]:
    """All overrides of one run: the recipe's, the experiment's, its directory and ``--checkpoint``."""
    # last.ckpt, written when training ends (so a resume repeats no epoch) and overwritten even
    # when CheckpointOnException wrote it (no last-v1.ckpt); and, where the config monitors a
    # validation metric, the best epoch's checkpoint beside it.
    overrides = {**args.overrides, **experiment.overrides, "trainer.default_root_dir": os.fspath(run_dir),
                 "checkpoint.enable_version_counter": False}
    monitored = resolve_config(experiment.config, overrides).get("checkpoint", {}).get("monitor")
    overrides.update({"checkpoint.save_top_k": 1, "checkpoint.filename": BEST_CHECKPOINT} if monitored
                     else {"checkpoint.save_top_k": 0})
    checkpoint, smoke = getattr(experiment, "checkpoint", None), getattr(args, "smoke", False)
    if not (checkpoint or smoke and "model.init_args.model" not in overrides):
        return overrides
    model = experiment_model(experiment, args)
    if checkpoint:
        overrides.update({f"model.init_args.{k}": v for k, v in trained_weights(model, checkpoint).items()})
    else:
        overrides["model.init_args.model"] = smoke_model(model)
    return overrides


def smoke_model(model: str) -> str:
    """The model a smoke run trains in place of a config's ``model``: the same variant on the B0 backbone.

    A smoke run checks a recipe's machinery, not its accuracy, so it takes the cheapest backbone.
    A recipe whose experiments name their models (the backbone ablation) keeps them.
    """
    variant, backbone = model.rsplit("_b", 1) if "_b" in model else (model, "")
    return f"{variant}_b0" if backbone.isdigit() else model


def run_experiment(experiment: Experiment, out: Path, args: argparse.Namespace
                   ) -> tuple[dict[str, float], dict[str, float] | None]:
    """Train and test one experiment in ``out/<name>``, or read its finished metrics.

    Returns the test metrics of the last epoch and, where the config monitors a validation
    metric, those of the best epoch on it (with its ``epoch``), else None.
    """
    run_dir = out / experiment.dirname
    done, done_best = run_dir / "metrics.json", run_dir / "metrics_best_val.json"
    if done.exists():
        print(f"[{experiment.name}] finished earlier: {done}")
        return json.loads(done.read_text()), json.loads(done_best.read_text()) if done_best.exists() else None
    run_dir.mkdir(parents=True, exist_ok=True)
    checkpoints = run_dir / "checkpoints"
    last = checkpoints / "last.ckpt"
    cli = run(experiment.config, experiment_overrides(experiment, run_dir, args), fit=False,
              callbacks=[CheckpointOnException(last), *experiment.callbacks])
    (run_dir / "config.yaml").write_text(cli.parser.dump(cli.config, skip_none=False))
    trainer = cli.trainer
    if experiment.checkpoint:
        print(f"[{experiment.name}] testing trained weights ({experiment.checkpoint}), no training")
    else:
        resume = newest_intact_checkpoint(checkpoints)
        if resume:
            print(f"[{experiment.name}] resuming from {resume}")
        trainer.fit(cli.model, cli.datamodule, ckpt_path=resume)
        if trainer.interrupted:
            raise KeyboardInterrupt(f"[{experiment.name}] interrupted; rerun the recipe to resume "
                                    f"from {last}")
    test_data = experiment.test_datamodule() if experiment.test_datamodule else cli.datamodule
    metrics = _test(trainer, cli.model, test_data)
    best = None
    best_path = getattr(trainer.checkpoint_callback, "best_model_path", "")
    if best_path and not experiment.checkpoint:
        best = {**_test(trainer, cli.model, test_data, ckpt_path=best_path),
                "epoch": float(read_lightning_checkpoint(best_path)["epoch"] + 1)}
        done_best.write_text(json.dumps(best, indent=2, sort_keys=True))
    done.write_text(json.dumps(metrics, indent=2, sort_keys=True))
    return metrics, best


def _test(trainer: L.Trainer, model: L.LightningModule, data: L.LightningDataModule,
          ckpt_path: str | None = None) -> dict[str, float]:
    tested = trainer.test(model, data, ckpt_path=ckpt_path, verbose=False, weights_only=True)[0]
    return {k.removeprefix("test/"): float(v) for k, v in tested.items() if k.startswith("test/")}


def experiment_cards(experiments: Sequence[Experiment], out: Path, args: argparse.Namespace) -> dict[str, list]:
    """Each experiment's :func:`~dmzoo.protocol.protocol_card`, from the config it will run with."""
    return {e.name: protocol_card(resolve_config(e.config, experiment_overrides(e, out / e.dirname, args)))
            for e in experiments}


def run_experiments(experiments: Sequence[Experiment], out: Path, args: argparse.Namespace) -> RunResults:
    """Run (or skip, or resume) each experiment; return the test metrics of each by name.

    With ``--checkpoint``, each run tests the weights that fit it (:func:`experiment_checkpoint`)
    and the runs that none fits are left out with a note; so are the runs whose global batch does
    not split over the devices x nodes (:func:`~dmzoo.distributed.split_global_batch`), and when
    no run splits, the recipe stops with a one-line error. With ``--protocol`` it prints each run's
    protocol card instead and exits.
    """
    if getattr(args, "checkpoint", None):
        for experiment in experiments:
            experiment.checkpoint = experiment_checkpoint(experiment, experiments, args)
        fitted = [e for e in experiments if e.checkpoint]
        if not fitted:  # say why for the first run
            trained_weights(experiment_model(experiments[0], args), (args.checkpoint or [""])[-1])
        for left_out in (e for e in experiments if not e.checkpoint):
            print(f"[{left_out.name}] left out: no --checkpoint fits {experiment_model(left_out, args)} "
                  f"(give it one with --checkpoint '{left_out.name}=WEIGHTS')")
        experiments = fitted
    cards, unsplit = {}, {}
    for experiment in experiments:
        try:
            cards.update(experiment_cards([experiment], out, args))
        except BatchSplitError as error:
            unsplit[experiment.name] = error
    if unsplit and not cards:
        raise SystemExit(f"dmzoo recipe: error: {next(iter(unsplit.values()))}")
    for name, error in unsplit.items():
        print(f"[{name}] left out: {error} (rerun the recipe on such a count: finished runs are kept)")
    experiments = [e for e in experiments if e.name in cards]
    if getattr(args, "protocol", False):
        print(format_card(cards))
        raise SystemExit(0)
    outcomes = {e.name: run_experiment(e, out, args) for e in experiments}
    return RunResults({name: last for name, (last, _) in outcomes.items()},
                      {name: best for name, (_, best) in outcomes.items() if best is not None},
                      protocol_line(cards))


def load_paper_table(key: str, path: Path = PAPER_RESULTS) -> dict[str, Any]:
    """One table of ``paper_results.yaml``: ``caption``, ``units``, ``columns``, ``metrics``, ``rows``."""
    tables = yaml.safe_load(Path(path).read_text())
    if key not in tables:
        raise KeyError(f"{path} has no table {key!r}; tables: {', '.join(tables)}")
    return tables[key]


def write_table(out: Path, table_key: str, results: Mapping[str, Mapping[str, float]], *,
                paper_rows: Mapping[str, str], smoke: bool, paper_file: Path = PAPER_RESULTS, digits: int = 3,
                note: str | None = None, protocol: str | None = None,
                best: Mapping[str, Mapping[str, float]] | None = None) -> str:
    """Write ``results.csv`` and ``results.md`` beside the runs; return the Markdown table.

    Args:
        table_key: the paper table in ``paper_results.yaml``.
        results: dmzoo's test metrics (last epoch) per run name; a :class:`RunResults` also
            brings ``protocol`` and ``best``.
        paper_rows: run name -> the paper's row it reproduces.
        smoke: put :data:`SMOKE_HEADER` on the table.
        paper_file: the paper's tables (default: the shipped ``paper_results.yaml``); the
            table's ``metrics`` maps each column dmzoo fills to (metric key, factor to the
            paper's unit), its ``extra_metrics`` the columns only dmzoo prints (no paper value).
        note: a sentence printed under the table (e.g. what split dmzoo's figures come from).
        protocol: the line above the table (default: ``results.protocol``).
        best: run name -> test metrics of the best epoch on validation, printed as a row
            ``<run> (best val, epoch N)`` under the run (default: ``results.best``).
    """
    paper = load_paper_table(table_key, paper_file)
    columns, extras = paper["metrics"], paper.get("extra_metrics") or {}
    protocol = protocol if protocol is not None else getattr(results, "protocol", None)
    best = best if best is not None else getattr(results, "best", {})
    out.mkdir(parents=True, exist_ok=True)
    for column in columns:
        if column not in paper["columns"]:
            raise KeyError(f"column {column!r} is not in the paper's table {table_key}: {paper['columns']}")
    rows: list[tuple[str, str, Mapping[str, float]]] = []
    for name, metrics in results.items():
        rows.append((name, paper_rows[name], metrics))
        if name in best:
            rows.append((f"{name} (best val, epoch {int(best[name]['epoch'])})", paper_rows[name], best[name]))
    header = ["run", "paper row", *[f"{c} (dmzoo)" for c in columns], *[f"{c} (paper)" for c in columns],
              *[f"{c} (diff)" for c in columns], *[f"{c} (dmzoo)" for c in extras]]
    records = []
    for name, paper_row, metrics in rows:
        reported = dict(zip(paper["columns"], paper["rows"][paper_row]))
        ours = [metrics[key] * factor if key in metrics else None for key, factor in columns.values()]
        theirs = [reported[c] for c in columns]
        diff = [None if t is None or o is None else o - t for o, t in zip(ours, theirs)]
        extra = [metrics[key] * factor if key in metrics else None for key, factor in extras.values()]
        records.append([name, paper_row, *ours, *theirs, *diff, *extra])
    with open(out / "results.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows([[_fmt(v, 6) for v in r] for r in records])
    title = f"{paper['caption']}" + (f" ({SMOKE_HEADER})" if smoke else "")
    n = len(columns)
    lines = [f"### {title}", ""] + ([protocol, ""] if protocol else [])
    lines += ["| run | " + " | ".join([*columns, *extras]) + " |", "|---|" + "---:|" * (n + len(extras))]
    for r in records:
        cells = [f"{_fmt(o, digits)} ({_fmt(t, digits)}, {_signed(d, digits)})"
                 for o, t, d in zip(r[2:2 + n], r[2 + n:2 + 2 * n], r[2 + 2 * n:2 + 3 * n])]
        cells += [_fmt(v, digits) for v in r[2 + 3 * n:]]
        lines.append(f"| {r[0]} | " + " | ".join(cells) + " |")
    others = [row for row in paper["rows"] if row not in paper_rows.values()]
    if others:
        lines += ["", "Rows quoted from the paper (not run here), for reference:", "",
                  "| method | " + " | ".join(columns) + " |", "|---|" + "---:|" * n]
        for row in others:
            reported = dict(zip(paper["columns"], paper["rows"][row]))
            lines.append(f"| {row} | " + " | ".join(_fmt(reported[c], digits) for c in columns) + " |")
    lines += ["", "Cells: dmzoo (paper, dmzoo - paper)"
              + (f"; {', '.join(extras)}: dmzoo only" if extras else "") + ". Units: "
              + (", ".join(f"{k} in {v}" for k, v in paper.get("units", {}).items()) or "fractions")
              + "; other columns as printed in the paper."]
    if paper.get("note"):
        lines += ["", paper["note"]]
    if note:
        lines += ["", note]
    text = "\n".join(lines) + "\n"
    (out / "results.md").write_text(text)
    return text


def _fmt(value: Any, digits: int) -> str:
    if value is None:
        return "--"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.{digits}f}"
    return str(value)


def _signed(value: float | None, digits: int) -> str:
    return "--" if value is None else f"{value:+.{digits}f}"
