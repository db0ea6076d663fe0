"""Training on several devices and nodes with the batch, batch norm and loss of one process.

Under DDP, Lightning's ``batch_size`` is per process, batch norm normalises each process's slice
and every process averages its own loss. dmzoo keeps the authors' single-process step instead:

- :class:`GlobalBatch` (a callback; ``dmzoo fit`` and the recipes always add it, as the
  ``global_batch`` group): the DataModule's ``batch_size`` is the global batch, split over
  devices x nodes, with gradient accumulation where ``max_per_device`` asks for it
  (:func:`split_global_batch`);
- :class:`SyncBatchNorm` (a Lightning ``LayerSync`` plugin, ``Trainer(plugins=[SyncBatchNorm()])``;
  ``dmzoo fit`` and :func:`dmzoo.run` pass it for ``trainer.sync_batchnorm: true``, see
  :func:`with_sync_batchnorm`): batch norm over the global batch, on CPUs (gloo) as on GPUs,
  keeping each layer's class (timm's ``BatchNormAct2d`` keeps its activation);
- :func:`dmzoo.losses.base.global_batch_mean`: the losses' means over the global batch.

docs/cluster.md says how to launch on a cluster (SLURM, torchrun).
"""
from __future__ import annotations

import math
from typing import Any

import lightning as L
import torch
import torch.distributed as dist
from lightning.pytorch.plugins import LayerSync, TorchSyncBatchNorm
from torch import nn

from dmzoo.callbacks import BATCH_NORMS

__all__ = ["BatchSplitError", "GlobalBatch", "SyncBatchNorm", "count_devices", "split_global_batch",
           "with_sync_batchnorm"]


class BatchSplitError(ValueError):
    """The global batch does not split over the processes (a one-line message naming the numbers)."""


