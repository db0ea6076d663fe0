"""``realsense``: an Intel RealSense SDK recording (``.bag``) read directly, without the SDK.

The root is the ``.bag`` file the RealSense Viewer or ``rs.config.enable_record_to_file`` wrote,
or a folder holding exactly one. The file is a ROS 1 bag (format 2.0; chunks uncompressed, lz4 or
bz2; RealSense file versions 2 to 4), read with rosbags (``pip install 'dmzoo[realsense]'``).
The topics librealsense's recorder writes, for any ``<s>`` (sensors are found by topic, not by
number)::

    /file_version                                    std_msgs/UInt32
    /device_0/sensor_<s>/Depth_0/image/data          sensor_msgs/Image, mono16 (z16) depth units
    /device_0/sensor_<s>/Color_0/image/data          sensor_msgs/Image, rgb8, bgr8, rgba8, bgra8 or YUYV
    .../<Stream>_0/info                              realsense_msgs/StreamInfo (fps, encoding)
    .../<Stream>_0/info/camera_info                  sensor_msgs/CameraInfo: K, distortion model and D
    .../<Stream>_0/tf/<ref>                          geometry_msgs/Transform, metres and a quaternion
    /device_0/sensor_<s>/option/Depth_Units/value    std_msgs/Float32 ("Depth Units" before 2.26;
    /device_0/sensor_<s>/property                    diagnostic_msgs/KeyValue "Depth Units" in version 2)

librealsense 2.49+ writes a float32 after each image's ``data`` (the depth units of a depth
frame, 0 for colour; it marks such messages with header ``frame_id`` "1"), so rosbags' own
deserialiser refuses them as too long; the Images are parsed here instead
(:mod:`~dmzoo.data.layouts.ros_images`), and a frame's own depth units win over the option's
(the option's value at the frame's time is the fallback, as librealsense does). Each stream's
``tf/<ref>`` is the transform from the group's reference (the depth stream) to that stream; the
depth-to-colour transform is ``colour * inverse(depth)``, as librealsense's playback composes it.

Frames are the depth frames, each paired with the colour frame of nearest device timestamp
(``header.stamp``) if that lies within ``max_time_difference`` seconds (default: half a frame
period of the faster stream, from the recorded fps). A depth or colour frame with no partner
within it is a problem. Frames are named by their order among the depth frames (``000000``,
...); :meth:`~dmzoo.data.layouts.base.CaptureSource.time` is the depth frame's device time.

Depth and colour come from separate cameras. The default ``grid="rgb"`` aligns depth to colour
exactly as ``rs.align(rs.stream.color)`` does (:mod:`dmzoo.data.realsense_align`; the usual
RealSense setup for colour-guided completion, and every colour pixel keeps its colour);
``grid="depth"`` resamples colour onto the depth grid instead. No confidence.

Indexing reads the header (seq and stamp) of every image message and decodes no pixels; reading a
frame checks its sizes against ``max_pixels``, its camera_info and its bytes before decoding, and
each chunk decompresses to at most what ``max_pixels`` allows (:mod:`~dmzoo.data.layouts.ros1_bag`),
so a crafted file cannot make the reader allocate more than one real frame.
"""
from __future__ import annotations

import math
import os
import re
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from dmzoo.data.io import MAX_IMAGE_PIXELS, DataError, check_image_size, check_intrinsics
from dmzoo.data.layouts.base import CaptureSource, NativeFrame
from dmzoo.data.layouts.ros1_bag import Ros1Bag
from dmzoo.data.layouts.ros_images import Ros1Cursor, image_array, read_ros1_image
from dmzoo.data.realsense_align import (
    MODELS,
    Camera,
    align_depth_to_color,
    color_to_depth,
    depth_to_color_transform,
    rotation_from_quaternion,
)
from dmzoo.data.sources import Problem

DEFAULT_FPS = 30
"""The frame rate assumed where a recording gives none (the default tolerance is half its period)."""
_IMAGE_TOPIC = re.compile(r"^/device_(\d+)/sensor_(\d+)/(Depth|Color)_(\d+)/image/data$")
_DEPTH_ENCODINGS = ("mono16", "16uc1", "z16")
_COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "yuyv", "yuv422_yuy2", "uyvy", "yuv422")
_DEPTH_UNITS_OPTIONS = ("Depth_Units", "Depth Units")
_MIN_FILE_VERSION = 2


class _Message(NamedTuple):
    """Where one image message is in the bag, and its header's seq and stamp (s)."""

    connection: int
    time_ns: int
    ordinal: int
    seq: int
    stamp: float


