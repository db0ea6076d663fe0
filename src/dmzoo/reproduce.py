"""The engine behind ``recipes/``: run experiments resumably and print the paper's tables.

A recipe describes its runs as :class:`Experiment` objects and calls :func:`run_experiments`,
then :func:`write_table`. Each run trains and tests through Lightning's ``Trainer`` in its own
directory under ``--out``, holding its checkpoints, its resolved configuration
(``config.yaml``) and, once finished, its test metrics (``metrics.json``). Rerunning a recipe
skips finished runs and resumes an interrupted one from its newest intact checkpoint (checkpoints
are written atomically; a truncated ``last.ckpt`` is skipped with a warning).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lightning as L
import yaml

from dmzoo.callbacks import BatchNormSchedule
from dmzoo.checkpoint_io import newest_intact_checkpoint
from dmzoo.plugins import SafeCheckpointIO
from dmzoo.module import DepthCompletionModule

#: The header of every table made on the embedded sample instead of the paper's dataset.
SMOKE_HEADER = "smoke run on the embedded sample: not comparable to the paper"

_INDOOR = {"RMSE": ("rmse", 1.0), "MAE": ("mae", 1.0), "delta_1.05": ("delta_1.05", 1.0),
           "delta_1.10": ("delta_1.10", 1.0), "delta_1.25": ("delta_1.25", 1.0),
           "delta_1.25^2": ("delta_1.25^2", 1.0), "delta_1.25^3": ("delta_1.25^3", 1.0),
           "SSIM": ("ssim", 1.0)}
_KITTI = {"RMSE": ("rmse", 1.0), "MAE": ("mae", 1.0), "iRMSE": ("irmse", 1.0), "iMAE": ("imae", 1.0)}
#: Per paper table: its column -> (dmzoo metric key, factor to the paper's unit). The metrics
#: return metres and fractions (indoor) or mm and 1/km (KITTI), as the tables print them, except
#: NYUv2's delta, in percent (see ``recipes/nyu_sampling.py``).
TABLE_COLUMNS: dict[str, dict[str, tuple[str, float]]] = {
    "mp3d_test": _INDOOR,
    "scannet_test": _INDOOR,
    "kitti_test": _KITTI,
    "mp3d_loss_ablation": {k: _INDOOR[k] for k in ("RMSE", "MAE", "delta_1.25", "delta_1.25^2",
                                                    "delta_1.25^3")},
    "kitti_loss_ablation": _KITTI,
}


@dataclass
class Experiment:
    """One training + test run.

    Args:
        name: row label and directory name (letters, digits, ``_``, ``-``, ``+`` and spaces).
        module: keyword arguments of :class:`~dmzoo.module.DepthCompletionModule`.
        datamodule: builds the LightningDataModule (called only when the run must execute).
        test_datamodule: builds the DataModule to test on, when it differs (cross-dataset tests).
        trainer: extra ``Trainer`` arguments; ``callbacks`` are added to the recipe's own.
    """

    name: str
    module: dict[str, Any]
    datamodule: Callable[[], L.LightningDataModule]
    test_datamodule: Callable[[], L.LightningDataModule] | None = None
    trainer: dict[str, Any] = field(default_factory=dict)

    @property
    def dirname(self) -> str:
        return "".join(c if c.isalnum() or c in "_-+." else "_" for c in self.name)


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


def recipe_parser(description: str, *, epochs: int, batch_size: int,
                  precision: str = "32-true") -> argparse.ArgumentParser:
    """The arguments every recipe takes; the defaults are the paper's settings."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--data-root", type=Path, default=None,
                        help="the dataset root; without it, a smoke run on the embedded sample")
    parser.add_argument("--out", type=Path, default=None, help="output directory")
    parser.add_argument("--epochs", type=int, default=None,
                        help=f"training epochs (paper: {epochs}; smoke run: 1)")
    parser.add_argument("--batch-size", type=int, default=None,
                        help=f"batch size (default {batch_size}; smoke run: 2)")
    parser.add_argument("--accelerator", default="auto")
    parser.add_argument("--devices", default="auto")
    parser.add_argument("--precision", default=precision)
    parser.add_argument("--num-workers", type=int, default=0)
    parser.add_argument("--pretrained", default="true",
                        help="encoder weights: 'true' (ImageNet via timm), 'false', or a local timm "
                             "state dict (smoke runs always start from random weights)")
    parser.add_argument("--checkpoint", default=None,
                        help="evaluate trained weights instead of training: a pretrained tag "
                             "('mp3d': the authors' release files, downloaded), a folder holding "
                             "the authors' release files (dm-lrn_b4.pth, ...) or one checkpoint "
                             "file (for a recipe of one model)")
    parser.set_defaults(paper_epochs=epochs, paper_batch_size=batch_size)
    return parser


