"""The checks of one camera frame on its way into a model, and of the depth that comes out of it.

:func:`prepared_depth` turns the sensor depth of a frame (metres, or integer sensor units with a
scale) into float32 metres once the frame passed its checks: an ``rgb`` (H, W, 3) uint8 array, a
depth (H, W) on its grid, finite, not negative, and (``depth_range``) of plausible units.
:func:`checked_prediction` refuses a completion with non-finite values (corrupt weights).
:meth:`dmzoo.runtimes.CompletionSession.complete`, and so :func:`dmzoo.complete`, runs both once
per frame.
"""
from __future__ import annotations

import numpy as np

from dmzoo.data.io import check_depth_plausible

__all__ = ["checked_prediction", "prepared_depth"]


def _depth_in_metres(depth: np.ndarray, depth_scale: float | None, invalid_value: int | None) -> np.ndarray:
    """Float depth as metres (or divided by ``depth_scale``); integer depth needs ``depth_scale``."""
    if not isinstance(depth, np.ndarray) or not np.issubdtype(depth.dtype, np.number):
        raise ValueError(f"depth must be an H x W numpy array of metres (0 = missing), got "
                         f"{getattr(depth, 'dtype', type(depth).__name__)}")
    if depth_scale is not None and not depth_scale > 0:
        raise ValueError(f"depth_scale must be positive (stored units per metre), got {depth_scale}")
    if np.issubdtype(depth.dtype, np.integer):
        if depth_scale is None:
            raise ValueError(f"depth is {depth.dtype}, i.e. in sensor units, not metres: pass depth_scale, "
                             "the units per metre (e.g. depth_scale=1000 for uint16 millimetres)")
        metres = depth.astype(np.float32) / np.float32(depth_scale)
        if invalid_value is not None:
            metres[depth == invalid_value] = 0.0
        return metres
    return depth if depth_scale is None else (depth / depth_scale).astype(np.float32)


def _check_frame(rgb: np.ndarray, depth: np.ndarray) -> None:
    """Raise ``ValueError`` with the fix for an ``rgb`` or a metric ``depth`` array that is no camera frame."""
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be an H x W x 3 uint8 numpy array, got "
                         f"{getattr(rgb, 'shape', None)} {getattr(rgb, 'dtype', type(rgb).__name__)}; "
                         "convert with np.asarray(image.convert('RGB'))")
    if not isinstance(depth, np.ndarray) or depth.ndim != 2:
        raise ValueError(f"depth must be an H x W numpy array of metres (0 = missing), got shape "
                         f"{getattr(depth, 'shape', None)}; squeeze a channel axis with depth[..., 0]")
    if depth.shape != rgb.shape[:2]:
        raise ValueError(f"depth is {depth.shape} (H, W) but rgb is {rgb.shape[:2]}; register and resize "
                         "them to one grid (depth with nearest-neighbour interpolation)")
    finite = np.isfinite(depth)
    if not finite.all():
        raise ValueError(f"depth has {int((~finite).sum())} NaN/inf values; mark missing readings with 0, "
                         "e.g. np.nan_to_num(depth, nan=0.0, posinf=0.0)")
    if (depth < 0).any():
        raise ValueError("depth has negative values; depth must be metres >= 0 (0 = missing)")


def prepared_depth(rgb: np.ndarray, depth: np.ndarray, depth_scale: float | None, invalid_value: int | None,
                   depth_range: tuple[float, float] | None) -> np.ndarray:
    """The frame's depth in metres, float32, once the frame and its depth units are checked."""
    depth = _depth_in_metres(depth, depth_scale, invalid_value)
    _check_frame(rgb, depth)
    check_depth_plausible(depth, "depth", depth_range)
    return np.ascontiguousarray(depth, dtype=np.float32)


def checked_prediction(completed: np.ndarray) -> np.ndarray:
    """``completed`` (metres), after checking that every value is finite."""
    bad = int((~np.isfinite(completed)).sum())
    if bad:
        raise ValueError(f"the model predicted {bad} non-finite depth values (NaN or inf) of {completed.size}; its "
                         "weights are probably corrupt: check the checkpoint, or retrain")
    return completed
