"""Median alignment of log depth to the sensor: pins the scale a pairwise loss leaves free.

It uses only the sensor depth that is the model's input, never ground truth, so it is legal at
inference and in evaluation.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .sorting import argsort_rows

__all__ = ["align_median_log_depth"]


def _row_median(values: Tensor, valid: Tensor, count: Tensor) -> Tensor:
    """Median of each row of ``values`` (B, P) over ``valid``; the mean of the two middle values
    for an even count (NumPy's convention). Rows without valid entries give 0."""
    keys = torch.where(valid, values.detach(), torch.inf)
    order = argsort_rows(keys)
    safe = torch.where(valid, values, 0.0)
    last = (count - 1).clamp(min=0)
    lower = torch.gather(safe, 1, torch.gather(order, 1, (last // 2).unsqueeze(1)))
    upper = torch.gather(safe, 1, torch.gather(order, 1, ((count // 2).clamp(max=last)).unsqueeze(1)))
    return (0.5 * (lower + upper)).squeeze(1)


def align_median_log_depth(log_pred: Tensor, sensor_depth: Tensor) -> Tensor:
    """Shift each image's log depth so its median over the sensor's valid pixels matches the
    median of ``log(sensor_depth)`` there.

    ``log_pred``: (B, 1, H, W) natural log of predicted depth (metres). ``sensor_depth``:
    (B, 1, H, W) raw sensor depth in metres; valid where > 0 and finite. Adding
    ``median(log sensor) - median(log_pred)`` multiplies the predicted depth by one factor per
    image, which is exactly the freedom a scale-invariant (pairwise) loss leaves. Images without
    any valid sensor pixel are returned unchanged. The shift is differentiable with respect to
    ``log_pred`` (through the median's selected pixels).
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
    batch = log_pred.shape[0]
    dtype = torch.promote_types(log_pred.dtype, torch.float32)  # medians in >= float32
    flat_pred = log_pred.to(dtype).reshape(batch, -1)
    sensor = sensor_depth.to(dtype).reshape(batch, -1)
    valid = (sensor > 0) & torch.isfinite(sensor)
    count = valid.sum(dim=1)
    log_sensor = torch.log(torch.where(valid, sensor, 1.0))
    shift = _row_median(log_sensor, valid, count) - _row_median(flat_pred, valid, count)
    shift = torch.where(count > 0, shift, 0.0)
    return log_pred + shift.to(log_pred.dtype).reshape(batch, 1, 1, 1)
