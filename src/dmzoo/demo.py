"""The main job on the embedded sample: complete the depth a sensor lacks, and beat a simple fill.

``python -m dmzoo.demo --out demo_out`` (what ``make demo`` runs) shows the authors' trained
``dm_lrn_b4.mp3d`` where it can be had (cached in the torch hub cache, or downloadable): no
training, it tests the weights on the held-out right part of the Middlebury Motorcycle image
under fixed sensor corruptions. Where they cannot be had (offline), it says so in one line and
trains ``dm_lrn_b0`` from scratch through :func:`dmzoo.reproduce.run` on the shipped config
``demo`` (the same run as ``dmzoo fit --config demo``): a fixed number of steps on crops of the
left part of the image, with a one-cycle learning rate, validated at the end, then tested on
the same views. Either way it prints the model against a nearest-valid-neighbour fill in metres,
over all ground truth and over the holes alone (the pixels the sensor lacks, which is what a
depth completion model is for), prints the time it took, and writes a figure (and a trained
checkpoint) into ``--out``.

``--checkpoint dm-lrn_b4.pth`` (an authors' release file, or a ``.ckpt`` of ``dmzoo fit``) or
``--pretrained-tag TAG`` shows those weights instead. ``--train`` trains even where the trained
weights can be had; so do the training options ``--model``, ``--loss``, ``--precision`` and
``--pretrained``.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from dmzoo.baselines import nearest_fill
from dmzoo.data.sample import MotorcycleDataModule
from dmzoo.deprecation import moved
from dmzoo.metrics import build_metrics
from dmzoo.module import DepthCompletionSystem


#: Columns of the printed table: (metric key, header). Metres, fractions.
COLUMNS = [("rmse", "RMSE"), ("mae", "MAE"), ("rmse_masked", "RMSE(masked)"),
           ("mae_masked", "MAE(masked)"), ("delta_1.05", "d1.05"), ("delta_1.25", "d1.25"),
           ("rel", "REL"), ("ssim", "SSIM")]


def format_table(rows: dict[str, dict[str, float]]) -> str:
    """A fixed-width table, one row per method; values in metres and fractions."""
    width = max(len(name) for name in rows) + 2
    lines = ["method".ljust(width) + "".join(h.rjust(13) for _, h in COLUMNS)]
    for name, values in rows.items():
        lines.append(name.ljust(width) + "".join(f"{values[k]:13.4f}" for k, _ in COLUMNS))
    return "\n".join(lines)


def evaluate(module: DepthCompletionSystem, datamodule: MotorcycleDataModule, label: str
             ) -> tuple[dict[str, dict[str, float]], dict[str, np.ndarray]]:
    """Score the model and the nearest-fill baseline on the test views; keep view 0 to draw.

    Rows come twice: over all ground-truth pixels (the paper's protocol, where the pixels that the
    sensor already gives count too) and over the holes alone (ground truth the sensor lacks).
    """
    rows = [label, "nearest-fill", f"{label}, holes only", "nearest-fill, holes only"]
    metrics = {name: build_metrics("indoor") for name in rows}
    module.eval()
    first: dict[str, np.ndarray] = {}
    with torch.no_grad():
        for batch in datamodule.test_dataloader():
            pred = module.infer(batch["rgb"], batch["depth"]).exp()
            fill = nearest_fill(batch["depth"])
            holes = torch.where(batch["depth"] > 0, torch.zeros_like(batch["gt"]), batch["gt"])
            for name, p, gt in zip(rows, (pred, fill, pred, fill),
                                   (batch["gt"], batch["gt"], holes, holes)):
                metrics[name].update(p, gt)
            if not first:
                first = {"rgb": batch["rgb"][0].permute(1, 2, 0).numpy(),
                         "sensor": batch["depth"][0, 0].numpy(), "gt": batch["gt"][0, 0].numpy(),
                         "pred": pred[0, 0].numpy(), "fill": fill[0, 0].numpy()}
    return {k: {n: float(v) for n, v in m.compute().items()} for k, m in metrics.items()}, first


def draw(view: dict[str, np.ndarray], path: Path) -> None:
    """RGB | sensor | ground truth | prediction | |error|, depths on one shared colour scale."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    valid = view["gt"] > 0
    vmin, vmax = np.percentile(view["gt"][valid], [1, 99])
    error = np.where(valid, np.abs(view["pred"] - view["gt"]), np.nan)
    panels = [("RGB", view["rgb"], None), ("sensor (emulated)", np.where(view["sensor"] > 0, view["sensor"], np.nan), "depth"),
              ("ground truth", np.where(valid, view["gt"], np.nan), "depth"),
              ("prediction", view["pred"], "depth"), ("|error|", error, "error")]
    fig, axes = plt.subplots(1, 5, figsize=(16, 4.6), constrained_layout=True)
    for ax, (title, image, kind) in zip(axes, panels):
        if kind is None:
            ax.imshow(image)
        elif kind == "depth":
            im = ax.imshow(image, cmap="turbo", vmin=vmin, vmax=vmax)
        else:
            err = ax.imshow(image, cmap="magma", vmin=0, vmax=np.nanpercentile(error, 99))
        ax.set_title(title)
        ax.axis("off")
    fig.colorbar(im, ax=axes[1:4], shrink=0.8, label="depth (m)")
    fig.colorbar(err, ax=axes[4], shrink=0.8, label="absolute error (m)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: The trained weights that the demo shows where they can be had.
DEMO_TAG = "dm_lrn_b4.mp3d"


def trained_module(checkpoint: str | None, pretrained_tag: str | None, model: str) -> DepthCompletionSystem:
    """The module of trained weights: a ``.ckpt``, an authors' release file or a pretrained tag."""
    from dmzoo.inference import load_module
    from dmzoo.models import PRETRAINED

    if pretrained_tag is not None or Path(checkpoint).suffix == ".ckpt":
        return load_module(pretrained_tag or checkpoint)
    path = Path(checkpoint)
    released = next((tag.model for tag in PRETRAINED.values() if tag.file == path.name), model)
    return DepthCompletionSystem(model=released, init_weights=str(path), align_median=False)


def default_trained_module(tag: str | None = None) -> DepthCompletionSystem | None:
    """The trained weights of ``tag`` (default :data:`DEMO_TAG`), cached or downloaded; None, after
    one line saying why, where they cannot be had."""
    from dmzoo.inference import load_module

    tag = tag or DEMO_TAG
    try:
        return load_module(tag)
    except RuntimeError as error:  # the download failed, or gave no usable file
        cause = error
        while cause.__cause__ is not None:  # the network's own error, under the download's
            cause = cause.__cause__
        reason = f"{type(cause).__name__}: {str(cause).splitlines()[0]}" if str(cause) else type(cause).__name__
        print(f"The trained {tag} weights cannot be had here ({reason}); training from scratch instead "
              f"(--checkpoint FILE shows a release file you have).", flush=True)
        return None


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    from dmzoo.reproduce import demo_steps, pretrained_argument, run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo_out"))
    parser.add_argument("--train", action="store_true",
                        help=f"train from scratch even where the trained {DEMO_TAG} weights can be had")
    parser.add_argument("--steps", type=int, default=None,
                        help="training steps where the demo trains (default: the demo config's, about 5 minutes "
                             "on an idle 2-core CPU)")
    parser.add_argument("--model", default=None, help="model to train (default: the config's, dm_lrn_b0)")
    parser.add_argument("--loss", default=None, type=yaml.safe_load,
                        help="a loss name or a YAML mapping, e.g. '{pairwise_log_l1: 1.0, log_l1: 0.1}'")
    parser.add_argument("--precision", default=None,
                        help="Lightning precision (default: dmzoo.precision.default_precision())")
    parser.add_argument("--pretrained", default=None,
                        help="start the encoder from ImageNet weights, as the paper does: 'true' (the "
                             "authors' start, efficientnet-b0-355c32eb.pth, downloaded), that file, 'timm' / "
                             "'timm:<name>.<tag>' or a timm state dict (default: random weights)")
    parser.add_argument("--checkpoint", default=None,
                        help="evaluate these trained weights instead of training: an authors' release file "
                             "(e.g. dm-lrn_b4.pth) or a .ckpt of dmzoo fit")
    parser.add_argument("--pretrained-tag", default=None,
                        help="evaluate a released model instead of training, e.g. dm_lrn_b4.mp3d (downloaded)")
    args = parser.parse_args(argv)
    if args.checkpoint and args.pretrained_tag:
        parser.error("--checkpoint and --pretrained-tag are two sources of weights: pass one")

    started = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    module, source = None, args.checkpoint or args.pretrained_tag
    if source:
        module = trained_module(args.checkpoint, args.pretrained_tag, args.model or "dm_lrn_b4")
    elif not (args.train or any(value is not None for value in (args.model, args.loss, args.precision,
                                                                 args.pretrained))):
        module, source = default_trained_module(), DEMO_TAG
    if module is not None:
        datamodule = MotorcycleDataModule()
        label = module.hparams.model.split(".")[0].upper().replace("_", "-")
        trained = f"trained weights {source}, no training"
    else:
        overrides = {"trainer.default_root_dir": str(args.out)}
        pretrained = None if args.pretrained is None else pretrained_argument(args.pretrained)
        for key, value in (("model.init_args.model", args.model), ("model.init_args.loss", args.loss),
                           ("trainer.precision", args.precision), ("model.init_args.pretrained", pretrained)):
            if value is not None:
                overrides[key] = value
        if args.steps is not None:
            overrides.update(demo_steps(args.steps))
        cli = run("demo", overrides)
        module, datamodule = cli.model, cli.datamodule
        label = module.hparams.model.upper().replace("_", "-")
        start = "from ImageNet encoder weights" if module.hparams.pretrained else "from scratch"
        trained = (f"trained {start} for {cli.trainer.global_step} steps at {cli.trainer.precision}, "
                   f"checkpoint {args.out / 'checkpoints' / 'last.ckpt'}")
    rows, view = evaluate(module, datamodule, label)
    print(f"\nHeld-out region of Middlebury 2014 Motorcycle ({datamodule.hparams.eval_views} fixed "
          f"emulated-sensor views), {label} {trained}; metres:")
    print(format_table(rows))
    draw(view, args.out / "demo.png")
    print(f"figure: {args.out / 'demo.png'}")
    print(f"took {time.perf_counter() - started:.0f} s")
    return rows


__getattr__ = moved(__name__, {"OneCycleSchedule": "dmzoo.callbacks"})  # the demo config's old class path


if __name__ == "__main__":
    main()