def resolve_budget(args: argparse.Namespace, name: str) -> argparse.Namespace:
    """Fill in the run settings: the paper's on real data, a tiny budget on the sample.

    Sets ``smoke``, ``epochs``, ``batch_size``, ``pretrained`` (a bool or a file path) and
    ``out`` (default ``runs/<name>``, or ``runs/<name>_smoke``).
    """
    args.smoke = args.data_root is None
    if args.epochs is None:
        args.epochs = 1 if args.smoke else args.paper_epochs
    if args.batch_size is None:
        args.batch_size = 2 if args.smoke else args.paper_batch_size
    choice = str(args.pretrained)
    args.pretrained = False if args.smoke else {"true": True, "false": False}.get(choice.lower(), choice)
    if args.out is None:
        suffix = ("_smoke" if args.smoke else "") + ("_checkpoint" if args.checkpoint else "")
        args.out = Path("runs") / f"{name}{suffix}"
    return args


def trained_weights(model: str, checkpoint: str) -> dict[str, Any]:
    """``DepthCompletionModule`` arguments that start ``model`` from ``checkpoint``'s weights.

    ``checkpoint`` is a pretrained tag (``mp3d``), a folder with the authors' release files, or
    one checkpoint file. Predictions are not median-aligned: the authors' models were trained
    with a loss that fixes the scale, and their evaluation does not align.
    """
    from dmzoo.models import PRETRAINED

    path = Path(checkpoint)
    if path.is_dir():
        tag = next((t for t in PRETRAINED.values() if t.model == model and t.tag == "mp3d"), None)
        if tag is None or not (path / tag.file).is_file():
            expected = tag.file if tag else f"a release file of {model}"
            raise FileNotFoundError(f"{path} has no {expected}: put the authors' release files "
                                    f"there (their names as released), or pass one file")
        return dict(model=model, init_weights=str(path / tag.file), align_median=False)
    if path.is_file():
        return dict(model=model, init_weights=str(path), align_median=False)
    if f"{model}.{checkpoint}" not in PRETRAINED:
        tags = [t.tag for t in PRETRAINED.values() if t.model == model]
        raise ValueError(f"--checkpoint {checkpoint!r} is neither a file, a folder nor a "
                         f"pretrained tag of {model} (its tags: {', '.join(tags) or 'none'})")
    return dict(model=f"{model}.{checkpoint}", pretrained=True, align_median=False)


def smoke_datamodule(batch_size: int, **overrides: Any) -> L.LightningDataModule:
    """The embedded sample sized for a smoke run: a few small crops, one evaluation view."""
    from dmzoo.data.sample import MotorcycleDataModule

    settings = dict(crop_size=(64, 96), batch_size=batch_size, samples_per_epoch=2 * batch_size,
                    eval_views=1)
    settings.update(overrides)
    return MotorcycleDataModule(**settings)


def run_experiment(experiment: Experiment, out: Path, args: argparse.Namespace) -> dict[str, float]:
    """Train and test one experiment in ``out/<name>``, or read its finished metrics."""
    run_dir = out / experiment.dirname
    done = run_dir / "metrics.json"
    if done.exists():
        print(f"[{experiment.name}] finished earlier: {done}")
        return json.loads(done.read_text())
    run_dir.mkdir(parents=True, exist_ok=True)
    last = run_dir / "last.ckpt"
    settings = dict(experiment.module)
    if getattr(args, "checkpoint", None):
        settings.pop("pretrained", None)
        settings.update(trained_weights(settings["model"], args.checkpoint))
    module = DepthCompletionModule(**settings)
    datamodule = experiment.datamodule()
    checkpoint = L.pytorch.callbacks.ModelCheckpoint(dirpath=run_dir, save_last=True,
                                                     save_top_k=0, every_n_epochs=1,
                                                     enable_version_counter=False)
    on_exception = CheckpointOnException(last)
    settings = dict(max_epochs=args.epochs, accelerator=args.accelerator, devices=args.devices,
                    precision=args.precision, default_root_dir=run_dir,
                    callbacks=[checkpoint, on_exception, BatchNormSchedule(finetune_epochs=1)],
                    plugins=[SafeCheckpointIO()],
                    logger=L.pytorch.loggers.CSVLogger(run_dir, name="logs"),
                    num_sanity_val_steps=0, enable_model_summary=False)
    if args.smoke:
        settings.update(limit_val_batches=0, log_every_n_steps=1)
    settings.update({k: v for k, v in experiment.trainer.items() if k != "callbacks"})
    settings["callbacks"] += list(experiment.trainer.get("callbacks", []))
    trainer = L.Trainer(**settings)
    config = {"experiment": experiment.name, "module": dict(module.hparams),
              "datamodule": _plain(dict(getattr(datamodule, "hparams", {}))),
              "trainer": _plain({k: v for k, v in settings.items() if k not in ("callbacks", "logger", "plugins")})}
    (run_dir / "config.yaml").write_text(yaml.safe_dump(_plain(config), sort_keys=False))
    if getattr(args, "checkpoint", None):
        print(f"[{experiment.name}] testing trained weights ({args.checkpoint}), no training")
    else:
        resume = newest_intact_checkpoint(run_dir)
        if resume:
            print(f"[{experiment.name}] resuming from {resume}")
        trainer.fit(module, datamodule, ckpt_path=resume)
        if trainer.interrupted:
            raise KeyboardInterrupt(f"[{experiment.name}] interrupted; rerun the recipe to resume "
                                    f"from {last}")
    test_data = experiment.test_datamodule() if experiment.test_datamodule else datamodule
    tested = trainer.test(module, test_data, verbose=False)[0]
    metrics = {k.removeprefix("test/"): float(v) for k, v in tested.items() if k.startswith("test/")}
    done.write_text(json.dumps(metrics, indent=2, sort_keys=True))
    return metrics