@dataclass(frozen=True)
class _Stream:
    """One image stream: its topic's connection, intrinsics, tf (rotation, translation; from the
    reference ``tf/<reference>``) and fps."""

    topic: str
    connection: int
    camera: Camera
    tf: tuple[np.ndarray, np.ndarray]
    reference: str
    fps: int | None


@dataclass(frozen=True)
class _Frame:
    """One depth frame and the colour frame paired with it."""

    name: str
    time: float
    depth: _Message
    color: _Message
    option_units: float | None
    """The Depth Units option's value at the depth frame's bag time (None: the recording has none)."""


@dataclass
class RealSenseFrame(NativeFrame):
    """A :class:`~dmzoo.data.layouts.base.NativeFrame` with both cameras' full intrinsics (distortion)."""

    depth_camera: Camera | None = None
    color_camera: Camera | None = None


class RealSenseSource(CaptureSource):
    """An Intel RealSense ``.bag`` recording (see the module doc).

    Args:
        max_time_difference: seconds a colour frame's device stamp may lie from its depth frame's;
            None: half the frame period of the faster stream (1/60 s at 30 fps).
        depth_units: metres per depth unit, replacing the recording's own (per frame or option);
            None: the recording's.
        max_pixels: the most pixels an image may have; None:
            :data:`~dmzoo.data.io.MAX_IMAGE_PIXELS`. A chunk may decompress to at most two
            images of that size with four bytes per pixel.
        **kwargs: the options of :class:`~dmzoo.data.layouts.base.CaptureSource`; ``grid``
            defaults to ``"rgb"`` (``rs.align`` to colour).
    """

    layout = "realsense"
    recording_file = True
    default_grid = "rgb"

    def __init__(self, root: str | os.PathLike, *, max_time_difference: float | None = None,
                 depth_units: float | None = None, max_pixels: int | None = None, **kwargs: Any) -> None:
        super().__init__(root, **kwargs)
        if max_time_difference is not None and not max_time_difference > 0:
            raise ValueError(f"max_time_difference must be positive seconds, got {max_time_difference}")
        if depth_units is not None and not 0 < depth_units < math.inf:
            raise ValueError(f"depth_units must be positive metres per unit (0.001 for millimetres), got {depth_units}")
        if max_pixels is not None and int(max_pixels) < 1:
            raise ValueError(f"max_pixels must be a positive pixel count, got {max_pixels}")
        self.max_time_difference = None if max_time_difference is None else float(max_time_difference)
        self.depth_units = None if depth_units is None else float(depth_units)
        self.max_pixels = MAX_IMAGE_PIXELS if max_pixels is None else int(max_pixels)
        self.path = self._bag_file()
        self._streams: dict[str, _Stream] = {}
        self._bag: Ros1Bag | None = None
        self._pid: int | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_bag"], state["_pid"] = None, None  # each process opens its own reader
        return state

    def _bag_file(self) -> Path:
        if self.root.is_file():
            return self.root
        bags = sorted(path for path in self.root.iterdir() if path.suffix.lower() == ".bag" and path.is_file())
        if len(bags) != 1:
            found = "no .bag file" if not bags else f"{len(bags)} .bag files ({', '.join(p.name for p in bags[:3])})"
            raise DataError(f"{self.root}: holds {found}; pass the RealSense recording itself, or a folder "
                            "holding exactly one")
        return bags[0]

    def _open(self) -> Ros1Bag:
        if self._bag is None or self._pid != os.getpid():
            self._bag = Ros1Bag(self.path, max_chunk_bytes=8 * self.max_pixels + (1 << 20), extra="realsense")
            self._pid = os.getpid()
        return self._bag

    # --- indexing ---------------------------------------------------------------------------
    def _index(self) -> tuple[list[_Frame], list[Problem]]:
        bag = self._open()
        connections = bag.connections
        by_topic = {connection.topic: connection for connection in connections}
        self._check_file_version(bag, by_topic)
        images: dict[str, list[Any]] = {"Depth": [], "Color": []}
        for connection in connections:
            found = _IMAGE_TOPIC.match(connection.topic)
            if found:
                images[found.group(3)].append(connection)
        for kind, what in (("Depth", "depth"), ("Color", "colour")):
            if not images[kind]:
                raise DataError(f"{self.path}: no {what} stream (no topic /device_0/sensor_<s>/{kind}_0/image/data); "
                                f"record the {what} stream too, or is this not a RealSense SDK recording?")
            if len(images[kind]) > 1:
                raise DataError(f"{self.path}: {len(images[kind])} {what} streams "
                                f"({', '.join(c.topic for c in images[kind])}); dmzoo reads recordings of one of each")
        self._streams = {kind: self._stream(bag, by_topic, images[kind][0]) for kind in ("Depth", "Color")}
        depth_stream, color_stream = self._streams["Depth"], self._streams["Color"]
        if depth_stream.reference != color_stream.reference:
            raise DataError(f"{self.path}: the depth and colour tf belong to different references "
                            f"({depth_stream.topic} tf/{depth_stream.reference}, {color_stream.topic} "
                            f"tf/{color_stream.reference}); the recording gives no transform between them")
        units = self._option_units(bag, images["Depth"][0].topic)
        messages, problems = self._headers(bag, {"depth": images["Depth"][0], "colour": images["Color"][0]})
        for what, stream in (("depth", depth_stream), ("colour", color_stream)):
            if not messages[what]:
                raise DataError(f"{self.path}: the {what} stream {stream.topic} holds no frame that can be read")
        frames, pairing_problems = self._pair(messages["depth"], messages["colour"], units)
        return frames, problems + pairing_problems

    def _check_file_version(self, bag: Ros1Bag, by_topic: dict[str, Any]) -> None:
        connection = by_topic.get("/file_version")
        if connection is None:
            return
        for _, _, raw in bag.messages([connection]):
            version = Ros1Cursor(raw, f"{self.path} /file_version").uint32("data")
            if version < _MIN_FILE_VERSION:
                raise DataError(f"{self.path}: RealSense file version {version} (librealsense 2.10 or older) is not "
                                "supported; play and record it again with a newer RealSense Viewer")

    def _stream(self, bag: Ros1Bag, by_topic: dict[str, Any], connection: Any) -> _Stream:
        prefix = connection.topic.removesuffix("/image/data")
        info = by_topic.get(f"{prefix}/info/camera_info")
        if info is None:
            raise DataError(f"{self.path}: no {prefix}/info/camera_info, so no intrinsics for {connection.topic}; "
                            "the recording is incomplete")
        camera = self._camera(bag, info)
        tfs = sorted((c for c in by_topic.values() if re.fullmatch(re.escape(prefix) + r"/tf/\d+", c.topic)),
                     key=lambda c: c.topic)
        if not tfs:
            raise DataError(f"{self.path}: no {prefix}/tf/<ref>, so no extrinsics for {connection.topic}; the "
                            "recording is incomplete")
        stream_info = by_topic.get(f"{prefix}/info")
        fps = None
        if stream_info is not None:
            for _, _, raw in bag.messages([stream_info]):
                fps = Ros1Cursor(raw, f"{self.path} {stream_info.topic}").uint32("fps") or None
        rotation, translation = self._tf(bag, tfs[0])
        return _Stream(connection.topic, connection.id, camera, (rotation, translation),
                       tfs[0].topic.rsplit("/", 1)[1], fps)

    def _only_message(self, bag: Ros1Bag, connection: Any) -> bytes:
        messages = [raw for _, _, raw in bag.messages([connection])]
        if not messages:
            raise DataError(f"{self.path}: {connection.topic} holds no message; the recording is incomplete")
        return messages[0]

    def _camera(self, bag: Ros1Bag, connection: Any) -> Camera:
        where = f"{self.path} {connection.topic}"
        cursor = Ros1Cursor(self._only_message(bag, connection), where)
        cursor.header()
        height, width = cursor.uint32("height"), cursor.uint32("width")
        model = cursor.string("distortion_model")
        coeffs = cursor.float64s(cursor.uint32("the length of D"), "D")
        K = cursor.float64s(9, "K").reshape(3, 3)
        check_image_size(where, width, height, self.max_pixels)
        with np.errstate(over="ignore"):  # the SDK keeps float32: a value beyond its range is inf, refused below
            fx, fy, ppx, ppy = K[[0, 1, 0, 1], [0, 1, 2, 2]].astype(np.float32)
            five = np.zeros(5, np.float32)
            five[:min(5, coeffs.size)] = coeffs[:5]
        check_intrinsics(np.array([[fx, 0, ppx], [0, fy, ppy], [0, 0, 1]]), where, "K (float32, as the SDK keeps it)")
        if model not in MODELS:
            raise DataError(f"{where}: distortion model {model!r} is not one of a RealSense depth or colour "
                            f"stream ({', '.join(MODELS)}); dmzoo cannot register it")
        if not np.isfinite(five).all():
            raise DataError(f"{where}: distortion coefficients D hold NaN or inf (as float32): {coeffs.tolist()}")
        return Camera(width, height, float(fx), float(fy), float(ppx), float(ppy), model,
                      tuple(float(c) for c in five))  # type: ignore[arg-type]

    def _tf(self, bag: Ros1Bag, connection: Any) -> tuple[np.ndarray, np.ndarray]:
        where = f"{self.path} {connection.topic}"
        cursor = Ros1Cursor(self._only_message(bag, connection), where)
        translation, quaternion = cursor.float64s(3, "translation"), cursor.float64s(4, "rotation")
        norm = float(np.linalg.norm(quaternion))
        with np.errstate(over="ignore"):
            metres = translation.astype(np.float32)
        if not (np.isfinite(metres).all() and abs(norm - 1) < 1e-3):
            raise DataError(f"{where}: the transform is not rigid (translation {translation.tolist()} m, quaternion "
                            f"{quaternion.tolist()} of norm {norm:g}); the recording is corrupt")
        return rotation_from_quaternion(*quaternion), metres

    def _option_units(self, bag: Ros1Bag, depth_topic: str) -> list[tuple[int, float]]:
        """(bag time, value) of the depth sensor's Depth Units option, in time order."""
        sensor = depth_topic.split("/Depth_")[0]
        topics = {f"{sensor}/option/{name}/value" for name in _DEPTH_UNITS_OPTIONS} | {f"{sensor}/property"}
        wanted = [c for c in bag.connections if c.topic in topics]
        values = []
        for connection, time_ns, raw in bag.messages(wanted):
            cursor = Ros1Cursor(raw, f"{self.path} {connection.topic}")
            if connection.topic.endswith("/property"):
                if cursor.string("key") != "Depth Units":
                    continue
                text = cursor.string("value")
                try:
                    value = float(text)
                except ValueError:
                    raise DataError(f"{cursor.where}: Depth Units is {text!r}, not a number") from None
            else:
                value = cursor.float32("data")
            if not 0 < value < math.inf:
                raise DataError(f"{cursor.where}: Depth Units is {value}; it must be positive metres per unit")
            values.append((time_ns, value))
        return values

    def _headers(self, bag: Ros1Bag, connections: dict[str, Any]) -> tuple[dict[str, list[_Message]], list[Problem]]:
        """Seq and stamp of every image of the streams ``connections`` (what -> connection), in one pass
        over the bag; an image whose header does not parse is a problem."""
        what = {connection.id: name for name, connection in connections.items()}
        messages: dict[str, list[_Message]] = {name: [] for name in connections}
        problems, ordinals = [], {}
        for connection, time_ns, raw in bag.messages(list(connections.values())):
            ordinal = ordinals[connection.id, time_ns] = ordinals.get((connection.id, time_ns), -1) + 1
            cursor = Ros1Cursor(raw, f"{self.path} {what[connection.id]} image at bag time {time_ns} ns")
            try:
                seq, stamp, _ = cursor.header()
            except DataError as error:
                problems.append(Problem("", str(error)))
                continue
            messages[what[connection.id]].append(_Message(connection.id, time_ns, ordinal, seq, stamp))
        return messages, problems

    def _tolerance(self) -> float:
        if self.max_time_difference is not None:
            return self.max_time_difference
        fps = max((s.fps for s in self._streams.values() if s.fps), default=DEFAULT_FPS)
        return 0.5 / fps

    def _pair(self, depth: list[_Message], color: list[_Message], units: list[tuple[int, float]]
              ) -> tuple[list[_Frame], list[Problem]]:
        """Each depth frame with the colour frame of nearest stamp within the tolerance."""
        tolerance = self._tolerance()
        color = sorted(color, key=lambda message: message.stamp)
        stamps = np.array([message.stamp for message in color])
        frames, problems = [], []
        unit_times = [time_ns for time_ns, _ in units]
        gaps = []
        for message in depth:
            after = int(np.searchsorted(stamps, message.stamp))
            nearest = min((i for i in (after - 1, after) if 0 <= i < len(stamps)),
                          key=lambda i: abs(stamps[i] - message.stamp))
            gap = abs(stamps[nearest] - message.stamp)
            gaps.append(gap)
            if gap >= tolerance:
                problems.append(Problem("", f"{self.path}: depth frame {message.seq} at {message.stamp:.6f} s has no "
                                            f"colour frame within {tolerance:.4g} s (the nearest is {gap:.4g} s "
                                            "away); raise max_time_difference if the streams are that far apart"))
                continue
            option = units[max(0, bisect_right(unit_times, message.time_ns) - 1)][1] if units else None
            frames.append(_Frame(f"{len(frames):06d}", message.stamp, message, color[nearest], option))
        if not frames:
            raise DataError(f"{self.path}: no colour frame lies within {tolerance:.4g} s of a depth frame (the "
                            f"closest pair is {min(gaps):.4g} s apart); raise max_time_difference if the clocks of "
                            "the streams are that far apart")
        depth_stamps = np.sort([message.stamp for message in depth])
        for message in color:
            after = int(np.searchsorted(depth_stamps, message.stamp))
            near = [abs(depth_stamps[j] - message.stamp) for j in (after - 1, after) if 0 <= j < len(depth_stamps)]
            if min(near) >= tolerance:
                problems.append(Problem("", f"{self.path}: colour frame {message.seq} at {message.stamp:.6f} s has no "
                                            f"depth frame within {tolerance:.4g} s"))
        return frames, problems

    # --- reading ----------------------------------------------------------------------------
    def _read(self, entry: _Frame) -> RealSenseFrame:
        bag = self._open()
        connections = {connection.id: connection for connection in bag.connections}
        depth_where = f"{self.path} depth frame {entry.depth.seq}"
        color_where = f"{self.path} colour frame {entry.color.seq} (for depth frame {entry.depth.seq})"
        raw_depth = bag.message(connections[entry.depth.connection], entry.depth.time_ns, entry.depth.ordinal)
        raw_color = bag.message(connections[entry.color.connection], entry.color.time_ns, entry.color.ordinal)
        depth_image = read_ros1_image(raw_depth, depth_where, self.max_pixels)
        color_image = read_ros1_image(raw_color, color_where, self.max_pixels)
        depth_camera, color_camera = self._streams["Depth"].camera, self._streams["Color"].camera
        for image, camera, where, encodings, what in (
                (depth_image, depth_camera, depth_where, _DEPTH_ENCODINGS, "depth"),
                (color_image, color_camera, color_where, _COLOR_ENCODINGS, "colour")):
            if image.encoding.lower() not in encodings:
                raise DataError(f"{where}: encoding {image.encoding!r} is not a {what} format dmzoo reads "
                                f"({', '.join(encodings)})")
            if (image.height, image.width) != (camera.height, camera.width):
                raise DataError(f"{where}: image is {image.width}x{image.height} but its camera_info says "
                                f"{camera.width}x{camera.height}; the recording is corrupt")
            if len(image.trailing) not in (0, 4):
                raise DataError(f"{where}: {len(image.trailing)} bytes follow the image data (librealsense 2.49+ "
                                "writes 4, its depth units); the message is corrupt")
        units = self._frame_units(depth_image.trailing, entry, depth_where)
        raw = image_array("mono16", depth_image.height, depth_image.width, depth_image.step, depth_image.data,
                          depth_image.is_bigendian, depth_where)
        depth = raw.astype(np.float32) * np.float32(units)  # float32, as the SDK scales before aligning
        rgb = color_image.array(color_where)
        transform = depth_to_color_transform(self._streams["Depth"].tf, self._streams["Color"].tf)
        return RealSenseFrame(rgb=rgb, depth=depth, rgb_file=color_where, depth_file=depth_where,
                              K_rgb=color_camera.K, K_depth=depth_camera.K,
                              T_rgb_from_depth=transform.astype(np.float64), depth_camera=depth_camera,
                              color_camera=color_camera)

    def _frame_units(self, trailing: bytes, entry: _Frame, where: str) -> float:
        """The metres per depth unit of one frame: the user's, the frame's own, or the option's."""
        if self.depth_units is not None:
            return self.depth_units
        if trailing:
            value = float(np.frombuffer(trailing, "<f4")[0])
            if not (value == 0 or 0 < value < math.inf):
                raise DataError(f"{where}: the frame's depth units are {value}; the message is corrupt")
            if value > 0:
                return value
        if entry.option_units is None:
            raise DataError(f"{where}: the recording gives no depth units (no Depth_Units option, property or "
                            "per-frame value); pass depth_units (metres per unit, 0.001 for D400 cameras)")
        return entry.option_units

    def register(self, native: NativeFrame, depth: np.ndarray, confidence: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """``grid="rgb"``: depth aligned to colour as ``rs.align(rs.stream.color)`` does;
        ``grid="depth"``: colour resampled onto the depth grid through the colour camera's distortion
        (see :mod:`dmzoo.data.realsense_align`)."""
        assert isinstance(native, RealSenseFrame) and native.depth_camera and native.color_camera
        transform = np.asarray(native.T_rgb_from_depth, np.float32)
        if self.grid == "rgb":
            aligned = align_depth_to_color(depth, native.depth_camera, native.color_camera, transform)
            return native.rgb, aligned, None, native.color_camera.K
        rgb = color_to_depth(native.rgb, depth, native.depth_camera, native.color_camera, transform)
        return rgb, depth, confidence, native.depth_camera.K
