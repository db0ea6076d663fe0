"""Live depth completion: complete frames as a camera or a played-back recording delivers them (``dmzoo stream``).

Sources are small iterables of :class:`StreamFrame`; everything after them is shared:

* :class:`RealSenseCamera`: a live Intel RealSense through ``pyrealsense2`` (``rs.pipeline`` with
  depth and colour streams, depth aligned to colour by ``rs.align``, metres by the device's
  depth scale, the colour stream's intrinsics).
* :class:`Playback`: any recording a capture layout (:mod:`dmzoo.data.layouts`) reads, delivered
  at its recorded rate (the layout's ``time(i)``) or at a given one. :func:`playback_layout`
  picks the layout from the file's suffix (:data:`PLAYBACK_LAYOUTS`).

Keeping up (:func:`run_stream`): the source runs in a producer thread, at its own pace, and hands
each frame to a one-slot buffer (:class:`LatestFrame`). The consumer (the calling thread)
completes the newest frame there; a frame still unread when the next arrives is dropped. So the
output falls at most one frame behind the source, at whatever rate the model reaches, instead of
queueing up an ever larger delay. ``realtime=False`` (``--no-realtime``, for recordings) plays
without pacing and the producer waits for the consumer, so every frame is completed.

The report (:class:`StreamReport`) counts frames delivered, completed, dropped and failed, the
frames per second completed (from the first frame's arrival to the last frame's end), and the
latency from a frame's arrival in the buffer to its completed depth (median and 95th percentile,
linear interpolation). ``dmzoo stream`` completes one frame of the stream's size before the
source starts (:func:`warm_up`), so the runtime's one-off set-up (the export, under ``auto``) is
not counted.
"""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dmzoo.data.io import DataError
from dmzoo.data.layouts import LAYOUTS, CaptureSource
from dmzoo.data.layouts.base import pinhole
from dmzoo.inference import CompletedFrame, FrameCallback, Intrinsics, write_depth_png, write_ply

__all__ = ["CAMERAS", "PLAYBACK_LAYOUTS", "FrameFiles", "LatestFrame", "Playback", "RealSenseCamera", "StreamFrame",
           "StreamReport", "playback_layout", "run_stream", "warm_up"]

