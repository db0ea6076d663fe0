"""Inference speed of DM-LRN on each runtime, side by side in one process, against fp32 eager PyTorch.

For each model and batch size it times, interleaved round by round (medians): PyTorch fp32 NCHW
eager (the reference), the default PyTorch path (channels-last, plus bf16 autocast where
``dmzoo.precision.default_precision`` finds native bf16), the exported graph under each installed
runtime of :mod:`dmzoo.runtimes`, and (``--int8``, on by default) the graph after ONNX Runtime's
post-training static int8 quantisation, calibrated on crops of the embedded sample's training
region. Each row gives frames per second, the latency of one call, the peak memory of one call
(resident memory sampled every millisecond, above the loaded model, in a fresh process per
variant, since one process's allocators keep what earlier variants freed), the
largest relative difference from the reference's output, and the ratio to the reference. A line
then gives ``dm_lrn_b0`` at batch 1 and 128x160 (a robot's frame rate), and int8's cost in
accuracy on the held-out views of the sample (masked RMSE, d1.05) next to the exact graph's:
with random weights unless ``--checkpoint`` gives trained ones (e.g. ``make demo``'s
``demo_out/checkpoints/last.ckpt``).

    python benchmarks/inference.py                  # batch 1 and 8 at 256x320
    python benchmarks/inference.py --quick          # about a minute on a 2-core CPU: checks that it runs
    python benchmarks/inference.py --checkpoint dm_lrn_b0=demo_out/checkpoints/last.ckpt

Exports are cached (``--cache``), so only the first run pays them (30 to 60 s per model). The
last line reads ``fastest exact inference vs fp32 eager: dm_lrn_b0 N.NNx, dm_lrn_b4 N.NNx
(RUNTIME)`` at the largest batch; the line before it gives int8 the same way.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

import dmzoo
from dmzoo.precision import default_precision
from dmzoo.runtimes import CompletionSession, installed_runtimes, quantize_int8, user_cache_dir

REFERENCE = "torch fp32 NCHW"
DEFAULT = "torch default"
INT8 = "onnxruntime int8"
#: The frame-rate line: dm_lrn_b0, batch 1, this size (H, W).
FPS_SIZE = (128, 160)


def resident_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_resident_mb(fn: Callable[[], object]) -> float:
    """The largest resident memory (MB) while ``fn()`` runs, sampled every millisecond."""
    peak, done = [resident_mb()], threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], resident_mb())
            time.sleep(0.001)

    sampler = threading.Thread(target=sample)
    sampler.start()
    try:
        fn()
    finally:
        done.set()
        sampler.join()
    return max(peak[0], resident_mb())


def peak_mb_per_batch(name: str, variant: str, batches: list[int], size: tuple[int, int], args) -> list[float]:
    """Peak memory (MB) of one call per batch size above the loaded model, in a fresh process
    holding only ``variant`` (one process's allocators keep what earlier variants freed)."""
    command = [sys.executable, __file__, "--worker", json.dumps([name, variant, sorted(batches), list(size)]),
               "--cache", os.fspath(args.cache), "--calibration-frames", str(args.calibration_frames),
               *(f"--checkpoint={text}" for text in args.checkpoint)]
    result = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def worker(name: str, variant: str, batches: list[int], size: tuple[int, int], args) -> None:
    network = load_network(name, args)
    calibration = args.cache / f"calibration-{args.calibration_frames}"
    fn = build_variants(network, args.cache, calibration, [variant])[variant]
    torch_row = variant.startswith("torch")
    loaded = resident_mb()
    peaks = []
    for batch in batches:  # ascending: each call's peak is its own
        rgb, depth = inputs(batch, size)
        args_ = (rgb, depth) if torch_row else (rgb.numpy(), depth.numpy())
        peaks.append(peak_resident_mb(lambda: fn(*args_)) - loaded)
    print(json.dumps(peaks))


def inputs(batch: int, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(batch)
    rgb = torch.rand(batch, 3, *size, generator=generator)
    depth = (0.5 + 4 * torch.rand(batch, 1, *size, generator=generator)) * (
        torch.rand(batch, 1, *size, generator=generator) > 0.3)
    return rgb, depth


def calibration_folder(folder: Path, frames: int, size: tuple[int, int]) -> Path:
    """``frames`` crops of the sample's training region with emulated sensor depth, as rgb/ + depth/ PNGs."""
    from PIL import Image

    from dmzoo.data.sample import MotorcycleDataModule

    if (folder / "depth" / f"{frames - 1:03d}.png").is_file():
        return folder
    (folder / "rgb").mkdir(parents=True, exist_ok=True)
    (folder / "depth").mkdir(exist_ok=True)
    datamodule = MotorcycleDataModule(crop_size=size, batch_size=1, samples_per_epoch=frames)
    datamodule.setup("fit")
    for index, batch in enumerate(datamodule.train_dataloader()):
        rgb = (batch["rgb"][0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        Image.fromarray(rgb).save(folder / "rgb" / f"{index:03d}.png")
        Image.fromarray(np.rint(batch["depth"][0, 0].numpy() * 1000).astype(np.uint16)).save(
            folder / "depth" / f"{index:03d}.png")
    return folder


def variant_names(int8: bool) -> list[str]:
    default = DEFAULT + (" (channels-last+bf16)" if default_precision("cpu") == "bf16-mixed" else " (channels-last)")
    exported = list(installed_runtimes()[1:])
    return [REFERENCE, default, *exported, *([INT8] if int8 and "onnxruntime" in exported else [])]


def build_variants(network: torch.nn.Module, cache: Path, calibration: Path | None, names: list[str]
                   ) -> dict[str, Callable]:
    """``name -> fn(rgb, depth)`` for each of ``names``; tensors for the PyTorch rows, numpy arrays otherwise."""
    bf16 = default_precision("cpu") == "bf16-mixed"
    variants: dict[str, Callable] = {}
    for name in names:
        if name == REFERENCE:
            def reference(rgb, depth):
                with torch.no_grad():
                    return network.predict(rgb, depth)
            variants[name] = reference
        elif name.startswith(DEFAULT):
            fast = copy.deepcopy(network).to(memory_format=torch.channels_last)

            def default(rgb, depth, fast=fast):
                with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                    return fast.predict(rgb.contiguous(memory_format=torch.channels_last), depth)
            variants[name] = default
        elif name == INT8:
            fp32 = CompletionSession(network, "onnxruntime", align_median=False, cache_dir=cache).onnx_path
            quantized = fp32.with_name(f"{fp32.stem}.int8-{calibration.name}.onnx")
            if not quantized.is_file():
                quantize_int8(fp32, quantized, calibration)
            variants[name] = CompletionSession(quantized, "onnxruntime")
        else:
            variants[name] = CompletionSession(network, name, align_median=False, cache_dir=cache)
    return variants


def load_network(name: str, args) -> torch.nn.Module:
    """``name`` with the weights ``--checkpoint`` gives it, else seeded random weights."""
    checkpoints = dict(text.split("=", 1) for text in args.checkpoint)
    torch.manual_seed(0)
    if name in checkpoints:
        from dmzoo.inference import load_module
        return load_module(checkpoints[name]).model.eval()
    return dmzoo.create_model(name).eval()


def as_numpy(output) -> np.ndarray:
    return output.float().numpy() if isinstance(output, torch.Tensor) else output


def measure(variants: dict[str, Callable], batch: int, size: tuple[int, int], repeats: int) -> dict[str, dict]:
    """Median seconds per call of every variant, interleaved; memory and difference from the reference."""
    rgb, depth = inputs(batch, size)
    arrays = (rgb.numpy(), depth.numpy())
    call = {name: (lambda fn=fn, torch_row=name.startswith("torch"): fn(*((rgb, depth) if torch_row else arrays)))
            for name, fn in variants.items()}
    expected = as_numpy(call[REFERENCE]())
    rows = {}
    for name, fn in call.items():  # the warm-up call, also the accuracy check
        output = as_numpy(fn())
        rows[name] = {"max_rel": float(np.max(np.abs(output - expected) / np.abs(expected))), "times": []}
    for _ in range(repeats):
        for name, fn in call.items():
            start = time.perf_counter()
            fn()
            rows[name]["times"].append(time.perf_counter() - start)
    for row in rows.values():
        row["s"] = float(np.median(row.pop("times")))
        row["fps"] = batch / row["s"]
    for row in rows.values():
        row["ratio"] = rows[REFERENCE]["s"] / row["s"]
    return rows


def accuracy(variants: dict[str, Callable], names: list[str], views: int) -> dict[str, dict[str, float]]:
    """Masked RMSE (m) and d1.05 of each named variant on the sample's held-out views."""
    from dmzoo.data.sample import MotorcycleDataModule
    from dmzoo.metrics import build_metrics

    datamodule = MotorcycleDataModule(eval_views=views)
    datamodule.setup("test")
    metrics = {name: build_metrics("indoor") for name in names}
    for batch in datamodule.test_dataloader():
        for name in names:
            pred = variants[name](batch["rgb"].numpy(), batch["depth"].numpy())
            metrics[name].update(torch.from_numpy(pred), batch["gt"])
    return {name: {key: float(value) for key, value in metric.compute().items()} for name, metric in metrics.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["dm_lrn_b0", "dm_lrn_b4"])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--size", type=int, nargs=2, default=(256, 320), metavar=("H", "W"))
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds per batch size (medians)")
    parser.add_argument("--int8", action=argparse.BooleanOptionalAction, default=True,
                        help="also time and score the int8 graph")
    parser.add_argument("--calibration-frames", type=int, default=16)
    parser.add_argument("--views", type=int, default=4, help="held-out views of the sample for int8's accuracy")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="MODEL=PATH",
                        help="trained weights for a model, e.g. dm_lrn_b0=demo_out/checkpoints/last.ckpt")
    parser.add_argument("--cache", type=Path, default=user_cache_dir() / "benchmarks",
                        help="where exports, int8 graphs and calibration frames are cached")
    parser.add_argument("--memory", action=argparse.BooleanOptionalAction, default=True,
                        help="measure each variant's peak memory (a fresh process per variant and model)")
    parser.add_argument("--quick", action="store_true",
                        help="dm_lrn_b0, batch 1 and 2 at 64x80, 1 round, 2 calibration frames, one view, no memory "
                             "column: checks that it runs (the exports still take a minute)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)  # one variant's memory, in a fresh process
    args = parser.parse_args()
    if args.worker:
        name, variant, batches, size = json.loads(args.worker)
        worker(name, variant, batches, tuple(size), args)
        return
    if args.quick:
        args.models, args.batches, args.size, args.repeats = ["dm_lrn_b0"], [1, 2], (64, 80), 1
        args.views, args.calibration_frames, args.memory = 1, 2, False
    size = tuple(args.size)
    checkpoints = dict(text.split("=", 1) for text in args.checkpoint)
    args.cache = args.cache.resolve()
    args.cache.mkdir(parents=True, exist_ok=True)
    calibration = calibration_folder(args.cache / f"calibration-{args.calibration_frames}", args.calibration_frames,
                                     size) if args.int8 else None
    print(f"CPU, {torch.get_num_threads()} threads; default precision {default_precision('cpu')}; "
          f"runtimes {', '.join(installed_runtimes())}; load average {os.getloadavg()[0]:.2f}; "
          f"median of {args.repeats} interleaved rounds")
    print(f"{'model':<11}{'batch':>6} {'size':<9}{'variant':<34}{'frames/s':>9}{'latency ms':>12}"
          f"{'peak MB':>9}{'max rel err':>13}{'vs fp32 eager':>15}")
    best: dict[str, tuple[float, str]] = {}
    int8_ratio: dict[str, float] = {}
    frame_rate: dict[str, float] = {}
    cost: dict[str, str] = {}
    for name in args.models:
        network = load_network(name, args)
        started = time.perf_counter()
        variants = build_variants(network, args.cache, calibration, variant_names(args.int8))
        print(f"{name}: sessions ready in {time.perf_counter() - started:.0f} s (exports are cached)")
        peaks = {variant: dict(zip(sorted(args.batches), peak_mb_per_batch(name, variant, args.batches, size, args)))
                 for variant in variants} if args.memory else {}
        shapes = [(batch, size) for batch in args.batches]
        if name == "dm_lrn_b0" and (1, FPS_SIZE) not in shapes:
            shapes.append((1, FPS_SIZE))
        for batch, shape in shapes:
            rows = measure(variants, batch, shape, args.repeats)
            for variant, row in rows.items():
                peak = f"{peaks[variant][batch]:>9.0f}" if shape == size and peaks else f"{'':>9}"
                print(f"{name:<11}{batch:>6} {shape[0]}x{shape[1]:<5}{variant:<34}{row['fps']:>9.2f}"
                      f"{1000 * row['s']:>12.1f}{peak}{row['max_rel']:>13.1e}{row['ratio']:>14.2f}x")
            if shape == size and batch == max(args.batches):
                exact = {v: r for v, r in rows.items() if v != INT8 and r["max_rel"] < 1e-4}
                fastest = max(exact, key=lambda v: exact[v]["ratio"])
                best[name] = (exact[fastest]["ratio"], fastest)
                if INT8 in rows:
                    int8_ratio[name] = rows[INT8]["ratio"]
            if name == "dm_lrn_b0" and (batch, shape) == (1, FPS_SIZE):
                frame_rate = {v: r["fps"] for v, r in rows.items()}
        if INT8 in variants:
            scores = accuracy(variants, ["onnxruntime", INT8], args.views)
            exact, quantized = scores["onnxruntime"], scores[INT8]
            weights = checkpoints.get(name, "random weights")
            print(f"{name} on the sample's {args.views} held-out view(s), {weights}: masked RMSE "
                  f"{exact['rmse_masked']:.4f} m exact, {quantized['rmse_masked']:.4f} m int8; d1.05 "
                  f"{exact['delta_1.05']:.4f} exact, {quantized['delta_1.05']:.4f} int8")
            cost[name] = (f"RMSE(masked) {quantized['rmse_masked'] - exact['rmse_masked']:+.4f} m, d1.05 "
                          f"{quantized['delta_1.05'] - exact['delta_1.05']:+.4f}")
    if frame_rate:
        print(f"dm_lrn_b0 at batch 1, {FPS_SIZE[0]}x{FPS_SIZE[1]}: "
              + ", ".join(f"{v} {fps:.1f} frames/s" for v, fps in frame_rate.items()))
    if int8_ratio:
        print("int8 inference vs fp32 eager: " + ", ".join(f"{n} {r:.2f}x" for n, r in int8_ratio.items())
              + f" ({INT8}; accuracy cost: " + "; ".join(f"{n} {c}" for n, c in cost.items()) + ")")
    runtimes = sorted({variant for _, variant in best.values()})
    print("fastest exact inference vs fp32 eager: " + ", ".join(f"{n} {r:.2f}x" for n, (r, _) in best.items())
          + f" ({' / '.join(runtimes)})")


if __name__ == "__main__":
    main()
