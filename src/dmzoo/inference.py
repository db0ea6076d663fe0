"""Depth completion on a user's own images: one frame in numpy, or a whole folder to files.

Files written by :func:`predict_folder` (and :func:`predict_capture`, for a recorder's capture
layout, with the frame's name as ``<stem>``) for a frame ``<stem>`` (``out/<stem>...``):

``<stem>_depth.png``  completed depth, 16-bit single-channel PNG, ``value = round(metres * png_scale)``
                      with ``png_scale`` 1000 by default (millimetres; 0 = none, max 65.535 m).
                      Read it back with ``png / png_scale``.
``<stem>_color.png``  the completed depth colourised (8-bit RGB, ``turbo``, near = blue), the range
                      being the frame's 1st..99th depth percentile.
``<stem>.ply``        with intrinsics only: a binary little-endian PLY point cloud, one vertex per
                      pixel, ``float x, y, z`` in metres in the camera frame (x right, y down, z
                      forward; ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``) and ``uchar red,
                      green, blue`` from the RGB image (the paper's Figure 1).

Each file is written to a temporary name in the output folder and renamed when complete, so a
full disk or a kill leaves no partial file. Depth whose median lies outside
:data:`~dmzoo.data.io.PLAUSIBLE_DEPTH_M` (a wrong depth scale), depth without any reading, and a
non-finite prediction (corrupt weights) are errors that name the frame.
"""
from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dmzoo.atomic import write_atomically
from dmzoo.data.io import PLAUSIBLE_DEPTH_M, UINT16_INVALID, DataError, check_depth_plausible
from dmzoo.data.layouts import CaptureSource
from dmzoo.data.layouts.folder import FolderSource
from dmzoo.reference import ModelLike, load_system
from dmzoo.runtimes import CompletionSession, Runtime, session_for

__all__ = ["CompletedFrame", "FolderPrediction", "Intrinsics", "complete", "load_module", "point_cloud",
           "predict_capture", "predict_folder", "write_depth_png", "write_color_png", "write_ply"]

