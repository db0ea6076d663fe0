"""``azure_kinect``: Azure Kinect recordings (``k4arecorder``'s ``.mkv``, and Orbbec Femto's through its K4A wrapper).

The root is the ``.mkv`` file, or a folder holding exactly one. Frames are named by the depth
frame's number in the recording (``000000``, ...) and timed by the device clock (the block's
time plus the ``K4A_START_OFFSET_NS`` tag), as the SDK's ``device_timestamp_usec``.

What a recording holds (Matroska, read with PyAV, the ``video`` extra)::

    track "DEPTH"  codec V_MS/VFW/FOURCC "b16g": uint16 millimetres, big-endian (0 = no reading),
                   one size per depth mode (tag K4A_DEPTH_MODE): NFOV 2x2 binned 320x288, NFOV
                   unbinned 640x576, WFOV 2x2 binned 512x512, WFOV unbinned / passive IR 1024x1024
    track "COLOR"  "MJPG", "NV12", "YUY2" or "BGRA" at 1280x720 ... 4096x3072 (the size names the
                   colour resolution, as the SDK reads it)
    attachment     calibration.json: per camera the 14 lens parameters normalised by the sensor's
                   size, MetricRadius, and Rt (the camera's pose, metres)
    tags           K4A_START_OFFSET_NS, K4A_DEPTH_DELAY_NS (the colour-depth offset pairing allows for)

Indexing demuxes the packets once (headers and byte positions, no decoding); a frame's bytes
are read at their position when it is read, depth exactly as stored. Each depth frame is paired
with the colour frame within half a frame period of it (after the depth delay), as the SDK
forms captures; a depth frame without one is a problem, not a frame.

Intrinsics are the SDK's mode-specific ones: the normalised parameters scaled to the mode's
calibration grid, its crop removed, on 0-centred pixels (:data:`DEPTH_MODES`,
:data:`COLOR_RESOLUTIONS`). Depth and colour are separate cameras with lens distortion, so
:meth:`AzureKinectSource.register` reprojects through both lens models (the SDK's rational
Brown-Conrady, :class:`K4ALens`); the intrinsics given with a frame are the pinhole part of the
grid's camera, whose image is still distorted. No confidence map.

A calibration is also checked against bounds no real device comes near (baseline, tilt, focal
lengths, distortion: :data:`MAX_BASELINE_M` and the constants after it), so that a crafted
file cannot make the registration's work unbounded.
"""
from __future__ import annotations

import json
import math
import os
from bisect import bisect_left
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from dmzoo.data.io import DataError, open_image
from dmzoo.data.layouts.base import CaptureSource, NativeFrame, pinhole
from dmzoo.data.registration import PixelRays, register_color, register_depth
from dmzoo.data.sources import Problem

MAX_CALIBRATION_BYTES = 1 << 20
"""The most bytes a calibration.json attachment may have (the SDK's are about 4 KB)."""
MAX_BASELINE_M = 0.25
"""The farthest the colour camera may sit from the depth camera (an Azure Kinect's: 3.2 cm)."""
MAX_TILT_DEGREES = 30.0
"""The largest angle between the two cameras' orientations (an Azure Kinect's: 5 degrees)."""
FOCAL_RANGE = (0.2, 2.0)
"""Focal lengths a calibration may give, in sensor widths and heights (an Azure Kinect's: 0.48-0.64)."""
MAX_METRIC_RADIUS = 4.0
"""The widest valid radius a lens model may claim on the z = 1 plane (76 degrees off axis)."""
MAX_TANGENTIAL = 0.05
"""The largest tangential coefficient (an Azure Kinect's are below 0.001)."""
LENS_SLOPES = (0.05, 20.0)
"""How fast the distorted radius may grow with the radius where a lens model counts as valid
(an Azure Kinect's: 0.2-1.1 within its metric radius)."""
DEFAULT_METRIC_RADIUS = 1.7
"""The valid radius of a lens model on the z = 1 plane when the calibration gives none (the SDK's)."""
UNPROJECT_PASSES = 20
"""Newton steps at most when inverting the lens model."""
UNPROJECT_TOLERANCE_PX2 = 1e-6
"""Squared pixel error above which an inverted position counts as having no ray (the SDK's)."""
CONVERGED_PX2 = 1e-16
"""Squared pixel error below which a position takes no further Newton step (1e-8 pixels)."""
DEPTH_LOCATION, COLOR_LOCATION = "CALIBRATION_CameraLocationD0", "CALIBRATION_CameraLocationPV0"
LENS_MODELS = {"CALIBRATION_LensDistortionModelBrownConrady": 2.0, "CALIBRATION_LensDistortionModelRational6KT": 1.0}
"""The lens models the SDK projects with -> the factor of their mixed tangential terms."""


