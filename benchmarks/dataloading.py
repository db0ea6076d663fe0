"""Data-loading throughput against the ``dm_lrn_b4`` training step rate, measured in one run.

Can the DataModules keep a DM-LRN busy? This script writes two fixtures into a temporary
folder with the real file formats (``tests/fixtures/datasets.py``):

* Matterport3D (Huang et al. layout, 256x320 JPEG + two 16-bit PNGs per frame), loaded in
  ``sensor`` mode with the default training augmentation;
* NYUv2 (a MATLAB v7.3 labeled ``.mat``), loaded with the paper's protocol: crop, bilinear
  resize to 256x320, Felzenszwalb sensor emulation (``emulate_from_sensor``).

and times full training epochs of each ``train_dataloader`` with 0 and 2 worker processes
(persistent workers): epoch 1 is cold (workers start, the segmentation cache is empty), epoch 2
is the steady state. With 0 workers the same loader is also timed with torch's
``default_collate`` instead of dmzoo's NumPy collate (the reference path). Then it times ``dm_lrn_b4`` training steps (forward, log-L1 loss,
backward, Adam) at 256x320 on this machine, so the last column says how many model steps'
worth of images one second of loading provides.

Run: ``python benchmarks/dataloading.py`` (``--help`` for options). Timings use wall clocks
(``time.perf_counter``); on a GPU, CUDA is synchronised before every reading.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader, default_collate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from fixtures import datasets as fixtures  # noqa: E402

from dmzoo.data.matterport import MatterportDataModule  # noqa: E402
from dmzoo.data.nyuv2 import NYUv2DataModule  # noqa: E402


def time_epochs(datamodule, epochs: int, torch_collate: bool = False) -> list[float]:
    """Samples per second of each full pass over the training loader.

    ``torch_collate`` swaps dmzoo's NumPy collate for ``torch.utils.data.default_collate`` (the
    reference path) in an otherwise identical loader.
    """
    loader = datamodule.train_dataloader()
    if torch_collate:
        loader = DataLoader(loader.dataset, batch_size=loader.batch_size, shuffle=True, drop_last=loader.drop_last,
                            num_workers=loader.num_workers, persistent_workers=loader.persistent_workers,
                            collate_fn=default_collate)
    rates = []
    for _ in range(epochs):
        start, count = time.perf_counter(), 0
        for batch in loader:
            count += batch["rgb"].shape[0]
        rates.append(count / (time.perf_counter() - start))
    del loader
    return rates


def model_step_rate(batch_size: int, steps: int, device: torch.device) -> float:
    """Images per second of ``dm_lrn_b4`` training steps at 256x320 (median over ``steps``)."""
    import dmzoo

    model = dmzoo.create_model("dm_lrn_b4").to(device).train()
    optimiser = torch.optim.Adam(model.parameters(), lr=1e-4)
    rgb = torch.rand(batch_size, 3, 256, 320, device=device)
    gt = torch.rand(batch_size, 1, 256, 320, device=device) * 4 + 0.5
    depth = gt * (torch.rand_like(gt) > 0.3)

    def step() -> None:
        optimiser.zero_grad(set_to_none=True)
        log_depth = model(rgb, depth)
        loss = (log_depth - gt.log()).abs().mean()
        loss.backward()
        optimiser.step()

    step()  # warm-up
    times = []
    for _ in range(steps):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return batch_size / statistics.median(times)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--matterport-frames", type=int, default=64)
    parser.add_argument("--nyu-frames", type=int, default=32)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--model-batch", type=int, default=4)
    parser.add_argument("--model-steps", type=int, default=2)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="dmzoo_bench_") as folder:
        root = Path(folder)
        fixtures.write_matterport(root / "matterport", extra_train=args.matterport_frames - 3, smooth=True)
        count = args.nyu_frames
        fixtures.write_nyuv2_labeled(root / "nyu", count=count, train=tuple(range(1, count + 1)), test=(1,))
        rows = []
        for name, build in (
            ("Matterport3D sensor + augment", lambda w: MatterportDataModule(
                root / "matterport", batch_size=args.batch_size, num_workers=w)),
            ("NYUv2 crop/resize + felzenszwalb", lambda w: NYUv2DataModule(
                root / "nyu", batch_size=args.batch_size, num_workers=w)),
        ):
            for workers in args.workers:
                rows.append((name, workers, time_epochs(build(workers), args.epochs)))
                if workers == 0:
                    rows.append(("  same, torch default_collate", workers,
                                 time_epochs(build(workers), args.epochs, torch_collate=True)))
    model_rate = model_step_rate(args.model_batch, args.model_steps, torch.device(args.device))

    print(f"torch threads: {torch.get_num_threads()}, model device: {args.device}, "
          f"loader batch {args.batch_size}, model batch {args.model_batch}, 256x320")
    header = f"{'pipeline':<34} {'workers':>7} " + " ".join(f"{f'epoch {i + 1} img/s':>14}"
                                                          for i in range(args.epochs)) + f" {'/ model rate':>13}"
    print(header)
    print("-" * len(header))
    for name, workers, rates in rows:
        print(f"{name:<34} {workers:>7} " + " ".join(f"{rate:>14.1f}" for rate in rates)
              + f" {rates[-1] / model_rate:>12.1f}x")
    print(f"{'dm_lrn_b4 training step':<34} {'-':>7} " + " ".join(f"{'-':>14}" for _ in range(args.epochs - 1))
          + f" {model_rate:>14.2f} {1.0:>12.1f}x")


if __name__ == "__main__":
    main()
