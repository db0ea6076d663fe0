"""Beyond the paper: zoo models side by side on one DataModule, under one protocol, with their cost.

    dmzoo recipe zoo_compare                                   # the embedded sample, the default models
    dmzoo recipe zoo_compare --data folder --root my_capture --layout stray \\
                             --models nearest_fill dm_lrn_b0 prompt_da_vits --out compare

Each model is a model reference (:mod:`dmzoo.reference`) in which a registered name stands for its
first pretrained tag (``dm_lrn_b0`` is ``dm_lrn_b0.mp3d``, ``prompt_da_vits`` is
``prompt_da_vits.hf``, ``msg_chn`` is ``msg_chn.kitti``): a pretrained tag, a dmzoo checkpoint
file (median-aligned if it was trained so), ``MODEL=FILE``
(a release file of another project, e.g. ``van_gansbeke2019=model_best_epoch.pth.tar``, read as
``create_model(MODEL, checkpoint_path=FILE)``) or ``nearest_fill`` (the classical baseline).
Every model completes the same frames of the DataModule's test split, batch 1, in eval mode.

Protocol. With ground truth (the sample, Matterport3D, KITTI, a folder with ``gt/``) it is the
dataset's: its input mode and metrics. Without ground truth (a folder or capture layout) the
DataModule runs in ``emulate_from_sensor`` mode: the emulator (``--emulator``) hides a seeded
share of the valid sensor readings, the same pixels for every model, and each model is scored on
the hidden readings only, which no model saw. The table says which protocol it used.

Prints one table (the metrics, parameters and mean forward time per frame on this machine, the
only column that changes between runs) and writes ``results.md``, ``results.csv`` and
``zoo_compare.png`` (the same views: each model's completion and its error map) to ``--out``.
"""
from __future__ import annotations

import argparse
import csv
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

DEFAULT_MODELS = ("nearest_fill", "dm_lrn_b0", "dm_lrn_b4", "prompt_da_vits", "prompt_da_vitl")
#: Metrics in the table per protocol kind: (key, header); metres unless said.
METRICS = {"indoor": [("rmse_masked", "RMSE (m)"), ("mae_masked", "MAE (m)"), ("delta_1.25", "d1.25")],
           "kitti": [("rmse", "RMSE (mm)"), ("mae", "MAE (mm)"), ("irmse", "iRMSE (1/km)"), ("imae", "iMAE (1/km)")]}


@dataclass
class Frame:
    """One evaluation frame: RGB in [0, 1] and input depth in metres (1 x C x H x W), and the scored target.

    ``target`` is metres where the frame is scored and 0 elsewhere: the ground truth, or under the
    hold-out protocol the hidden sensor readings.
    """

    name: str
    rgb: torch.Tensor
    depth: torch.Tensor
    target: torch.Tensor


@dataclass
class Candidate:
    """A model to compare: ``complete(rgb, depth) -> metres`` (1 x 1 x H x W) and its parameter count."""

    label: str
    complete: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
    parameters: int
    network: torch.nn.Module | None = field(default=None, repr=False)


def build_datamodule(data: str, root: str | os.PathLike | None = None, layout: str | None = None,
                     emulator: str = "felzenszwalb", seed: int = 0):
    """The registered DataModule ``data`` with the options the command line gave."""
    from dmzoo.data.registry import get_datamodule

    cls = get_datamodule(data)
    kwargs = {"emulator": emulator, "seed": seed}
    if getattr(cls, "needs_root", True):
        if root is None:
            raise ValueError(f"--data {data} needs --root: the folder holding the {data} data")
        kwargs["root"] = root
    if layout is not None:
        kwargs["layout"] = layout
    return cls(**kwargs)


def load_frames(datamodule, max_frames: int | None = None) -> tuple[list[Frame], bool]:
    """The test split's frames, and whether they are scored on held-out sensor readings (no ground truth)."""
    holdout = datamodule.mode_for("test") == "emulate_from_sensor"
    dataset = datamodule.build_dataset("test")
    frames = []
    for index in range(len(dataset) if max_frames is None else min(max_frames, len(dataset))):
        item = dataset[index]
        depth, target = item["depth"][None], item["gt"][None]
        if holdout:  # the sensor readings the emulator hid: valid in the sensor, missing in the input
            target = torch.where((depth <= 0) & (target > 0), target, torch.zeros_like(target))
        frames.append(Frame(str(item["name"]), item["rgb"][None], depth, target))
    return frames, holdout


