"""What pure pairwise training does to the global scale, and the two fixes, on the embedded sample.

Trains ``dm_lrn_b0`` through the demo pipeline (``DepthCompletionModule`` on
``MotorcycleDataModule``) with three losses for the same wall-clock budget each, then tests every
checkpoint with and without median alignment to the sensor:

    python benchmarks/scale_alignment.py --minutes 3 --out runs/scale_alignment
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from dmzoo.data.sample import MotorcycleDataModule
from dmzoo.demo import evaluate
from dmzoo.demo import main as train_demo
from dmzoo.module import DepthCompletionModule

LOSSES = {"pairwise_log_l1": "pairwise_log_l1",
          "pairwise_log_l1 + 0.1 log_l1": "{pairwise_log_l1: 1.0, log_l1: 0.1}",
          "log_l1": "log_l1"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=3.0)
    parser.add_argument("--out", type=Path, default=Path("runs/scale_alignment"))
    args = parser.parse_args()
    rows = []
    for label, spec in LOSSES.items():
        out = args.out / label.replace(" ", "_").replace("+", "plus")
        if not (out / "last.ckpt").exists():
            train_demo(["--out", str(out), "--minutes", str(args.minutes), "--loss", spec])
        best = out / "best.ckpt" if (out / "best.ckpt").exists() else out / "last.ckpt"
        datamodule = MotorcycleDataModule()
        figures = {}
        for align in (False, True):
            module = DepthCompletionModule.load_from_checkpoint(best, align_median=align)
            figures[align] = evaluate(module, datamodule, label)[0][label]
        module.hparams.align_median = False
        with torch.no_grad():
            batch = next(iter(datamodule.test_dataloader()))
            pred = module.infer(batch["rgb"], batch["depth"]).exp()
            valid = batch["gt"] > 0
            scale = float((pred[valid] / batch["gt"][valid]).median())
        rows.append((label, figures[False]["rmse"], figures[True]["rmse"], scale))
    print(f"\n{'training loss':<30}{'RMSE raw (m)':>14}{'RMSE aligned (m)':>18}{'median pred/gt':>16}")
    for label, raw, aligned, scale in rows:
        print(f"{label:<30}{raw:14.3f}{aligned:18.3f}{scale:16.3f}")


if __name__ == "__main__":
    main()