@dataclass(frozen=True)
class SensorMode:
    """How a mode's image sits on the sensor: the normalised calibration is scaled to ``grid``
    (W, H) pixels, then ``crop`` (x, y) pixels are cut off the top left, leaving ``size`` (W, H)."""

    grid: tuple[int, int]
    crop: tuple[int, int]
    size: tuple[int, int]

    def on_grid(self, cx: float, cy: float, fx: float, fy: float) -> tuple[float, float, float, float]:
        """Normalised intrinsics -> this mode's pixels, (0, 0) the top left corner of the image."""
        (grid_w, grid_h), (crop_x, crop_y) = self.grid, self.crop
        return cx * grid_w - crop_x, cy * grid_h - crop_y, fx * grid_w, fy * grid_h


DEPTH_MODES = {
    "NFOV_2X2BINNED": SensorMode((512, 512), (96, 90), (320, 288)),
    "NFOV_UNBINNED": SensorMode((1024, 1024), (192, 180), (640, 576)),
    "WFOV_2X2BINNED": SensorMode((512, 512), (0, 0), (512, 512)),
    "WFOV_UNBINNED": SensorMode((1024, 1024), (0, 0), (1024, 1024)),
    "PASSIVE_IR": SensorMode((1024, 1024), (0, 0), (1024, 1024)),
}
"""The depth modes by their K4A_DEPTH_MODE tag (the SDK's mode-specific calibration)."""
LEGACY_DEPTH_MODES = {"NFOV_2x2BINNED": "NFOV_2X2BINNED", "WFOV_2x2BINNED": "WFOV_2X2BINNED"}
"""Tag values of early recordings -> the mode."""
COLOR_RESOLUTIONS = {
    "720P": SensorMode((1280, 960), (0, 120), (1280, 720)),
    "1080P": SensorMode((1920, 1440), (0, 180), (1920, 1080)),
    "1440P": SensorMode((2560, 1920), (0, 240), (2560, 1440)),
    "1536P": SensorMode((2048, 1536), (0, 0), (2048, 1536)),
    "2160P": SensorMode((3840, 2880), (0, 360), (3840, 2160)),
    "3072P": SensorMode((4096, 3072), (0, 0), (4096, 3072)),
}
"""The colour resolutions on the 4:3 sensor; the 16:9 ones are a 4:3 grid with rows cropped."""
LEGACY_16_9 = SensorMode((4096, 2304), (0, -384), (4096, 3072))
"""An early calibration of the 16:9 sensor area, widened to the 4:3 sensor (normalised)."""
COLOR_FORMATS = {"MJPG": None, "NV12": (3, 2), "YUY2": (2, 1), "BGRA": (4, 1)}
"""Colour FOURCCs -> bytes per pixel as (numerator, denominator), None for JPEG (any size)."""


