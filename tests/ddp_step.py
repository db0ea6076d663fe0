"""One training step of a tiny run, on one process, two (ddp_spawn) or two torchrun "nodes".

The DDP tests compare what :func:`fit_one_step` records: the gradients DDP hands the optimiser,
and the weights and batch-norm running statistics after the step. The step runs in float64: in
float32 a random network's rounding alone moves these gradients by about 3e-3 (relative), which
would hide what the comparison is about, the reductions over processes. The global batch is 4 frames
of 32 x 32 whose valid ground truth differs from 95 % to 5 % of the pixels, so that the two
processes' shards (frames 0, 2 and 1, 3) hold very different numbers of valid pixels.

Under torchrun (one process per node)::

    python -m torch.distributed.run --nnodes 2 --node-rank R --nproc-per-node 1 \\
        --master-addr 127.0.0.1 --master-port PORT tests/ddp_step.py MODEL WEIGHTS OUT
"""
from __future__ import annotations

import sys
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset

from dmzoo import DepthCompletionSystem
from dmzoo.distributed import GlobalBatch, SyncBatchNorm

#: Model -> the loss it trains with here (its recipe's: DM-LRN's pixel mean, Van Gansbeke's official masked MSE).
LOSSES = {"dm_lrn_b0": "pairwise_log_l1", "van_gansbeke2019": "gansbeke_mse"}
GLOBAL_BATCH, SIZE = 4, 32
VALID_FRACTIONS = (0.95, 0.05, 0.6, 0.2)


class FixedFrames(Dataset):
    """Four seeded frames: RGB, a sensor depth with holes and ground truth valid on ``VALID_FRACTIONS``."""

    def __init__(self) -> None:
        generator = torch.Generator().manual_seed(7)
        shape = (GLOBAL_BATCH, 1, SIZE, SIZE)
        self.rgb = torch.rand(GLOBAL_BATCH, 3, SIZE, SIZE, generator=generator)
        gt = 0.5 + 5.0 * torch.rand(shape, generator=generator)
        fractions = torch.tensor(VALID_FRACTIONS).view(-1, 1, 1, 1)
        self.gt = torch.where(torch.rand(shape, generator=generator) < fractions, gt, 0.0)
        self.depth = torch.where(torch.rand(shape, generator=generator) < 0.3, gt, 0.0)

    def __len__(self) -> int:
        return GLOBAL_BATCH

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {"rgb": self.rgb[index], "depth": self.depth[index], "gt": self.gt[index]}


class FixedData(L.LightningDataModule):
    """The four frames, unshuffled, in batches of ``batch_size`` (what GlobalBatch splits)."""

    def __init__(self, batch_size: int = GLOBAL_BATCH) -> None:
        super().__init__()
        self.batch_size = batch_size

    def train_dataloader(self) -> DataLoader:
        return DataLoader(FixedFrames(), batch_size=self.batch_size, shuffle=False)


def build_system(model: str) -> DepthCompletionSystem:
    """The system of ``model`` without randomness in its step: dropout and drop-connect off."""
    torch.manual_seed(0)
    system = DepthCompletionSystem(model=model, loss=LOSSES[model], loss_reduction="pixels", lr=1e-3)
    for module in system.modules():
        if isinstance(module, torch.nn.modules.dropout._DropoutNd):
            module.p = 0.0
        if hasattr(module, "drop_prob"):  # timm's DropPath
            module.drop_prob = 0.0
    return system


class Record(L.Callback):
    """Rank 0 saves the reduced gradients before the step and the state after it to ``path``."""

    def __init__(self, path: Path) -> None:
        self.path, self.grads = Path(path), {}

    def on_before_optimizer_step(self, trainer, pl_module, optimizer) -> None:
        self.grads = {name: p.grad.detach().clone() for name, p in pl_module.named_parameters() if p.grad is not None}

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if trainer.is_global_zero:
            torch.save({"grads": self.grads, "state": {k: v.detach().clone() for k, v in pl_module.state_dict().items()},
                        "batch": batch["rgb"].shape[0], "classes": sorted({type(m).__name__ for m in pl_module.modules()})},
                       self.path)


def fit_one_step(model: str, weights: Path, out: Path, devices: int = 1, num_nodes: int = 1,
                 strategy: str = "auto") -> None:
    """Train ``model`` from ``weights`` for one step of the global batch; rank 0 writes ``out``."""
    torch.set_num_threads(1)
    system = build_system(model)
    system.load_state_dict(torch.load(weights))
    trainer = L.Trainer(accelerator="cpu", devices=devices, num_nodes=num_nodes, strategy=strategy, max_steps=1,
                        precision="64-true", sync_batchnorm=True, plugins=[SyncBatchNorm()],
                        callbacks=[GlobalBatch(), Record(out)], logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        default_root_dir=Path(out).parent)
    trainer.fit(system, FixedData())


if __name__ == "__main__":
    fit_one_step(sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]), devices=1, num_nodes=2, strategy="ddp")
