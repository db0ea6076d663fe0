"""Where a DM-LRN training step spends its time, block by block.

Each block (encoder, LRN decoder, mask encoder, mask projections, SPADE blocks, head, loss) is
timed on its own, forward and forward + backward, on the inputs it receives inside the full
model (captured with forward hooks). The shares are of the blocks' sum, measured in one run.

    python benchmarks/profile_step.py --model dm_lrn_b0 --batch 8 --size 256 320
    python benchmarks/profile_step.py --quick        # seconds: checks that it runs
"""
from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch

import dmzoo


def median_time(fn: Callable[[], None], repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return sorted(times)[len(times) // 2]


def blocks(model: torch.nn.Module) -> dict[str, torch.nn.Module]:
    parts = {"encoder": model.encoder, "LRN decoder (adapt, CRP, FUSE)": model.decoder}
    if model.modulated:
        parts["mask encoder"] = model.modulation.mask_encoder
        parts["mask projections"] = model.modulation.projections
        parts["SPADE blocks, strides 32-4"] = model.modulation.blocks[:4]
        parts["SPADE blocks, strides 2-1"] = model.modulation.blocks[4:]
    parts["head"] = model.head
    return parts


def capture(model: torch.nn.Module, rgb: torch.Tensor, depth: torch.Tensor, autocast: torch.autocast
            ) -> list[tuple[str, torch.nn.Module, tuple, dict]]:
    """Every call of a block's submodule during one forward, with its arguments.

    The forward runs under ``autocast``, so each block is timed on the dtype it receives in the
    model (bf16 activations under bf16 autocast), not on fp32 copies.
    """
    calls: list[tuple[str, torch.nn.Module, tuple, dict]] = []
    handles = []
    for label, part in blocks(model).items():
        members = list(part) if isinstance(part, torch.nn.ModuleList) else [part]
        for member in members:
            def hook(module, args, kwargs, label=label):
                # The decoder's ``refine`` callbacks are the SPADE blocks, timed on their own.
                kept = tuple(a.detach() if torch.is_tensor(a) else
                             [t.detach() for t in a] if isinstance(a, list) and torch.is_tensor(a[0])
                             else a for a in args if not (isinstance(a, list) and callable(a[0])))
                calls.append((label, module, kept, kwargs))
            handles.append(member.register_forward_pre_hook(hook, with_kwargs=True))
    with torch.no_grad(), autocast:
        model(rgb, depth)
    for handle in handles:
        handle.remove()
    return calls


def leaf(value, grad: bool):
    """A fresh copy of a captured argument (tensor or list of tensors) as a graph leaf."""
    if isinstance(value, list):
        return [leaf(v, grad) for v in value]
    if torch.is_tensor(value):
        return value.clone().requires_grad_(grad and value.is_floating_point())
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="dm_lrn_b0")
    parser.add_argument("--build", default="authors")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--size", type=int, nargs=2, default=(256, 320))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--channels-last", action="store_true")
    parser.add_argument("--bf16", action="store_true")
    parser.add_argument("--quick", action="store_true", help="batch 1 at 64x80, 1 repeat: checks that it runs")
    args = parser.parse_args()
    if args.quick:
        args.batch, args.size, args.repeats = 1, (64, 80), 1
    torch.manual_seed(0)
    model = dmzoo.create_model(args.model, build=args.build).train()
    fmt = torch.channels_last if args.channels_last else torch.contiguous_format
    model = model.to(memory_format=fmt)
    rgb = torch.rand(args.batch, 3, *args.size).contiguous(memory_format=fmt)
    depth = (torch.rand(args.batch, 1, *args.size) * 4 + 0.5) * (torch.rand(args.batch, 1, *args.size) > 0.3)
    gt = torch.rand(args.batch, 1, *args.size) * 4 + 0.5
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16)
    calls = capture(model, rgb, depth, autocast)
    rows: dict[str, list[float]] = {}

    def run(calls_of_label, backward: bool) -> None:
        for module, inputs, kwargs in calls_of_label:
            with autocast, torch.set_grad_enabled(backward):
                out = module(*inputs, **kwargs)
            if backward:
                outs = out if isinstance(out, (list, tuple)) else [out]
                sum(o.float().mean() for o in outs).backward()

    for label in blocks(model):
        # The leaves are made once, outside the timing: copying a block's inputs is not its cost.
        mine = {grad: [(module, tuple(leaf(a, grad) for a in call_args), kwargs)
                       for name, module, call_args, kwargs in calls if name == label] for grad in (False, True)}
        rows[label] = [median_time(lambda: run(mine[False], False), args.repeats),
                       median_time(lambda: run(mine[True], True), args.repeats)]
    prediction = torch.randn(args.batch, 1, *args.size, requires_grad=True)
    loss = dmzoo.losses.get_loss("pairwise_log_l1")

    def loss_step(backward: bool) -> None:
        with torch.set_grad_enabled(backward):
            value = loss(prediction, gt)
        if backward:
            value.backward()

    rows["loss (pairwise log L1)"] = [median_time(lambda: loss_step(False), args.repeats),
                                      median_time(lambda: loss_step(True), args.repeats)]
    total = [sum(r[i] for r in rows.values()) for i in range(2)]
    mode = ("channels-last " if args.channels_last else "NCHW ") + ("bf16" if args.bf16 else "fp32")
    print(f"{args.model} ({args.build} build), batch {args.batch} at {args.size[0]}x{args.size[1]}, "
          f"{mode}, {torch.get_num_threads()} threads, median of {args.repeats}")
    print(f"{'block':<34}{'forward s':>11}{'share':>8}{'fwd+bwd s':>11}{'share':>8}")
    for label, (fwd, both) in rows.items():
        print(f"{label:<34}{fwd:11.3f}{fwd / total[0]:8.1%}{both:11.3f}{both / total[1]:8.1%}")
    print(f"{'sum':<34}{total[0]:11.3f}{'':>8}{total[1]:11.3f}")


if __name__ == "__main__":
    main()
