"""The authors' fp32 training step against dmzoo's default step on one GPU: DM-LRN-B0 and -B4, batch 32 at 256x320.

Variants, each built through ``dmzoo.module.DepthCompletionSystem`` with the paper's loss as the
authors' code computes it (``pairwise_log_l1``, averaged over every valid pixel of the batch:
``loss_reduction="pixels"``), on random inputs shaped like a DataLoader's batch (NCHW):

* ``authors``: float32, NCHW weights, plain ``torch.optim.Adam`` (``foreach=False``: one kernel
  per parameter and operation, as the PyTorch of the authors' release ran it); evaluation float32.
* ``dmzoo``: what ``dmzoo fit`` runs on the GPU: ``default_precision()`` (``bf16-mixed`` autocast
  on a bf16 GPU, the loss included, as Lightning's precision plugin runs ``training_step``),
  channels-last weights (``channels_last=True``), the fused Adam of ``configure_optimizers``;
  evaluation through ``infer``: float32 by default (``eval_fp32``), and bf16 (``eval_fp32=False``).
* ``dmzoo + compile``: the same with ``compile_model=True`` (``torch.compile``), training and
  float32 evaluation (each graph compiles once more); its first calls compile, so they are
  reported apart (``compile s``) and not timed.

Each variant runs in a fresh process (its own peak memory and compile caches): evaluation first
(weights and activations only), then training; medians of ``--steps`` timed calls after
``--warmup`` untimed ones, the GPU synchronised around each. Peak memory is the CUDA allocator's
peak in each phase (on a CPU: the rise of the peak resident memory). Variants are launched in the
order above while ``--budget-s`` (280 s) lasts; a compiled variant gets what remains and is
reported as cut short if it needs more. The summary gives dmzoo's default step against the
authors' per model, with ``torch.compile`` counted where it made the step faster.

    python benchmarks/gpu.py                  # on one GPU, under 5 minutes
    python benchmarks/gpu.py --quick          # on a CPU, batch 2 at 64x80, one thread, one process, no compile
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
import warnings
from contextlib import nullcontext

import torch

from dmzoo.module import DepthCompletionSystem
from dmzoo.precision import cpu_model, default_precision

MODELS = ("dm_lrn_b0", "dm_lrn_b4")
VARIANTS = ("authors", "dmzoo", "dmzoo + compile")
LOSS = {"loss": "pairwise_log_l1", "loss_reduction": "pixels"}


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class PeakMemory:
    """Peak memory (MiB) of a phase: the CUDA allocator's, or on a CPU the rise of the peak RSS."""

    def __init__(self, device: torch.device) -> None:
        self.device = device

    def __enter__(self) -> PeakMemory:
        if self.device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(self.device)
        else:
            with open("/proc/self/clear_refs", "w") as handle:
                handle.write("5")  # the peak resident size (VmHWM) restarts from the current one
            self.start = self._status_mib("VmRSS")
        return self

    def __exit__(self, *exc: object) -> None:
        if self.device.type == "cuda":
            self.mib = torch.cuda.max_memory_allocated(self.device) / 2**20
        else:
            self.mib = self._status_mib("VmHWM") - self.start

    @staticmethod
    def _status_mib(field: str) -> float:
        with open("/proc/self/status") as status:
            return next(int(line.split()[1]) for line in status if line.startswith(field + ":")) / 1024


def timed(fn, warmup: int, steps: int, device: torch.device) -> tuple[float, float]:
    """(median seconds of ``steps`` calls, seconds of the ``warmup`` calls before them)."""
    start = time.perf_counter()
    for _ in range(warmup):
        fn()
    sync(device)
    first = time.perf_counter() - start
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times), first


def measure(model: str, variant: str, args: argparse.Namespace) -> dict[str, float]:
    """Evaluation, then training, of one variant: seconds per batch, peak MiB, compile seconds."""
    device = torch.device(args.device)
    authors = variant == "authors"
    precision = "32-true" if authors else args.precision
    torch.manual_seed(0)
    module = DepthCompletionSystem(model=model, channels_last=not authors, compile_model=variant.endswith("compile"),
                                   **LOSS).to(device)
    if authors:
        optimizer = torch.optim.Adam(module.parameters(), lr=1e-4, foreach=False, fused=False)
    else:
        optimizer = module.configure_optimizers()
    batch, (height, width) = args.batch, args.size
    gt = 0.5 + 4 * torch.rand(batch, 1, height, width, device=device)
    inputs = {"rgb": torch.rand(batch, 3, height, width, device=device),
              "depth": gt * (torch.rand(batch, 1, height, width, device=device) > 0.3), "gt": gt}
    def autocast():
        return torch.autocast(device.type, dtype=torch.bfloat16) if precision == "bf16-mixed" else nullcontext()

    def evaluate() -> None:
        with torch.no_grad(), autocast():
            module.infer(inputs["rgb"], inputs["depth"])

    def step() -> None:
        with autocast():
            loss = module.training_step(inputs, 0)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    result = {}
    module.eval()
    phases = [("eval", True)] + ([("eval_bf16", False)] if variant == "dmzoo" else [])
    for phase, eval_fp32 in phases:
        module.hparams.eval_fp32 = eval_fp32
        with PeakMemory(device) as peak:
            seconds, first = timed(evaluate, args.warmup, args.steps, device)
        result.update({f"{phase}_s": seconds, f"{phase}_mib": peak.mib, f"{phase}_first_s": first})
    module.train()
    with PeakMemory(device) as peak:
        seconds, first = timed(step, args.warmup, args.steps, device)
    result.update(train_s=seconds, train_mib=peak.mib, train_first_s=first)
    return result


