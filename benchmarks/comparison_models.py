"""The comparison models' cost beside DM-LRN's: forward time and training-step time, as ratios in one run.

For each model it times, in this process and alternating model by model round after round (a
shared machine's drift then falls on every model alike): the eval forward (no grad) and one
training step (forward, the model's loss, backward, the Adam step that
``DepthCompletionSystem.configure_optimizers`` builds). The loss is each model's official one
(``gansbeke_mse``, ``msg_chn_mse``, ``huang_boundary_consistency`` with its training-only
boundary UNet) or, with ``--pipeline ours``, DM-LRN's pairwise log L1 for every model. The
table gives each model's median times and their ratios to the reference model (DM-LRN-B4 unless
``--reference``), the parameters and the forward GFLOP.

    python benchmarks/comparison_models.py                       # 2 x 256 x 320, under 10 minutes on 2 cores
    python benchmarks/comparison_models.py --batch 8 --rounds 5 --pipeline ours
    python benchmarks/comparison_models.py --quick               # seconds: checks that it runs
"""
from __future__ import annotations

import argparse
import statistics
import time
import warnings

import torch

from dmzoo.module import DepthCompletionSystem
from dmzoo.precision import cpu_model

#: Model -> its official loss (what ``--pipeline official`` trains it with).
OFFICIAL_LOSS = {"dm_lrn_b4": "pairwise_log_l1", "dm_lrn_b0": "pairwise_log_l1",
                 "van_gansbeke2019": "gansbeke_mse", "msg_chn": "msg_chn_mse",
                 "huang2019": "huang_boundary_consistency"}


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def build(model: str, pipeline: str, device: torch.device) -> tuple[DepthCompletionSystem, torch.optim.Optimizer]:
    loss = OFFICIAL_LOSS[model] if pipeline == "official" else "pairwise_log_l1"
    module = DepthCompletionSystem(model=model, loss=loss, align_median=pipeline == "ours").to(device)
    optimizer = module.configure_optimizers()
    return module, optimizer["optimizer"] if isinstance(optimizer, dict) else optimizer


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=["dm_lrn_b4", "dm_lrn_b0", "van_gansbeke2019", "msg_chn",
                                                        "huang2019"])
    parser.add_argument("--reference", default="dm_lrn_b4")
    parser.add_argument("--pipeline", choices=("official", "ours"), default="official")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--size", type=int, nargs=2, default=(256, 320))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="batch 1 at 64x96, 1 round: checks that it runs")
    args = parser.parse_args(argv)
    if args.quick:
        args.batch, args.size, args.rounds = 1, (64, 96), 1
    if args.reference not in args.models:
        parser.error(f"--reference {args.reference} must be one of --models")
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    torch.manual_seed(0)
    rgb = torch.rand(args.batch, 3, *args.size, device=device)
    gt = 1 + 4 * torch.rand(args.batch, 1, *args.size, device=device)
    depth = gt * (torch.rand_like(gt) > 0.3)
    # Huang et al.'s normals and boundaries, in the official loader's normalised range (the batch
    # keys of MatterportDataModule(guidance=True); other models ignore them).
    guidance = {"normals": torch.rand(args.batch, 3, *args.size, device=device) - 0.5,
                "boundary": torch.rand(args.batch, 1, *args.size, device=device) - 0.5}
    batch = {"rgb": rgb, "depth": depth, "gt": gt, **guidance}
    warnings.filterwarnings("ignore", message=r"You are trying to `self.log\(\)`")  # no Trainer here
    warnings.filterwarnings("ignore", message="HuangNet got no")  # forward_gflop's call, without guidance
    built = {name: build(name, args.pipeline, device) for name in args.models}
    forward = {name: [] for name in args.models}
    step = {name: [] for name in args.models}
    for round_index in range(args.rounds + 1):  # round 0 warms every model up, untimed
        for name, (module, optimizer) in built.items():
            module.eval()
            sync(device)
            start = time.perf_counter()
            with torch.no_grad():
                module.infer(rgb, depth, **module.extra_inputs(batch))
            sync(device)
            forward_seconds = time.perf_counter() - start
            module.train()
            start = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            loss = module.training_step(batch, 0)
            loss.backward()
            optimizer.step()
            sync(device)
            if round_index:
                forward[name].append(forward_seconds)
                step[name].append(time.perf_counter() - start)
    reference_forward = statistics.median(forward[args.reference])
    reference_step = statistics.median(step[args.reference])
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_model()
    print(f"{args.batch} x {args.size[0]} x {args.size[1]}, {args.pipeline} losses, fp32, {where}, "
          f"median of {args.rounds} rounds; ratios to {args.reference} in this run")
    print("| model | params (M) | GFLOP/image | forward (ms) | x ref | train step (ms) | x ref |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, (module, _) in built.items():
        f, s = statistics.median(forward[name]), statistics.median(step[name])
        params = sum(p.numel() for p in module.model.parameters()) / 1e6
        print(f"| {name} | {params:.3f} | {module.model.forward_gflop(tuple(args.size)):.1f} | {1000 * f:.0f} | "
              f"{f / reference_forward:.2f} | {1000 * s:.0f} | {s / reference_step:.2f} |")


if __name__ == "__main__":
    main()
