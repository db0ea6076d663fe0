"""librealsense's alignment of depth to colour (``rs.align(rs.stream.color)``), vectorised in numpy.

:func:`align_depth_to_color` gives what pyrealsense2's x86-64 build gives, value for value: it was
worked out from librealsense's ``src/proc/align.cpp``, ``sse/sse-align.cpp`` and
``rs2_project_point_to_pixel`` and checked against pyrealsense2 2.59 on the real D435 recording
(every pixel equal) and on crafted recordings for each distortion model and grid ratio. For each
depth pixel with a reading (in float32, as the SDK computes):

* its top-left and bottom-right corners ``(x - 0.5, y - 0.5)`` and ``(x + 0.5, y + 0.5)`` are
  back-projected at its depth, ``((u - ppx) / fx, (v - ppy) / fy) * z``, where a depth camera of
  model "Inverse Brown Conrady" applies that model's forward formula to the ray (other depth
  models are taken as pinhole, as the SDK does; D400 depth has no distortion);
* moved into the colour camera (``R p + t``) and projected; the colour camera's distortion is
  applied only for "Modified Brown Conrady" (the SDK's x86 alignment ignores "Inverse Brown
  Conrady" and "Brown Conrady" coefficients here, although ``rs2_project_point_to_pixel`` would
  apply them);
* each corner's pixel is ``int(p + 0.5)`` (truncation toward zero); the depth fills the colour
  pixels of the rectangle between the two, both ends included, those inside the image (a
  rectangle partly outside is clipped, not skipped);
* when the depth camera has at least the colour camera's pixels per degree in both axes (and the
  sizes are not 640x480 -> 640x360 or 640x240 -> 320x180), only the top-left corner is used: each
  depth pixel fills one colour pixel;
* where several depth pixels fill one colour pixel the smallest raw depth wins (the depth
  camera's own reading, not the depth along the colour camera's axis, is what is written).

Left out, unlike the SDK: depth pixels with a corner behind the colour camera (``z <= 0``) or whose
clipped rectangle spans more than :data:`MAX_FOOTPRINT` pixels, which only crafted calibrations
give. librealsense builds without SSSE3 (plain ``align.cpp``) skip a depth pixel whose rectangle
leaves the image, and ARM builds use fused multiply-adds; their output differs from the x86 one
by a pixel at rectangle edges.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MODELS = ("None", "Modified Brown Conrady", "Inverse Brown Conrady", "Brown Conrady")
"""The distortion models of RealSense depth and colour streams, as the SDK names them."""
MAX_FOOTPRINT = 64
"""The most colour pixels (per side) one depth pixel may fill; larger footprints are left out."""
_F32 = np.float32
_BLOCK = 1 << 22
"""Colour pixels filled per step (bounds the index arrays' memory)."""


@dataclass(frozen=True)
class Camera:
    """A stream's intrinsics as librealsense keeps them (``rs2_intrinsics``, float32 values)."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str = "None"
    coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def K(self) -> np.ndarray:
        """The 3x3 pinhole matrix (float64)."""
        return np.array([[self.fx, 0.0, self.ppx], [0.0, self.fy, self.ppy], [0.0, 0.0, 1.0]])


def rotation_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The 3x3 rotation of a unit quaternion, as librealsense's ``quat2rot`` (float32)."""
    return np.array([[1 - 2 * y * y - 2 * z * z, 2 * x * y - 2 * z * w, 2 * x * z + 2 * y * w],
                     [2 * x * y + 2 * z * w, 1 - 2 * x * x - 2 * z * z, 2 * y * z - 2 * x * w],
                     [2 * x * z - 2 * y * w, 2 * y * z + 2 * x * w, 1 - 2 * x * x - 2 * y * y]]).astype(_F32)


def depth_to_color_transform(depth_tf: tuple[np.ndarray, np.ndarray], color_tf: tuple[np.ndarray, np.ndarray]
                             ) -> np.ndarray:
    """The 4x4 transform (float32, metres) from the depth camera to the colour camera.

    Each stream's ``tf/<ref>`` message holds the transform (rotation 3x3, translation 3) from the
    group's reference to that stream, and librealsense's playback composes ``depth * inverse(colour)``
    for colour -> depth (``playback_device::calc_extrinsic``); ``get_extrinsics_to`` depth -> colour,
    which ``rs.align`` uses, is that inverted. This composes the same way in float32, so the
    translation has the SDK's rounding too (an ulp off the recorded one).
    """
    (R_d, t_d), (R_c, t_c) = depth_tf, color_tf
    R_d, t_d, R_c, t_c = (np.asarray(a, _F32) for a in (R_d, t_d, R_c, t_c))
    color_to_depth_rotation = _times(R_d, R_c.T)
    color_to_depth_translation = _times(R_d, -_times(R_c.T, t_c[:, None]))[:, 0] + t_d
    transform = np.eye(4, dtype=_F32)
    transform[:3, :3] = color_to_depth_rotation.T
    transform[:3, 3] = -_times(color_to_depth_rotation.T, color_to_depth_translation[:, None])[:, 0]
    return transform


def _times(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` in float32 summed in order, as librealsense's float3x3 products (no fused multiply-add)."""
    return (a[:, 0:1] * b[0:1, :] + a[:, 1:2] * b[1:2, :]) + a[:, 2:3] * b[2:3, :]


def _rays(camera: Camera, offset: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) ray slopes x/z, y/z of the pixel corners ``(u + offset, v + offset)`` (see the module doc)."""
    cols = np.arange(camera.width, dtype=_F32)[None, :] + _F32(offset)
    rows = np.arange(camera.height, dtype=_F32)[:, None] + _F32(offset)
    x = np.broadcast_to((cols - _F32(camera.ppx)) / _F32(camera.fx), (camera.height, camera.width))
    y = np.broadcast_to((rows - _F32(camera.ppy)) / _F32(camera.fy), (camera.height, camera.width))
    if camera.model == "Inverse Brown Conrady":
        k = np.asarray(camera.coeffs, _F32)
        r2 = x * x + y * y
        f = _F32(1) + k[0] * r2 + k[1] * r2 * r2 + k[4] * r2 * r2 * r2
        x, y = (x * f + _F32(2) * k[2] * x * y + k[3] * (r2 + _F32(2) * x * x),
                y * f + _F32(2) * k[3] * x * y + k[2] * (r2 + _F32(2) * y * y))
    return x, y


def _to_color(depth: np.ndarray, x: np.ndarray, y: np.ndarray, transform: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points at ``depth`` along rays (x, y) moved into the colour camera, summed in the SDK's order."""
    R, t = transform[:3, :3].astype(_F32), transform[:3, 3].astype(_F32)
    px, py = depth * x, depth * y
    X, Y, Z = (R[i, 0] * px + (R[i, 1] * py + (R[i, 2] * depth + t[i])) for i in range(3))
    return X, Y, Z


def project(X: np.ndarray, Y: np.ndarray, Z: np.ndarray, camera: Camera, distort: bool = True
            ) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates of points in ``camera``'s frame, as ``rs2_project_point_to_pixel`` (float32).

    ``distort``: apply the camera's model ("Modified/Inverse Brown Conrady": tangential terms on the
    radially distorted point; "Brown Conrady": on the undistorted one); False: pinhole.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = X / Z, Y / Z
    if distort and camera.model != "None":
        k = np.asarray(camera.coeffs, _F32)
        r2 = x * x + y * y
        f = _F32(1) + k[0] * r2 + k[1] * r2 * r2 + k[4] * r2 * r2 * r2
        tx, ty = (x * f, y * f) if camera.model != "Brown Conrady" else (x, y)
        x, y = (x * f + _F32(2) * k[2] * tx * ty + k[3] * (r2 + _F32(2) * tx * tx),
                y * f + _F32(2) * k[3] * tx * ty + k[2] * (r2 + _F32(2) * ty * ty))
    return x * _F32(camera.fx) + _F32(camera.ppx), y * _F32(camera.fy) + _F32(camera.ppy)


def _degrees(camera: Camera) -> tuple[float, float]:
    """The field of view in degrees (``rs2_fov``)."""
    horizontal = np.arctan2(camera.ppx + 0.5, camera.fx) + np.arctan2(camera.width - (camera.ppx + 0.5), camera.fx)
    vertical = np.arctan2(camera.ppy + 0.5, camera.fy) + np.arctan2(camera.height - (camera.ppy + 0.5), camera.fy)
    return float(np.degrees(horizontal)), float(np.degrees(vertical))


def uses_both_corners(depth_camera: Camera, color_camera: Camera) -> bool:
    """Whether a depth pixel fills the rectangle of its two corners (True) or only its top-left corner's pixel."""
    (depth_h, depth_v), (color_h, color_v) = _degrees(depth_camera), _degrees(color_camera)
    sizes = (depth_camera.width, depth_camera.height, color_camera.width, color_camera.height)
    return (depth_camera.width / depth_h < color_camera.width / color_h
            or depth_camera.height / depth_v < color_camera.height / color_v
            or sizes in ((640, 240, 320, 180), (640, 480, 640, 360)))


def align_depth_to_color(depth: np.ndarray, depth_camera: Camera, color_camera: Camera,
                         transform: np.ndarray) -> np.ndarray:
    """Depth (float32 metres, 0 = missing, on the depth grid) aligned to the colour grid as
    ``rs.align(rs.stream.color)`` does (see the module doc); ``transform`` is the 4x4 depth-to-colour
    transform. Returns (H, W) float32 metres of the colour grid, 0 where no depth pixel lands."""
    depth = np.asarray(depth, _F32)
    if depth.shape != (depth_camera.height, depth_camera.width):
        raise ValueError(f"depth is {depth.shape[0]}x{depth.shape[1]} but its camera is "
                         f"{depth_camera.height}x{depth_camera.width}")
    corners = []
    for offset in (-0.5, 0.5) if uses_both_corners(depth_camera, color_camera) else (-0.5,):
        X, Y, Z = _to_color(depth, *_rays(depth_camera, offset), transform)
        u, v = project(X, Y, Z, color_camera, distort=color_camera.model == "Modified Brown Conrady")
        corners.append((u, v, Z))
    (u0, v0, z0), (u1, v1, z1) = corners[0], corners[-1]
    with np.errstate(invalid="ignore"):
        valid = (depth > 0) & (z0 > 0) & (z1 > 0) & np.isfinite(u0 + v0 + u1 + v1)
    values = depth[valid]
    limit = float(1 << 30)  # far outside any image, and exactly representable for the int conversion
    x0, y0, x1, y1 = (np.trunc(np.clip(a[valid] + _F32(0.5), -limit, limit)).astype(np.int64) for a in (u0, v0, u1, v1))
    width, height = color_camera.width, color_camera.height
    x0, y0 = np.maximum(x0, 0), np.maximum(y0, 0)
    x1, y1 = np.minimum(x1, width - 1), np.minimum(y1, height - 1)
    across, down = x1 - x0 + 1, y1 - y0 + 1
    keep = (across > 0) & (down > 0) & (across <= MAX_FOOTPRINT) & (down <= MAX_FOOTPRINT)
    x0, y0, across, down, values = x0[keep], y0[keep], across[keep], down[keep], values[keep]
    nearest = np.full(height * width, np.inf, _F32)
    counts = across * down
    ends = np.cumsum(counts)
    cuts = np.searchsorted(ends, np.arange(1, int(ends[-1]) // _BLOCK + 1) * _BLOCK, side="right") if ends.size else []
    for first, last in zip([0, *cuts], [*cuts, counts.size]):  # blocks of at most _BLOCK colour pixels
        count = counts[first:last]
        owner = np.repeat(np.arange(first, last), count)
        offset = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
        target = (y0[owner] + offset // across[owner]) * width + x0[owner] + offset % across[owner]
        np.minimum.at(nearest, target, values[owner])
    nearest[np.isinf(nearest)] = 0
    return nearest.reshape(height, width)


def color_to_depth(rgb: np.ndarray, depth: np.ndarray, depth_camera: Camera, color_camera: Camera,
                   transform: np.ndarray) -> np.ndarray:
    """The colour image resampled onto the depth grid: bilinear at the point each depth pixel's
    centre sees, through the colour camera's distortion model. A pixel without a reading is
    placed at the median depth of the frame's readings (at 1 m when there are none), so it still
    gets a colour, off by the parallax of that guess; pixels landing outside the colour image
    are black. Returns (H, W, 3) uint8 on the depth grid."""
    depth = np.asarray(depth, _F32)
    readings = depth[depth > 0]
    guess = _F32(np.median(readings)) if readings.size else _F32(1)
    X, Y, Z = _to_color(np.where(depth > 0, depth, guess), *_rays(depth_camera, 0.0), transform)
    u, v = project(X, Y, Z, color_camera)
    in_front = (Z > 0) & np.isfinite(u) & np.isfinite(v)
    map_x = np.where(in_front, u, -1e6).astype(np.float32)
    map_y = np.where(in_front, v, -1e6).astype(np.float32)
    return cv2.remap(np.ascontiguousarray(rgb), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=0)
