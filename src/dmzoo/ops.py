"""Tensor operations that models, losses and export share: a row-wise argsort, the median shift,
and the step from a network's log depth to the completed depth (:func:`completed_depth`).

Nothing here imports from :mod:`dmzoo.models` or :mod:`dmzoo.losses`; both import from here.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from torch import Tensor

__all__ = ["SortBackend", "align_median_log_depth", "argsort_rows", "check_sort_backend", "completed_depth",
           "in_export", "in_graph", "median_log_shift"]

SortBackend = Literal["auto", "torch", "numpy"]
_BACKENDS = ("auto", "torch", "numpy")


def check_sort_backend(backend: str, owner: str) -> SortBackend:
    """Return ``backend`` if it is a known backend name, else raise ``ValueError`` for ``owner``."""
    if backend not in _BACKENDS:
        raise ValueError(f"{owner}: sort_backend must be one of {_BACKENDS}, got {backend!r}.")
    return backend  # type: ignore[return-value]


def in_graph() -> bool:
    """True while tracing, scripting, compiling or exporting: NumPy cannot be recorded there."""
    return torch.jit.is_scripting() or torch.jit.is_tracing() or torch.compiler.is_compiling()


def in_export() -> bool:
    """True while recording a graph that must serve every input size (TorchScript, ONNX, ``torch.export``).

    ``torch.compile`` is not included: it specialises on sizes and guards a Python branch on them.
    """
    return torch.jit.is_scripting() or torch.jit.is_tracing() or torch.compiler.is_exporting()


def argsort_rows(keys: Tensor, backend: SortBackend = "auto") -> Tensor:
    """Indices (int64) that sort each row of the 2-D tensor ``keys`` ascending (+inf last).

    ``backend="auto"`` uses NumPy's SIMD sort for CPU tensors in eager mode (the same result as
    ``torch.argsort``, faster there) and ``torch.sort`` elsewhere, including inside a traced or
    exported graph (ONNX ``TopK``); "numpy" requires a CPU tensor. Ties may be ordered
    differently by the two backends. Keys must be detached: the values a loss differentiates are
    then gathered with ``torch.gather``, so autograd is unaffected.
    """
    if keys.requires_grad:
        raise ValueError("argsort_rows: sort keys must be detached (call .detach() first).")
    use_numpy = backend == "numpy" or (backend == "auto" and keys.device.type == "cpu" and not in_graph())
    if not use_numpy:
        return torch.sort(keys, dim=1).indices
    if keys.device.type != "cpu":
        raise ValueError(
            f"argsort_rows: sort_backend='numpy' needs a CPU tensor, got device {keys.device}; "
            f"use 'auto' or 'torch'."
        )
    return torch.from_numpy(np.argsort(keys.contiguous().numpy(), axis=1))


def _row_median(values: Tensor, valid: Tensor, count: Tensor) -> Tensor:
    """Median of each row of ``values`` (B, P) over ``valid``; the mean of the two middle values
    for an even count (NumPy's convention). Rows without valid entries give 0."""
    order = argsort_rows(torch.where(valid, values.detach(), torch.inf))
    safe = torch.where(valid, values, 0.0)
    last = (count - 1).clamp(min=0)
    lower = torch.gather(safe, 1, torch.gather(order, 1, (last // 2).unsqueeze(1)))
    upper = torch.gather(safe, 1, torch.gather(order, 1, torch.minimum(count // 2, last).unsqueeze(1)))
    return (0.5 * (lower + upper)).squeeze(1)


def median_log_shift(log_pred: Tensor, sensor_depth: Tensor) -> Tensor:
    """Per image ``median(log sensor) - median(log_pred)`` over the valid sensor pixels, (B, 1, 1, 1).

    ``log_pred``: (B, 1, H, W) natural log of depth in metres; ``sensor_depth``: (B, 1, H, W)
    metres, valid where > 0 and finite. An image without valid sensor pixels gets 0. Computed in
    at least float32, returned in ``log_pred``'s dtype; differentiable with respect to
    ``log_pred`` (through the selected pixels) and exportable to ONNX (sort and gathers).
    """
    batch = log_pred.shape[0]
    dtype = torch.promote_types(log_pred.dtype, torch.float32)
    flat_pred = log_pred.to(dtype).reshape(batch, -1)
    sensor = sensor_depth.to(dtype).reshape(batch, -1)
    valid = (sensor > 0) & torch.isfinite(sensor)
    count = valid.sum(dim=1)
    log_sensor = torch.log(torch.where(valid, sensor, 1.0))
    shift = _row_median(log_sensor, valid, count) - _row_median(flat_pred, valid, count)
    return torch.where(count > 0, shift, 0.0).to(log_pred.dtype).reshape(batch, 1, 1, 1)


def completed_depth(log_depth: Tensor, sensor_depth: Tensor, align_median: bool = False,
                    output: Literal["depth", "log_depth"] = "depth") -> Tensor:
    """What a network's log depth (B, 1, H, W) completes to: shifted by :func:`median_log_shift`
    against ``sensor_depth`` (metres) when ``align_median``, then metres (``exp``), or the shifted
    log depth with ``output="log_depth"``.

    The one place of the median shift and exp: ``DepthCompletionNet.predict``, the exported graph
    (:class:`~dmzoo.export.ExportableDepthModel`) and ``DepthCompletionSystem``'s evaluation and
    prediction all call it. No input checks, so that it records into a graph.
    """
    if align_median:
        log_depth = log_depth + median_log_shift(log_depth, sensor_depth)
    return log_depth.exp() if output == "depth" else log_depth


def align_median_log_depth(log_pred: Tensor, sensor_depth: Tensor) -> Tensor:
    """Shift each image's log depth so its median over the sensor's valid pixels matches the
    median of ``log(sensor_depth)`` there (:func:`median_log_shift`; no ground truth is used).

    Adding the shift multiplies the predicted depth by one factor per image, which is exactly the
    freedom a scale-invariant (pairwise) loss leaves. Shapes (B, 1, H, W); images without any
    valid sensor pixel are returned unchanged.
    """
    if not isinstance(log_pred, Tensor) or not isinstance(sensor_depth, Tensor):
        raise ValueError(
            f"align_median_log_depth expects tensors, got log_pred={type(log_pred).__name__}, "
            f"sensor_depth={type(sensor_depth).__name__}."
        )
    if log_pred.ndim != 4 or sensor_depth.shape != log_pred.shape:
        raise ValueError(
            f"align_median_log_depth: log_pred {tuple(log_pred.shape)} and sensor_depth "
            f"{tuple(sensor_depth.shape)} must both be (B, 1, H, W) with the same shape."
        )
    if not log_pred.is_floating_point() or not sensor_depth.is_floating_point():
        raise ValueError(
            f"align_median_log_depth: log_pred ({log_pred.dtype}) and sensor_depth "
            f"({sensor_depth.dtype}) must be floating point; sensor_depth in metres."
        )
    return completed_depth(log_pred, sensor_depth, align_median=True, output="log_depth")
