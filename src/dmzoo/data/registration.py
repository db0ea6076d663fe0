"""Bringing depth onto the colour camera's grid: resolution changes and reprojection.

Intrinsics are 3x3 pinhole matrices ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in pixels, with
pixel ``(u, v)`` centred on integer coordinates (column ``u``, row ``v``). Sizes are (H, W).

* :func:`resize_depth_nearest` puts depth onto a finer or coarser grid of the same camera (an
  iPhone's 256x192 LiDAR depth onto its colour grid). Each target pixel takes the depth of the
  source pixel whose area holds its centre, so depths never blend across edges.
* :func:`scale_intrinsics` gives the matrix of the same camera on a resized grid.
* :func:`register_depth` reprojects depth from a separate depth camera (raw Kinect, ToF) into
  the colour camera: each depth pixel's footprint is splatted, nearest surface first.
* :func:`register_color` is the other direction: the colour each depth pixel sees, on the depth grid.

Both take a pinhole model by default; a camera with lens distortion passes its depth camera's
:class:`PixelRays` (where each pixel looks) and its colour camera's ``project`` (where a point
lands in the colour image) instead, and the same splatting and sampling apply.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

Projector = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""Points (3, N) in a camera's frame (metres, z > 0) -> their pixel positions (u, v), each (N,),
NaN where the camera's lens model does not image the point."""


@dataclass(frozen=True)
class PixelRays:
    """Where a depth camera's pixels look, for a lens with distortion: each ray as (x, y) = (X/Z, Y/Z).

    ``centres`` (2, H, W): the ray through pixel (v, u)'s centre; ``corners`` (2, H + 1, W + 1):
    the ray through image position (u, v) = (j - 0.5, i - 0.5) at index (i, j), the corners the
    pixel footprints share. NaN where the lens model has no ray (outside its valid radius).
    """

    centres: np.ndarray
    corners: np.ndarray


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


MAX_LENS_SPLAT = 64.0
"""With lens models, the widest footprint (colour pixels, each way) a depth pixel may cover; a
wider one is a model pushed past its validity and is left out (real cameras': under 25)."""
SPLAT_CHUNK = 1 << 22
"""Colour pixels :func:`register_depth` fills in one vectorised run (bounds its temporaries to ~200 MB)."""
_AHEAD = np.array([[0.0], [0.0], [1.0]])
"""A point in front of any camera, projected in place of points behind it (whose result is unused)."""


