"""A ROS 1 bag (format 2.0) read with rosbags, bounded and with every failure a DataError naming the file.

rosbags (the ``rosbag`` extra) parses the bag's records and index; around it, :class:`Ros1Bag`

* gives rosbags a file whose ``read(n)`` never asks for more than the bytes left in it, so a
  record claiming gigabytes cannot make Python allocate them;
* decompresses each chunk (bz2 or lz4) to at most ``max_chunk_bytes``, so a decompression bomb
  stops there;
* turns whatever rosbags raises on a damaged file (``ReaderError``, its assertions, ``KeyError``,
  ``struct.error``, ...) into one :class:`~dmzoo.data.io.DataError` line naming the file.

Messages come back as their serialised bytes; parse them with
:class:`~dmzoo.data.layouts.ros_images.Ros1Cursor` or
:func:`~dmzoo.data.layouts.ros_images.read_ros1_image`.
"""
from __future__ import annotations

import bz2
import os
import struct
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from dmzoo.data.io import DataError, _BoundedFile

_DAMAGE = (AssertionError, EOFError, IndexError, KeyError, OSError, OverflowError, RuntimeError, TypeError,
           ValueError, struct.error)
"""What rosbags and the decompressors raise on damaged bytes (besides their ``ReaderError``)."""


class _BoundedPath:
    """The path rosbags' Reader opens: the same file, as a :class:`~dmzoo.data.io._BoundedFile`."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def exists(self) -> bool:
        return self.path.exists()

    def open(self, mode: str = "rb") -> _BoundedFile:
        return _BoundedFile(self.path)

    def __str__(self) -> str:
        return os.fspath(self.path)


def _bounded(compression: str, limit: int, where: str) -> Callable[[bytes], bytes]:
    """A chunk decompressor that stops past ``limit`` bytes and refuses a cut or damaged stream."""
    import lz4.frame

    def decompress(data: bytes) -> bytes:
        decompressor = bz2.BZ2Decompressor() if compression == "bz2" else lz4.frame.LZ4FrameDecompressor()
        try:
            raw = decompressor.decompress(data, limit + 1)
        except _DAMAGE as error:
            raise DataError(f"{where}: a {compression} chunk does not decompress ({error}); the file is "
                            "corrupt") from None
        if len(raw) > limit:
            raise DataError(f"{where}: a {compression} chunk decompresses to more than {limit} bytes, more than "
                            "its messages can hold (a decompression bomb?); if the recording is real, raise "
                            "max_pixels")
        if not decompressor.eof:
            raise DataError(f"{where}: a {compression} chunk ends before its compressed stream does; the file "
                            "is truncated or corrupt")
        return raw
    return decompress


class Ros1Bag:
    """An open ROS 1 bag; ``max_chunk_bytes`` bounds each decompressed chunk; ``extra`` is the dmzoo
    extra named when rosbags is not installed.

    Not shared between processes: open one per process (a reader's file position is its own).
    """

    def __init__(self, path: Path, max_chunk_bytes: int, extra: str = "rosbag") -> None:
        try:
            from rosbags.rosbag1 import Reader, ReaderError
        except ImportError as error:
            raise DataError(f"{path}: reading a ROS bag needs rosbags; install it with `pip install "
                            f"'dmzoo[{extra}]'` (or `pip install rosbags`)") from error
        self.path = path
        self._errors: tuple[type[BaseException], ...] = (ReaderError, *_DAMAGE)
        reader = Reader(path)
        reader.path = _BoundedPath(path)
        self._call(reader.open, "the bag's header and index")
        self._reader: Any = reader
        import lz4.frame

        kinds = {bz2.decompress: "bz2", lz4.frame.decompress: "lz4"}
        for position, chunk in reader.chunks.items():
            kind = kinds.get(chunk.decompressor)
            if kind is not None:
                reader.chunks[position] = chunk._replace(decompressor=_bounded(kind, max_chunk_bytes, os.fspath(path)))

    def _call(self, function: Callable[..., Any], what: str, *args: Any) -> Any:
        try:
            return function(*args)
        except DataError:
            raise
        except self._errors as error:
            detail = str(error).splitlines()[0] if str(error) else type(error).__name__
            raise DataError(f"{self.path}: {what} cannot be read ({detail}); the bag is truncated or corrupt "
                            "(a recording cut short has no index: reindex it with `rosbag reindex`)") from None

    @property
    def connections(self) -> list[Any]:
        """rosbags' connections (``id``, ``topic``, ``msgtype``, ``msgcount``), in the bag's order."""
        return list(self._reader.connections)

    def messages(self, connections: Sequence[Any]) -> Iterator[tuple[Any, int, bytes]]:
        """(connection, bag time in ns, serialised message) of ``connections`` in time order."""
        if not connections:
            return
        iterator = self._reader.messages(connections=list(connections))
        while True:
            item = self._call(next, "a message", iterator, None)
            if item is None:
                return
            yield item

    def message(self, connection: Any, time_ns: int, ordinal: int) -> bytes:
        """The ``ordinal``-th message of ``connection`` stamped ``time_ns`` in the bag."""
        found = self._call(lambda: list(self._reader.messages(connections=[connection], start=time_ns,
                                                              stop=time_ns + 1)), f"the message of {connection.topic}")
        if ordinal >= len(found):
            raise DataError(f"{self.path}: the message of {connection.topic} at {time_ns} ns is gone; the file "
                            "changed since it was indexed")
        return found[ordinal][2]

    def close(self) -> None:
        self._reader.close()
