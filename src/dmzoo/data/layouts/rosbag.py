"""``rosbag``: depth and colour images that robots record, in ROS 1 ``.bag`` and ROS 2 ``.db3`` / ``.mcap`` bags.

The root is a ROS 1 bag file, a ROS 2 storage file (``.db3`` or ``.mcap``), a ROS 2 bag folder
(``metadata.yaml`` beside its storage files), or a folder holding one ROS 1 bag. Bags are read
with the pure-Python ``rosbags`` library (the ``rosbag`` extra).

* **Depth** is ``sensor_msgs/Image`` as REP 118 defines it: ``16UC1`` (or ``mono16``) in
  millimetres with 0 = no reading, or ``32FC1`` in metres with NaN = no reading (and +-Inf,
  too far or too near, also count as missing). ``compressedDepth`` ``sensor_msgs/CompressedImage``
  (image_transport's PNG of 16UC1) is read too.
* **Colour** is ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8) or a JPEG/PNG
  ``sensor_msgs/CompressedImage``. Each image topic's ``camera_info`` sibling gives its K.
* **Topics:** ``depth_topic=`` and ``color_topic=`` choose them. Otherwise they are found by
  encoding: an aligned-depth topic (realsense-ros ``aligned_depth_to_color``, or any depth topic
  in the colour image's frame) is preferred, since its depth is already on the colour grid;
  among several equal candidates the error lists them all.
* **Registration:** depth in the colour image's frame (aligned depth) is resized only. Else the
  transform between the two images' ``frame_id`` is looked up in ``/tf_static`` and ``/tf``
  (the first of each edge, composed along the tree); without one, ``extrinsics=`` (a 4x4
  colour-from-depth transform in metres, a ``.npy`` or whitespace-separated text file, or
  ``identity``) must say how the cameras sit, and the error says so. Distortion in
  ``camera_info`` is not modelled: use rectified topics (``image_rect``), as a problem line says.
* **Pairing:** each depth image takes the colour image nearest in ``header.stamp`` (the device
  time), if within ``max_time_difference`` seconds; others are problems.
* **The empty-read trap:** a ROS 2 ``metadata.yaml`` that disagrees with its storage file (a
  copied or re-recorded bag) makes readers that trust it return no messages. dmzoo reads the
  storage files themselves, counts the messages of the topics it reads and reports any
  disagreement as a problem.

Frames are named by the depth image's stamp in nanoseconds; ``time(i)`` is that stamp in seconds.
"""
from __future__ import annotations

import os
import struct
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dmzoo.data.io import DataError, check_image_size, check_intrinsics
from dmzoo.data.layouts.base import MILLIMETRES, CaptureSource, NativeFrame
from dmzoo.data.layouts.ros1_bag import Ros1Bag
from dmzoo.data.layouts.ros_images import image_array
from dmzoo.data.sources import Problem

ROS1_SUFFIXES = (".bag",)
ROS2_SUFFIXES = (".db3", ".mcap")
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
ALIGNED_MARKERS = ("aligned_depth_to_color", "aligned_depth_to_rgb", "depth_registered")
MAX_PIXELS = 4096 * 4096
"""Largest image (pixels) a message may claim; bigger ones are rejected before decoding."""


def _import_rosbags() -> Any:
    try:
        import rosbags.rosbag1
        import rosbags.rosbag2
        import rosbags.typesys
    except ImportError as error:
        raise DataError("reading ROS bags needs the rosbags library; install it with "
                        "`pip install 'dmzoo[rosbag]'` (or `pip install rosbags`)") from error
    return rosbags


@dataclass(frozen=True)
class _Topic:
    name: str
    msgtype: str
    storage: int
    """Index of the storage file that holds it."""
    connection: Any


@dataclass(frozen=True)
class _Message:
    topic: _Topic
    timestamp: int
    """The bag's receive time (ns): the key to find the message again."""
    stamp: int
    """``header.stamp`` (ns), the device time."""
    ordinal: int
    """How many messages of its topic share its bag time before it."""


@dataclass(frozen=True)
class _RosFrame:
    name: str
    time: float
    depth: _Message
    color: _Message


