"""What the decoder modulation costs: DM-LRN against LRN and the cheaper ``dm_lrn_lite``.

For each backbone it prints parameters, forward GFLOP per image (``torch.utils.flop_counter``)
and the median training step (forward + backward + Adam) of each model, interleaved in one
process so that the ratios share the machine's state. Accuracy under the same training budget
is a training question, not a timing one: see the ``modulation_cost`` recipe.

    python benchmarks/modulation_cost.py --backbones 0 4 --batch 4 --size 128 160
    python benchmarks/modulation_cost.py --quick      # seconds: checks that it runs
"""
from __future__ import annotations

import argparse
import time

import torch

import dmzoo
from dmzoo.precision import default_precision

VARIANTS = ("lrn", "dm_lrn", "dm_lrn_lite")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backbones", type=int, nargs="+", default=[0, 4])
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--size", type=int, nargs=2, default=(128, 160), metavar=("H", "W"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="backbone 0, batch 1 at 64x80, 1 repeat: checks that it runs")
    args = parser.parse_args()
    if args.quick:
        args.backbones, args.batch, args.size, args.repeats = [0], 1, (64, 80), 1
    bf16 = default_precision("cpu") == "bf16-mixed"
    size = tuple(args.size)
    flop_size = size if args.quick else (256, 320)  # counting at 256x320 costs seconds per model
    torch.manual_seed(0)
    rgb = torch.rand(args.batch, 3, *size).contiguous(memory_format=torch.channels_last)
    depth = (torch.rand(args.batch, 1, *size) * 4 + 0.5) * (torch.rand(args.batch, 1, *size) > 0.3)
    target = (torch.rand(args.batch, 1, *size) * 4 + 0.5).log()
    print(f"CPU, {torch.get_num_threads()} threads; batch {args.batch} at {size[0]}x{size[1]}; "
          f"channels-last{' + bf16' if bf16 else ''}; GFLOP per {flop_size[0]}x{flop_size[1]} image; "
          f"median of {args.repeats}")
    print(f"{'model':<18}{'params M':>10}{'GFLOP':>8}{'train step s':>14}{'vs dm_lrn':>11}")
    for backbone in args.backbones:
        steps, rows = {}, {}
        for variant in VARIANTS:
            name = f"{variant}_b{backbone}"
            model = dmzoo.create_model(name).to(memory_format=torch.channels_last)
            gflop = model.forward_gflop(flop_size)
            optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)

            def step(model=model, optimizer=optimizer) -> None:
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                    out = model(rgb, depth)
                loss = (out.float() - target).abs().mean()
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()

            step()
            steps[name] = step
            rows[name] = [sum(p.numel() for p in model.parameters()) / 1e6,
                          gflop, []]
        for _ in range(args.repeats):  # interleaved: each repeat times every model once
            for name, step in steps.items():
                start = time.perf_counter()
                step()
                rows[name][2].append(time.perf_counter() - start)
        reference = sorted(rows[f"dm_lrn_b{backbone}"][2])[args.repeats // 2]
        for name, (params, gflop, times) in rows.items():
            median = sorted(times)[args.repeats // 2]
            print(f"{name:<18}{params:10.3f}{gflop:8.2f}{median:14.3f}{reference / median:10.2f}x")


if __name__ == "__main__":
    main()