def register_depth(depth: np.ndarray, K_depth: np.ndarray, K_color: np.ndarray,
                   T_color_from_depth: np.ndarray, color_size: tuple[int, int], *,
                   rays: PixelRays | None = None, project: Projector | None = None) -> np.ndarray:
    """Reproject a depth camera's map (metres, 0 = missing) into the colour camera.

    Each valid depth pixel is a small square of the surface: its four corners (at the pixel's
    depth) are back-projected with ``K_depth``, moved into the colour camera's frame with the 4x4
    rigid transform ``T_color_from_depth`` (metres) and projected with ``K_color``. The pixel's
    depth fills every colour pixel whose centre lies in the box of those corners, as
    librealsense's ``align`` splats. Neighbouring pixels of one surface share their corners, so
    the surface is covered without cracks at any sub-pixel shift and on a finer colour grid.
    Where several depth pixels cover one colour pixel the nearest wins (z-buffer), so every
    output value is one depth pixel's own: a foreground edge is never blended with the
    background behind it. Colour pixels that no depth pixel covers (occluded from the depth
    camera, or outside its view) are 0. Returns (H, W) = ``color_size`` float32, the depth
    along the colour camera's optical axis of the depth pixel's centre.

    ``rays`` (the depth camera's :class:`PixelRays`) replaces the back-projection with
    ``K_depth`` and ``project`` (a :data:`Projector` of the colour camera) the projection with
    ``K_color``, for lenses with distortion; a pixel whose centre or a corner has no ray, or
    lands where ``project`` gives NaN, or whose footprint is wider than :data:`MAX_LENS_SPLAT`,
    is left out.
    """
    depth = np.asarray(depth, dtype=np.float32)
    transform = np.asarray(T_color_from_depth, dtype=np.float64)
    if transform.shape != (4, 4):
        raise ValueError(f"T_color_from_depth must be a 4x4 rigid transform, got shape {transform.shape}")
    K_depth, K_color = np.asarray(K_depth, np.float64), np.asarray(K_color, np.float64)
    height, width = color_size
    rows, cols = np.nonzero(depth > 0)
    z = depth[rows, cols].astype(np.float64)

    def to_color(du: np.ndarray, dv: np.ndarray) -> np.ndarray:
        """Depth-image positions at depth ``z`` -> points (3, N) in the colour camera's frame."""
        points = np.stack([(du - K_depth[0, 2]) * z / K_depth[0, 0], (dv - K_depth[1, 2]) * z / K_depth[1, 1], z])
        return transform[:3, :3] @ points + transform[:3, 3:4]

    def ray_to_color(ray_x: np.ndarray, ray_y: np.ndarray) -> np.ndarray:
        """Rays (x, y) of the depth camera at depth ``z`` -> points (3, N) in the colour camera's frame."""
        return transform[:3, :3] @ np.stack([ray_x * z, ray_y * z, z]) + transform[:3, 3:4]

    if rays is None:
        centre_z = to_color(cols, rows)[2]
        corners = [to_color(cols + du, rows + dv) for du in (-0.5, 0.5) for dv in (-0.5, 0.5)]
    else:
        centre_z = ray_to_color(rays.centres[0, rows, cols], rays.centres[1, rows, cols])[2]
        corners = [ray_to_color(rays.corners[0, rows + i, cols + j], rays.corners[1, rows + i, cols + j])
                   for j in (0, 1) for i in (0, 1)]
    in_front = (centre_z > 0) & np.all([corner[2] > 0 for corner in corners], axis=0)
    if project is None:
        x = np.stack([K_color[0, 0] * c[0] / np.where(in_front, c[2], 1.0) + K_color[0, 2] for c in corners])
        y = np.stack([K_color[1, 1] * c[1] / np.where(in_front, c[2], 1.0) + K_color[1, 2] for c in corners])
    else:
        x, y = (np.stack(axis) for axis in zip(*(project(np.where(in_front, c, _AHEAD)) for c in corners)))
    in_front &= np.isfinite(x).all(0) & np.isfinite(y).all(0)  # no ray, or outside the lens model
    if rays is not None or project is not None:
        in_front &= (np.ptp(x, axis=0) <= MAX_LENS_SPLAT) & (np.ptp(y, axis=0) <= MAX_LENS_SPLAT)
    x, y = np.where(in_front, x, 0.0), np.where(in_front, y, 0.0)
    # Colour pixel u is covered when lo <= u < hi (half-open: a shared corner belongs to one side).
    col0 = np.clip(np.ceil(x.min(0)), 0, width).astype(np.intp)
    col1 = np.clip(np.ceil(x.max(0)), 0, width).astype(np.intp)
    row0 = np.clip(np.ceil(y.min(0)), 0, height).astype(np.intp)
    row1 = np.clip(np.ceil(y.max(0)), 0, height).astype(np.intp)
    n_cols, n_rows = (col1 - col0) * in_front, (row1 - row0) * in_front
    counts = n_cols * n_rows
    ends = np.cumsum(counts)
    nearest = np.full(height * width, np.inf)
    start = 0
    while start < counts.size:  # a run of splats at a time, so memory stays bounded on a fine colour grid
        done = int(ends[start - 1]) if start else 0
        stop = max(int(np.searchsorted(ends, done + SPLAT_CHUNK, side="right")), start + 1)
        run = counts[start:stop]
        owner = np.repeat(np.arange(start, stop), run)
        offset = np.arange(owner.size) - np.repeat(np.cumsum(run) - run, run)
        target = (row0[owner] + offset // n_cols[owner]) * width + col0[owner] + offset % n_cols[owner]
        np.minimum.at(nearest, target, centre_z[owner])
        start = stop
    nearest[np.isinf(nearest)] = 0.0
    return nearest.reshape(height, width).astype(np.float32)


def register_color(rgb: np.ndarray, depth: np.ndarray, K_depth: np.ndarray, K_color: np.ndarray,
                   T_color_from_depth: np.ndarray, *, rays: PixelRays | None = None,
                   project: Projector | None = None) -> np.ndarray:
    """The colour image resampled onto the depth camera's grid (the inverse of :func:`register_depth`).

    Each depth pixel is back-projected at its depth (metres), moved into the colour camera with
    ``T_color_from_depth`` and projected with ``K_color``; the colour there is sampled bilinearly.
    A pixel without a reading still needs a colour for completion: it is placed at the median
    depth of the frame's readings (at infinity when there are none, where only the rotation
    matters), so its colour is off by the parallax of that guess. Depth pixels that land outside
    the colour image are black. Returns (H, W, 3) uint8 on the depth grid. ``rays`` and
    ``project`` replace the pinhole models as in :func:`register_depth` (only ``rays.centres``
    is used); a pixel without a ray, or landing where ``project`` gives NaN, is black.
    """
    depth = np.asarray(depth, dtype=np.float64)
    transform = np.asarray(T_color_from_depth, dtype=np.float64)
    K_depth, K_color = np.asarray(K_depth, np.float64), np.asarray(K_color, np.float64)
    valid = depth > 0
    if rays is None:
        rows, cols = np.mgrid[0:depth.shape[0], 0:depth.shape[1]].astype(np.float64)
        view = np.stack([(cols - K_depth[0, 2]) / K_depth[0, 0], (rows - K_depth[1, 2]) / K_depth[1, 1],
                         np.ones_like(cols)])
    else:
        view = np.concatenate([rays.centres, np.ones((1, *depth.shape))])
    if valid.any():
        z = np.where(valid, depth, np.median(depth[valid]))
        points = np.einsum("ij,jhw->ihw", transform[:3, :3], view * z) + transform[:3, 3, None, None]
    else:
        points = np.einsum("ij,jhw->ihw", transform[:3, :3], view)
    in_front = points[2] > 0
    if project is None:
        z = np.where(in_front, points[2], 1.0)
        map_x = np.where(in_front, K_color[0, 0] * points[0] / z + K_color[0, 2], -1e6).astype(np.float32)
        map_y = np.where(in_front, K_color[1, 1] * points[1] / z + K_color[1, 2], -1e6).astype(np.float32)
    else:
        flat = np.where(in_front, points, _AHEAD[:, :, None]).reshape(3, -1)
        u, v = (axis.reshape(depth.shape) for axis in project(flat))
        seen = in_front & np.isfinite(u) & np.isfinite(v)
        map_x = np.where(seen, u, -1e6).astype(np.float32)
        map_y = np.where(seen, v, -1e6).astype(np.float32)
    return cv2.remap(np.ascontiguousarray(rgb), map_x, map_y, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
