"""Benchmark of the indoor evaluation (CPU): the Matterport3D test set's size, SSIM included.

Evaluates ``--images`` (default 474, the Matterport3D test list) random 256x320 images in
batches of ``--batch`` (default 8) with three paths and prints one table:

- ``IndoorDepthMetrics``: dmzoo's metric (float64 statistics, separable SSIM, exact pooled
  median REL from a "cat" state of the valid pixels' values).
- ``IndoorDepthMetrics(rel=False)``: the same without REL, whose states are a few scalars.
- naive reference: the official evaluation script's recipe, image by image in NumPy, float32,
  SSIM by a 2-D 11x11 convolution (torch, float32, as the official ``pytorch_ssim``), and the
  per-image squared/absolute error maps kept until the end, as the script keeps them (its REL
  values are kept as float32 arrays here, not as a Python list of scalars as in the script).

Columns: wall and process CPU time of the metric calls only (data generation excluded), and CPU
time per image (with one thread, CPU time is the work done, less disturbed than wall time when
other processes share the cores); "state MiB":
bytes of the tensors or arrays the path keeps across images (for the metric: its registered
states after the last update, their peak, since they only grow); "peak RSS MiB": rise of the
process's peak resident set size (VmHWM, reset through /proc/self/clear_refs before each path)
over its resident size at the reset, which includes compute()'s transient copies. A second table
gives each result's relative difference between dmzoo and the naive float32 reference.

Run: ``python benchmarks/metrics.py`` (``--help`` for options; ``--quick``: 8 images, seconds).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Iterator

import numpy as np
import torch
import torch.nn.functional as F

from dmzoo.metrics import IndoorDepthMetrics

HEIGHT, WIDTH = 256, 320
THRESHOLDS = {"delta_1.05": 1.05, "delta_1.10": 1.10, "delta_1.25": 1.25, "delta_1.25^2": 1.5625, "delta_1.25^3": 1.953125}


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} is missing from /proc/self/status")


def _reset_peak_rss() -> int:
    """Reset VmHWM to the current resident size and return that size in KiB."""
    with open("/proc/self/clear_refs", "w") as clear_refs:
        clear_refs.write("5")
    return _status_kib("VmRSS")


def batches(images: int, batch: int, seed: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """Random Matterport-like batches: 0.5-10 m, 55-100 % valid gt, 2 % zeros in the prediction."""
    generator = torch.Generator().manual_seed(seed)
    for start in range(0, images, batch):
        size = min(batch, images - start)
        shape = (size, 1, HEIGHT, WIDTH)
        gt = 0.5 + 9.5 * torch.rand(shape, generator=generator)
        fraction = 0.55 + 0.45 * torch.rand(size, 1, 1, 1, generator=generator)
        gt = torch.where(torch.rand(shape, generator=generator) < fraction, gt, 0.0)
        pred = gt.clamp(min=0.5) * torch.exp(0.1 * torch.randn(shape, generator=generator))
        pred = torch.where(torch.rand(shape, generator=generator) < 0.02, 0.0, pred)
        yield pred, gt


class NaiveReference:
    """The official script's recipe, one image at a time (float32, NumPy + a 2-D torch conv)."""

    def __init__(self) -> None:
        taps = torch.exp(-((torch.arange(11, dtype=torch.float32) - 5) ** 2) / (2 * 1.5**2))
        taps = taps / taps.sum()
        self.window = (taps[:, None] * taps[None, :]).view(1, 1, 11, 11)
        self.squared, self.absolute, self.rel, self.ssim = [], [], [], []
        self.hits = dict.fromkeys(THRESHOLDS, 0)
        self.valid = 0

    def _ssim(self, x: np.ndarray, y: np.ndarray) -> float:
        a, b = torch.from_numpy(x)[None, None], torch.from_numpy(y)[None, None]
        mu_a, mu_b = F.conv2d(a, self.window, padding=5), F.conv2d(b, self.window, padding=5)
        var_a = F.conv2d(a * a, self.window, padding=5) - mu_a**2
        var_b = F.conv2d(b * b, self.window, padding=5) - mu_b**2
        cov = F.conv2d(a * b, self.window, padding=5) - mu_a * mu_b
        c1, c2 = 0.01**2, 0.03**2
        ssim = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2))
        return float(ssim.mean())

    def update(self, pred: torch.Tensor, gt: torch.Tensor) -> None:
        for p, g in zip(pred[:, 0].numpy(), gt[:, 0].numpy()):
            mask = g == 0
            p, g = np.where(mask, 0, p).astype(np.float32), np.where(mask, 0, g).astype(np.float32)
            self.valid += int((~mask).sum())
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.nan_to_num(np.maximum(p / g, g / p), nan=0.0)
            for key, t in THRESHOLDS.items():
                self.hits[key] += int((ratio[~mask] < t).sum())
            self.squared.append((g - p) ** 2)
            self.absolute.append(np.abs(g - p))
            self.rel.append(np.abs(p - g)[~mask] / g[~mask])
            self.ssim.append(self._ssim(p, g))

    def state_bytes(self) -> int:
        return sum(array.nbytes for array in (*self.squared, *self.absolute, *self.rel))

    def compute(self) -> dict[str, float]:
        result = {
            "rmse": float(np.sqrt(np.mean(self.squared))),
            "mae": float(np.mean(self.absolute)),
            "rel": float(np.median(np.concatenate(self.rel))),
            "ssim": float(np.mean(self.ssim)),
        }
        result.update({key: count / self.valid for key, count in self.hits.items()})
        return result