# ------------------------------------------------------------------------------------ lens model
@dataclass(frozen=True)
class K4ALens:
    """One camera of an Azure Kinect calibration on one mode's pixel grid.

    Pinhole part ``fx, fy, cx, cy`` in pixels, pixel (0, 0)'s centre at (0, 0). A point (X, Y, Z)
    in the camera's frame has ``(x, y) = (X/Z, Y/Z)``; around the centre of distortion
    ``(codx, cody)`` (0 for Brown-Conrady) with ``r2`` the squared radius, it is scaled by the
    rational factor ``(1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)`` and moved
    by the tangential terms ``p1, p2`` (OpenCV's names and roles, its rational model's order:
    the SDK's JSON lists them p2 first); ``tangential`` is the factor of the mixed ``x y`` terms
    (2, OpenCV's, for Brown-Conrady; 1 in the deprecated Rational 6KT). Beyond
    ``metric_radius`` on the z = 1 plane the model is not valid: the calibration's MetricRadius
    (1.7 when it gives none), or less where the model stops behaving as a lens. ``size`` is (H, W).
    """

    size: tuple[int, int]
    fx: float
    fy: float
    cx: float
    cy: float
    k: tuple[float, float, float, float, float, float]
    p1: float
    p2: float
    codx: float
    cody: float
    metric_radius: float
    tangential: float

    @property
    def K(self) -> np.ndarray:
        """The 3x3 pinhole matrix."""
        return pinhole(self.fx, self.fy, self.cx, self.cy)

    def distort(self, x: np.ndarray, y: np.ndarray, jacobian: bool = False) -> tuple[np.ndarray, ...]:
        """Undistorted (x, y) on the z = 1 plane -> distorted (x, y) and the squared radius; with
        ``jacobian`` also d(xd)/dx, d(xd)/dy, d(yd)/dx, d(yd)/dy."""
        k1, k2, k3, k4, k5, k6 = self.k
        xp, yp = x - self.codx, y - self.cody
        r2 = xp * xp + yp * yp
        upper = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        lower = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
        lower = np.where(lower == 0, 1.0, lower)  # the SDK's guard: no radial division then
        scale = upper / lower
        t, xy = self.tangential, xp * yp
        xd = xp * scale + (r2 + 2 * xp * xp) * self.p2 + t * xy * self.p1 + self.codx
        yd = yp * scale + (r2 + 2 * yp * yp) * self.p1 + t * xy * self.p2 + self.cody
        if not jacobian:
            return xd, yd, r2
        d_scale = ((k1 + r2 * (2 * k2 + 3 * k3 * r2)) * lower - upper * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / (
            lower * lower)  # d(scale) / d(r2)
        j_xx = scale + 2 * xp * xp * d_scale + 6 * xp * self.p2 + t * yp * self.p1
        j_xy = 2 * xy * d_scale + 2 * yp * self.p2 + t * xp * self.p1
        j_yx = 2 * xy * d_scale + 2 * xp * self.p1 + t * yp * self.p2
        j_yy = scale + 2 * yp * yp * d_scale + 6 * yp * self.p1 + t * xp * self.p2
        return xd, yd, r2, j_xx, j_xy, j_yx, j_yy

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (3, N) in the camera's frame -> pixel positions (u, v); NaN behind the camera or
        beyond the model's radius (a :data:`~dmzoo.data.registration.Projector`)."""
        points = np.asarray(points, np.float64)
        z = points[2]
        ahead = z > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            xd, yd, r2 = self.distort(points[0] / np.where(ahead, z, 1.0), points[1] / np.where(ahead, z, 1.0))
        seen = ahead & (r2 <= self.metric_radius ** 2)
        return np.where(seen, xd * self.fx + self.cx, np.nan), np.where(seen, yd * self.fy + self.cy, np.nan)

    def unproject(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel positions -> their rays (x, y) on the z = 1 plane; NaN where the model has none.

        The distortion is inverted by Newton's method from a first guess that undoes the radial
        factor at the distorted radius. A position keeps its best iterate if that reprojects
        within :data:`UNPROJECT_TOLERANCE_PX2`; one whose iterates leave the valid radius has
        no ray (the SDK's rule). Only positions still improving take further steps.
        """
        shape = np.shape(u)
        goal_x = ((np.asarray(u, np.float64) - self.cx) / self.fx).ravel()
        goal_y = ((np.asarray(v, np.float64) - self.cy) / self.fy).ravel()
        best_x, best_y = np.full(goal_x.size, np.nan), np.full(goal_x.size, np.nan)
        best = np.full(goal_x.size, np.inf)
        with np.errstate(all="ignore"):
            k1, k2, k3, k4, k5, k6 = self.k
            r2 = (goal_x - self.codx) ** 2 + (goal_y - self.cody) ** 2
            upper = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            lower = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
            guess = np.where(upper == 0, 1.0, lower / np.where(upper == 0, 1.0, upper))
            x = (goal_x - self.codx) * guess + self.codx
            y = (goal_y - self.cody) * guess + self.cody
            todo = np.arange(goal_x.size)
            for _ in range(UNPROJECT_PASSES):
                xd, yd, r2, j_xx, j_xy, j_yx, j_yy = self.distort(x, y, jacobian=True)
                ex, ey = goal_x[todo] - xd, goal_y[todo] - yd
                error = (ex * self.fx) ** 2 + (ey * self.fy) ** 2
                outside = ~(r2 <= self.metric_radius ** 2)
                best[todo[outside]] = np.inf  # no ray, whatever an earlier iterate gave
                better = ~outside & (error < best[todo])
                best_x[todo[better]], best_y[todo[better]], best[todo[better]] = x[better], y[better], error[better]
                step = better & (error > CONVERGED_PX2)
                det = j_xx * j_yy - j_xy * j_yx
                x = (x + (j_yy * ex - j_xy * ey) / det)[step]
                y = (y + (j_xx * ey - j_yx * ex) / det)[step]
                todo = todo[step]
                if not todo.size:
                    break
        kept = best <= UNPROJECT_TOLERANCE_PX2
        return (np.where(kept, best_x, np.nan).reshape(shape), np.where(kept, best_y, np.nan).reshape(shape))

    def pixel_rays(self) -> PixelRays:
        """The rays of this camera's pixel centres and corners (for the registration)."""
        height, width = self.size
        rows, cols = np.mgrid[0:height, 0:width].astype(np.float64)
        corner_rows, corner_cols = np.mgrid[0:height + 1, 0:width + 1].astype(np.float64) - 0.5
        return PixelRays(np.stack(self.unproject(cols, rows)), np.stack(self.unproject(corner_cols, corner_rows)))


@dataclass(frozen=True)
class K4ACalibration:
    """The two cameras of a recording in its modes, and ``T_color_from_depth`` (4x4, metres)."""

    depth: K4ALens
    color: K4ALens
    T_color_from_depth: np.ndarray


def _calibration_error(where: str, problem: str) -> DataError:
    return DataError(f"{where}: calibration.json {problem}; the attachment is not an Azure Kinect calibration "
                     f"(re-record, or re-export the recording with its calibration)")


def _item(node: Any, key: str, where: str, path: str) -> Any:
    if not isinstance(node, dict) or key not in node:
        raise _calibration_error(where, f"has no {path}")
    return node[key]


def _numbers(value: Any, count: int, where: str, path: str, exact: bool = True) -> list[float]:
    """``count`` finite numbers (at least ``count`` when not ``exact``) from the JSON list ``value``."""
    ok = isinstance(value, list) and (len(value) == count if exact else len(value) >= count) and all(
        isinstance(item, (int, float)) and not isinstance(item, bool) and math.isfinite(item) for item in value)
    if not ok:
        raise _calibration_error(where, f"{path} is not a list of {count}{'' if exact else ' or more'} finite numbers")
    return [float(item) for item in value]


def _integer(value: Any, where: str, path: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise _calibration_error(where, f"{path} is not an integer")
    return value


def _pose(camera: dict, where: str, name: str) -> np.ndarray:
    """The camera's 4x4 pose ``camera_from_depth_world`` (metres) from its ``Rt``."""
    rt = _item(camera, "Rt", where, f"{name}.Rt")
    rotation = np.array(_numbers(_item(rt, "Rotation", where, f"{name}.Rt.Rotation"), 9, where,
                                 f"{name}.Rt.Rotation")).reshape(3, 3)
    translation = np.array(_numbers(_item(rt, "Translation", where, f"{name}.Rt.Translation"), 3, where,
                                    f"{name}.Rt.Translation"))
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-3) or not np.linalg.det(rotation) > 0:
        raise _calibration_error(where, f"{name}.Rt.Rotation is not a rotation matrix")
    tilt = math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(rotation) - 1) / 2))))
    if tilt > MAX_TILT_DEGREES:
        raise _calibration_error(where, f"{name}.Rt.Rotation turns it {tilt:.0f} degrees from the depth camera, more "
                                        f"than the {MAX_TILT_DEGREES:.0f} of cameras on one face")
    if not np.linalg.norm(translation) <= MAX_BASELINE_M:
        raise _calibration_error(where, f"{name}.Rt.Translation is {np.linalg.norm(translation):.3g} m from the "
                                        f"depth camera's origin, more than the {MAX_BASELINE_M} m of any such camera")
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, translation
    return pose