def _stamp(raw: bytes | memoryview, ros2: bool) -> int:
    """``header.stamp`` in ns from a serialised message whose first field is a std_msgs/Header.

    ROS 1: uint32 seq, then uint32 sec, uint32 nsec. ROS 2 CDR: a 4-byte encapsulation header,
    then int32 sec, uint32 nanosec. Both put the stamp at bytes 4..12.
    """
    if len(raw) < 12:
        raise ValueError("message is shorter than its header")
    nsec, sec = struct.unpack_from("<I", raw, 8)[0], struct.unpack_from("<i" if ros2 else "<I", raw, 4)[0]
    return sec * 1_000_000_000 + nsec


def _rotation(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The 3x3 rotation of a unit quaternion (normalised first)."""
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    if not np.isfinite(norm) or norm == 0:
        raise ValueError("quaternion is zero or not finite")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read_extrinsics(value: str | os.PathLike | np.ndarray) -> np.ndarray:
    """A 4x4 colour-from-depth rigid transform (metres) from an array, ``"identity"``, or a
    ``.npy`` / whitespace-separated text file of 16 numbers (row-major)."""
    if isinstance(value, np.ndarray):
        matrix, where = value, "extrinsics"
    elif str(value) == "identity":
        return np.eye(4)
    else:
        path = Path(value)
        where = os.fspath(path)
        if not path.is_file():
            raise DataError(f"{where}: extrinsics file does not exist; pass a .npy or text file of the 4x4 "
                            f"colour-from-depth transform in metres, or extrinsics=identity")
        try:
            matrix = np.load(path, allow_pickle=False) if path.suffix == ".npy" else np.loadtxt(path)
        except (OSError, ValueError) as error:
            raise DataError(f"{where}: not a readable 4x4 matrix ({error}); write 16 numbers, row by row") from error
    matrix = np.asarray(matrix, dtype=np.float64).reshape(-1)
    if matrix.size != 16 or not np.isfinite(matrix).all():
        raise DataError(f"{where}: extrinsics must be 16 finite numbers (a 4x4 colour-from-depth transform in "
                        f"metres), found {matrix.size}")
    matrix = matrix.reshape(4, 4)
    if not np.allclose(matrix[3], [0, 0, 0, 1]) or not np.allclose(matrix[:3, :3] @ matrix[:3, :3].T, np.eye(3),
                                                                      atol=1e-4):
        raise DataError(f"{where}: extrinsics is not a rigid transform (rotation and translation, last row "
                        f"0 0 0 1)")
    return matrix


class RosbagSource(CaptureSource):
    """Depth and colour image topics of a ROS 1 or ROS 2 bag (see the module doc).

    Args (beyond :class:`CaptureSource`'s):
        depth_topic, color_topic: the image topics; None finds them (see the module doc).
        max_time_difference: largest gap (s) between a depth image's and its colour image's stamps.
        extrinsics: the colour-from-depth transform where the bag has none (see the module doc).

    The default grid is ``"rgb"``: depth onto the colour camera, as ROS's aligned-depth topics are.
    """

    layout = "rosbag"
    recording_file = True
    default_grid = "rgb"

    def __init__(self, root: str | os.PathLike, *, depth_topic: str | None = None, color_topic: str | None = None,
                 max_time_difference: float = 0.02, extrinsics: str | os.PathLike | np.ndarray | None = None,
                 **options: Any) -> None:
        super().__init__(root, **options)
        if not max_time_difference >= 0:
            raise ValueError(f"max_time_difference must be >= 0 seconds, got {max_time_difference}")
        self.depth_topic, self.color_topic = depth_topic, color_topic
        self.max_time_difference = float(max_time_difference)
        self.extrinsics = None if extrinsics is None else read_extrinsics(extrinsics)
        self._files = self._storage_files()
        self._readers: list[Any] | None = None
        self._stores: dict[int, Any] = {}
        self._pid: int | None = None
        self._K: dict[str, np.ndarray | None] = {}
        self._T: np.ndarray | None = None
        self._registered = False

    # --- files ----------------------------------------------------------------------------------
    def _storage_files(self) -> list[Path]:
        root = self.root
        if root.is_file():
            if root.suffix not in ROS1_SUFFIXES + ROS2_SUFFIXES:
                raise DataError(f"{root}: not a ROS bag (expected .bag, .db3 or .mcap); pass the bag the robot recorded")
            return [root]
        storage = sorted(p for p in root.iterdir() if p.is_file() and p.suffix in ROS2_SUFFIXES)
        if (root / "metadata.yaml").is_file() or storage:
            if not storage:
                raise DataError(f"{root}: ROS 2 bag folder has metadata.yaml but no .db3 or .mcap storage file; "
                                f"copy the storage files beside it")
            return storage
        bags = sorted(p for p in root.iterdir() if p.is_file() and p.suffix in ROS1_SUFFIXES)
        if len(bags) != 1:
            found = ", ".join(p.name for p in bags) or "none"
            raise DataError(f"{root}: expected one ROS 1 .bag or a ROS 2 bag folder (metadata.yaml + .db3/.mcap), "
                            f"found .bag files: {found}; pass the bag itself")
        return bags

    def _fail(self, what: str) -> DataError:
        return DataError(f"{self.root}: {what}")

    def _open(self) -> list[Any]:
        """One open reader per storage file: :class:`~dmzoo.data.layouts.ros1_bag.Ros1Bag` (bounded) for
        ROS 1, rosbags' storage reader for ROS 2."""
        if self._readers is None or self._pid != os.getpid():
            rosbags = _import_rosbags()
            readers = []
            for path in self._files:
                if path.suffix in ROS1_SUFFIXES:
                    readers.append(Ros1Bag(path, max_chunk_bytes=8 * MAX_PIXELS + (1 << 20)))
                    continue
                reader = rosbags.rosbag2.Reader(path)
                try:
                    reader.open()
                except Exception as error:  # rosbags raises its own, sqlite, struct and OS errors on bad files
                    raise DataError(f"{path}: not a readable ROS bag ({type(error).__name__}: {error}); the "
                                    f"recording is truncated or corrupt") from error
                readers.append(reader)
            self._readers, self._pid = readers, os.getpid()
        return self._readers

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_readers"], state["_pid"], state["_stores"] = None, None, {}
        return state

    def _typestore(self, storage: int) -> Any:
        """The message types of storage file ``storage``: ROS 1 Noetic's or ROS 2 Humble's, with the
        definitions the bag embeds (ROS 1 always, ROS 2 mostly) registered over them."""
        if storage not in self._stores:
            typesys = _import_rosbags().typesys
            path = self._files[storage]
            store = typesys.get_typestore(typesys.Stores.ROS1_NOETIC if path.suffix in ROS1_SUFFIXES
                                          else typesys.Stores.ROS2_HUMBLE)
            for connection in self._open()[storage].connections:
                msgdef = getattr(connection, "msgdef", None)
                if (connection.msgtype in (IMAGE, COMPRESSED, CAMERA_INFO, TF) and msgdef is not None
                        and getattr(msgdef.format, "name", "") == "MSG" and msgdef.data):
                    try:
                        store.register(typesys.get_types_from_msg(msgdef.data, connection.msgtype))
                    except Exception:  # a definition at odds with the base store: the base store's stands
                        continue
            self._stores[storage] = store
        return self._stores[storage]

    def _deserialize(self, topic: _Topic, raw: bytes | memoryview) -> Any:
        path = self._files[topic.storage]
        store = self._typestore(topic.storage)
        try:
            if path.suffix in ROS1_SUFFIXES:
                return store.deserialize_ros1(raw, topic.msgtype)
            return store.deserialize_cdr(raw, topic.msgtype)
        except Exception as error:  # the deserialisers raise several kinds on malformed bytes
            raise DataError(f"{path}: a {topic.msgtype} message on {topic.name} is malformed "
                            f"({type(error).__name__}: {error}); the bag is corrupt") from error

    def _messages(self, topic: _Topic) -> Iterator[tuple[int, bytes]]:
        """(bag time in ns, serialised message) of ``topic`` in bag-time order."""
        reader = self._open()[topic.storage]
        if isinstance(reader, Ros1Bag):
            for _, timestamp, raw in reader.messages([topic.connection]):
                yield timestamp, raw
            return
        try:
            for _, timestamp, raw in reader.messages([topic.connection]):
                yield timestamp, raw
        except Exception as error:  # rosbags, sqlite3 and the mcap decompressors raise several kinds
            raise DataError(f"{self._files[topic.storage]}: messages on {topic.name} cannot be read "
                            f"({type(error).__name__}: {error}); the bag is truncated or corrupt") from error

    def _topics(self) -> dict[str, list[_Topic]]:
        topics: dict[str, list[_Topic]] = {}
        for index, reader in enumerate(self._open()):
            for connection in reader.connections:
                topics.setdefault(connection.topic, []).append(
                    _Topic(connection.topic, connection.msgtype, index, connection))
        return topics

    def _first(self, topics: list[_Topic]) -> Any | None:
        for topic in topics:
            for _, raw in self._messages(topic):
                return self._deserialize(topic, raw)
        return None

    # --- topics ---------------------------------------------------------------------------------
    def _kind(self, topics: list[_Topic]) -> tuple[str, Any] | None:
        """("depth" | "color", first message) of an image topic, or None."""
        msgtype = topics[0].msgtype
        if msgtype not in (IMAGE, COMPRESSED):
            return None
        message = self._first(topics)
        if message is None:
            return None
        if msgtype == IMAGE:
            kind = ("depth" if message.encoding in DEPTH_ENCODINGS
                    else "color" if message.encoding in COLOR_ENCODINGS else None)
        else:
            kind = "depth" if "compressedDepth" in message.format else "color"
        return None if kind is None else (kind, message)

    def _choose(self, topics: dict[str, list[_Topic]]) -> tuple[str, str, Any, Any]:
        wanted = {"depth": self.depth_topic, "color": self.color_topic}
        for kind, name in wanted.items():
            if name is not None and name not in topics:
                raise self._fail(f"has no topic {name!r} ({kind}_topic); its image topics: "
                                 f"{', '.join(t for t in topics if topics[t][0].msgtype in (IMAGE, COMPRESSED)) or 'none'}")
        found: dict[str, dict[str, Any]] = {"depth": {}, "color": {}}
        for name, group in sorted(topics.items()):
            if name in wanted.values() or None in wanted.values():
                kind = self._kind(group)
                if kind is not None:
                    found[kind[0]][name] = kind[1]
        chosen: dict[str, str] = {}
        for kind in ("color", "depth"):
            name = wanted[kind]
            if name is not None:
                if name not in found[kind]:
                    raise self._fail(f"topic {name!r} ({kind}_topic) does not hold {kind} images "
                                     f"(expected {', '.join(DEPTH_ENCODINGS if kind == 'depth' else COLOR_ENCODINGS)})")
                chosen[kind] = name
                continue
            candidates = sorted(found[kind])
            if kind == "depth" and len(candidates) > 1:
                color_frame = found["color"][chosen["color"]].header.frame_id
                aligned = [c for c in candidates if any(m in c for m in ALIGNED_MARKERS)
                           or found[kind][c].header.frame_id == color_frame]
                candidates = aligned if len(aligned) == 1 else candidates
            if kind == "color" and len(candidates) > 1:
                raw = [c for c in candidates if found[kind][c].__msgtype__ == IMAGE]
                candidates = raw if len(raw) == 1 else candidates
            if len(candidates) != 1:
                what = "none" if not candidates else ", ".join(candidates)
                raise self._fail(f"cannot tell which topic holds the {kind} images (candidates: {what}); pass "
                                 f"{kind}_topic=<topic> (-o {kind}_topic=... on the command line)")
            chosen[kind] = candidates[0]
        return chosen["depth"], chosen["color"], found["depth"][chosen["depth"]], found["color"][chosen["color"]]

    def _camera_info(self, topics: dict[str, list[_Topic]], image_topic: str) -> tuple[np.ndarray | None, str]:
        """The K of ``image_topic``'s camera_info sibling and a note on its distortion."""
        namespace = image_topic.rsplit("/", 1)[0]
        names = [f"{namespace}/camera_info"]
        if image_topic.endswith("/compressed") or image_topic.endswith("/compressedDepth"):
            names.append(f"{namespace.rsplit('/', 1)[0]}/camera_info")
        for name in names:
            if name in topics and topics[name][0].msgtype == CAMERA_INFO:
                info = self._first(topics[name])
                if info is None:
                    continue
                K = check_intrinsics(np.asarray(info.k if hasattr(info, "k") else info.K, dtype=np.float64).reshape(3, 3),
                                     f"{self.root} topic {name}", "K")
                D = np.asarray(info.d if hasattr(info, "d") else info.D, dtype=np.float64)
                note = ""
                if D.size and np.abs(D).max() > 0:
                    note = (f"{name} gives {info.distortion_model} distortion, which dmzoo does not model: "
                            f"registration and point clouds use K alone; use a rectified topic (image_rect) "
                            f"for exact geometry")
                return K, note
        return None, ""

    def _transforms(self, topics: dict[str, list[_Topic]]) -> dict[tuple[str, str], np.ndarray]:
        """(parent, child) -> T_parent_from_child, the first of each edge in /tf_static then /tf."""
        edges: dict[tuple[str, str], np.ndarray] = {}
        for name in ("/tf_static", "/tf"):
            for topic in topics.get(name, []):
                if topic.msgtype != TF:
                    continue
                for _, raw in self._messages(topic):
                    for stamped in self._deserialize(topic, raw).transforms:
                        key = (stamped.header.frame_id.lstrip("/"), stamped.child_frame_id.lstrip("/"))
                        if key in edges:
                            continue
                        t, q = stamped.transform.translation, stamped.transform.rotation
                        T = np.eye(4)
                        T[:3, :3] = _rotation(q.x, q.y, q.z, q.w)
                        T[:3, 3] = (t.x, t.y, t.z)
                        edges[key] = T
        return edges

    @staticmethod
    def _chain(edges: dict[tuple[str, str], np.ndarray], target: str, source: str) -> np.ndarray | None:
        """T_target_from_source along the tree of ``edges``, or None when they are not connected."""
        graph: dict[str, list[tuple[str, np.ndarray]]] = {}
        for (parent, child), T in edges.items():
            graph.setdefault(child, []).append((parent, T))
            graph.setdefault(parent, []).append((child, np.linalg.inv(T)))
        reached = {source: np.eye(4)}
        queue = deque([source])
        while queue:
            frame = queue.popleft()
            for neighbour, T in graph.get(frame, []):
                if neighbour not in reached:
                    reached[neighbour] = T @ reached[frame]
                    queue.append(neighbour)
        return reached.get(target)

    # --- CaptureSource --------------------------------------------------------------------------
    def _index(self) -> tuple[list[_RosFrame], list[Problem]]:
        topics = self._topics()
        problems: list[Problem] = []
        depth_name, color_name, depth_first, color_first = self._choose(topics)
        for name in (depth_name, color_name):
            K, note = self._camera_info(topics, name)
            self._K[name] = K
            if note:
                problems.append(Problem(os.fspath(self.root), note))
        self._depth_name, self._color_name = depth_name, color_name
        depth_frame = depth_first.header.frame_id.lstrip("/")
        color_frame = color_first.header.frame_id.lstrip("/")
        self._registered = (any(m in depth_name for m in ALIGNED_MARKERS) or depth_frame == color_frame)
        if not self._registered:
            self._T = self.extrinsics
            if self._T is None:
                self._T = self._chain(self._transforms(topics), color_frame, depth_frame)
            if self._T is None:
                raise self._fail(f"depth ({depth_name}, frame {depth_frame!r}) and colour ({color_name}, frame "
                                 f"{color_frame!r}) are separate cameras and the bag holds no transform between "
                                 f"their frames (/tf_static, /tf); pass the colour-from-depth transform with "
                                 f"extrinsics=FILE (a 4x4 matrix in metres; --extrinsics FILE on the command line)")
            if self._K[depth_name] is None or self._K[color_name] is None:
                missing = depth_name if self._K[depth_name] is None else color_name
                raise self._fail(f"{missing} has no camera_info beside it, which registering depth onto colour "
                                 f"needs; record the camera_info topics too")
        depth = self._stamps(topics[depth_name])
        color = self._stamps(topics[color_name])
        problems[:0] = self._count_check({depth_name: len(depth), color_name: len(color)})
        frames = self._pair(depth, color, problems)
        return frames, problems

    def _count_check(self, held: dict[str, int]) -> list[Problem]:
        """Problems where a ROS 2 folder's metadata.yaml disagrees with the messages its storage files
        hold on the topics read (``held``: topic -> count, from indexing them)."""
        metadata = self.root / "metadata.yaml" if self.root.is_dir() else None
        if metadata is None or not metadata.is_file():
            return []
        try:
            from ruamel.yaml import YAML

            info = YAML(typ="safe").load(metadata.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            declared = {entry["topic_metadata"]["name"]: int(entry["message_count"])
                        for entry in info["topics_with_message_count"]}
            listed = {Path(name).name for name in info.get("relative_file_paths", [])}
        except Exception as error:  # YAML errors, missing keys, wrong types
            return [Problem(os.fspath(metadata), f"is not a readable rosbag2 metadata file ({type(error).__name__}: "
                                                 f"{error}); dmzoo reads the storage files without it")]
        problems = []
        unlisted = sorted(p.name for p in self._files if p.name not in listed)
        if unlisted:
            problems.append(Problem(os.fspath(metadata), f"does not list {', '.join(unlisted)}; dmzoo reads them anyway"))
        for name, count in sorted(held.items()):
            if declared.get(name, 0) != count:
                problems.append(Problem(os.fspath(metadata), f"says {declared.get(name, 0)} messages on {name}, the "
                                                             f"storage files hold {count}; dmzoo reads the storage files"))
        return problems

    def _stamps(self, group: list[_Topic]) -> list[_Message]:
        ros2 = [self._files[topic.storage].suffix in ROS2_SUFFIXES for topic in group]
        messages = []
        for topic, is_ros2 in zip(group, ros2):
            previous, ordinal = None, 0
            for timestamp, raw in self._messages(topic):
                ordinal = ordinal + 1 if timestamp == previous else 0
                previous = timestamp
                try:
                    stamp = _stamp(raw, is_ros2)
                except ValueError as error:
                    raise DataError(f"{self._files[topic.storage]}: a message on {topic.name} at {timestamp} ns: "
                                    f"{error}; the bag is corrupt") from error
                messages.append(_Message(topic, timestamp, stamp, ordinal))
        return sorted(messages, key=lambda message: message.stamp)

    def _pair(self, depth: list[_Message], color: list[_Message], problems: list[Problem]) -> list[_RosFrame]:
        if not color:
            raise self._fail(f"topic {self._color_name} holds no colour images")
        stamps = np.array([message.stamp for message in color], dtype=np.int64)
        limit = int(round(self.max_time_difference * 1e9))
        frames = []
        for message in depth:
            position = int(np.searchsorted(stamps, message.stamp))
            near = [i for i in (position - 1, position) if 0 <= i < len(stamps)]
            best = min(near, key=lambda i: abs(int(stamps[i]) - message.stamp))
            gap = abs(int(stamps[best]) - message.stamp)
            if gap > limit:
                problems.append(Problem(os.fspath(self.root), f"depth image at {message.stamp} ns on {self._depth_name} "
                                        f"has no colour image within {self.max_time_difference} s (nearest "
                                        f"{gap / 1e9:.3f} s away); raise max_time_difference to pair it"))
                continue
            frames.append(_RosFrame(str(message.stamp), message.stamp / 1e9, message, color[best]))
        return frames

    def _message(self, message: _Message) -> Any:
        """The deserialised message of an index entry, found again by its bag time and ordinal."""
        reader = self._open()[message.topic.storage]
        path = self._files[message.topic.storage]
        if isinstance(reader, Ros1Bag):
            raw = reader.message(message.topic.connection, message.timestamp, message.ordinal)
        else:
            try:
                found = [raw for _, _, raw in reader.messages([message.topic.connection], start=message.timestamp,
                                                               stop=message.timestamp + 1)]
            except Exception as error:
                raise DataError(f"{path}: the message on {message.topic.name} at {message.timestamp} ns cannot be "
                                f"read ({type(error).__name__}: {error}); the bag is corrupt") from error
            if message.ordinal >= len(found):
                raise DataError(f"{path}: the message on {message.topic.name} at {message.timestamp} ns is gone; "
                                f"the bag changed after it was indexed")
            raw = found[message.ordinal]
        return self._deserialize(message.topic, raw)

    def _image(self, message: _Message, depth: bool) -> np.ndarray:
        where = f"{self._files[message.topic.storage]} {message.topic.name} at {message.stamp} ns"
        msg = self._message(message)
        if message.topic.msgtype == COMPRESSED:
            return _compressed(msg, where, depth)
        check_image_size(where, int(msg.width), int(msg.height), MAX_PIXELS)
        array = image_array(msg.encoding, int(msg.height), int(msg.width), int(msg.step), msg.data,
                            bool(msg.is_bigendian), where)
        if not depth:
            return array
        if msg.encoding == "32FC1":
            return np.where(np.isfinite(array) & (array > 0), array, np.float32(0)).astype(np.float32)
        return array.astype(np.float32) / np.float32(MILLIMETRES)

    def _read(self, entry: _RosFrame) -> NativeFrame:
        depth = self._image(entry.depth, depth=True)
        rgb = self._image(entry.color, depth=False)
        if rgb.ndim == 2:
            rgb = np.repeat(rgb[..., None], 3, axis=2)
        return NativeFrame(rgb=np.ascontiguousarray(rgb[..., :3]), depth=depth,
                           rgb_file=f"{self._files[entry.color.topic.storage]} {self._color_name} {entry.color.stamp}",
                           depth_file=f"{self._files[entry.depth.topic.storage]} {self._depth_name} {entry.depth.stamp}",
                           K_rgb=self._K.get(self._color_name), K_depth=self._K.get(self._depth_name),
                           T_rgb_from_depth=None if self._registered else self._T)


def _compressed(msg: Any, where: str, depth: bool) -> np.ndarray:
    """Decode a CompressedImage: JPEG/PNG colour, or image_transport's compressedDepth PNG (16UC1 mm)."""
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if depth:
        if "16UC1" not in msg.format or "png" not in msg.format.lower():
            raise DataError(f"{where}: compressedDepth format {msg.format!r} is not supported; dmzoo reads "
                            f"'16UC1; compressedDepth png' (record depth raw, or with the png codec)")
        data = data[12:]  # image_transport's ConfigHeader: int32 format, float32 depthQuantA, depthQuantB
    if data.size < 8:
        raise DataError(f"{where}: compressed image is {data.size} bytes, too short to be an image; the bag is corrupt")
    size = _png_size(bytes(data[:24])) if bytes(data[:4]) == b"\x89PNG" else _jpeg_size(data)
    if size is None:
        raise DataError(f"{where}: compressed image ({msg.format}) has no PNG or JPEG frame header; the bag is corrupt")
    check_image_size(where, size[1], size[0], MAX_PIXELS)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED if depth else cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{where}: compressed image ({msg.format}) cannot be decoded; the bag is corrupt")
    if depth:
        if image.dtype != np.uint16 or image.ndim != 2:
            raise DataError(f"{where}: compressedDepth PNG is not 16-bit single-channel; it cannot be 16UC1 depth")
        return image.astype(np.float32) / np.float32(MILLIMETRES)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _jpeg_size(data: np.ndarray) -> tuple[int, int] | None:
    """(H, W) from a JPEG's start-of-frame marker (segments skipped by their lengths), or None."""
    head = data.tobytes()
    position = 2
    while position + 9 <= len(head) and head[position] == 0xFF:
        marker, length = head[position + 1], struct.unpack(">H", head[position + 2:position + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height, width = struct.unpack(">HH", head[position + 5:position + 9])
            return int(height), int(width)
        position += 2 + length
    return None


def _png_size(header: bytes) -> tuple[int, int] | None:
    """(H, W) from a PNG's IHDR, or None when the header is too short."""
    if len(header) < 24:
        return None
    width, height = struct.unpack(">II", header[16:24])
    return int(height), int(width)
