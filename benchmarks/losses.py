"""Benchmark of dmzoo's exact fast pairwise losses (CPU; prints one side-by-side table).

Part 1: forward + backward of ``pairwise_log_l1`` / ``pairwise_log_l2`` against the brute-force
N x N form of the same formula, on one image with N = 1k, 4k, 16k valid pixels.
Part 2: the fast forms at 256x320 and 256x1216, batch 8, against ``log_l1`` and against one
``dm_lrn_b0`` training step (forward, pairwise_log_l1, backward, Adam step) of the same batch.

Time: the best (minimum) wall time of ``--repeats`` runs (``--brute-repeats``, ``--model-repeats``)
after a warm-up; the minimum, not the median, because this CPU is shared and other jobs only
ever add time. Memory: each case runs in a fresh Python process; "peak MiB" is the rise of the
process's peak resident set size (VmHWM, reset through /proc/self/clear_refs just before the
first timed run) above its resident size at that moment. For the brute force, "N x N MiB" is also
given analytically as the size of one N x N float32 matrix, N^2 * 4 bytes; the measured peak
holds about 3 (L1: differences, sign, gradient) or 4 (L2) of them at once.

Run: ``python benchmarks/losses.py`` (``--help`` for options; ``--quick``: tiny cases, seconds).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Callable

import torch

def _read_status_kib(field: str) -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} not found in /proc/self/status")


def _peak_rss_rise_mib(run: Callable[[], None]) -> float:
    """Rise of the peak RSS during ``run()`` above the current RSS, in MiB (Linux only)."""
    with open("/proc/self/clear_refs", "w") as clear_refs:
        clear_refs.write("5")  # reset VmHWM to the current RSS
    before = _read_status_kib("VmRSS")
    run()
    return (_read_status_kib("VmHWM") - before) / 1024


def _seconds(run: Callable[[], None]) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def _measure(run: Callable[[], None], repeats: int) -> dict:
    """Peak-RSS rise of the first run and the best wall time of ``repeats`` runs (>= 1)."""
    first: list[float] = []
    peak = _peak_rss_rise_mib(lambda: first.append(_seconds(run)))
    best = min(first + [_seconds(run) for _ in range(repeats - 1)])
    return {"seconds": best, "peak_mib": peak}


def _brute_force(power: int) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The paper's formula with the full N x N matrix: 1/N^2 sum_ij |e_i - e_j|^power (one image)."""

    def loss(log_pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
        residual = (log_pred - gt.log()).reshape(-1)
        difference = residual[:, None] - residual[None, :]
        pairwise = difference.abs() if power == 1 else difference.square()
        return pairwise.sum() / residual.numel() ** 2

    return loss


def _loss_inputs(batch: int, height: int, width: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    gt = torch.rand(batch, 1, height, width, generator=gen) * 8 + 0.5
    log_pred = (gt.log() + 0.1 * torch.randn(gt.shape, generator=gen)).requires_grad_(True)
    return log_pred, gt


def _loss_case(case: dict) -> dict:
    from dmzoo.losses import get_loss

    torch.set_num_threads(case["threads"])
    name, form = case["loss"], case["form"]
    if form == "brute":
        loss_fn = _brute_force(1 if name == "pairwise_log_l1" else 2)
    else:
        loss_fn = get_loss(name)
    shape = (case["batch"], case["height"], case["width"])

    def step(log_pred: torch.Tensor, gt: torch.Tensor) -> None:
        log_pred.grad = None
        loss_fn(log_pred, gt).backward()

    warm_pred, warm_gt = _loss_inputs(1, 1, 64, seed=1)
    step(warm_pred, warm_gt)  # first-use initialisation, kept out of the memory figure
    log_pred, gt = _loss_inputs(*shape, seed=0)
    return _measure(lambda: step(log_pred, gt), case["repeats"])


def _model_case(case: dict) -> dict:
    from dmzoo import create_model
    from dmzoo.losses import get_loss

    torch.set_num_threads(case["threads"])
    torch.manual_seed(0)
    model = create_model("dm_lrn_b0").train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    loss_fn = get_loss("pairwise_log_l1")
    gen = torch.Generator().manual_seed(0)

    def make_batch(height: int, width: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        rgb = torch.rand(case["batch"], 3, height, width, generator=gen)
        gt = torch.rand(case["batch"], 1, height, width, generator=gen) * 8 + 0.5
        return rgb, gt * (torch.rand(gt.shape, generator=gen) > 0.3), gt

    def step(rgb: torch.Tensor, depth: torch.Tensor, gt: torch.Tensor) -> None:
        optimizer.zero_grad(set_to_none=True)
        loss_fn(model(rgb, depth), gt).backward()
        optimizer.step()

    # Warm-up on a small batch: first-use initialisation and Adam's state, out of the peak.
    step(*make_batch(64, 80))
    full = make_batch(case["height"], case["width"])
    return _measure(lambda: step(*full), case["repeats"])


def _run_in_this_process(case: dict) -> dict:
    return _model_case(case) if case["loss"] == "dm_lrn_b0 step" else _loss_case(case)


def _run_in_fresh_process(case: dict) -> dict:
    result = subprocess.run(
        [sys.executable, __file__, "--worker", json.dumps(case)],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        raise RuntimeError(f"benchmark case {case} failed:\n{result.stderr}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def _parse_size(text: str) -> tuple[int, int]:
    height, _, width = text.partition("x")
    if not (height.isdigit() and width.isdigit()):
        raise argparse.ArgumentTypeError(f"size must look like 256x320 (HxW), got {text!r}")
    return int(height), int(width)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=10, help="timed runs per loss case (best of)")
    parser.add_argument("--brute-repeats", type=int, default=2, help="timed runs per brute-force case")
    parser.add_argument("--model-repeats", type=int, default=1,
                        help="timed dm_lrn_b0 steps per size (one step at 256x1216 takes minutes here)")
    parser.add_argument("--counts", type=int, nargs="+", default=[1000, 4000, 16000], help="N valid pixels")
    parser.add_argument("--sizes", type=_parse_size, nargs="+", default=[(256, 320), (256, 1216)], help="HxW")
    parser.add_argument("--model-sizes", type=_parse_size, nargs="*", default=None,
                        help="HxW sizes for the dm_lrn_b0 step (default: all --sizes; none: no model row)")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch intra-op threads for every case (default 1: on a shared CPU "
                             "2 OpenMP threads stall badly when another job holds a core)")
    parser.add_argument("--quick", action="store_true",
                        help="N = 500, one 32x64 size, the dm_lrn_b0 step at 64x80, batch 2, one run each, every "
                             "case in this process (peaks then share it): checks that it runs")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.quick:
        args.counts, args.sizes, args.model_sizes, args.batch = [500], [(32, 64), (64, 80)], [(64, 80)], 2
        args.repeats = args.brute_repeats = args.model_repeats = 1
    if min(args.repeats, args.brute_repeats, args.model_repeats, args.threads) < 1:
        parser.error("--repeats, --brute-repeats, --model-repeats and --threads must be >= 1")

    if args.worker:
        case = json.loads(args.worker)
        print(json.dumps(_run_in_this_process(case)))
        return
    run_case = _run_in_this_process if args.quick else _run_in_fresh_process

    model_sizes = args.sizes if args.model_sizes is None else args.model_sizes
    print(f"torch {torch.__version__}, {args.threads} thread(s), CPU, float32 NCHW; "
          f"time = best of repeated runs after a warm-up; peak = rise of peak RSS in "
          + ("this process (--quick)" if args.quick else "a fresh process"))

    print("\n1) Exact pairwise losses, forward + backward, one image of N valid pixels")
    header = (f"{'loss':<16} {'N':>6} | {'fast ms':>9} {'fast MiB':>9} | {'brute ms':>9} "
              f"{'brute MiB':>9} {'1 NxN MiB':>9} | {'speed-up':>8}")
    print(header)
    print("-" * len(header))
    for name in ("pairwise_log_l1", "pairwise_log_l2"):
        for count in args.counts:
            base = {"loss": name, "batch": 1, "height": 1, "width": count, "threads": args.threads}
            fast = run_case({**base, "form": "fast", "repeats": args.repeats})
            brute = run_case({**base, "form": "brute", "repeats": args.brute_repeats})
            nxn_mib = count * count * 4 / 2**20
            print(f"{name:<16} {count:>6} | {fast['seconds'] * 1e3:>9.3f} {fast['peak_mib']:>9.1f} | "
                  f"{brute['seconds'] * 1e3:>9.1f} {brute['peak_mib']:>9.1f} {nxn_mib:>9.0f} | "
                  f"{brute['seconds'] / fast['seconds']:>7.0f}x")

    print(f"\n2) Forward + backward at full resolution, batch {args.batch}")
    header = f"{'size':<9} {'loss':<16} | {'ms':>9} {'peak MiB':>9} | {'vs log_l1':>9} {'% of step':>9}"
    print(header)
    print("-" * len(header))
    for height, width in args.sizes:
        base = {"batch": args.batch, "height": height, "width": width, "threads": args.threads}
        step = None
        if (height, width) in model_sizes:
            step = run_case({**base, "loss": "dm_lrn_b0 step", "repeats": args.model_repeats})
        reference = run_case({**base, "loss": "log_l1", "form": "fast", "repeats": args.repeats})
        for name in ("log_l1", "pairwise_log_l1", "pairwise_log_l2"):
            row = reference if name == "log_l1" else run_case(
                {**base, "loss": name, "form": "fast", "repeats": args.repeats})
            share = f"{100 * row['seconds'] / step['seconds']:>8.2f}%" if step else f"{'-':>9}"
            print(f"{height}x{width:<5} {name:<16} | {row['seconds'] * 1e3:>9.2f} {row['peak_mib']:>9.1f} | "
                  f"{row['seconds'] / reference['seconds']:>8.2f}x {share}")
        if step:
            print(f"{height}x{width:<5} {'dm_lrn_b0 step':<16} | {step['seconds'] * 1e3:>9.0f} "
                  f"{step['peak_mib']:>9.1f} | {step['seconds'] / reference['seconds']:>8.0f}x {100:>8.2f}%")


if __name__ == "__main__":
    main()