def _lens(camera: dict, mode: SensorMode, where: str, name: str, color: bool) -> K4ALens:
    """The camera's lens on the pixel grid of ``mode`` (the SDK's mode-specific calibration)."""
    intrinsics = _item(camera, "Intrinsics", where, f"{name}.Intrinsics")
    model = _item(intrinsics, "ModelType", where, f"{name}.Intrinsics.ModelType")
    if not isinstance(model, str) or model not in LENS_MODELS:
        raise _calibration_error(where, f"{name} has lens model {str(model)[:80]!r}; the SDK projects only with "
                                        f"{' and '.join(LENS_MODELS)}")
    values = _numbers(_item(intrinsics, "ModelParameters", where, f"{name}.Intrinsics.ModelParameters"), 14, where,
                      f"{name}.Intrinsics.ModelParameters", exact=False)
    cx, cy, fx, fy, *k = values[:10]
    codx, cody, p2, p1 = values[10:14]
    width = _integer(_item(camera, "SensorWidth", where, f"{name}.SensorWidth"), where, f"{name}.SensorWidth")
    height = _integer(_item(camera, "SensorHeight", where, f"{name}.SensorHeight"), where, f"{name}.SensorHeight")
    radius = _item(camera, "MetricRadius", where, f"{name}.MetricRadius")
    radius = _numbers([radius], 1, where, f"{name}.MetricRadius")[0]
    if color:
        if width * 9 // 16 == height:  # an early 16:9 calibration: onto the 4:3 sensor first, still normalised
            corner_x, corner_y, focal_x, focal_y = LEGACY_16_9.on_grid(cx, cy, fx, fy)
            full_w, full_h = LEGACY_16_9.size
            cx, cy, fx, fy = corner_x / full_w, corner_y / full_h, focal_x / full_w, focal_y / full_h
        elif width * 3 // 4 != height:
            raise _calibration_error(where, f"{name} sensor is {width}x{height}, neither 16:9 nor 4:3")
    elif (width, height) != (1024, 1024):
        raise _calibration_error(where, f"{name} sensor is {width}x{height}; the depth camera's is 1024x1024")
    low, high = FOCAL_RANGE
    if not (low <= fx <= high and low <= fy <= high and 0 <= cx <= 1 and 0 <= cy <= 1):
        raise _calibration_error(where, f"{name} has focal lengths {fx:.4g}, {fy:.4g} and principal point {cx:.4g}, "
                                        f"{cy:.4g} (in sensor sizes): focal lengths must lie in {low}-{high}, the "
                                        "principal point on the sensor")
    if not (radius <= MAX_METRIC_RADIUS and max(abs(p1), abs(p2)) <= MAX_TANGENTIAL
            and max(abs(codx), abs(cody)) <= 0.5):
        raise _calibration_error(where, f"{name} has MetricRadius {radius:.4g}, tangential terms {p1:.3g}, {p2:.3g} "
                                        f"and centre of distortion {codx:.3g}, {cody:.3g}; no lens is that far off "
                                        f"(at most {MAX_METRIC_RADIUS}, {MAX_TANGENTIAL}, 0.5)")
    corner_x, corner_y, pixels_x, pixels_y = mode.on_grid(cx, cy, fx, fy)
    lens = K4ALens(size=(mode.size[1], mode.size[0]), fx=pixels_x, fy=pixels_y, cx=corner_x - 0.5, cy=corner_y - 0.5,
                   k=tuple(k), p1=p1, p2=p2, codx=codx, cody=cody, tangential=LENS_MODELS[model],
                   metric_radius=radius if radius > 1e-4 else DEFAULT_METRIC_RADIUS)
    return replace(lens, metric_radius=_lens_radius(lens))