def run_experiments(experiments: Sequence[Experiment], out: Path,
                    args: argparse.Namespace) -> dict[str, dict[str, float]]:
    """Run (or skip, or resume) each experiment; return its test metrics by name."""
    return {e.name: run_experiment(e, out, args) for e in experiments}


def _plain(value: Any) -> Any:
    """Make hyperparameters YAML-safe (tuples to lists, paths and objects to strings)."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def load_paper_table(key: str, path: Path) -> dict[str, Any]:
    """One table of ``recipes/paper_results.yaml``: ``caption``, ``units``, ``columns``, ``rows``."""
    if not path.is_file():
        raise FileNotFoundError(f"paper results file {path} is missing; it ships in recipes/ of the "
                                "dmzoo source tree: run the recipe from a checkout")
    tables = yaml.safe_load(path.read_text())
    if key not in tables:
        raise KeyError(f"{path} has no table {key!r}; tables: {', '.join(tables)}")
    return tables[key]


def write_table(out: Path, table_key: str, results: Mapping[str, Mapping[str, float]], *,
                paper_rows: Mapping[str, str], smoke: bool, paper_file: Path,
                columns: Mapping[str, tuple[str, float]] | None = None, digits: int = 3,
                note: str | None = None) -> str:
    """Write ``results.csv`` and ``results.md`` beside the runs; return the Markdown table.

    Args:
        table_key: the paper table in ``paper_results.yaml``.
        results: dmzoo's test metrics per run name.
        paper_rows: run name -> the paper's row it reproduces.
        smoke: put :data:`SMOKE_HEADER` on the table.
        paper_file: ``recipes/paper_results.yaml``.
        columns: paper column -> (metric key, factor to the paper's unit), e.g.
            ``{"RMSE": ("rmse", 1.0), "delta_1.25": ("delta_1.25", 100.0)}``; default
            :data:`TABLE_COLUMNS` of the table.
        note: a sentence printed under the table (e.g. what split dmzoo's figures come from).
    """
    paper = load_paper_table(table_key, paper_file)
    columns = TABLE_COLUMNS[table_key] if columns is None else columns
    out.mkdir(parents=True, exist_ok=True)
    for column in columns:
        if column not in paper["columns"]:
            raise KeyError(f"column {column!r} is not in the paper's table {table_key}: {paper['columns']}")
    header = ["run", "paper row", *[f"{c} (dmzoo)" for c in columns], *[f"{c} (paper)" for c in columns],
              *[f"{c} (diff)" for c in columns]]
    records = []
    for name, metrics in results.items():
        reported = dict(zip(paper["columns"], paper["rows"][paper_rows[name]]))
        ours = [metrics[key] * factor for key, factor in columns.values()]
        theirs = [reported[c] for c in columns]
        diff = [None if t is None else o - t for o, t in zip(ours, theirs)]
        records.append([name, paper_rows[name], *ours, *theirs, *diff])
    with open(out / "results.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        writer.writerows([[_fmt(v, 6) for v in r] for r in records])
    title = f"{paper['caption']}" + (f" ({SMOKE_HEADER})" if smoke else "")
    lines = [f"### {title}", "", "| run | " + " | ".join(columns) + " |",
             "|---|" + "---:|" * len(columns)]
    n = len(columns)
    for r in records:
        cells = [f"{_fmt(o, digits)} ({_fmt(t, digits)}, {_signed(d, digits)})"
                 for o, t, d in zip(r[2:2 + n], r[2 + n:2 + 2 * n], r[2 + 2 * n:])]
        lines.append(f"| {r[0]} | " + " | ".join(cells) + " |")
    others = [row for row in paper["rows"] if row not in paper_rows.values()]
    if others:
        lines += ["", "The paper's other rows, for reference:", "",
                  "| method | " + " | ".join(columns) + " |", "|---|" + "---:|" * n]
        for row in others:
            reported = dict(zip(paper["columns"], paper["rows"][row]))
            lines.append(f"| {row} | " + " | ".join(_fmt(reported[c], digits) for c in columns) + " |")
    lines += ["", "Cells: dmzoo (paper, dmzoo - paper). Units: "
              + (", ".join(f"{k} in {v}" for k, v in paper.get("units", {}).items()) or "fractions")
              + "; other columns as printed in the paper."]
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
