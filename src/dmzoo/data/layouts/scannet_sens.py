"""``scannet_sens``: ScanNet ``.sens`` files read directly (no SensReader export needed).

The root holds ``<scene>.sens`` files, or scene folders that each hold one (ScanNet's
``scans/sceneXXXX_YY/sceneXXXX_YY.sens``). Frames are named ``<scene>/<frame number>``.

The format (SensReader version 4, little-endian)::

    uint32 version (4); uint64 n + n bytes sensor name
    float32[4x4] intrinsic_color, extrinsic_color, intrinsic_depth, extrinsic_depth
    int32 color_compression_type (0 raw, 1 png, 2 jpeg), int32 depth_compression_type (0 raw_ushort, 1 zlib_ushort)
    uint32 color_width, color_height, depth_width, depth_height; float32 depth_shift (1000: mm)
    uint64 num_frames, then per frame:
        float32[4x4] camera_to_world; uint64 timestamp_color, timestamp_depth, color_size_bytes,
        depth_size_bytes; the colour bytes; the depth bytes (uint16 depth_height x depth_width)

Indexing reads the header and seeks over each frame's bytes, so it decodes nothing; a frame is
decoded only when read. The header's sizes are checked against ``max_pixels`` and its intrinsics
when indexing, and depth is inflated to at most the ``depth_height x depth_width x 2`` bytes the
header promises, so a crafted file cannot make the reader allocate more than one real frame. Colour (1296x968) and depth (640x480) differ in resolution; ScanNet's
depth is registered to colour up to that, so ``grid`` resizes one onto the other and the
intrinsics of the chosen grid's camera are used. No confidence.
"""
from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import cv2
import numpy as np

from dmzoo.data.io import DataError, open_image, check_image_size, check_intrinsics
from dmzoo.data.layouts.base import CaptureSource, NativeFrame
from dmzoo.data.sources import Problem

SENS_VERSION = 4
_MATRICES = struct.Struct("<64f")
_FORMATS = struct.Struct("<ii4IfQ")
_FRAME_HEAD = struct.Struct("<16f4Q")
COLOR_COMPRESSION = {0: "raw", 1: "png", 2: "jpeg"}
DEPTH_COMPRESSION = {0: "raw_ushort", 1: "zlib_ushort"}


@dataclass(frozen=True)
class SensHeader:
    """What a ``.sens`` file says about all its frames; intrinsics as 3x3, sizes as (H, W)."""

    path: Path
    K_color: np.ndarray
    K_depth: np.ndarray
    color_compression: int
    depth_compression: int
    color_size: tuple[int, int]
    depth_size: tuple[int, int]
    depth_shift: float
    num_frames: int


def _read_exact(handle: BinaryIO, count: int, path: Path, what: str) -> bytes:
    data = handle.read(count)
    if len(data) != count:
        raise DataError(f"{path}: file ends inside {what}; the .sens file is truncated, download it again")
    return data


def read_sens_header(handle: BinaryIO, path: Path, max_pixels: int | None = None) -> SensHeader:
    """Parse and check the header at the start of an open ``.sens`` file.

    ``max_pixels``: the most pixels the colour and the depth image may have (None:
    :data:`~dmzoo.data.io.MAX_IMAGE_PIXELS`).
    """
    (version,) = struct.unpack("<I", _read_exact(handle, 4, path, "the header"))
    if version != SENS_VERSION:
        raise DataError(f"{path}: .sens version {version}, expected {SENS_VERSION}; is this a ScanNet .sens file?")
    (name_length,) = struct.unpack("<Q", _read_exact(handle, 8, path, "the header"))
    if name_length > 1024:
        raise DataError(f"{path}: sensor name length {name_length} is implausible; the header is corrupt")
    _read_exact(handle, name_length, path, "the header")
    matrices = np.array(_MATRICES.unpack(_read_exact(handle, _MATRICES.size, path, "the header"))).reshape(4, 4, 4)
    color_type, depth_type, color_w, color_h, depth_w, depth_h, shift, count = _FORMATS.unpack(
        _read_exact(handle, _FORMATS.size, path, "the header"))
    if color_type not in COLOR_COMPRESSION or depth_type not in DEPTH_COMPRESSION:
        raise DataError(f"{path}: unsupported compression (colour {color_type}, depth {depth_type}); dmzoo reads "
                        "colour raw/png/jpeg and depth raw_ushort/zlib_ushort")
    if not 0 < shift < float("inf"):
        raise DataError(f"{path}: depth_shift is {shift}, expected the stored units per metre (1000)")
    for what, width, height in (("colour", color_w, color_h), ("depth", depth_w, depth_h)):
        try:
            check_image_size(path, width, height, max_pixels)
        except DataError as error:
            raise DataError(f"{what} size in the header: {error}") from None
    for field, matrix in (("intrinsic_color", matrices[0, :3, :3]), ("intrinsic_depth", matrices[2, :3, :3])):
        check_intrinsics(matrix, path, f"header field {field}")
    return SensHeader(path, matrices[0, :3, :3], matrices[2, :3, :3], color_type, depth_type,
                      (color_h, color_w), (depth_h, depth_w), float(shift), int(count))


@dataclass(frozen=True)
class _SensFrame:
    name: str
    header: SensHeader
    color_offset: int
    color_bytes: int
    depth_bytes: int


