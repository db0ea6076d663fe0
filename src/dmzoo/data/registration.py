"""Bringing depth onto the colour camera's grid: resolution changes and reprojection.

Intrinsics are 3x3 pinhole matrices ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels, with
pixel ``(u, v)`` centred on integer coordinates (column ``u``, row ``v``). Sizes are (H, W).

* :func:`resize_depth_nearest` puts depth onto a finer or coarser grid of the same camera (an
  iPhone's 256x192 LiDAR depth onto its colour grid). Each target pixel takes the depth of the
  source pixel whose area holds its centre, so depths never blend across edges.
* :func:`scale_intrinsics` gives the matrix of the same camera on a resized grid.
* :func:`register_depth` reprojects depth from a separate depth camera (raw Kinect, ToF) into
  the colour camera with a z-buffer.
"""
from __future__ import annotations

import numpy as np


def scale_intrinsics(K: np.ndarray, from_size: tuple[int, int], to_size: tuple[int, int]) -> np.ndarray:
    """The intrinsics of the camera ``K`` (on a ``from_size`` grid) after resizing to ``to_size``.

    Pixel areas are scaled, not pixel indices: ``fx' = fx * sx`` and ``cx' = (cx + 0.5) * sx - 0.5``
    with ``sx = W' / W`` (the same for y), which matches area and centre-nearest resizing.
    """
    K = np.asarray(K, dtype=np.float64)
    sy, sx = to_size[0] / from_size[0], to_size[1] / from_size[1]
    scaled = K.copy()
    scaled[0, 0], scaled[1, 1] = K[0, 0] * sx, K[1, 1] * sy
    scaled[0, 2], scaled[1, 2] = (K[0, 2] + 0.5) * sx - 0.5, (K[1, 2] + 0.5) * sy - 0.5
    return scaled


def resize_depth_nearest(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize a depth map (metres, 0 = missing) to ``size`` by centre-nearest sampling.

    Target pixel ``(v, u)`` reads source pixel ``(floor((v + 0.5) * H / H'), floor((u + 0.5) * W / W'))``.
    Every output value is an input value: no depth is invented between a foreground and a
    background surface, and a missing reading stays missing.
    """
    height, width = depth.shape
    rows = np.minimum(((np.arange(size[0]) + 0.5) * height / size[0]).astype(np.intp), height - 1)
    cols = np.minimum(((np.arange(size[1]) + 0.5) * width / size[1]).astype(np.intp), width - 1)
    return depth[rows[:, None], cols[None, :]]


def register_depth(depth: np.ndarray, K_depth: np.ndarray, K_color: np.ndarray,
                   T_color_from_depth: np.ndarray, color_size: tuple[int, int]) -> np.ndarray:
    """Reproject a depth camera's map (metres, 0 = missing) into the colour camera.

    Each valid depth pixel is back-projected with ``K_depth``, moved into the colour camera's
    frame with the 4x4 rigid transform ``T_color_from_depth`` (metres) and projected with
    ``K_color``; it lands on the colour pixel nearest its projection (sub-pixel positions are
    rounded). Where several points land on one pixel the nearest wins (z-buffer), so a
    foreground edge is never blended with the background behind it. Colour pixels that no depth
    pixel reaches (occluded from the depth camera, outside its view, or between sparse samples
    when the colour grid is finer) are 0. Returns (H, W) = ``color_size`` float32, the depth
    along the colour camera's optical axis.

    For a colour grid finer than the depth grid, register onto a grid of the depth camera's
    density (``scale_intrinsics(K_color, color_size, smaller)``) and then
    :func:`resize_depth_nearest`.
    """
    depth = np.asarray(depth, dtype=np.float32)
    transform = np.asarray(T_color_from_depth, dtype=np.float64)
    if transform.shape != (4, 4):
        raise ValueError(f"T_color_from_depth must be a 4x4 rigid transform, got shape {transform.shape}")
    K_depth, K_color = np.asarray(K_depth, np.float64), np.asarray(K_color, np.float64)
    rows, cols = np.nonzero(depth > 0)
    z = depth[rows, cols].astype(np.float64)
    points = np.stack([(cols - K_depth[0, 2]) * z / K_depth[0, 0],
                       (rows - K_depth[1, 2]) * z / K_depth[1, 1], z])
    points = transform[:3, :3] @ points + transform[:3, 3:4]
    in_front = points[2] > 0
    points = points[:, in_front]
    target_cols = np.rint(K_color[0, 0] * points[0] / points[2] + K_color[0, 2]).astype(np.intp)
    target_rows = np.rint(K_color[1, 1] * points[1] / points[2] + K_color[1, 2]).astype(np.intp)
    height, width = color_size
    inside = (target_cols >= 0) & (target_cols < width) & (target_rows >= 0) & (target_rows < height)
    nearest = np.full(height * width, np.inf)
    np.minimum.at(nearest, target_rows[inside] * width + target_cols[inside], points[2, inside])
    nearest[np.isinf(nearest)] = 0.0
    return nearest.reshape(height, width).astype(np.float32)