def _lens_radius(lens: K4ALens) -> float:
    """The radius up to which the lens model behaves as a lens: within its metric radius, while
    the distorted radius grows with the radius at a slope in :data:`LENS_SLOPES` (a rational
    model bends back or blows up past that; the SDK would still project there)."""
    radii = np.linspace(0.0, lens.metric_radius, 1025)
    low, high = LENS_SLOPES
    with np.errstate(all="ignore"):
        k4, k5, k6 = lens.k[3:]
        lower = 1 + radii ** 2 * (k4 + radii ** 2 * (k5 + radii ** 2 * k6))
        slope = np.diff(lens.distort(radii + lens.codx, np.full_like(radii, lens.cody))[0]) / np.diff(radii)
    bad = ~((lower[1:] > 0) & (slope >= low) & (slope <= high))
    return float(radii[np.argmax(bad)]) if bad.any() else lens.metric_radius


def parse_calibration(data: bytes, depth_mode: str, color_resolution: str, where: str) -> K4ACalibration:
    """The calibration of a recording from its ``calibration.json`` bytes, in its modes
    (keys of :data:`DEPTH_MODES` and :data:`COLOR_RESOLUTIONS`); ``where`` names it in errors."""
    try:
        document = json.loads(data)
    except (ValueError, RecursionError) as error:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise _calibration_error(where, f"is not JSON ({str(error)[:120]})") from None
    cameras = _item(_item(document, "CalibrationInformation", where, "CalibrationInformation"), "Cameras", where,
                    "CalibrationInformation.Cameras")
    if not isinstance(cameras, list):
        raise _calibration_error(where, "CalibrationInformation.Cameras is not a list")
    found: dict[str, Any] = {}
    for camera in cameras:  # the first camera of each location, as the SDK takes it
        if isinstance(camera, dict) and isinstance(camera.get("Location"), str):
            found.setdefault(camera["Location"], camera)
    for location in (DEPTH_LOCATION, COLOR_LOCATION):
        if location not in found:
            raise _calibration_error(where, f"has no camera with Location {location}")
    depth_camera, color_camera = found[DEPTH_LOCATION], found[COLOR_LOCATION]
    depth = _lens(depth_camera, DEPTH_MODES[depth_mode], where, "depth camera", color=False)
    color = _lens(color_camera, COLOR_RESOLUTIONS[color_resolution], where, "colour camera", color=True)
    T = _pose(color_camera, where, "colour camera") @ np.linalg.inv(_pose(depth_camera, where, "depth camera"))
    return K4ACalibration(depth, color, T)


# ------------------------------------------------------------------------------------ matroska
def _import_av(path: Path) -> Any:
    try:
        import av
    except ImportError as error:
        raise DataError(f"{path}: reading Azure Kinect recordings needs PyAV; install it with "
                        "`pip install 'dmzoo[video]'` (or `pip install av`)") from error
    return av


def _vint(data: bytes, at: int) -> tuple[int, int]:
    """(value, byte length) of the EBML variable-length integer at ``data[at]``; the all-ones
    value (size unknown) is -1. ValueError when it does not fit in ``data``."""
    if at >= len(data) or data[at] == 0:
        raise ValueError("no EBML integer here")
    length = 9 - data[at].bit_length()
    if at + length > len(data):
        raise ValueError("EBML integer cut short")
    value = data[at] & (0xFF >> length)
    for byte in data[at + 1:at + length]:
        value = value << 8 | byte
    return (-1 if value == (1 << 7 * length) - 1 else value), length


