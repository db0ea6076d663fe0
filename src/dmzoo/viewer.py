"""The Rerun viewer for completed depth: each frame's colour, sensor depth, completed depth and point cloud in 3D.

Needs ``rerun-sdk`` (``pip install 'dmzoo[viewer]'``). :class:`RerunLog` writes a ``.rrd``
recording (open it with ``rerun FILE.rrd``) or streams to a Rerun Viewer it starts. It is a
:data:`~dmzoo.inference.FrameCallback`: ``dmzoo complete --rerun`` and ``dmzoo stream --rerun``
call it with every completed frame. Entities (metres; the camera frame is the world frame,
x right, y down, z forward):

==============================  ===============================================================
``world``                       ``ViewCoordinates`` RDF (static)
``world/camera``                ``Pinhole``: the frame's intrinsics and image size
``world/camera/rgb``            ``Image``: the colour, on the depth grid
``world/camera/sensor_depth``   ``DepthImage`` of float metres (``meter=1``); 0 = no reading
``world/camera/completed_depth``  ``DepthImage`` of float metres (``meter=1``)
``world/points``                ``Points3D``: the completed depth's points coloured from the RGB,
                                as the PLY files hold them (:func:`~dmzoo.inference.point_cloud`)
==============================  ===============================================================

A frame without intrinsics has no ``Pinhole`` and no points. Timelines: ``frame`` (the frame's
index in the run) and, where the source records times, ``capture_time`` (seconds since the first
logged frame's time).

Analytics. Writing and streaming a recording send nothing: rerun-sdk 0.47's logging in this
process never starts Rerun's analytics (checked under a fresh home folder: no analytics file).
The Rerun Viewer (the ``rerun`` program that :meth:`RerunLog.spawn` starts) collects anonymous
usage analytics unless ``rerun analytics disable`` saved the opt-out in its config
(``~/.config/rerun/analytics.json``). Rerun has no opt-out variable, but the Viewer skips
analytics altogether, writing nothing, when the variable ``CI`` is set, unless
``FORCE_RERUN_ANALYTICS`` is set too. So dmzoo starts the Viewer with ``CI=1``
(:func:`viewer_environment`) unless the user set ``CI`` or ``FORCE_RERUN_ANALYTICS`` themselves:
``FORCE_RERUN_ANALYTICS=1`` lets the Viewer report. This process's own environment is left as
it was (the Viewer is the only reader of these variables; ``CI`` changes other tools too).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import sys
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dmzoo.inference import CompletedFrame, point_cloud

__all__ = ["ANALYTICS_OFF", "ANALYTICS_ON_VARIABLE", "RerunLog", "viewer_environment"]

#: The variable (and value) that keeps the Rerun Viewer's analytics off, and the one with which
#: the user turns them on instead.
ANALYTICS_OFF = ("CI", "1")
ANALYTICS_ON_VARIABLE = "FORCE_RERUN_ANALYTICS"
APPLICATION_ID = "dmzoo"
CAMERA = "world/camera"


def viewer_environment(environ: Mapping[str, str]) -> dict[str, str]:
    """The environment to start the Rerun Viewer in: ``environ`` with ``CI=1`` unless the user set
    ``CI`` or ``FORCE_RERUN_ANALYTICS`` (see the module doc)."""
    variable, value = ANALYTICS_OFF
    if variable in environ or ANALYTICS_ON_VARIABLE in environ:
        return dict(environ)
    return {**environ, variable: value}


@contextlib.contextmanager
def _environment(values: Mapping[str, str]) -> Iterator[None]:
    """``os.environ`` set to ``values`` inside the block (for a child process to inherit), restored after."""
    saved = dict(os.environ)
    os.environ.update(values)
    try:
        yield
    finally:
        for key in set(os.environ) - set(saved):
            del os.environ[key]
        os.environ.update(saved)


def _rerun() -> Any:
    """The ``rerun`` module, or an error with the line that installs it."""
    try:
        import rerun
    except ImportError as error:
        raise ValueError("--rerun needs the Rerun SDK: pip install 'dmzoo[viewer]'") from error
    return rerun


def _viewer_executable() -> str | None:
    """The ``rerun`` program: on the PATH, else the one the ``rerun-sdk`` wheel ships; None if neither."""
    found = shutil.which("rerun")
    if found:
        return found
    with contextlib.suppress(ImportError):
        import rerun_cli

        bundled = Path(rerun_cli.__file__).with_name("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if bundled.is_file():
            return os.fspath(bundled)
    return None


class RerunLog:
    """A Rerun recording of completed frames (see the module doc): call it with each :class:`CompletedFrame`.

    Args:
        path: the ``.rrd`` file to write; None streams to a Rerun Viewer started by :meth:`spawn`.

    Use it as a context manager, or call :meth:`close`, so that the file is complete.
    """

    def __init__(self, path: str | os.PathLike | None = None) -> None:
        rr = self._rr = _rerun()
        self.path = None if path is None else Path(path)
        self.recording = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
        if self.path is None:
            self.spawn()
        else:
            if self.path.suffix != ".rrd":
                raise ValueError(f"{self.path}: a Rerun recording is a .rrd file; name it e.g. {self.path.stem}.rrd")
            if not self.path.parent.is_dir():
                raise ValueError(f"{self.path}: folder {self.path.parent} does not exist; create it or save elsewhere")
            self.recording.save(self.path)
        self.recording.log("world", rr.ViewCoordinates.RDF, static=True)
        self._first_time: float | None = None

    def spawn(self) -> None:
        """Start a Rerun Viewer (analytics off, see the module doc) and stream to it; an error says what
        to do instead where none can start (no display, no ``rerun`` program)."""
        instead = "save a recording with --rerun out.rrd and open it with `rerun out.rrd` where there is a display"
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ValueError(f"--rerun without a file starts the Rerun Viewer, which needs a display, and neither "
                             f"DISPLAY nor WAYLAND_DISPLAY is set; {instead}")
        executable = _viewer_executable()
        if executable is None:
            raise ValueError(f"--rerun without a file starts the Rerun Viewer, and no `rerun` program was found "
                             f"(pip install 'dmzoo[viewer]' installs one); {instead}")
        try:
            with _environment(viewer_environment(os.environ)):
                self._rr.spawn(executable_path=executable, recording=self.recording)
        except Exception as error:  # the viewer's own failure, whatever it raises
            raise ValueError(f"the Rerun Viewer ({executable}) did not start ({error}); {instead}") from error

    def __call__(self, frame: CompletedFrame) -> None:
        """Log one frame under :data:`CAMERA` and ``world/points``, at its index and capture time."""
        rr, recording = self._rr, self.recording
        recording.set_time("frame", sequence=frame.index)
        if frame.time is not None:
            if self._first_time is None:
                self._first_time = frame.time
            recording.set_time("capture_time", duration=frame.time - self._first_time)
        height, width = frame.completed.shape
        if frame.intrinsics is not None:
            K = frame.intrinsics
            recording.log(CAMERA, rr.Pinhole(image_from_camera=[[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]],
                                             resolution=[width, height]))
        recording.log(f"{CAMERA}/rgb", rr.Image(frame.rgb))
        recording.log(f"{CAMERA}/sensor_depth", rr.DepthImage(np.asarray(frame.sensor, np.float32), meter=1.0))
        recording.log(f"{CAMERA}/completed_depth", rr.DepthImage(np.asarray(frame.completed, np.float32), meter=1.0))
        if frame.intrinsics is not None:
            points, colours = point_cloud(frame.completed, frame.rgb, frame.intrinsics)
            recording.log("world/points", rr.Points3D(points, colors=colours))

    def close(self) -> None:
        """Write out everything logged (the file is complete afterwards) and disconnect."""
        self.recording.flush()
        self.recording.disconnect()

    def __enter__(self) -> RerunLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