def metric_state_bytes(metric: IndoorDepthMetrics) -> int:
    total = 0
    for name in metric._defaults:
        value = getattr(metric, name)
        for tensor in value if isinstance(value, list) else [value]:
            total += tensor.numel() * tensor.element_size()
    return total


def run(
    label: str, make: Callable[[], object], state_bytes: Callable[[object], int], args: argparse.Namespace
) -> tuple[list[str], dict[str, float]]:
    evaluator = make()
    rss_before = _reset_peak_rss()
    elapsed = cpu = 0.0
    for pred, gt in batches(args.images, args.batch, args.seed):
        start, start_cpu = time.perf_counter(), time.process_time()
        evaluator.update(pred, gt)
        elapsed += time.perf_counter() - start
        cpu += time.process_time() - start_cpu
    state = state_bytes(evaluator)
    start, start_cpu = time.perf_counter(), time.process_time()
    result = {key: float(value) for key, value in evaluator.compute().items()}
    elapsed += time.perf_counter() - start
    cpu += time.process_time() - start_cpu
    peak_rise = (_status_kib("VmHWM") - rss_before) / 1024
    row = [
        label,
        f"{elapsed:.2f}",
        f"{cpu:.2f}",
        f"{1000 * cpu / args.images:.1f}",
        f"{state / 2**20:.1f}",
        f"{peak_rise:.0f}",
    ]
    return row, result


def print_table(header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(str(cell)) for cell in column) for column in zip(header, *rows)]
    for line in (header, ["-" * width for width in widths], *rows):
        print("  ".join(str(cell).ljust(width) for cell, width in zip(line, widths)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=474, help="number of 256x320 images (474)")
    parser.add_argument("--batch", type=int, default=8, help="batch size of the updates (8)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="8 images in batches of 4: checks that it runs")
    args = parser.parse_args()
    if args.quick:
        args.images, args.batch = 8, 4
    torch.set_num_threads(args.threads)
    print(
        f"{args.images} images of {HEIGHT}x{WIDTH}, batches of {args.batch}, SSIM included, CPU, "
        f"{torch.get_num_threads()} torch thread(s), torch {torch.__version__}"
    )
    rows, results = [], {}
    for label, make, size in (
        ("IndoorDepthMetrics", IndoorDepthMetrics, metric_state_bytes),
        ("IndoorDepthMetrics(rel=False)", lambda: IndoorDepthMetrics(rel=False), metric_state_bytes),
        ("naive reference (official recipe)", NaiveReference, NaiveReference.state_bytes),
    ):
        row, results[label] = run(label, make, size, args)
        rows.append(row)
    print_table(["path", "wall s", "CPU s", "CPU ms/image", "state MiB", "peak RSS MiB"], rows)
    print()
    fast, naive = results["IndoorDepthMetrics"], results["naive reference (official recipe)"]
    comparison = [
        [key, f"{fast[key]:.6f}", f"{naive[key]:.6f}", f"{abs(fast[key] - naive[key]) / abs(naive[key]):.1e}"]
        for key in naive
    ]
    print_table(["result", "dmzoo (float64)", "naive (float32)", "rel. diff"], comparison)
    rmse_check = math.isclose(results["IndoorDepthMetrics(rel=False)"]["rmse"], fast["rmse"], rel_tol=1e-12)
    print(f"\nrel=False gives the same rmse: {rmse_check}")


if __name__ == "__main__":
    main()
