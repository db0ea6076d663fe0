"""The main job on the embedded sample: train DM-LRN-B0, evaluate it, compare, draw.

``python -m dmzoo.demo --out demo_out`` (what ``make demo`` runs) trains ``dm_lrn_b0`` from
scratch on crops of the left part of the Middlebury Motorcycle image for a fixed wall-clock
budget, tests the best checkpoint on the held-out right part under fixed sensor corruptions,
prints the model against a nearest-valid-neighbour fill in metres, and writes a figure and the
checkpoint into ``--out``.
"""
from __future__ import annotations

import argparse
import datetime
from pathlib import Path

import lightning as L
import numpy as np
import torch
import yaml

from dmzoo.baselines import nearest_fill
from dmzoo.plugins import SafeCheckpointIO
from dmzoo.data.sample import MotorcycleDataModule
from dmzoo.metrics import build_metrics
from dmzoo.module import DepthCompletionModule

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


def evaluate(module: DepthCompletionModule, datamodule: MotorcycleDataModule, label: str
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


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("demo_out"))
    parser.add_argument("--minutes", type=float, default=4.0, help="training wall-clock budget")
    parser.add_argument("--max-epochs", type=int, default=1000)
    parser.add_argument("--model", default="dm_lrn_b0")
    parser.add_argument("--loss", default="log_l1", type=yaml.safe_load,
                        help="a loss name or a YAML mapping, e.g. '{pairwise_log_l1: 1.0, log_l1: 0.1}'")
    parser.add_argument("--align-median", action="store_true",
                        help="median-align predictions to the sensor at evaluation")
    parser.add_argument("--lr", type=float, default=1e-3,
                        help="Adam learning rate (the paper's 1e-4 is for 100 epochs on Matterport3D)")
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    L.seed_everything(args.seed, workers=True)
    args.out.mkdir(parents=True, exist_ok=True)
    datamodule = MotorcycleDataModule(batch_size=args.batch_size)
    module = DepthCompletionModule(model=args.model, loss=args.loss, lr=args.lr, channels_last=True,
                                   align_median=args.align_median)
    checkpoint = L.pytorch.callbacks.ModelCheckpoint(dirpath=args.out, filename="best",
                                                     monitor="val/rmse", mode="min", save_last=True)
    trainer = L.Trainer(max_epochs=args.max_epochs,
                        max_time=datetime.timedelta(seconds=int(args.minutes * 60)),
                        accelerator="cpu", devices=1, callbacks=[checkpoint], plugins=[SafeCheckpointIO()],
                        logger=L.pytorch.loggers.CSVLogger(args.out, name="logs"),
                        check_val_every_n_epoch=5, log_every_n_steps=4, num_sanity_val_steps=0,
                        deterministic=False)
    trainer.fit(module, datamodule)
    best = checkpoint.best_model_path or checkpoint.last_model_path
    module = DepthCompletionModule.load_from_checkpoint(best)
    label = args.model.upper().replace("_", "-")
    rows, view = evaluate(module, datamodule, label)
    print(f"\nHeld-out region of Middlebury 2014 Motorcycle ({datamodule.hparams.eval_views} fixed "
          f"emulated-sensor views), checkpoint {best}, metres:")
    print(format_table(rows))
    draw(view, args.out / "demo.png")
    print(f"figure: {args.out / 'demo.png'}")
    return rows


if __name__ == "__main__":
    main()
