"""The exact CPU training levers of DM-LRN, each switched off in turn, side by side in one run.

dmzoo computes the encoder's depthwise convolutions in fp32 under CPU autocast
(``dmzoo.models.encoder.CPUAutocastFP32``) and gives the mask features' ``1/stride`` resizes one
shared backward (``dmzoo.models.modulation.bilinear_downsamples``). This script measures both:

1. every distinct depthwise layer of the model at the benchmark size, forward + backward, in
   bf16 and in fp32 (both channels-last);
2. the default training step (channels-last + bf16 autocast) as dmzoo runs it, with the
   depthwise layers left to autocast (bf16), and with five separate resizes; interleaved
   repetitions.

    python benchmarks/training_levers.py --models dm_lrn_b0 dm_lrn_b4 --batch 8 --size 256 320
    python benchmarks/training_levers.py --quick     # seconds: checks that it runs
"""
from __future__ import annotations

import argparse
import copy
import time

import torch

import dmzoo
from dmzoo.models.encoder import CPUAutocastFP32, DepthwiseConv2d, TFSameConv2d, TFSameDepthwiseConv2d
from profile_step import median_time  # this folder's


def depthwise_inputs(model: torch.nn.Module, rgb: torch.Tensor, depth: torch.Tensor) -> dict:
    """Each distinct (input shape, kernel, stride) of the model's depthwise layers: a layer and a count."""
    seen: dict[tuple, list] = {}

    def record(layer: torch.nn.Module, args: tuple, _out: torch.Tensor) -> None:
        key = (tuple(args[0].shape), layer.kernel_size[0], layer.stride[0])
        seen.setdefault(key, [layer, 0])[1] += 1

    hooks = [m.register_forward_hook(record) for m in model.modules() if isinstance(m, CPUAutocastFP32)]
    with torch.no_grad():
        model(rgb, depth)
    for hook in hooks:
        hook.remove()
    return seen


def plain(layer: torch.nn.Module) -> torch.nn.Module:
    """``layer`` without the fp32 mixin: the convolution autocast would run in bf16."""
    layer.__class__ = {DepthwiseConv2d: torch.nn.Conv2d, TFSameDepthwiseConv2d: TFSameConv2d}[type(layer)]
    return layer


def layer_time(layer: torch.nn.Module, shape: tuple, dtype: torch.dtype, repeats: int) -> float:
    """Forward + backward of ``layer`` (its own padding) on a channels-last input of ``dtype``."""
    conv = plain(copy.deepcopy(layer)).to(dtype)
    x = torch.randn(shape, dtype=dtype).contiguous(memory_format=torch.channels_last).requires_grad_(True)

    def step() -> None:
        out = conv(x)
        out.backward(torch.ones_like(out))

    return median_time(step, repeats)


def bf16_depthwise(model: torch.nn.Module) -> torch.nn.Module:
    """The same model with its depthwise layers left to autocast (bf16), for comparison only."""
    for module in model.modules():
        if isinstance(module, CPUAutocastFP32):
            plain(module)
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["dm_lrn_b0", "dm_lrn_b4"])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--size", type=int, nargs=2, default=(256, 320), metavar=("H", "W"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true",
                        help="dm_lrn_b0, batch 1 at 64x80, 1 repeat: checks that it runs")
    args = parser.parse_args()
    if args.quick:
        args.models, args.batch, args.size, args.repeats = ["dm_lrn_b0"], 1, (64, 80), 1
    print(f"CPU, {torch.get_num_threads()} threads; batch {args.batch} at {args.size[0]}x{args.size[1]}; "
          f"median of {args.repeats}")
    torch.manual_seed(0)
    rgb = torch.rand(args.batch, 3, *args.size).contiguous(memory_format=torch.channels_last)
    depth = (torch.rand(args.batch, 1, *args.size) * 4 + 0.5) * (torch.rand(args.batch, 1, *args.size) > 0.3)
    gt = torch.rand(args.batch, 1, *args.size) * 4 + 0.5
    summary = []
    for name in args.models:
        model = dmzoo.create_model(name).to(memory_format=torch.channels_last)
        print(f"\n{name}: depthwise layers, forward + backward, channels-last")
        print(f"{'input shape':<24}{'kernel':>7}{'stride':>7}{'count':>6}{'bf16 ms':>9}{'fp32 ms':>9}{'bf16/fp32':>10}")
        total = {torch.bfloat16: 0.0, torch.float32: 0.0}
        for (shape, kernel, stride), (layer, count) in depthwise_inputs(model, rgb, depth).items():
            ms = {dtype: 1e3 * layer_time(layer, shape, dtype, args.repeats) for dtype in total}
            for dtype in total:
                total[dtype] += count * ms[dtype]
            print(f"{str(shape):<24}{kernel:>7}{stride:>7}{count:>6}{ms[torch.bfloat16]:9.1f}"
                  f"{ms[torch.float32]:9.1f}{ms[torch.bfloat16] / ms[torch.float32]:9.2f}x")
        print(f"{'all depthwise layers':<44}{total[torch.bfloat16]:9.1f}{total[torch.float32]:9.1f}"
              f"{total[torch.bfloat16] / total[torch.float32]:9.2f}x")

        separate = dmzoo.create_model(name).to(memory_format=torch.channels_last)
        blocks = len(separate.modulation.projections)
        separate.modulation.resized_mask_features = lambda features: [None] * blocks
        variants = {"dmzoo": model,
                    "bf16 depthwise": bf16_depthwise(dmzoo.create_model(name).to(memory_format=torch.channels_last)),
                    "separate resizes": separate}
        optimizers = {k: torch.optim.Adam(m.parameters(), lr=1e-4) for k, m in variants.items()}

        def step(key: str) -> None:
            with torch.autocast("cpu", dtype=torch.bfloat16):
                out = variants[key](rgb, depth)
            loss = (out.float() - gt.log()).abs().mean()
            optimizers[key].zero_grad(set_to_none=True)
            loss.backward()
            optimizers[key].step()

        times: dict[str, list[float]] = {k: [] for k in variants}
        for key in variants:
            step(key)  # warm-up
        for _ in range(args.repeats):
            for key in variants:
                start = time.perf_counter()
                step(key)
                times[key].append(time.perf_counter() - start)
        median = {k: sorted(v)[len(v) // 2] for k, v in times.items()}
        for key, seconds in median.items():
            print(f"train step, channels-last + bf16, {key:<24}{seconds:8.3f} s")
        summary.append(f"{name} {median['bf16 depthwise'] / median['dmzoo']:.2f}x and "
                       f"{median['separate resizes'] / median['dmzoo']:.2f}x")
    print("\ndmzoo's train step against bf16 depthwise layers and against separate resizes: " + ", ".join(summary))


if __name__ == "__main__":
    main()
