"""``sensor_msgs/Image`` for readers of ROS bags: the ROS 1 message bytes and the pixel encodings.

ROS 1 serialises a message as its fields in order, little-endian: ``uint32``/``float64`` as their
bytes, ``time`` as ``uint32 sec, uint32 nsec``, a ``string`` or ``uint8[]`` as a ``uint32``
length and that many bytes. An Image is::

    std_msgs/Header header   (uint32 seq, time stamp, string frame_id)
    uint32 height, uint32 width, string encoding, uint8 is_bigendian, uint32 step
    uint8[] data             (height rows of step bytes)

:class:`Ros1Cursor` reads such fields with every length checked against the bytes left, so a
crafted message cannot make a reader allocate more than the message holds;
:func:`read_ros1_image` parses an Image without copying its pixels (the bytes after ``data``
are kept: librealsense 2.49+ appends a float32 there) and :func:`image_array` decodes the
pixels. Encodings (case-insensitive, since librealsense writes some in upper case):

=============================  ===========================  =============================
encoding                       bytes per pixel              array returned
=============================  ===========================  =============================
``rgb8``, ``bgr8``             3                            (H, W, 3) uint8 RGB
``rgba8``, ``bgra8``           4                            (H, W, 3) uint8 RGB (alpha dropped)
``yuyv`` (``yuv422_yuy2``)     2 (Y0 U Y1 V per two pixels) (H, W, 3) uint8 RGB
``uyvy`` (``yuv422``)          2 (U Y0 V Y1 per two pixels) (H, W, 3) uint8 RGB
``mono8``, ``8UC1``            1                            (H, W) uint8
``mono16``, ``16UC1``          2                            (H, W) uint16
``32FC1``                      4                            (H, W) float32
=============================  ===========================  =============================

YUV 4:2:2 becomes RGB by BT.601 studio swing in integers, exactly as librealsense's
``rs.yuy_decoder`` does in the x86-64 SDK (its SSSE3 ``unpack_yuy2``, checked against
pyrealsense2 2.59): with ``c = Y - 16``, ``d = U - 128``, ``e = V - 128`` and ``f(x) = floor(x / 256)``,
``R = f(298c) + f(409e)``, ``G = f(298c) - f(100d) - f(208e)``, ``B = f(298c) + f(516d)``, each
clamped to 0..255. (librealsense's plain C++ version rounds the sum once instead,
``(298c + 409e + 128) >> 8``, and differs by up to 2 levels; OpenCV's ``COLOR_YUV2RGB_YUYV`` by
up to 20.)
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from dmzoo.data.io import DataError, check_image_size

_YUV = ("yuyv", "uyvy")
ENCODINGS: dict[str, tuple[int, str]] = {
    "rgb8": (3, "rgb8"), "bgr8": (3, "bgr8"), "rgba8": (4, "rgba8"), "bgra8": (4, "bgra8"),
    "yuyv": (2, "yuyv"), "yuv422_yuy2": (2, "yuyv"), "uyvy": (2, "uyvy"), "yuv422": (2, "uyvy"),
    "mono8": (1, "mono8"), "8uc1": (1, "mono8"), "mono16": (2, "mono16"), "16uc1": (2, "mono16"),
    "32fc1": (4, "32fc1"),
}
"""Lower-case encoding name -> (bytes per pixel, the canonical name of its layout)."""
_ENCODING_NAMES = "rgb8, bgr8, rgba8, bgra8, yuyv, yuv422_yuy2, uyvy, yuv422, mono8, 8UC1, mono16, 16UC1, 32FC1"
_U32, _U8, _F32, _F64 = struct.Struct("<I"), struct.Struct("<B"), struct.Struct("<f"), struct.Struct("<d")


class Ros1Cursor:
    """Reads ROS 1 serialised fields from ``data`` in order; ``where`` names the message in errors."""

    def __init__(self, data: bytes | memoryview, where: str) -> None:
        self.data = memoryview(data).cast("B")
        self.offset = 0
        self.where = where

    @property
    def remaining(self) -> int:
        return len(self.data) - self.offset

    def take(self, count: int, field: str) -> memoryview:
        """The next ``count`` bytes (no copy), or DataError when the message ends before them."""
        if count > self.remaining:
            raise DataError(f"{self.where}: message ends inside {field} ({count} bytes announced, "
                            f"{self.remaining} left); the file is truncated or corrupt")
        start, self.offset = self.offset, self.offset + count
        return self.data[start:self.offset]

    def uint8(self, field: str) -> int:
        return _U8.unpack(self.take(1, field))[0]

    def uint32(self, field: str) -> int:
        return _U32.unpack(self.take(4, field))[0]

    def float32(self, field: str) -> float:
        return _F32.unpack(self.take(4, field))[0]

    def float64s(self, count: int, field: str) -> np.ndarray:
        return np.frombuffer(self.take(8 * count, field), "<f8").astype(np.float64)

    def time(self, field: str) -> tuple[int, int]:
        """A ROS ``time``: (seconds, nanoseconds)."""
        return self.uint32(f"{field}.sec"), self.uint32(f"{field}.nsec")

    def blob(self, field: str) -> memoryview:
        """A length-prefixed ``uint8[]`` (no copy)."""
        return self.take(self.uint32(f"the length of {field}"), field)

    def header(self, field: str = "header") -> tuple[int, float, str]:
        """A ``std_msgs/Header``: (seq, stamp in seconds, frame_id)."""
        seq = self.uint32(f"{field}.seq")
        sec, nsec = self.time(f"{field}.stamp")
        return seq, sec + nsec / 1e9, self.string(f"{field}.frame_id")

    def string(self, field: str) -> str:
        raw = self.blob(field)
        try:
            return str(raw, "utf-8")
        except UnicodeDecodeError:
            raise DataError(f"{self.where}: {field} is not UTF-8 text; the file is corrupt") from None


@dataclass(frozen=True)
class RosImage:
    """A parsed ``sensor_msgs/Image``: ``stamp`` in seconds, ``data`` its pixel bytes (a view into
    the message), ``trailing`` the bytes after ``data`` (none in a standard message)."""

    seq: int
    stamp: float
    frame_id: str
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: memoryview
    trailing: bytes

    def array(self, where: str) -> np.ndarray:
        """The decoded pixels (see :func:`image_array`)."""
        return image_array(self.encoding, self.height, self.width, self.step, self.data, self.is_bigendian, where)


def read_ros1_image(raw: bytes | memoryview, where: str, max_pixels: int | None = None) -> RosImage:
    """Parse one ROS 1 serialised Image and check its sizes (:func:`check_image`) without decoding it."""
    cursor = Ros1Cursor(raw, where)
    seq, stamp, frame_id = cursor.header()
    height, width = cursor.uint32("height"), cursor.uint32("width")
    encoding = cursor.string("encoding")
    is_bigendian, step = cursor.uint8("is_bigendian"), cursor.uint32("step")
    check_image(encoding, height, width, step, None, where, max_pixels)
    data = cursor.blob("data")
    check_image(encoding, height, width, step, len(data), where, max_pixels)
    return RosImage(seq, stamp, frame_id, height, width, encoding, is_bigendian, step, data,
                    bytes(cursor.take(cursor.remaining, "the trailing bytes")))


def bytes_per_pixel(encoding: str, where: str) -> int:
    """The bytes per pixel of ``encoding``, or DataError naming the encodings dmzoo decodes."""
    known = ENCODINGS.get(encoding.lower())
    if known is None:
        raise DataError(f"{where}: image encoding {encoding!r} is not one dmzoo decodes; it reads "
                        f"{_ENCODING_NAMES}")
    return known[0]


def check_image(encoding: str, height: int, width: int, step: int, data_length: int | None, where: str,
                max_pixels: int | None = None) -> None:
    """Raise naming ``where`` unless an Image's fields describe its bytes.

    The size must be positive and at most ``max_pixels`` (None:
    :data:`~dmzoo.data.io.MAX_IMAGE_PIXELS`), a row (``step`` bytes) must hold ``width`` pixels of
    the encoding (rows may be padded), and ``data`` must be ``height`` rows exactly
    (``data_length`` None skips that check, for a header read before its data).
    """
    check_image_size(where, width, height, max_pixels)
    per_pixel = bytes_per_pixel(encoding, where)
    canonical = ENCODINGS[encoding.lower()][1]
    if canonical in _YUV and width % 2:
        raise DataError(f"{where}: {encoding} image is {width} pixels wide; YUV 4:2:2 rows hold pixel pairs, "
                        "so the width must be even; the file is corrupt")
    if step < width * per_pixel:
        raise DataError(f"{where}: step is {step} bytes but a row of {width} {encoding} pixels needs "
                        f"{width * per_pixel}; the file is corrupt")
    if data_length is not None and data_length != step * height:
        raise DataError(f"{where}: image data has {data_length} bytes but height x step = {height} x {step} = "
                        f"{step * height}; the file is truncated or corrupt")


def image_array(encoding: str, height: int, width: int, step: int, data: bytes | memoryview, is_bigendian: int,
                where: str) -> np.ndarray:
    """Decode an Image's pixel bytes (see the module doc for what each encoding becomes).

    The arguments are the message's fields; ``where`` names it in errors. The sizes are checked
    first (:func:`check_image`), so any defect is a :class:`~dmzoo.data.io.DataError` and no
    array is larger than ``data``. The array owns its memory.
    """
    check_image(encoding, height, width, step, len(data), where)
    per_pixel, canonical = ENCODINGS[encoding.lower()]
    rows = np.frombuffer(data, np.uint8).reshape(height, step)[:, :width * per_pixel]
    if canonical in ("mono16", "32fc1"):
        dtype = np.dtype(np.uint16 if canonical == "mono16" else np.float32).newbyteorder(">" if is_bigendian else "<")
        return np.ascontiguousarray(rows).view(dtype).reshape(height, width).astype(dtype.newbyteorder("="))
    pixels = rows.reshape(height, width, per_pixel) if per_pixel > 1 else rows
    if canonical == "mono8":
        return np.ascontiguousarray(pixels)
    if canonical in _YUV:
        return _yuv422_to_rgb(pixels, luma_first=canonical == "yuyv")
    order = {"rgb8": [0, 1, 2], "rgba8": [0, 1, 2], "bgr8": [2, 1, 0], "bgra8": [2, 1, 0]}[canonical]
    return np.ascontiguousarray(pixels[..., order])


def _yuv422_to_rgb(pixels: np.ndarray, luma_first: bool) -> np.ndarray:
    """(H, W, 2) YUYV (``luma_first``) or UYVY bytes -> (H, W, 3) RGB by librealsense's integer rule."""
    luma, chroma = (pixels[..., 0], pixels[..., 1]) if luma_first else (pixels[..., 1], pixels[..., 0])
    c = (luma.astype(np.int32) - 16) * 298 >> 8
    d = np.repeat(chroma[:, 0::2].astype(np.int32) - 128, 2, axis=1)  # U is the chroma byte of even pixels
    e = np.repeat(chroma[:, 1::2].astype(np.int32) - 128, 2, axis=1)  # V that of odd ones
    rgb = np.stack([c + (409 * e >> 8), c - (100 * d >> 8) - (208 * e >> 8), c + (516 * d >> 8)], axis=-1)
    return np.clip(rgb, 0, 255).astype(np.uint8)