def run_variant(model: str, variant: str, args: argparse.Namespace, timeout: float) -> tuple[dict | None, str]:
    """One variant in a fresh process: its result, or None and why not."""
    command = [sys.executable, __file__, "--worker", json.dumps([model, variant]), "--batch", str(args.batch),
               "--size", *map(str, args.size), "--steps", str(args.steps), "--warmup", str(args.warmup),
               "--precision", args.precision, "--device", args.device]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=max(timeout, 1.0))
    except subprocess.TimeoutExpired:
        return None, f"cut short: needed more than the {timeout:.0f} s left of --budget-s"
    if done.returncode:
        return None, "failed: " + (done.stderr.strip().splitlines() or ["no error output"])[-1][:160]
    return json.loads(done.stdout.strip().splitlines()[-1]), ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=list(MODELS))
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--size", type=int, nargs=2, default=(256, 320), metavar=("H", "W"))
    parser.add_argument("--steps", type=int, default=10, help="timed calls per phase (median)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed calls first (compilation, cuDNN's choice)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--budget-s", type=float, default=280.0, help="launch no variant after this many seconds")
    parser.add_argument("--precision", help="dmzoo's training precision (default: default_precision() of the device)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--quick", action="store_true",
                        help="batch 2 at 64x80, 1 timed call, bf16-mixed (the GPU's path), no compile, one "
                             "thread, in this process: checks on a CPU that it runs")
    parser.add_argument("--worker", help=argparse.SUPPRESS)  # one variant, in a fresh process
    args = parser.parse_args()
    args.size = tuple(args.size)
    warnings.filterwarnings("ignore", message=r"You are trying to `self.log\(\)`")  # no Trainer here
    warnings.filterwarnings("ignore", message=r"The loss .* has only scale-invariant terms")  # the paper's loss
    if args.quick:
        torch.set_num_threads(1)  # on a shared CPU two threads stall whenever another job holds a core
        args.batch, args.size, args.steps, args.warmup = 2, (64, 80), 1, 1
        args.precision = args.precision or "bf16-mixed"
        args.variants = [v for v in args.variants if v != "dmzoo + compile"]
    args.precision = args.precision or default_precision(torch.device(args.device).type)
    if args.precision not in ("32-true", "bf16-mixed"):
        parser.error(f"--precision must be '32-true' or 'bf16-mixed', got {args.precision!r}")
    if args.worker:
        print(json.dumps(measure(*json.loads(args.worker), args)))
        return

    device = torch.device(args.device)
    where = (f"{torch.cuda.get_device_name(device)}, cuDNN TF32 {torch.backends.cudnn.allow_tf32}"
             if device.type == "cuda" else f"CPU {cpu_model()}, {torch.get_num_threads()} threads")
    print(f"{where}; torch {torch.__version__}; batch {args.batch} at {args.size[0]}x{args.size[1]}; median of "
          f"{args.steps} after {args.warmup} warm-up; dmzoo precision {args.precision}"
          + ("; --quick: in one process, no torch.compile" if args.quick else ""))
    header = (f"{'model':<10} {'variant':<16} {'phase':<10} {'ms/batch':>9} {'frames/s':>9} {'peak MiB':>9} "
              f"{'vs authors':>10} {'compile s':>9}")
    print(header)
    print("-" * len(header))
    started = time.perf_counter()
    results: dict[tuple[str, str], dict] = {}
    order = [(variant, model) for variant in args.variants for model in args.models]
    for variant, model in order:
        left = args.budget_s - (time.perf_counter() - started)
        if args.quick:
            result, reason = measure(model, variant, args), ""
        elif left <= 0:
            result, reason = None, "not run: --budget-s spent"
        else:
            result, reason = run_variant(model, variant, args, left)
        if result is None:
            print(f"{model:<10} {variant:<16} {reason}", flush=True)
            continue
        results[(model, variant)] = result
        reference = results.get((model, "authors"))
        for phase in ("eval", "eval_bf16", "train"):
            if f"{phase}_s" not in result:
                continue
            seconds = result[f"{phase}_s"]
            base = reference and reference["train_s" if phase == "train" else "eval_s"]
            ratio = f"{base / seconds:>9.2f}x" if base else f"{'-':>10}"
            compile_s = max(result[f"{phase}_first_s"] - args.warmup * seconds, 0.0) if "compile" in variant else 0.0
            print(f"{model:<10} {variant:<16} {phase:<10} {1000 * seconds:>9.1f} {args.batch / seconds:>9.1f} "
                  f"{result[f'{phase}_mib']:>9.0f} {ratio} {compile_s:>9.1f}", flush=True)
    summary = []
    for model in args.models:
        authors, eager, compiled = (results.get((model, v)) for v in VARIANTS)
        if not (authors and eager):
            summary.append(f"{model} not measured")
            continue
        best, used = eager, "eager"
        if compiled and compiled["train_s"] < eager["train_s"]:
            best, used = compiled, f"compiled, {eager['train_s'] / compiled['train_s']:.2f}x eager"
        elif compiled:
            used = f"eager; compile {eager['train_s'] / compiled['train_s']:.2f}x, no gain"
        evaluation = min(eager["eval_s"], compiled["eval_s"] if compiled else eager["eval_s"])
        summary.append(f"{model} train {authors['train_s'] / best['train_s']:.2f}x "
                       f"({1000 * best['train_s']:.0f} vs {1000 * authors['train_s']:.0f} ms, peak "
                       f"{best['train_mib']:.0f} vs {authors['train_mib']:.0f} MiB, {used}), eval "
                       f"{authors['eval_s'] / evaluation:.2f}x fp32 / {authors['eval_s'] / eager['eval_bf16_s']:.2f}x bf16")
    print(f"dmzoo default vs the authors' step, {where.split(',')[0]}: " + "; ".join(summary))


if __name__ == "__main__":
    main()