def segment_end(head: bytes) -> int | None:
    """Where the Matroska Segment that follows the EBML header in ``head`` (the file's first
    bytes) says it ends, or None when its size is unknown or not in ``head``."""
    try:
        header_size, length = _vint(head, 4)
        at = 4 + length + header_size
        if head[at:at + 4] != b"\x18\x53\x80\x67":
            return None
        size, length = _vint(head, at + 4)
    except ValueError:
        return None
    return None if size < 0 else at + 4 + length + size


@dataclass(frozen=True)
class _Recording:
    """What every frame of one recording shares."""

    path: Path
    depth_mode: str
    color_format: str
    color_size: tuple[int, int]
    calibration: K4ACalibration


@dataclass(frozen=True)
class _Capture:
    """One depth frame and its colour frame: each block's byte position (of its track number, as
    PyAV reports it) and data size."""

    name: str
    time: float
    recording: _Recording
    depth_block: tuple[int, int]
    color_block: tuple[int, int]


@dataclass(frozen=True)
class _Packet:
    """A block as indexing sees it: its time in the file (seconds), position and data size."""

    time: float
    position: int
    size: int


def _tag(metadata: dict[str, str], name: str, path: Path, default: int) -> int:
    """An integer tag (nanoseconds) of the recording, ``default`` when absent."""
    text = metadata.get(name)
    if text is None:
        return default
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or abs(value) >= 1 << 63:
        raise DataError(f"{path}: tag {name} is {text[:40]!r}, not a 64-bit integer of nanoseconds; the "
                        "recording's tags are corrupt")
    return value


def _track(container: Any, title: str, path: Path) -> Any:
    tracks = [stream for stream in container.streams.video if stream.metadata.get("title") == title]
    if len(tracks) != 1:
        found = sorted({stream.metadata.get("title", "?") for stream in container.streams.video})
        raise DataError(f"{path}: {'no' if not tracks else 'more than one'} {title} track (video tracks: "
                        f"{', '.join(found) or 'none'}); dmzoo reads recordings with depth and colour, as "
                        f"k4arecorder writes them with --depth-mode and --color-mode on")
    return tracks[0]


def _calibration_bytes(container: Any, path: Path) -> bytes:
    """The calibration.json attachment (tagged K4A_CALIBRATION_FILE, or by its name)."""
    attachments = list(container.streams.attachments)
    chosen = [a for a in attachments if "K4A_CALIBRATION_FILE" in a.metadata] or [
        a for a in attachments if a.metadata.get("filename") == "calibration.json"]
    if not chosen:
        raise DataError(f"{path}: has no calibration.json attachment, so depth and colour cannot be put on one "
                        "grid; record with k4arecorder (it attaches the device's calibration)")
    data = bytes(chosen[0].data or b"")
    if len(data) > MAX_CALIBRATION_BYTES:
        raise DataError(f"{path}: calibration.json attachment is {len(data)} bytes, more than the "
                        f"{MAX_CALIBRATION_BYTES} any calibration takes; the recording is corrupt")
    return data


