"""Does bf16 training learn the same thing as fp32? Training curves on the embedded sample.

Trains the demo's run (``dmzoo.run("demo")``: DM-LRN-B0, channels-last) for ``--steps`` steps in
fp32 with two seeds and in bf16-mixed with the same two seeds, then prints the training loss
averaged over windows of steps and the held-out test RMSE of each run. The bf16 curve agrees with
fp32 "within noise" when its gap to the fp32 curve of the same seed is no larger than the gap
between the two fp32 seeds.

    python benchmarks/precision_curves.py --steps 200
    python benchmarks/precision_curves.py --quick     # 2 steps per run on 64x80 crops: checks that it runs
"""
from __future__ import annotations

import argparse
import statistics
import time

import lightning as L

from dmzoo.reproduce import demo_steps, resolve_config, run


class LossRecorder(L.Callback):
    """The training loss of every step."""

    def __init__(self) -> None:
        self.losses: list[float] = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self.losses.append(float(outputs["loss"]))


def windows(values: list[float], size: int) -> list[float]:
    return [statistics.fmean(values[i:i + size]) for i in range(0, len(values), size)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--window", type=int, default=25)
    parser.add_argument("--seeds", type=int, nargs=2, default=(0, 1))
    parser.add_argument("--out", default="runs/precision_curves")
    parser.add_argument("--quick", action="store_true",
                        help="2 steps of batch 2 on 64x80 crops per run, no validation, one test view: checks "
                             "that it runs")
    args = parser.parse_args()
    batch_size = resolve_config("demo")["data"]["init_args"]["batch_size"]
    extra = {}
    if args.quick:
        args.steps, args.window, batch_size = 2, 1, 2
        extra = {"data.init_args.crop_size": [64, 80], "data.init_args.batch_size": batch_size,
                 "data.init_args.eval_views": 1, "data.init_args.num_workers": 0, "trainer.limit_val_batches": 0}
    curves, rmse, seconds = {}, {}, {}
    for seed in args.seeds:
        for precision in ("32-true", "bf16-mixed"):
            name = f"{precision} seed {seed}"
            recorder = LossRecorder()
            start = time.perf_counter()
            cli = run("demo", {"seed_everything": seed, "trainer.precision": precision,
                               "trainer.default_root_dir": f"{args.out}/{precision}_{seed}",
                               "trainer.enable_progress_bar": False, "trainer.logger": False,
                               "checkpoint.save_last": False, **demo_steps(args.steps, batch_size), **extra},
                      callbacks=[recorder])
            seconds[name] = time.perf_counter() - start
            rmse[name] = cli.trainer.test(cli.model, cli.datamodule, verbose=False)[0]["test/rmse"]
            curves[name] = windows(recorder.losses, args.window)
    names = list(curves)
    print(f"\ntraining loss (log L1), mean over windows of {args.window} steps; batch {batch_size}")
    print(f"{'steps':>10}" + "".join(f"{n:>22}" for n in names))
    for i in range(len(curves[names[0]])):
        label = f"{i * args.window + 1}-{min((i + 1) * args.window, args.steps)}"
        print(f"{label:>10}" + "".join(f"{curves[n][i]:22.4f}" for n in names))
    print(f"{'test RMSE':>10}" + "".join(f"{rmse[n]:22.4f}" for n in names))
    print(f"{'fit s':>10}" + "".join(f"{seconds[n]:22.1f}" for n in names))

    def gap(a: str, b: str) -> float:  # mean absolute difference of two curves
        return statistics.fmean(abs(x - y) for x, y in zip(curves[a], curves[b]))

    s0, s1 = args.seeds
    seed_gap = gap(f"32-true seed {s0}", f"32-true seed {s1}")
    bf16_gap = statistics.fmean([gap(f"32-true seed {s}", f"bf16-mixed seed {s}") for s in args.seeds])
    print(f"\ncurve gap, fp32 seed {s0} vs seed {s1} (noise): {seed_gap:.4f}; "
          f"bf16 vs fp32, same seed: {bf16_gap:.4f} ({bf16_gap / seed_gap:.2f}x the noise)")


if __name__ == "__main__":
    main()