def resolve_model(spec: str, device: str | torch.device = "cpu") -> Candidate:
    """A :class:`Candidate` from ``nearest_fill``, ``MODEL=FILE``, or a model reference
    (:mod:`dmzoo.reference`) in which a registered name stands for its first pretrained tag."""
    import dmzoo
    from dmzoo.baselines import nearest_fill
    from dmzoo.reference import ModelReferenceError, load_system, parse_reference

    if spec == "nearest_fill":
        return Candidate(spec, lambda rgb, depth: nearest_fill(depth), 0)
    model, separator, release_file = spec.partition("=")
    if separator and not Path(spec).is_file():
        if model not in dmzoo.list_models():
            raise ValueError(f"--models {spec!r}: {model!r} is not a model; models: {', '.join(dmzoo.list_models())}")
        network = dmzoo.create_model(model, checkpoint_path=release_file).to(device).eval()
        aligned, label = False, f"{model} ({Path(release_file).name})"
    else:
        try:
            reference = parse_reference(spec)
        except ModelReferenceError as error:
            raise ModelReferenceError(f"--models {spec!r}: {error}; or nearest_fill, or MODEL=FILE") from error
        if reference.kind == "name":
            tags = dmzoo.list_models(f"{spec}.*", pretrained=True)
            if not tags:
                raise ValueError(f"--models {spec!r} has no trained weights to compare; pass a pretrained tag "
                                 "or a checkpoint file of it")
            reference = parse_reference(tags[0])
        system = load_system(reference.require_torch("zoo_compare"), map_location=device)
        network, aligned = system.model, bool(system.hparams.align_median)
        label = f"{reference.path.name} ({system.hparams.model})" if reference.path else reference.label

    def complete(rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        return network.predict(rgb.to(device), depth.to(device), align_median=aligned).float().cpu()

    return Candidate(label, complete, sum(p.numel() for p in network.parameters()), network)


@torch.no_grad()
def evaluate(candidates: Sequence[Candidate], frames: Sequence[Frame], metric_kind: str
             ) -> tuple[dict[str, dict[str, float]], dict[str, list[torch.Tensor]]]:
    """Every candidate on every frame: ``(rows, predictions)``, rows keyed by label (metrics, params, time)."""
    from dmzoo.metrics import build_metrics

    rows, predictions = {}, {}
    for candidate in candidates:
        metric = build_metrics(metric_kind)
        outputs, seconds = [], []
        for index, frame in enumerate(frames):
            start = time.perf_counter()
            completed = candidate.complete(frame.rgb, frame.depth)
            if index or len(frames) == 1:  # the first call pays one-off set-up
                seconds.append(time.perf_counter() - start)
            metric.update(completed, frame.target)
            outputs.append(completed)
        values = {key: float(value) for key, value in metric.compute().items()}
        rows[candidate.label] = {**values, "params_m": candidate.parameters / 1e6,
                                 "ms_per_frame": 1000.0 * float(np.mean(seconds))}
        predictions[candidate.label] = outputs
    return rows, predictions


def format_table(rows: dict[str, dict[str, float]], metric_kind: str, where: str, holdout: bool) -> str:
    """The Markdown table of :func:`evaluate`'s rows, with a line saying the protocol."""
    metrics = METRICS[metric_kind]
    lines = [f"### Zoo comparison: {where}", "",
             "| model | params (M) | " + " | ".join(header for _, header in metrics) + " | forward (ms/frame) |",
             "|---|---:|" + "---:|" * (len(metrics) + 1)]
    for label, row in rows.items():
        lines.append(f"| {label} | {row['params_m']:.3f} | " + " | ".join(f"{row[key]:.4f}" for key, _ in metrics)
                     + f" | {row['ms_per_frame']:.1f} |")
    protocol = ("No ground truth: scored on held-out sensor readings, the valid readings the emulator hid "
                "from every model's input (the same pixels for all)." if holdout
                else "Scored against the dataset's ground truth under its own protocol.")
    return "\n".join(lines + ["", protocol, "Forward time: mean over the frames after the first, on this machine."]) + "\n"


def draw_figure(frames: Sequence[Frame], predictions: dict[str, list[torch.Tensor]], path: Path,
                views: int = 3) -> Path:
    """For up to ``views`` frames: RGB, input, target, then each model's completion above its error map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = list(range(min(views, len(frames))))
    columns = 3 + len(predictions)
    figure, axes = plt.subplots(2 * len(shown), columns, figsize=(2.4 * columns, 3.8 * len(shown)), squeeze=False)
    for row, index in enumerate(shown):
        frame = frames[index]
        target = frame.target[0, 0].numpy()
        scored = target > 0
        valid = frame.depth[0, 0].numpy()
        reference = target[scored] if scored.any() else valid[valid > 0]
        vmin, vmax = np.percentile(reference, [1, 99]) if reference.size else (0.0, 1.0)
        top, bottom = axes[2 * row], axes[2 * row + 1]
        top[0].imshow(frame.rgb[0].permute(1, 2, 0).numpy())
        top[0].set_title(frame.name, fontsize=8)
        for axis, values, title in ((top[1], valid, "input"), (top[2], target, "scored target")):
            axis.imshow(np.where(values > 0, values, np.nan), cmap="turbo", vmin=vmin, vmax=vmax)
            axis.set_title(title, fontsize=8)
        for column, (label, outputs) in enumerate(predictions.items(), start=3):
            completed = outputs[index][0, 0].numpy()
            top[column].imshow(completed, cmap="turbo", vmin=vmin, vmax=vmax)
            top[column].set_title(label, fontsize=8)
            error = np.where(scored, np.abs(completed - target), np.nan)
            bottom[column].imshow(error, cmap="magma", vmin=0.0, vmax=max(0.25 * (vmax - vmin), 1e-3))
            bottom[column].set_title("|error| (m)", fontsize=8)
        for axis in (*top, *bottom):
            axis.axis("off")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="sample", help="a registered DataModule (default: the embedded sample)")
    parser.add_argument("--root", default=None, help="the data folder, for DataModules that need one")
    parser.add_argument("--layout", default=None, help="a capture layout of the folder DataModule (stray, tum, ...)")
    parser.add_argument("--models", nargs="+", default=list(DEFAULT_MODELS),
                        help="model names, pretrained tags, checkpoint files or nearest_fill")
    parser.add_argument("--emulator", default="felzenszwalb",
                        help="the sensor emulation that hides readings (or makes the sensor from ground truth)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the emulated corruptions")
    parser.add_argument("--max-frames", type=int, default=None, help="evaluate at most this many frames")
    parser.add_argument("--views", type=int, default=3, help="frames in the figure")
    parser.add_argument("--device", default="cpu", help="torch device of the models (cpu, cuda)")
    parser.add_argument("--out", type=Path, default=Path("zoo_compare_out"), help="output directory")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> str:
    args = parse_args(argv)
    datamodule = build_datamodule(args.data, args.root, args.layout, args.emulator, args.seed)
    frames, holdout = load_frames(datamodule, args.max_frames)
    metric_kind = getattr(datamodule, "metric_kind", "indoor")
    candidates = [resolve_model(spec, args.device) for spec in args.models]
    rows, predictions = evaluate(candidates, frames, metric_kind)
    where = f"{datamodule.dataset_name}, {len(frames)} test frame(s)" + (
        f", held-out readings ({args.emulator} emulator, seed {args.seed})" if holdout else "")
    table = format_table(rows, metric_kind, where, holdout)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.md").write_text(table)
    with open(args.out / "results.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["model", *next(iter(rows.values()))])
        writer.writeheader()
        writer.writerows({"model": label, **row} for label, row in rows.items())
    draw_figure(frames, predictions, args.out / "zoo_compare.png", args.views)
    print(table)
    return table


if __name__ == "__main__":
    main()