class AzureKinectSource(CaptureSource):
    """An Azure Kinect ``.mkv`` recording (see the module doc).

    Args:
        root: the ``.mkv`` file, or a folder holding exactly one.
        **kwargs: the options of :class:`~dmzoo.data.layouts.base.CaptureSource`.
    """

    layout = "azure_kinect"
    recording_file = True

    def __init__(self, root: str | os.PathLike, **kwargs: Any) -> None:
        super().__init__(root, **kwargs)
        self._rays: PixelRays | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_rays"] = None  # recomputed where needed (tens of MB)
        return state

    def _path(self) -> Path:
        if self.root.is_file():
            return self.root
        files = sorted(self.root.glob("*.mkv"))
        if len(files) != 1:
            raise DataError(f"{self.root}: holds {len(files)} .mkv files{': ' if files else ''}"
                            f"{', '.join(f.name for f in files[:5])}; pass the recording file itself")
        return files[0]

    def _index(self) -> tuple[list[_Capture], list[Problem]]:
        path = self._path()
        av = _import_av(path)
        try:
            container = av.open(os.fspath(path))
        except (av.FFmpegError, UnicodeDecodeError) as error:
            raise DataError(f"{path}: not a readable Matroska recording ({error}); pass the .mkv k4arecorder "
                            "wrote") from None
        problems: list[Problem] = []
        with container:
            if "matroska" not in container.format.name:
                raise DataError(f"{path}: is a {container.format.name} file, not Matroska; pass the .mkv "
                                "k4arecorder wrote")
            recording, depth, color = self._tracks(container, path)
            packets: dict[Any, list[_Packet]] = {depth: [], color: []}
            period = None
            try:
                for packet in container.demux(depth, color):
                    if packet.size and packet.pts is not None and packet.pos is not None:
                        packets[packet.stream].append(_Packet(float(packet.pts * packet.time_base), packet.pos,
                                                              packet.size))
                    if packet.stream is depth and packet.size and packet.duration:
                        period = float(packet.duration * packet.time_base)
            except av.FFmpegError as error:
                problems.append(Problem(os.fspath(path), f"unreadable after {len(packets[depth])} depth frames "
                                        f"({error}); the rest of the recording is lost"))
            metadata = dict(container.metadata)
        with path.open("rb") as handle:
            end = segment_end(handle.read(4096))
            size = os.fstat(handle.fileno()).st_size
        if end is not None and size < end:
            problems.append(Problem(os.fspath(path), f"file ends {end - size} bytes before its Matroska segment "
                                    "does; the recording is truncated (the recorder did not finish), frames "
                                    "after that point are lost"))
        if not packets[depth]:
            detail = f" ({problems[0].message})" if problems else ""
            raise DataError(f"{path}: no depth frame in the DEPTH track{detail}")
        if period is None:
            raise DataError(f"{path}: the DEPTH track declares no frame duration (DefaultDuration), so depth "
                            "and colour frames cannot be paired; the recording's track header is corrupt")
        offset = _tag(metadata, "K4A_START_OFFSET_NS", path, 0) * 1e-9
        delay = _tag(metadata, "K4A_DEPTH_DELAY_NS", path, 0) * 1e-9
        captures = self._pair(recording, packets[depth], packets[color], period, offset, delay, problems)
        if not captures:
            raise DataError(f"{path}: none of its {len(packets[depth])} depth frames has a colour frame within half "
                            f"a frame period ({len(packets[color])} colour frames); dmzoo needs both")
        return captures, problems

    def _tracks(self, container: Any, path: Path) -> tuple[_Recording, Any, Any]:
        """The recording's modes, formats and calibration, and its DEPTH and COLOR streams."""
        depth, color = _track(container, "DEPTH", path), _track(container, "COLOR", path)
        for title, stream in (("DEPTH", depth), ("COLOR", color)):
            if stream.codec_context is None:
                raise DataError(f"{path}: {title} track's codec is not one FFmpeg knows; the recording's track "
                                "header is corrupt")
            if not (stream.codec_context.width and stream.codec_context.height):
                raise DataError(f"{path}: {title} track declares no frame size FFmpeg accepts (absent, or "
                                "absurdly large); the recording's track header is corrupt")
        tag = depth.metadata.get("K4A_DEPTH_MODE") or container.metadata.get("K4A_DEPTH_MODE")
        mode = LEGACY_DEPTH_MODES.get(tag, tag)
        if mode not in DEPTH_MODES:
            raise DataError(f"{path}: depth mode (tag K4A_DEPTH_MODE) is {str(tag)[:40]!r}, expected one of "
                            f"{', '.join(DEPTH_MODES)}")
        depth_size = (depth.codec_context.width, depth.codec_context.height)
        if depth.codec_context.codec_tag != "b16g" or depth_size != DEPTH_MODES[mode].size:
            raise DataError(f"{path}: DEPTH track is {depth.codec_context.codec_tag!r} {depth_size[0]}x"
                            f"{depth_size[1]}; depth mode {mode} records 'b16g' "
                            f"{DEPTH_MODES[mode].size[0]}x{DEPTH_MODES[mode].size[1]}")
        color_format = color.codec_context.codec_tag
        if color_format not in COLOR_FORMATS:
            raise DataError(f"{path}: COLOR track's format is {color_format!r}; Azure Kinect records "
                            f"{', '.join(COLOR_FORMATS)}")
        color_size = (color.codec_context.width, color.codec_context.height)
        resolution = next((name for name, m in COLOR_RESOLUTIONS.items() if m.size == color_size), None)
        if resolution is None:
            raise DataError(f"{path}: COLOR track is {color_size[0]}x{color_size[1]}, not an Azure Kinect colour "
                            f"resolution ({', '.join(f'{m.size[0]}x{m.size[1]}' for m in COLOR_RESOLUTIONS.values())})")
        calibration = parse_calibration(_calibration_bytes(container, path), mode, resolution,
                                        f"{path}: attachment")
        return (_Recording(path, mode, color_format, (color_size[1], color_size[0]), calibration), depth, color)

    @staticmethod
    def _pair(recording: _Recording, depth: list[_Packet], color: list[_Packet], period: float, offset: float,
              delay: float, problems: list[Problem]) -> list[_Capture]:
        """Each depth frame with the colour frame within half a period of it, allowing for ``delay``
        (the depth camera's lag behind colour, seconds): the SDK's captures."""
        color = sorted(color, key=lambda packet: packet.time)
        color_times = [packet.time + max(delay, 0.0) for packet in color]
        captures, used = [], set()
        for number, packet in enumerate(sorted(depth, key=lambda packet: packet.time)):
            when = packet.time + max(-delay, 0.0)
            at = bisect_left(color_times, when)
            nearest = min((i for i in (at - 1, at) if 0 <= i < len(color)),
                          key=lambda i: abs(color_times[i] - when), default=None)
            if nearest is None or nearest in used or abs(color_times[nearest] - when) >= period / 2:
                problems.append(Problem(os.fspath(recording.path), f"depth frame {number:06d} (device time "
                                        f"{packet.time + offset:.6f} s) has no colour frame within half a frame "
                                        "period; skipped"))
                continue
            used.add(nearest)
            captures.append(_Capture(f"{number:06d}", packet.time + offset, recording,
                                     (packet.position, packet.size), (color[nearest].position, color[nearest].size)))
        return captures

    def _read(self, entry: _Capture) -> NativeFrame:
        recording = entry.recording
        where = f"{recording.path} frame {entry.name}"
        with recording.path.open("rb") as handle:
            depth_data = _read_block(handle, entry.depth_block, where, "depth")
            color_data = _read_block(handle, entry.color_block, where, "colour")
        depth_size = recording.calibration.depth.size
        if len(depth_data) != depth_size[0] * depth_size[1] * 2:
            raise DataError(f"{where}: depth block has {len(depth_data)} bytes, but depth mode "
                            f"{recording.depth_mode} is {depth_size[1]}x{depth_size[0]}x2 = "
                            f"{depth_size[0] * depth_size[1] * 2}; the recording is corrupt")
        depth = np.frombuffer(depth_data, ">u2").reshape(depth_size).astype(np.float32) / np.float32(1000)
        rgb = _decode_color(color_data, recording.color_format, recording.color_size, where)
        calibration = recording.calibration
        return NativeFrame(rgb=rgb, depth=depth, rgb_file=where, depth_file=where, K_rgb=calibration.color.K,
                           K_depth=calibration.depth.K, T_rgb_from_depth=calibration.T_color_from_depth)

    def register(self, native: NativeFrame, depth: np.ndarray, confidence: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """Depth and colour on one grid through both cameras' lens models (the SDK's transformation
        rule, with :func:`~dmzoo.data.registration.register_depth`'s splatting)."""
        calibration = self.entries[0].recording.calibration
        if self._rays is None:
            self._rays = calibration.depth.pixel_rays()
        lens, T = calibration.color, calibration.T_color_from_depth
        if self.grid == "rgb":
            registered = register_depth(depth, native.K_depth, native.K_rgb, T, lens.size, rays=self._rays,
                                        project=lens.project)
            return native.rgb, registered, None, native.K_rgb
        rgb = register_color(native.rgb, depth, native.K_depth, native.K_rgb, T, rays=self._rays,
                             project=lens.project)
        return rgb, depth, confidence, native.K_depth


def _read_block(handle: Any, block: tuple[int, int], where: str, what: str) -> bytes:
    """The data of the Matroska block at ``block`` = (position of its track number, data size)."""
    position, size = block
    handle.seek(position)
    head = handle.read(11)
    try:
        _, length = _vint(head, 0)
        flags = head[length + 2]
    except (ValueError, IndexError):
        raise DataError(f"{where}: {what} block header at byte {position} is unreadable; the recording is "
                        "truncated or corrupt") from None
    if flags & 0x06:
        raise DataError(f"{where}: {what} block at byte {position} is laced (several frames in one block), "
                        "which k4arecorder never writes; the recording is corrupt")
    handle.seek(position + length + 3)
    data = handle.read(size)
    if len(data) != size:
        raise DataError(f"{where}: file ends inside the {what} block at byte {position}; the recording is truncated")
    return data


def _decode_color(data: bytes, fourcc: str, size: tuple[int, int], where: str) -> np.ndarray:
    """A colour block as (H, W, 3) uint8 RGB; ``size`` is the track's (H, W)."""
    import cv2

    height, width = size
    if fourcc == "MJPG":
        image = open_image(where, data=data)
        if image.size != (width, height):
            raise DataError(f"{where}: colour JPEG is {image.size[0]}x{image.size[1]} but the COLOR track is "
                            f"{width}x{height}; the recording is corrupt")
        return np.asarray(image.convert("RGB"))
    numerator, denominator = COLOR_FORMATS[fourcc]
    expected = height * width * numerator // denominator
    if len(data) != expected:
        raise DataError(f"{where}: {fourcc} colour block has {len(data)} bytes, expected {width}x{height} x "
                        f"{numerator}/{denominator} = {expected}; the recording is corrupt")
    pixels = np.frombuffer(data, np.uint8)
    if fourcc == "NV12":
        return cv2.cvtColor(pixels.reshape(height * 3 // 2, width), cv2.COLOR_YUV2RGB_NV12)
    if fourcc == "YUY2":
        return cv2.cvtColor(pixels.reshape(height, width, 2), cv2.COLOR_YUV2RGB_YUY2)
    return np.ascontiguousarray(pixels.reshape(height, width, 4)[..., 2::-1])
