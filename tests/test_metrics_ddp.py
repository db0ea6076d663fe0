"""A 2-process DDP run (gloo, CPU) of the metrics gives the single-process result."""

from __future__ import annotations

import os
from datetime import timedelta
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from dmzoo.metrics import IndoorDepthMetrics, KittiDepthMetrics

pytestmark = pytest.mark.slow  # two processes

# Interleaved like a DistributedSampler, and uneven: the REL "cat" states differ in length.
SHARDS = {0: [0, 2, 4, 6], 1: [1, 3, 5]}
BATCH = 2


def make_data() -> dict[str, torch.Tensor]:
    """Seven indoor and seven KITTI-like images with very different valid fractions."""
    generator = torch.Generator().manual_seed(2024)
    shape = (7, 1, 18, 22)
    fractions = torch.tensor([0.95, 0.1, 0.5, 0.8, 0.02, 0.6, 0.3]).view(7, 1, 1, 1)
    gt = 0.5 + 9.5 * torch.rand(shape, generator=generator)
    gt = torch.where(torch.rand(shape, generator=generator) < fractions, gt, 0.0)
    gt[:, 0, 9, 11] = 3.0  # at least one valid pixel per image (the KITTI protocol needs it)
    pred = gt.clamp(min=0.8) * torch.exp(0.2 * torch.randn(shape, generator=generator))
    pred = torch.where(torch.rand(shape, generator=generator) < 0.1, 0.0, pred)
    return {"pred": pred, "gt": gt}


def update_in_batches(metric: torch.nn.Module, data: dict[str, torch.Tensor], indices: list[int]) -> None:
    for start in range(0, len(indices), BATCH):
        chunk = indices[start : start + BATCH]
        metric.update(data["pred"][chunk], data["gt"][chunk])


def _worker(rank: int, world_size: int, init_file: str, out_dir: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group(
        "gloo",
        init_method=f"file://{init_file}",
        rank=rank,
        world_size=world_size,
        timeout=timedelta(seconds=120),  # a failing rank must not leave the other waiting
    )
    try:
        data = make_data()
        results = {}
        for name, metric_class in (("indoor", IndoorDepthMetrics), ("kitti", KittiDepthMetrics)):
            synced = metric_class()
            local = metric_class(sync_on_compute=False)
            update_in_batches(synced, data, SHARDS[rank])
            update_in_batches(local, data, SHARDS[rank])
            results[name] = synced.compute()
            results[f"{name}_local"] = local.compute()
        torch.save(results, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


@pytest.fixture(scope="module")
def ddp_results(tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, dict[str, torch.Tensor]]]:
    out_dir = tmp_path_factory.mktemp("ddp")
    mp.spawn(_worker, args=(2, str(out_dir / "process_group"), str(out_dir)), nprocs=2, join=True)
    return [torch.load(Path(out_dir) / f"rank{rank}.pt") for rank in (0, 1)]


@pytest.mark.parametrize("name", ["indoor", "kitti"])
def test_ddp_equals_single_process(ddp_results: list[dict], name: str) -> None:
    data = make_data()
    single = IndoorDepthMetrics() if name == "indoor" else KittiDepthMetrics()
    update_in_batches(single, data, list(range(7)))
    expected = single.compute()
    for rank, results in enumerate(ddp_results):
        synced, local = results[name], results[f"{name}_local"]
        assert list(synced) == list(expected)
        for key, value in expected.items():
            if key.startswith("delta") or key == "rel":
                # Integer counts and the median of the same multiset of values: bit-identical.
                assert torch.equal(synced[key], value), (rank, key)
            else:
                # float64 sums added in another order.
                assert float(synced[key]) == pytest.approx(float(value), rel=1e-12), (rank, key)
        # Without the sync each rank only knows its shard: the reduction did real work.
        assert float(local["rmse"]) != pytest.approx(float(expected["rmse"]), rel=1e-3), rank