#: The capture layout that reads a recording file, by its suffix (``dmzoo stream --playback FILE``
#: without ``--layout``). A name here need not be registered in ``LAYOUTS`` yet: playing such a
#: file then says which layout this dmzoo lacks. A ROS 1 ``.bag`` without the RealSense SDK's
#: ``/device_0/`` topics (a robot's bag) plays with ``rosbag`` instead.
PLAYBACK_LAYOUTS: dict[str, str] = {".bag": "realsense", ".mkv": "azure_kinect", ".db3": "rosbag", ".mcap": "rosbag"}
#: The live cameras of ``dmzoo stream --camera``.
CAMERAS: tuple[str, ...] = ("realsense",)
#: How long a live camera may send nothing before the stream stops with an error, in seconds.
CAMERA_TIMEOUT_S = 5.0
Complete = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Completes one frame: RGB (H, W, 3) uint8 and sensor depth (H, W) metres -> depth (H, W) metres."""


def _is_realsense_bag(path: Path) -> bool:
    """Whether a ROS 1 bag holds the RealSense SDK's ``/device_0/`` topics (True when it cannot be
    read: the realsense reader then says what is wrong with it)."""
    from dmzoo.data.io import DataError
    from dmzoo.data.layouts.ros1_bag import Ros1Bag

    try:
        bag = Ros1Bag(path, max_chunk_bytes=1 << 20)
    except DataError:
        return True
    try:
        return any(connection.topic.startswith("/device_0/") for connection in bag.connections)
    finally:
        bag.close()


def playback_layout(path: str | os.PathLike, layout: str | None = None) -> str:
    """The registered capture layout that plays ``path``: ``layout`` if given, else by suffix
    (:data:`PLAYBACK_LAYOUTS`); an error names the fix for a folder, an unknown suffix, or a
    layout this dmzoo does not have."""
    path = Path(path)
    registered = ", ".join(sorted(LAYOUTS))
    if layout is None:
        if path.is_dir():
            raise ValueError(f"{path} is a folder: name the capture layout that reads it with --layout "
                             f"({registered})")
        layout = PLAYBACK_LAYOUTS.get(path.suffix.lower())
        if layout is None:
            known = ", ".join(f"{suffix} ({name})" for suffix, name in PLAYBACK_LAYOUTS.items())
            raise ValueError(f"{path}: cannot tell its capture layout from the suffix {path.suffix or '(none)'!r} "
                             f"(known: {known}); pass --layout ({registered})")
        if layout == "realsense" and "rosbag" in LAYOUTS and path.is_file() and not _is_realsense_bag(path):
            layout = "rosbag"
        if layout not in LAYOUTS:
            raise ValueError(f"{path}: {path.suffix} recordings are read by the capture layout {layout!r}, which this "
                             f"dmzoo does not have (its layouts: {registered}); pass --layout if another "
                             "layout reads it")
    elif layout not in LAYOUTS:
        raise ValueError(f"unknown capture layout {layout!r}; choose one of {registered}")
    return layout


@dataclass
class StreamFrame:
    """One delivered frame: ``rgb`` (H, W, 3) uint8 and ``depth`` (H, W) float32 metres (0 = missing) on
    one grid, its 3x3 ``intrinsics`` (None where unknown), the source's capture ``time`` in seconds
    (None where it records none), and ``arrival``, the clock when it entered the buffer."""

    index: int
    name: str
    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray | None
    time: float | None
    arrival: float = 0.0


# ---------------------------------------------------------------------------------- sources
def _pyrealsense2():
    """The ``pyrealsense2`` module, or an error with the line that installs it."""
    try:
        import pyrealsense2
    except ImportError as error:
        raise ValueError("--camera realsense needs Intel's RealSense SDK for Python: pip install pyrealsense2") \
            from error
    return pyrealsense2


class RealSenseCamera:
    """A live Intel RealSense: iterating starts the camera and yields its frames until closed.

    Depth (z16) and colour (rgb8) stream at ``width`` x ``height`` and ``fps``; each frame set is
    aligned to the colour camera (``rs.align``), depth is scaled to metres by the device's depth
    scale, and the intrinsics are the colour stream's. The frame time is the SDK's frame-set
    timestamp (its clock domain: the device's, or the host's global time) in seconds.

    Args:
        serial: the camera's serial number (default: the first connected).
        recording: a ``.bag`` the RealSense SDK plays as if it were the camera (its own playback:
            checks this source and a set-up without a camera; the streams are the file's).

    Raises:
        ValueError: at construction, when no camera (or none with ``serial``) is connected.
    """

    def __init__(self, width: int = 640, height: int = 480, fps: float = 30, serial: str | None = None,
                 recording: str | os.PathLike | None = None) -> None:
        rs = self._rs = _pyrealsense2()
        self.width, self.height, self.fps, self.serial = int(width), int(height), int(fps), serial
        self.recording = None if recording is None else Path(recording)
        if self.recording is not None:
            if not self.recording.is_file():
                raise ValueError(f"{self.recording}: RealSense recording does not exist")
            return
        devices = rs.context().query_devices()
        serials = [device.get_info(rs.camera_info.serial_number) for device in devices]
        if not serials:
            raise ValueError("no RealSense camera is connected (the RealSense SDK finds no device): plug one into a "
                             "USB 3 port and check that `rs-enumerate-devices` lists it, or play a recording with "
                             "--playback FILE.bag")
        if serial is not None and serial not in serials:
            raise ValueError(f"no RealSense camera with serial number {serial!r} is connected; connected: "
                             f"{', '.join(serials)}")

    def _config(self):
        rs = self._rs
        config = rs.config()
        if self.recording is not None:
            config.enable_device_from_file(os.fspath(self.recording), repeat_playback=False)
            return config
        if self.serial is not None:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        return config

    def __iter__(self) -> Iterator[StreamFrame]:
        rs = self._rs
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(self._config())
        except RuntimeError as error:
            what = self.recording or f"depth and colour at {self.width}x{self.height}, {self.fps} fps"
            raise ValueError(f"the RealSense camera did not start ({what}): {error}; try another --width, "
                             "--height or --fps that the camera offers (rs-enumerate-devices lists them)") from error
        try:
            device = profile.get_device()
            scale = np.float32(device.first_depth_sensor().get_depth_scale())
            playback = device.as_playback() if self.recording is not None else None
            align = rs.align(rs.stream.color)
            index, waited = 0, 0.0
            while True:
                arrived, frames = pipeline.try_wait_for_frames(100)
                if not arrived:
                    if playback is not None and playback.current_status() == rs.playback_status.stopped:
                        return
                    waited += 0.1
                    if waited >= CAMERA_TIMEOUT_S:
                        raise ValueError(f"the RealSense camera sent no frame for {CAMERA_TIMEOUT_S:g} s; check its "
                                         "USB 3 connection")
                    continue
                waited = 0.0
                frames = align.process(frames)
                depth, color = frames.get_depth_frame(), frames.get_color_frame()
                if not depth or not color:
                    continue
                rgb = np.asanyarray(color.get_data())
                if color.get_profile().format() == rs.format.bgr8:
                    rgb = rgb[..., ::-1]
                K = color.get_profile().as_video_stream_profile().get_intrinsics()
                yield StreamFrame(index, f"{index:06d}", np.array(rgb, np.uint8),
                                  np.asanyarray(depth.get_data()).astype(np.float32) * scale,
                                  pinhole(K.fx, K.fy, K.ppx, K.ppy), frames.get_timestamp() / 1000)
                index += 1
        finally:
            pipeline.stop()


class Playback:
    """A recording a capture layout reads, delivered frame by frame at its recorded rate.

    Frame ``i`` is due ``time(i) - time(0)`` seconds after the start (``i / fps`` with ``fps``); a
    frame read after it is due is delivered at once. ``realtime=False`` delivers each frame as soon
    as it is read. Frames that fail to read are skipped and listed in ``unreadable``.

    Raises:
        ValueError: an empty recording, or a layout without frame times played in real time
            without ``fps``.
    """

    def __init__(self, source: CaptureSource, realtime: bool = True, fps: float | None = None,
                 clock: Callable[[], float] = time.perf_counter, sleep: Callable[[float], None] = time.sleep) -> None:
        if len(source) == 0:
            raise DataError(f"{source.root}: no frames to play in this {source.layout} recording")
        if fps is not None and not fps > 0:
            raise ValueError(f"fps must be a positive number of frames per second, got {fps}")
        if realtime and fps is None and source.time(0) is None:
            raise ValueError(f"{source.root}: the {source.layout} layout records no frame times, so it cannot be "
                             "played at its recorded rate; pass --fps N to play N frames per second, or "
                             "--no-realtime")
        self.source, self.realtime, self.fps, self.clock, self.sleep = source, realtime, fps, clock, sleep
        self.unreadable: list[str] = []

    def offset(self, index: int) -> float:
        """Seconds after the start that frame ``index`` is due."""
        if self.fps is not None:
            return index / self.fps
        first, current = self.source.time(0), self.source.time(index)
        if first is None or current is None:
            raise DataError(f"{self.source.root}: frame {self.source.name(index)} has no time; pass --fps N")
        return current - first

    def __iter__(self) -> Iterator[StreamFrame]:
        start = self.clock()
        for index in range(len(self.source)):
            try:
                frame = self.source.read(index)
            except DataError as error:
                self.unreadable.append(f"{self.source.name(index)}: {error}")
                continue
            if self.realtime:
                wait = start + self.offset(index) - self.clock()
                if wait > 0:
                    self.sleep(wait)
            yield StreamFrame(index, frame.name, frame.rgb, frame.depth, frame.intrinsics, self.source.time(index))


# ------------------------------------------------------------------------------ keeping up
class LatestFrame:
    """A one-slot buffer between the producer and the consumer.

    :meth:`put` stamps the frame's ``arrival`` with ``clock`` as it enters the slot and replaces
    a frame not yet taken, which counts as dropped; with ``wait=True`` it waits until the slot is
    free instead (nothing is dropped). :meth:`take` waits for a frame and returns None once the
    producer has closed the slot and it is empty. :meth:`stop` (the consumer's) makes every later
    :meth:`put` refuse; a frame left in the slot counts as dropped.
    """

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self._condition = threading.Condition()
        self._clock = clock
        self._frame: StreamFrame | None = None
        self._closed = self._stopped = False
        self.delivered = self.dropped = 0
        self.first_arrival: float | None = None

    def put(self, frame: StreamFrame, wait: bool = False) -> bool:
        """Deliver ``frame``; False (frame not delivered) once the consumer has stopped."""
        with self._condition:
            if wait:
                self._condition.wait_for(lambda: self._frame is None or self._stopped)
            if self._stopped:
                return False
            if self._frame is not None:
                self.dropped += 1
            frame.arrival = self._clock()
            if self.first_arrival is None:
                self.first_arrival = frame.arrival
            self._frame = frame
            self.delivered += 1
            self._condition.notify_all()
            return True

    def take(self) -> StreamFrame | None:
        """The newest frame (waiting for one), or None at the end of the stream."""
        with self._condition:
            self._condition.wait_for(lambda: self._frame is not None or self._closed)
            frame, self._frame = self._frame, None
            self._condition.notify_all()
            return frame

    def close(self) -> None:
        """The producer has no more frames."""
        with self._condition:
            self._closed = True
            self._condition.notify_all()

    def stop(self) -> None:
        """The consumer takes no more frames."""
        with self._condition:
            self._stopped = True
            if self._frame is not None:
                self.dropped += 1
                self._frame = None
            self._condition.notify_all()


@dataclass
class StreamReport:
    """What :func:`run_stream` did. ``delivered == completed + dropped + failed``; ``seconds`` runs
    from the first frame's arrival to the end of the last completed frame; ``latencies`` are each
    completed frame's seconds from arrival to completed depth."""

    realtime: bool = True
    delivered: int = 0
    completed: int = 0
    dropped: int = 0
    failed: list[str] = field(default_factory=list)
    """``<name>: <error>`` for each delivered frame the model refused (no depth reading, implausible units)."""
    latencies: list[float] = field(default_factory=list)
    seconds: float = 0.0
    interrupted: bool = False

    @property
    def fps(self) -> float:
        """Frames completed per second of the run."""
        return self.completed / self.seconds if self.seconds > 0 else 0.0

    def latency_ms(self, percentile: float) -> float:
        """That percentile of the latencies, in milliseconds (linear interpolation)."""
        return 1000 * float(np.percentile(self.latencies, percentile))

    def line(self) -> str:
        """The report in one line."""
        mode = "realtime: newest frame kept" if self.realtime else "no-realtime: every frame completed"
        counts = (f"stream ({mode}): {self.delivered} frame(s) delivered, {self.completed} completed, "
                  f"{self.dropped} dropped, {len(self.failed)} failed")
        if self.interrupted:
            counts += " (interrupted)"
        if not self.completed:
            return f"{counts}; no frame completed"
        return (f"{counts}; {self.fps:.2f} frames/s ({self.completed} in {self.seconds:.2f} s); latency from "
                f"arrival to completed depth: median {self.latency_ms(50):.1f} ms, p95 {self.latency_ms(95):.1f} ms")


def warm_up(complete: Complete, height: int, width: int) -> None:
    """Complete one synthetic frame of the stream's size (grey, 1 m everywhere) before the source starts:
    the runtime's one-off set-up at that size (the export under ``auto``, the first run, the
    check of the graph for ordinary sizes) is then not paid by the first real frame."""
    complete(np.full((height, width, 3), 128, np.uint8), np.ones((height, width), np.float32))


def run_stream(frames: Iterable[StreamFrame], complete: Complete, on_frame: FrameCallback | None = None,
               realtime: bool = True, limit: int | None = None,
               clock: Callable[[], float] = time.perf_counter) -> StreamReport:
    """Complete ``frames`` as they arrive (see the module doc) and report; ``on_frame`` gets each completed one.

    The producer thread iterates ``frames`` (and closes the iterator at the end, which stops a
    camera), stopping after ``limit`` delivered frames. A frame the model refuses with a
    ``ValueError`` is listed in ``failed``; Ctrl-C ends the stream and the report says so. An
    error of the source, or of ``on_frame``, is raised once the producer has stopped.
    """
    slot = LatestFrame(clock)
    report = StreamReport(realtime=realtime)
    errors: list[BaseException] = []

    def produce() -> None:
        iterator = iter(frames)
        try:
            for frame in iterator:
                if not slot.put(frame, wait=not realtime) or (limit is not None and slot.delivered >= limit):
                    break
        except BaseException as error:  # handed to the consumer, which raises it
            errors.append(error)
        finally:
            try:
                getattr(iterator, "close", lambda: None)()
            finally:
                slot.close()

    producer = threading.Thread(target=produce, name="dmzoo-stream-source", daemon=True)
    producer.start()
    try:
        while (frame := slot.take()) is not None:
            try:
                depth = complete(frame.rgb, frame.depth)
            except ValueError as error:
                report.failed.append(f"{frame.name}: {error}")
                continue
            report.latencies.append(clock() - frame.arrival)
            if on_frame is not None:
                camera = None if frame.intrinsics is None else Intrinsics.from_any(frame.intrinsics)
                on_frame(CompletedFrame(frame.name, frame.index, frame.rgb, frame.depth, depth, camera, frame.time))
            report.completed += 1
            report.seconds = clock() - slot.first_arrival
    except KeyboardInterrupt:
        report.interrupted = True
    finally:
        slot.stop()
        producer.join()
    report.delivered, report.dropped = slot.delivered, slot.dropped
    if errors:
        raise errors[0]
    return report


# ---------------------------------------------------------------------------------- outputs
class FrameFiles:
    """Writes each completed frame to ``out``: ``<name>_depth.png`` (:func:`~dmzoo.inference.write_depth_png`,
    ``png_scale`` units per metre) and with ``ply`` ``<name>.ply`` (frames with intrinsics; the
    others are listed in ``without_ply``)."""

    def __init__(self, out: str | os.PathLike, png_scale: float = 1000.0, ply: bool = False) -> None:
        self.out, self.png_scale, self.ply = Path(out), png_scale, ply
        self.written: list[str] = []
        self.without_ply: list[str] = []
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ValueError(f"{self.out}: cannot create the output folder ({error.strerror or error})") from error

    def __call__(self, frame: CompletedFrame) -> None:
        target = self.out / frame.name
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            write_depth_png(f"{target}_depth.png", frame.completed, self.png_scale)
            if self.ply and frame.intrinsics is not None:
                write_ply(f"{target}.ply", frame.completed, frame.rgb, frame.intrinsics)
        except OSError as error:
            raise ValueError(f"{target}_*: could not write frame {frame.name} ({error.strerror or error}); check "
                             f"that {self.out} is writable and has free space") from error
        if self.ply and frame.intrinsics is None:
            self.without_ply.append(frame.name)
        self.written.append(frame.name)
