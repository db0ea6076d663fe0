"""Training-step throughput, peak memory and inference latency of DM-LRN, side by side.

For each model and build (``authors``, the default, and ``timm``, see ``docs/models.md``) it
times, in one run: forward alone and forward + backward + Adam step in fp32 NCHW,
channels-last, bf16 autocast, both, and (``--compile``) torch.compile of the default path.
The Adam step is built as ``DepthCompletionSystem.configure_optimizers`` builds it (fused
where PyTorch has the kernel). A ``+previous`` mode runs a path as dmzoo ran it before its CPU
step levers: per-parameter Adam and oneDNN's own weight gradient of the 5 x 5 depthwise
convolutions (``dmzoo.models.encoder.CPUWeightGrad3x3``). The ``vs authors``
column compares each row with the authors' build in the same mode: the cost of TF "same"
padding, the 7x7 stem and the other choices that the authors' function needs. It runs
unchanged on a GPU when one is present (times are synchronised). Every row runs in a fresh
process, so its peak memory is its own: the CUDA allocator's peak on a GPU, and on the CPU the
growth of the process's peak RSS over the model's construction (a coarse upper bound).

    python benchmarks/train_step.py --models dm_lrn_b0 dm_lrn_b4 --batch 8 --size 256 320
    python benchmarks/train_step.py --builds authors timm --modes fp32 channels-last+bf16
    python benchmarks/train_step.py --quick       # about a minute on a 2-core CPU: checks that it runs
    python benchmarks/train_step.py --frozen-bn   # the step after epoch 1 (batch norm frozen)

The last line compares the default training path (channels-last, plus bf16 autocast where
``dmzoo.precision.default_precision`` finds native bf16) with the same model's fp32 NCHW eager
step, measured in the same run; the line before it does the same for the eval forward. With
``--versus-previous`` (on in ``--quick``) a line before those times the default step against
its ``+previous`` path in one process, alternating round by round (the median of the
per-round ratios), which a machine shared with other work measures more fairly than rows
from separate processes.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import types

import torch

import dmzoo
from dmzoo.callbacks import batch_norm_layers
from dmzoo.models.encoder import CPUWeightGrad3x3
from dmzoo.module import fused_adam_supported
from dmzoo.precision import default_precision


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def peak_mb(device: torch.device, rss_before: float) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - rss_before, 0.0)


def timed(fn, repeats: int, device: torch.device) -> float:
    """Median seconds of ``fn()`` over ``repeats`` runs, after one warm-up run."""
    fn()
    sync(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def previous_depthwise(model: torch.nn.Module) -> None:
    """Give ``model``'s depthwise layers oneDNN's own weight gradient back (the ``+previous`` path)."""
    for module in model.modules():
        if isinstance(module, CPUWeightGrad3x3):
            module._conv_forward = types.MethodType(torch.nn.Conv2d._conv_forward, module)


def setup(name: str, build: str, mode: str, batch: int, size: tuple[int, int], device: torch.device,
          frozen_bn: bool = False):
    """The model of one row and its ``step``, ``forward`` and batch-1 ``latency`` closures."""
    torch.manual_seed(0)
    model = dmzoo.create_model(name, build=build).to(device)
    channels_last = "channels-last" in mode
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    previous = "previous" in mode
    if previous:
        previous_depthwise(model)
    run = torch.compile(model) if "compiled" in mode else model
    dtype = torch.bfloat16 if "bf16" in mode else None
    rgb = torch.rand(batch, 3, *size, device=device)
    depth = (torch.rand(batch, 1, *size, device=device) * 4 + 0.5) * (torch.rand(batch, 1, *size, device=device) > 0.3)
    gt = torch.rand(batch, 1, *size, device=device) * 4 + 0.5
    if channels_last:
        rgb = rgb.contiguous(memory_format=torch.channels_last)
    fused = None if previous else fused_adam_supported(model.parameters()) or None  # as configure_optimizers
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4, fused=fused)
    frozen = batch_norm_layers(model) if frozen_bn else []
    frozen_affine = [p for layer in frozen for p in (layer.weight, layer.bias) if p is not None]

    def step() -> None:
        with torch.autocast(device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
            out = run(rgb, depth)
        loss = (out.float() - gt.log()).abs().mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        for parameter in frozen_affine:  # what BatchNormSchedule does after its first epoch
            parameter.grad = None
        optimizer.step()

    def forward() -> None:
        with torch.no_grad(), torch.autocast(device.type, dtype=dtype or torch.float32,
                                             enabled=dtype is not None):
            run(rgb, depth)

    def latency() -> None:
        with torch.no_grad(), torch.autocast(device.type, dtype=dtype or torch.float32,
                                             enabled=dtype is not None):
            run(rgb[:1], depth[:1])

    model.train()
    for layer in frozen:
        layer.eval()
    return model, step, forward, latency


def bench(name: str, build: str, mode: str, batch: int, size: tuple[int, int], repeats: int,
          device: torch.device, frozen_bn: bool = False) -> dict[str, float]:
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    model, step, forward, latency = setup(name, build, mode, batch, size, device, frozen_bn)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    start = time.perf_counter()
    step()  # the first step, which includes torch.compile's compilation when compiled
    sync(device)
    first_s = time.perf_counter() - start
    step_s = timed(step, repeats, device)
    memory = peak_mb(device, rss)
    model.eval()
    return {"step_s": step_s, "images_per_s": batch / step_s, "forward_s": timed(forward, repeats, device),
            "latency_ms": 1000 * timed(latency, repeats, device), "peak_mb": memory,
            "compile_s": max(first_s - step_s, 0.0) if "compiled" in mode else 0.0}


def interleaved(name: str, build: str, modes: list[str], batch: int, size: tuple[int, int], repeats: int,
                device: torch.device, frozen_bn: bool = False) -> dict[str, float]:
    """Training steps of ``modes`` in one process, one step of each per round after a warm-up.

    Returns each mode's median step (seconds) and ``ratio``, the first mode's speed-up over the
    second: the median over the rounds of the second mode's step over the first's.
    """
    steps = [setup(name, build, mode, batch, size, device, frozen_bn)[1] for mode in modes]
    for step in steps:
        step()
    times: list[list[float]] = [[] for _ in modes]
    for _ in range(repeats):
        for step, kept in zip(steps, times):
            start = time.perf_counter()
            step()
            sync(device)
            kept.append(time.perf_counter() - start)
    result = {mode: sorted(kept)[len(kept) // 2] for mode, kept in zip(modes, times)}
    ratios = sorted(second / first for first, second in zip(*times[:2]))
    return dict(result, ratio=ratios[len(ratios) // 2])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["dm_lrn_b0", "dm_lrn_b4"])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--size", type=int, nargs=2, default=(256, 320), metavar=("H", "W"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--builds", nargs="+", default=["authors", "timm"],
                        help="model builds to compare (see docs/models.md)")
    parser.add_argument("--modes", nargs="+",
                        default=["fp32", "channels-last", "bf16", "channels-last+bf16"])
    parser.add_argument("--compile", action="store_true", help="also time torch.compile(model)")
    parser.add_argument("--quick", action="store_true",
                        help="dm_lrn_b0, batch 2 at 64x80, the authors' build, fp32 and the default path only "
                             "(with --versus-previous, 2 rounds): checks that it runs")
    parser.add_argument("--versus-previous", action="store_true",
                        help="add a row for the default path as dmzoo ran it before its CPU step levers "
                             "(+previous), and time the two alternately in one process")
    parser.add_argument("--rounds", type=int, default=5,
                        help="rounds of the alternating comparison (--versus-previous)")
    parser.add_argument("--frozen-bn", action="store_true",
                        help="time the step of epochs 2 to 100 of the paper's schedule: batch norm in "
                             "eval mode and its affine weights fixed (BatchNormSchedule)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)  # one row, in a fresh process
    parser.add_argument("--interleave-worker", help=argparse.SUPPRESS)  # two modes, alternately
    args = parser.parse_args()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if args.worker or args.interleave_worker:
        name, build, mode = json.loads(args.worker or args.interleave_worker)
        measure = bench if args.worker else interleaved
        print(json.dumps(measure(name, build, mode, args.batch, tuple(args.size), args.repeats,
                                 device, args.frozen_bn)))
        return
    default_mode = "channels-last+bf16" if default_precision(device.type) == "bf16-mixed" else "channels-last"
    if args.quick:
        args.models, args.batch, args.size, args.repeats, args.builds = ["dm_lrn_b0"], 2, (64, 80), 1, ["authors"]
        args.modes, args.versus_previous, args.rounds = ["fp32", default_mode], True, 2
    previous_mode = default_mode + "+previous"
    modes = list(args.modes) + ([default_mode + "+compiled"] if args.compile else [])
    if args.versus_previous and previous_mode not in modes:
        modes.insert(modes.index(default_mode) if default_mode in modes else len(modes), previous_mode)
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    print(f"device: {where}; batch {args.batch} at {args.size[0]}x{args.size[1]}; median of {args.repeats}"
          + ("; batch norm frozen (epochs 2 to 100)" if args.frozen_bn else "; batch norm training (epoch 1)"))
    header = (f"{'model':<11}{'build':<9}{'mode':<28}{'train step s':>13}{'img/s':>8}"
              f"{'vs fp32':>9}{'vs authors':>11}{'forward s':>11}{'bs1 latency ms':>16}"
              f"{'peak MB':>9}{'compile s':>11}")
    print(header)
    def run_worker(flag: str, spec: list, repeats: int) -> tuple[dict | None, str]:
        """One measurement in a fresh process: its result, or ``None`` and why it failed."""
        command = [sys.executable, __file__, flag, json.dumps(spec),
                   "--batch", str(args.batch), "--size", *map(str, args.size),
                   "--repeats", str(repeats)] + (["--frozen-bn"] if args.frozen_bn else [])
        result = subprocess.run(command, capture_output=True, text=True)
        if result.returncode:
            return None, (result.stderr.strip().splitlines() or ["no error output"])[-1]
        return json.loads(result.stdout.strip().splitlines()[-1]), ""

    speedups, eval_speedups, previous_speedups, versus_previous = {}, {}, {}, {}
    for name in args.models:
        fp32, fp32_forward, authors = {}, {}, {}
        for mode in modes:
            for build in args.builds:
                r, reason = run_worker("--worker", [name, build, mode], args.repeats)
                if r is None:  # say why in one line, and go on with the other rows
                    print(f"{name:<11}{build:<9}{mode:<28} failed: {reason[:160]}", flush=True)
                    continue
                fp32.setdefault(build, r["step_s"])
                fp32_forward.setdefault(build, r["forward_s"])
                authors.setdefault(mode, r["step_s"])
                print(f"{name:<11}{build:<9}{mode:<28}{r['step_s']:13.3f}{r['images_per_s']:8.2f}"
                      f"{fp32[build] / r['step_s']:8.2f}x{authors[mode] / r['step_s']:10.2f}x"
                      f"{r['forward_s']:11.3f}{r['latency_ms']:16.1f}{r['peak_mb']:9.0f}"
                      f"{r['compile_s']:11.1f}", flush=True)
                if build == args.builds[0] and mode == default_mode and "fp32" in modes:
                    speedups[name] = fp32[build] / r["step_s"]
                    eval_speedups[name] = fp32_forward[build] / r["forward_s"]
                if build == args.builds[0] and mode == previous_mode and "fp32" in modes:
                    previous_speedups[name] = fp32[build] / r["step_s"]
        if args.versus_previous:
            r, reason = run_worker("--interleave-worker", [name, args.builds[0], [default_mode, previous_mode]],
                                   args.rounds)
            versus_previous[name] = f"{r['ratio']:.2f}x" if r else f"failed ({reason[:80]})"
    if versus_previous:
        print(f"default training step ({default_mode}) vs its previous path, alternating in one process "
              f"(median of {args.rounds} rounds): "
              + ", ".join(f"{name} {ratio}" for name, ratio in versus_previous.items()))
    if speedups:
        print(f"default eval forward ({default_mode}) vs fp32 eager: "
              + ", ".join(f"{name} {ratio:.2f}x" for name, ratio in eval_speedups.items()))
        if previous_speedups:
            print(f"previous default training path ({previous_mode}) vs fp32 eager: "
                  + ", ".join(f"{name} {ratio:.2f}x" for name, ratio in previous_speedups.items()))
        print(f"default training path ({default_mode}) vs fp32 eager: "
              + ", ".join(f"{name} {ratio:.2f}x" for name, ratio in speedups.items()))

if __name__ == "__main__":
    main()