def split_global_batch(global_batch: int, devices: int, nodes: int = 1,
                       max_per_device: int | None = None) -> tuple[int, int]:
    """``(per-device batch, accumulated batches)`` whose product over ``devices`` x ``nodes`` is ``global_batch``.

    The accumulation is the smallest that keeps the per-device batch at most ``max_per_device``
    (no limit: 1). Raises :class:`BatchSplitError` when the processes do not divide the batch.
    """
    for name, value in (("global batch", global_batch), ("devices", devices), ("nodes", nodes),
                        ("max_per_device", 1 if max_per_device is None else max_per_device)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise BatchSplitError(f"{name} must be an int >= 1, got {value!r}")
    processes = devices * nodes
    if global_batch % processes:
        fitting = [n for n in range(1, global_batch + 1) if global_batch % n == 0]
        raise BatchSplitError(
            f"the global batch {global_batch} (data.init_args.batch_size x trainer.accumulate_grad_batches) does "
            f"not split over {devices} device{'s' * (devices > 1)} x {nodes} node{'s' * (nodes > 1)} = {processes} "
            f"processes: run {', '.join(map(str, fitting))} processes (trainer.devices x trainer.num_nodes), "
            f"or change the batch")
    share = global_batch // processes
    limit = share if max_per_device is None else max_per_device
    accumulate = next(a for a in range(math.ceil(share / limit), share + 1) if share % a == 0)
    return share // accumulate, accumulate


def count_devices(devices: Any) -> int | None:
    """The number of devices per node that Lightning's ``devices`` asks for; None for ``"auto"`` / -1
    (known only where the run starts)."""
    if devices is None or devices in ("auto", -1, "-1"):
        return None
    if isinstance(devices, (list, tuple)):
        return len(devices)
    if isinstance(devices, str):
        parts = [part for part in devices.split(",") if part.strip()]
        return int(parts[0]) if len(parts) == 1 and "," not in devices else len(parts)
    return int(devices)


class GlobalBatch(L.Callback):
    """Make the configured batch the global batch of the run, on any number of devices and nodes.

    At the start of fit the global batch is the DataModule's ``batch_size`` times the trainer's
    ``accumulate_grad_batches``, as configured (one optimiser step of one process); the callback
    then sets both so that devices x nodes x per-device batch x accumulation equals it
    (:func:`split_global_batch`), and puts them back at the end of fit. On one device nothing
    changes. The learning rate and its schedule are left as they are: the step is the same.
    Evaluation batches (``eval_batch_size``) stay per device: the metrics do not depend on them.

    With accumulation, each accumulated batch is a batch of its own for batch norm and for the
    loss's mean over valid pixels; the gradient is the mean of theirs.

    Args:
        max_per_device: the most images one device holds per forward pass; the split accumulates
            gradients to keep under it. ``None``: the configured ``batch_size``.
    """

    def __init__(self, max_per_device: int | None = None) -> None:
        super().__init__()
        if max_per_device is not None and (isinstance(max_per_device, bool) or not isinstance(max_per_device, int)
                                           or max_per_device < 1):
            raise ValueError(f"GlobalBatch: max_per_device must be an int >= 1 or None, got {max_per_device!r}")
        self.max_per_device = max_per_device
        self._configured: tuple[int, int] | None = None

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if stage != "fit":
            return
        datamodule = trainer.datamodule
        if not isinstance(getattr(datamodule, "batch_size", None), int):
            raise ValueError("GlobalBatch needs Trainer.fit(model, datamodule) with a DataModule whose train_dataloader "
                             "reads an int batch_size attribute; pass such a DataModule, or drop the callback")
        batch, accumulate = datamodule.batch_size, int(trainer.accumulate_grad_batches)
        per_device, accumulation = split_global_batch(batch * accumulate, trainer.num_devices, trainer.num_nodes,
                                                      self.max_per_device or batch)
        self._configured = (batch, accumulate)
        datamodule.batch_size, trainer.accumulate_grad_batches = per_device, accumulation

    def teardown(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if stage == "fit" and self._configured is not None:
            trainer.datamodule.batch_size, trainer.accumulate_grad_batches = self._configured
            self._configured = None


# ------------------------------------------------------------------------------ batch norm
def _world_size() -> int:
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


class _SumOverProcesses(torch.autograd.Function):
    """All-reduce (sum) whose gradient is the all-reduced gradient: each process's output feeds
    its own loss, so an input's gradient sums the gradients of every process's output."""

    @staticmethod
    def forward(ctx: Any, tensor: torch.Tensor) -> torch.Tensor:
        total = tensor.clone()
        dist.all_reduce(total)
        return total

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        total = grad.clone()
        dist.all_reduce(total)
        return total


def global_batch_norm(layer: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``layer``'s training-mode batch norm of ``x`` with the statistics of every process's batch.

    The mean and the biased variance are those of the images of all processes together (each
    process's ``var_mean``, combined by two all-reduces of per-channel values), and the running
    statistics take the same update as one process's batch norm of the whole batch.
    """
    dims = [0, *range(2, x.ndim)]
    stats_input = x.float() if x.dtype in (torch.float16, torch.bfloat16) else x
    var, mean = torch.var_mean(stats_input, dim=dims, correction=0)
    count = torch.full((1,), x.numel() // x.shape[1], dtype=mean.dtype, device=mean.device)
    reduced = _SumOverProcesses.apply(torch.cat([mean * count, count]))
    total = reduced[-1]
    global_mean = reduced[:-1] / total
    global_var = _SumOverProcesses.apply(count * (var + (mean - global_mean).square())) / total
    if layer.track_running_stats:
        with torch.no_grad():
            layer.num_batches_tracked.add_(1)
            factor = 1.0 / float(layer.num_batches_tracked) if layer.momentum is None else layer.momentum
            layer.running_mean.lerp_(global_mean.to(layer.running_mean.dtype), factor)
            layer.running_var.lerp_((global_var * total / (total - 1).clamp(min=1)).to(layer.running_var.dtype), factor)
    shape = (1, -1) + (1,) * (x.ndim - 2)
    scale = torch.rsqrt(global_var + layer.eps)
    if layer.affine:
        scale = scale * layer.weight
    y = (stats_input - global_mean.view(shape)) * scale.view(shape)
    if layer.affine:
        y = y + layer.bias.view(shape)
    return y.to(x.dtype)


def _timm_norm_act() -> type | None:
    try:
        from timm.layers import BatchNormAct2d
    except ImportError:  # timm is a dependency; without it no layer is timm's
        return None
    return BatchNormAct2d


class _Synced:
    """Mixed into a batch-norm layer's class by :class:`SyncBatchNorm`: a training forward under a
    process group of several normalises over the global batch; everything else is the layer's own."""

    _plain_class: type

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and _world_size() > 1):
            return super().forward(x)
        self._check_input_dim(x)
        y = global_batch_norm(self, x)
        norm_act = _timm_norm_act()
        if norm_act is not None and isinstance(self, norm_act):  # timm's norm + activation layer
            y = self.act(self.drop(y))
        return y


_SYNCED_CLASSES: dict[type, type] = {}


def _synced_class(plain: type) -> type:
    norm_act = _timm_norm_act()
    known = plain.forward is nn.BatchNorm2d.forward or (  # the forward torch's batch norms share
        norm_act is not None and issubclass(plain, norm_act) and plain.forward is norm_act.forward)
    if not known:
        raise ValueError(f"SyncBatchNorm cannot synchronise {plain.__module__}.{plain.__qualname__}: its forward is "
                         "its own; use torch's BatchNorm1d/2d/3d or timm's BatchNormAct2d, or set "
                         "trainer.sync_batchnorm: false")
    if plain not in _SYNCED_CLASSES:
        _SYNCED_CLASSES[plain] = type(f"Synced{plain.__name__}", (_Synced, plain), {"_plain_class": plain})
    return _SYNCED_CLASSES[plain]


class SyncBatchNorm(TorchSyncBatchNorm):
    """Lightning's ``sync_batchnorm`` for dmzoo's models: batch-norm statistics of the global batch.

    Lightning's own plugin swaps each layer for ``torch.nn.SyncBatchNorm``, which runs on GPUs
    only and drops what a subclass adds (timm's ``BatchNormAct2d`` of the EfficientNet encoder
    loses its activation). This one keeps every layer, its class, parameters and submodules, and
    only changes how a training forward on several processes computes its statistics
    (:func:`global_batch_norm`); :meth:`revert` restores the plain classes. One process, eval
    mode and the weights are unchanged. Pass it as ``Trainer(plugins=[SyncBatchNorm()])`` (with
    or without ``sync_batchnorm=True``); :class:`~dmzoo.module.DepthCompletionSystem` refuses
    ``sync_batchnorm=True`` without it.
    """

    def apply(self, model: nn.Module) -> nn.Module:
        for module in model.modules():
            if isinstance(module, BATCH_NORMS) and not isinstance(module, (_Synced, nn.SyncBatchNorm)):
                module.__class__ = _synced_class(type(module))
        return model

    def revert(self, model: nn.Module) -> nn.Module:
        for module in model.modules():
            if isinstance(module, _Synced):
                module.__class__ = module._plain_class
        return model


def with_sync_batchnorm(plugins: Any, sync_batchnorm: bool | None) -> list[Any]:
    """Trainer ``plugins`` (None, one plugin or a list) as a list, with :class:`SyncBatchNorm` added
    where ``sync_batchnorm`` is true and no ``LayerSync`` plugin is named: how a config's
    ``trainer.sync_batchnorm: true`` reaches the Trainer."""
    plugins = [] if plugins is None else list(plugins) if isinstance(plugins, (list, tuple)) else [plugins]
    if sync_batchnorm and not any(isinstance(plugin, LayerSync) for plugin in plugins):
        plugins.append(SyncBatchNorm())
    return plugins
