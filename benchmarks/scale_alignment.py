"""What pure pairwise training does to the global scale, and the two fixes, on the embedded sample.

Trains ``dm_lrn_b0`` through the demo's run (``dmzoo.run("demo")``: ``DepthCompletionSystem`` on
``MotorcycleDataModule``) with three losses for the same number of steps each, then tests every
run's last checkpoint with and without median alignment to the sensor. A run whose checkpoint is
already in ``--out`` is not trained again.

    python benchmarks/scale_alignment.py --steps 500 --out runs/scale_alignment
    python benchmarks/scale_alignment.py --quick     # 2 steps on 64x80 crops, one view: checks that it runs
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch
import yaml

from dmzoo.data.sample import MotorcycleDataModule
from dmzoo.demo import evaluate
from dmzoo.module import DepthCompletionSystem
from dmzoo.reproduce import demo_steps, run

LOSSES = {"pairwise_log_l1": "pairwise_log_l1",
          "pairwise_log_l1 + 0.1 log_l1": "{pairwise_log_l1: 1.0, log_l1: 0.1}",
          "log_l1": "log_l1"}
QUICK = {"data.init_args.crop_size": [64, 80], "data.init_args.eval_views": 1, "data.init_args.num_workers": 0,
         "trainer.limit_val_batches": 0, "trainer.enable_progress_bar": False, "trainer.logger": False}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500, help="training steps per loss (the demo's 500)")
    parser.add_argument("--out", type=Path, default=Path("runs/scale_alignment"))
    parser.add_argument("--quick", action="store_true",
                        help="2 steps of batch 2 on 64x80 crops, no validation, one test view, in a temporary "
                             "--out: checks that it runs")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        batch_size, extra, eval_views = None, {}, 4
        if args.quick:
            args.steps, args.out, batch_size, eval_views = 2, Path(scratch), 2, 1
            extra = {**QUICK, "data.init_args.batch_size": batch_size}
        rows = []
        for label, spec in LOSSES.items():
            out = args.out / label.replace(" ", "_").replace("+", "plus")
            last = out / "checkpoints" / "last.ckpt"
            if not last.exists():
                run("demo", {"trainer.default_root_dir": str(out), "model.init_args.loss": yaml.safe_load(spec),
                             **demo_steps(args.steps, batch_size), **extra})
            datamodule = MotorcycleDataModule(eval_views=eval_views)
            figures = {}
            for align in (False, True):
                module = DepthCompletionSystem.load_from_checkpoint(last, align_median=align)
                figures[align] = evaluate(module, datamodule, label)[0][label]
            module.hparams.align_median = False
            with torch.no_grad():
                batch = next(iter(datamodule.test_dataloader()))
                pred = module.infer(batch["rgb"], batch["depth"]).exp()
                valid = batch["gt"] > 0
                scale = float((pred[valid] / batch["gt"][valid]).median())
            rows.append((label, figures[False]["rmse"], figures[True]["rmse"], scale))
    print(f"\n{args.steps} steps per loss; {eval_views} held-out view(s)")
    print(f"{'training loss':<30}{'RMSE raw (m)':>14}{'RMSE aligned (m)':>18}{'median pred/gt':>16}")
    for label, raw, aligned, scale in rows:
        print(f"{label:<30}{raw:14.3f}{aligned:18.3f}{scale:16.3f}")


if __name__ == "__main__":
    main()
