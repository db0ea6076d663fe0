"""Pixels of a ``sensor_msgs/Image`` message as a numpy array, by its ``encoding``."""
from __future__ import annotations

import cv2
import numpy as np

from dmzoo.data.io import DataError

#: encoding -> (numpy dtype, channels)
ENCODINGS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3), "bgr8": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4), "mono8": ("u1", 1),
    "8UC1": ("u1", 1), "8UC3": ("u1", 3), "mono16": ("u2", 1), "16UC1": ("u2", 1), "32FC1": ("f4", 1),
    "yuyv": ("u1", 2), "yuv422_yuy2": ("u1", 2),
}


def image_array(encoding: str, height: int, width: int, step: int, data: bytes | memoryview | np.ndarray,
                is_bigendian: bool, where: str) -> np.ndarray:
    """The image as (H, W) for one channel or (H, W, 3) RGB uint8 for colour encodings.

    rgb8/bgr8/rgba8/bgra8/yuyv come back as RGB (alpha dropped, YUYV converted with OpenCV's BT.601
    rule); mono8/mono16/16UC1/32FC1 as (H, W) of their own type in native byte order. ``step``
    (bytes per row) may pad rows. ``where`` names the message in errors.
    """
    if encoding not in ENCODINGS:
        raise DataError(f"{where}: image encoding {encoding!r} is not supported; dmzoo reads "
                        f"{', '.join(ENCODINGS)}")
    kind, channels = ENCODINGS[encoding]
    itemsize = np.dtype(kind).itemsize
    row = width * channels * itemsize
    if height < 1 or width < 1 or step < row:
        raise DataError(f"{where}: image header says {width}x{height} with {step} bytes per row, but a row of "
                        f"{encoding} needs {row} bytes; the message is corrupt")
    buffer = np.frombuffer(data, dtype=np.uint8) if not isinstance(data, np.ndarray) else data.reshape(-1).view(np.uint8)
    if buffer.size != step * height:
        raise DataError(f"{where}: image data is {buffer.size} bytes, but {height} rows of {step} bytes make "
                        f"{step * height}; the message is truncated or corrupt")
    rows = buffer.reshape(height, step)[:, :row]
    dtype = np.dtype(kind).newbyteorder(">" if is_bigendian else "<")
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(height, width, channels).astype(np.dtype(kind))
    if encoding in ("yuyv", "yuv422_yuy2"):
        return cv2.cvtColor(pixels, cv2.COLOR_YUV2RGB_YUYV)
    if encoding in ("bgr8", "bgra8"):
        return np.ascontiguousarray(pixels[..., 2::-1])
    if channels == 4:
        return np.ascontiguousarray(pixels[..., :3])
    return pixels[..., 0] if channels == 1 else pixels