def index_sens(path: Path, max_pixels: int | None = None) -> tuple[list[_SensFrame], list[Problem]]:
    """The frames of one ``.sens`` file by seeking over their bytes; a truncated file keeps its whole frames."""
    frames: list[_SensFrame] = []
    with path.open("rb") as handle:
        header = read_sens_header(handle, path, max_pixels)
        size = os.fstat(handle.fileno()).st_size
        for number in range(header.num_frames):
            head = handle.read(_FRAME_HEAD.size)
            if len(head) == _FRAME_HEAD.size:
                color_bytes, depth_bytes = _FRAME_HEAD.unpack(head)[-2:]
                offset = handle.tell()
                if offset + color_bytes + depth_bytes <= size:
                    frames.append(_SensFrame(f"{path.stem}/{number}", header, offset, color_bytes, depth_bytes))
                    handle.seek(color_bytes + depth_bytes, os.SEEK_CUR)
                    continue
            return frames, [Problem(os.fspath(path), f"file ends inside frame {number} of {header.num_frames}; "
                                    "the .sens file is truncated, download it again")]
    return frames, []


def inflate_depth(data: bytes, size: tuple[int, int], where: str) -> bytes:
    """The uint16 bytes of a ``zlib_ushort`` depth image of ``size`` = (H, W), inflated to at most
    the H x W x 2 bytes expected (a zlib bomb stops there); any other length is an error."""
    expected = size[0] * size[1] * 2
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(data, expected)
        longer = bool(inflater.decompress(inflater.unconsumed_tail, 1)) if not inflater.eof else False
    except zlib.error as error:
        raise DataError(f"{where}: depth does not decompress ({error}); the file is corrupt") from error
    if longer or len(raw) != expected or not inflater.eof:
        found = f"more than {expected}" if longer else f"{len(raw)}"
        ending = "" if longer or inflater.eof else " and its zlib stream is cut short"
        raise DataError(f"{where}: depth decompresses to {found} bytes{ending}, expected {size[0]}x{size[1]}x2 = "
                        f"{expected}; the file is corrupt")
    return raw


class ScanNetSensSource(CaptureSource):
    """ScanNet ``.sens`` files (see the module doc).

    Args:
        max_pixels: the most pixels a header's colour or depth size may have; None:
            :data:`~dmzoo.data.io.MAX_IMAGE_PIXELS` (8192 x 8192, more than any sensor gives).
        **kwargs: the options of :class:`~dmzoo.data.layouts.base.CaptureSource`.
    """

    layout = "scannet_sens"

    def __init__(self, root: str | os.PathLike, *, max_pixels: int | None = None, **kwargs: Any) -> None:
        super().__init__(root, **kwargs)
        if max_pixels is not None and int(max_pixels) < 1:
            raise ValueError(f"max_pixels must be a positive pixel count, got {max_pixels}")
        self.max_pixels = None if max_pixels is None else int(max_pixels)

    def _index(self) -> tuple[list[_SensFrame], list[Problem]]:
        files = sorted(self.root.glob("*.sens")) or sorted(self.root.glob("*/*.sens"))
        if not files:
            raise DataError(f"{self.root}: no .sens files here or in its sub-folders; pass the folder holding "
                            "<scene>.sens (or ScanNet's scans/ with one folder per scene)")
        frames: list[_SensFrame] = []
        problems: list[Problem] = []
        for path in files:
            try:
                found, trouble = index_sens(path, self.max_pixels)
            except DataError as error:
                problems.append(Problem("", str(error)))
                continue
            frames += found
            problems += trouble
        return frames, problems

    def _read(self, entry: _SensFrame) -> NativeFrame:
        header = entry.header
        with header.path.open("rb") as handle:
            handle.seek(entry.color_offset)
            color_data = _read_exact(handle, entry.color_bytes, header.path, f"frame {entry.name}")
            depth_data = _read_exact(handle, entry.depth_bytes, header.path, f"frame {entry.name}")
        where = f"{header.path} frame {entry.name.rsplit('/', 1)[-1]}"
        if header.color_compression == 0:
            rgb = np.frombuffer(color_data, np.uint8)
            expected = header.color_size[0] * header.color_size[1] * 3
            if rgb.size != expected:
                raise DataError(f"{where}: raw colour has {rgb.size} bytes, expected {expected}")
            rgb = rgb.reshape(*header.color_size, 3)
        else:
            open_image(where, data=color_data, max_pixels=self.max_pixels, decode=False)  # checks the size
            bgr = cv2.imdecode(np.frombuffer(color_data, np.uint8), cv2.IMREAD_COLOR)
            if bgr is None:
                raise DataError(f"{where}: colour is not a readable {COLOR_COMPRESSION[header.color_compression]}")
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if header.depth_compression == 1:
            raw = inflate_depth(depth_data, header.depth_size, where)
        elif len(depth_data) != header.depth_size[0] * header.depth_size[1] * 2:
            raise DataError(f"{where}: raw depth has {len(depth_data)} bytes, expected {header.depth_size[0]}x"
                            f"{header.depth_size[1]}x2")
        else:
            raw = depth_data
        values = np.frombuffer(raw, "<u2")
        depth = values.reshape(header.depth_size).astype(np.float32) / np.float32(header.depth_shift)
        return NativeFrame(rgb=rgb, depth=depth, rgb_file=where, depth_file=where,
                           K_rgb=header.K_color, K_depth=header.K_depth)