ModelOrCheckpoint = ModelLike
#: Maximum depth a 16-bit PNG can hold at scale ``s``: 65535 / s metres.
UINT16_MAX = 65535


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the depth grid in pixels: focal lengths and principal point."""

    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(value) for value in (self.fx, self.fy, self.cx, self.cy)):
            raise ValueError(f"intrinsics fx, fy, cx, cy must be finite pixels, got fx={self.fx}, fy={self.fy}, "
                             f"cx={self.cx}, cy={self.cy}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"intrinsics fx and fy must be positive focal lengths in pixels, got "
                             f"fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_any(cls, value: Intrinsics | Sequence[float] | np.ndarray) -> Intrinsics:
        """From ``Intrinsics``, ``(fx, fy, cx, cy)`` or a 3x3 camera matrix."""
        if isinstance(value, Intrinsics):
            return value
        array = np.asarray(value, dtype=np.float64)
        if array.shape == (4,):
            return cls(*map(float, array))
        if array.shape in ((3, 3), (4, 4)):
            return cls(float(array[0, 0]), float(array[1, 1]), float(array[0, 2]), float(array[1, 2]))
        raise ValueError(f"intrinsics must be (fx, fy, cx, cy) or a 3x3 camera matrix, got shape {array.shape}")


#: :func:`dmzoo.reference.load_system` under its earlier name: a ``DepthCompletionSystem`` in eval
#: mode from any model reference (a name, a tag, a ``.ckpt`` file; a system in memory as it is).
load_module = load_system


def complete(rgb: np.ndarray, depth: np.ndarray, model_or_checkpoint: ModelOrCheckpoint,
             device: str | torch.device | None = None, align_median: bool | None = None,
             depth_scale: float | None = None, invalid_value: int | None = UINT16_INVALID,
             depth_range: tuple[float, float] | None = PLAUSIBLE_DEPTH_M, runtime: Runtime | None = None
             ) -> np.ndarray:
    """Complete one frame: ``rgb`` (H, W, 3) uint8 and sensor ``depth`` (H, W) metres -> (H, W) float32 metres.

    What :meth:`~dmzoo.runtimes.CompletionSession.complete` of a session for the model does
    (:func:`~dmzoo.runtimes.session_for`: a file's session is made once per process).

    Args:
        rgb, depth: the frame; depth 0 marks missing readings.
        model_or_checkpoint: any model reference (:mod:`dmzoo.reference`): a
            ``DepthCompletionSystem``, a zoo network, a registered name, a pretrained tag such as
            ``"dm_lrn_b4.mp3d"`` (downloaded once), a ``.ckpt`` checkpoint or an exported
            ``.onnx`` graph (files loaded once per process); for many frames, a
            :class:`~dmzoo.runtimes.CompletionSession` skips the per-call set-up.
        device: where to run (default: the model's device). A model elsewhere is copied there;
            the caller's model is not moved.
        align_median: median-align the prediction to the sensor; default: the module's setting
            (``False`` for a bare model).
        depth_scale: units per metre of ``depth``; required for integer depth (e.g. 1000 for
            uint16 millimetres), float depth is metres unless given.
        invalid_value: integer depth value meaning "no reading" (65535); None keeps it as depth.
        depth_range: (low, high) metres the median valid depth must lie in, else the scale is
            probably wrong and a ``ValueError`` says so; None skips the check.
        runtime: ``torch``, ``onnxruntime``, ``openvino`` or ``auto`` (default; see
            :mod:`dmzoo.runtimes`: the exported graph for a checkpoint on the CPU, else PyTorch).

    Raises:
        ModelReferenceError: a reference that names no usable model (one line; see :mod:`dmzoo.reference`).
        ValueError: bad arrays, no valid depth, implausible depth units, or a non-finite
            prediction (the model's weights are corrupt).
    """
    return session_for(model_or_checkpoint, runtime, align_median, device).complete(
        rgb, depth, depth_scale, invalid_value, depth_range)


def write_depth_png(path: str | os.PathLike, depth: np.ndarray, png_scale: float = 1000.0) -> Path:
    """Write depth (metres) as a 16-bit PNG, ``value = round(depth * png_scale)``, clipped to 65535."""
    from PIL import Image

    if png_scale <= 0:
        raise ValueError(f"png_scale must be positive (stored units per metre), got {png_scale}")
    units = np.rint(np.nan_to_num(depth, nan=0.0) * png_scale)
    if units.max(initial=0) > UINT16_MAX:
        far = float(np.nanmax(depth))
        raise ValueError(f"png_scale {png_scale:g} cannot store depth up to {far:.4g} m in a 16-bit PNG "
                         f"(max {UINT16_MAX} units); use a png_scale of at most {UINT16_MAX / far:.6g}")
    values = np.clip(units, 0, UINT16_MAX).astype(np.uint16)
    return write_atomically(path, lambda handle: Image.fromarray(values).save(handle, format="PNG"))


def write_color_png(path: str | os.PathLike, depth: np.ndarray, cmap: str = "turbo") -> Path:
    """Write depth colourised with ``cmap`` over its 1st..99th percentile (near = low end of the map)."""
    from PIL import Image

    from dmzoo.colour import colourise  # matplotlib loads only here

    valid = np.isfinite(depth) & (depth > 0)
    vmin, vmax = np.percentile(depth[valid], [1, 99]) if valid.any() else (0.0, 1.0)
    image = Image.fromarray(colourise(np.where(valid, depth, np.nan), float(vmin), float(vmax), cmap))
    return write_atomically(path, lambda handle: image.save(handle, format="PNG"))


def point_cloud(depth: np.ndarray, rgb: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """The coloured points of ``depth`` (metres) in the camera frame (see module doc): (N, 3) float32
    x, y, z metres and (N, 3) uint8 colours, one per pixel with depth (> 0 and finite), row by row."""
    height, width = depth.shape
    v, u = np.mgrid[0:height, 0:width]
    valid = np.isfinite(depth) & (depth > 0)
    z = depth[valid].astype(np.float64)
    x = (u[valid] - intrinsics.cx) * z / intrinsics.fx
    y = (v[valid] - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=1).astype(np.float32), rgb[valid]


def write_ply(path: str | os.PathLike, depth: np.ndarray, rgb: np.ndarray, intrinsics: Intrinsics) -> Path:
    """Write the coloured point cloud of ``depth`` (metres) as binary little-endian PLY (see module doc).

    Pixels without depth (<= 0 or non-finite) are left out.
    """
    xyz, colours = point_cloud(depth, rgb, intrinsics)
    vertex = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    points = np.empty(len(xyz), vertex)
    points["x"], points["y"], points["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    points["red"], points["green"], points["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    header = ("ply\nformat binary_little_endian 1.0\ncomment dmzoo completed depth, metres, camera frame\n"
              f"element vertex {len(xyz)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")

    def write(handle) -> None:
        handle.write(header.encode("ascii"))
        handle.write(points.tobytes())

    return write_atomically(path, write)


@dataclass
class CompletedFrame:
    """One completed frame, as a viewer or another consumer of the predictions takes it: ``rgb`` (H, W, 3)
    uint8, ``sensor`` and ``completed`` depth (H, W) float32 metres (sensor 0 = missing), the
    intrinsics of that grid (None where unknown), its ``index`` in the run and the capture ``time``
    in seconds (None where the source records none)."""

    name: str
    index: int
    rgb: np.ndarray
    sensor: np.ndarray
    completed: np.ndarray
    intrinsics: Intrinsics | None
    time: float | None = None


#: What :func:`predict_folder` and :func:`predict_capture` call with each frame they complete
#: (``dmzoo.viewer.RerunLog`` is one).
FrameCallback = Callable[[CompletedFrame], None]


@dataclass
class FolderPrediction:
    """What :func:`predict_capture` (or :func:`predict_folder`) did: frames written, pairs missing,
    frames that failed to read."""

    written: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    """One line per unpaired file: ``<path>: <what is missing>``."""
    failed: list[str] = field(default_factory=list)
    """One line per frame that could not be read: ``<stem>: <error>``."""
    without_ply: list[str] = field(default_factory=list)
    """Frames written without a PLY point cloud, for want of intrinsics."""


def predict_folder(model_or_checkpoint: ModelOrCheckpoint, input_dir: str | os.PathLike,
                   output_dir: str | os.PathLike, depth_scale: float | None = None, png_scale: float = 1000.0,
                   intrinsics: Intrinsics | Sequence[float] | np.ndarray | None = None,
                   device: str | torch.device | None = None, align_median: bool | None = None,
                   cmap: str = "turbo", depth_range: tuple[float, float] | None = PLAUSIBLE_DEPTH_M,
                   runtime: Runtime | None = None, on_frame: FrameCallback | None = None) -> FolderPrediction:
    """Complete every frame of ``input_dir/rgb`` + ``input_dir/depth`` and write the files of the module doc.

    :func:`predict_capture` over the ``folder`` layout
    (:class:`~dmzoo.data.layouts.folder.FolderSource`, that of
    :class:`~dmzoo.data.folder.RGBDFolderDataModule`: stems matched across ``rgb/*.jpg|png`` and
    ``depth/*.png|tif|npy``, sub-folders allowed). A colour image without depth, or depth without
    colour, is listed in the result's ``missing`` and skipped; the other frames are still
    processed. Colour of another resolution than the depth (same aspect ratio) is resized onto
    the depth grid.

    A frame whose depth has no reading or implausible units (see ``depth_range``) is listed in
    ``failed``. A folder without a pair, a non-finite prediction and a file that cannot be
    written raise ``ValueError`` naming the frame or file.

    Args:
        depth_scale: stored input depth units per metre (1000 for millimetre PNGs, 1 for metres);
            None: 1000 for integer files, metres for float ``.tif``/``.npy`` files.
        png_scale: output PNG units per metre (1000: millimetres).
        intrinsics: of the depth grid, ``(fx, fy, cx, cy)`` or a 3x3 matrix; enables the PLY files.
        device: where to run; the model is copied there once, not moved.
        depth_range, runtime: as in :func:`complete`.
        on_frame: called with each :class:`CompletedFrame` once its files are written (no time).
    """
    return predict_capture(model_or_checkpoint, FolderSource(input_dir, depth_scale=depth_scale), output_dir,
                           png_scale=png_scale, intrinsics=intrinsics, device=device, align_median=align_median,
                           cmap=cmap, depth_range=depth_range, runtime=runtime, on_frame=on_frame)


def _complete_and_write(session: CompletionSession, rgb: np.ndarray, sensor: np.ndarray, name: str,
                        out: Path, png_scale: float, cmap: str, camera: Intrinsics | None, what: str) -> np.ndarray:
    """Complete one frame and write its depth PNG, colour PNG and (with ``camera``) PLY; returns the depth.

    The frame is a capture layout's, checked as it was read: it goes to the network as it is.
    """
    try:
        depth = session.complete_checked(rgb, sensor)
    except ValueError as error:
        raise ValueError(f"{what}: {error}") from error
    target = out / name
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        write_depth_png(f"{target}_depth.png", depth, png_scale)
        write_color_png(f"{target}_color.png", depth, cmap)
        if camera is not None:
            write_ply(f"{target}.ply", depth, rgb, camera)
    except OSError as error:
        raise ValueError(f"{target}_*: could not write the output of {what} ({error.strerror or error}); "
                         f"check that {out} is writable and has free space") from error
    return depth


def predict_capture(model_or_checkpoint: ModelOrCheckpoint, source: CaptureSource, output_dir: str | os.PathLike,
                    png_scale: float = 1000.0, intrinsics: Intrinsics | Sequence[float] | np.ndarray | None = None,
                    device: str | torch.device | None = None, align_median: bool | None = None,
                    cmap: str = "turbo", depth_range: tuple[float, float] | None = PLAUSIBLE_DEPTH_M,
                    runtime: Runtime | None = None, on_frame: FrameCallback | None = None) -> FolderPrediction:
    """Complete every frame of a capture layout (:mod:`dmzoo.data.layouts`) into the files of the module doc.

    The PLY files use ``intrinsics`` when given, else the layout's own for each frame. Frames
    the layout could not pair are listed in ``missing``; frames that fail to read, or whose depth
    has no reading or implausible units (``depth_range``, as in :func:`complete`), in ``failed``.
    Each frame is checked once: the layout checks its files as it reads them, this its depth's
    units. A capture without frames, a non-finite prediction and a file that cannot be written
    raise ``ValueError`` naming the frame or file. ``on_frame`` is called with each
    :class:`CompletedFrame` (with the layout's frame time) once its files are written.
    """
    if not png_scale > 0:
        raise ValueError(f"png_scale must be positive (stored units per metre), got {png_scale}")
    if len(source) == 0:
        found = f"; {len(source.problems)} problem(s), the first: {source.problems[0]}" if source.problems else ""
        raise DataError(f"{source.root}: no frames to predict in this {source.layout} capture{found}")
    camera = Intrinsics.from_any(intrinsics) if intrinsics is not None else None
    session = CompletionSession(model_or_checkpoint, runtime, align_median, device)
    out = Path(output_dir)
    report = FolderPrediction(missing=[str(problem) for problem in source.problems])
    for index in range(len(source)):
        try:
            frame = source.read(index)
            check_depth_plausible(frame.depth, source.name(index), depth_range)
        except DataError as error:
            report.failed.append(f"{source.name(index)}: {error}")
            continue
        frame_camera = camera or (Intrinsics.from_any(frame.intrinsics) if frame.intrinsics is not None else None)
        if frame_camera is None:
            report.without_ply.append(frame.name)
        depth = _complete_and_write(session, frame.rgb, frame.depth, frame.name, out, png_scale, cmap,
                                    frame_camera, f"frame {frame.name}")
        if on_frame is not None:
            on_frame(CompletedFrame(frame.name, len(report.written), frame.rgb, frame.depth, depth, frame_camera,
                                    source.time(index)))
        report.written.append(frame.name)
    return report
