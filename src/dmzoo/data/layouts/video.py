"""Random access to the frames of a video file by index, with PyAV (the ``video`` extra).

A requested frame is reached by seeking to the keyframe at or before it and decoding forward;
a request a little ahead of the last one decodes on from there instead, so reading a capture in
order (or with a small stride) decodes every frame once and never the whole video per frame.
Frame ``i`` is the frame whose timestamp is ``i / fps`` after the stream's start.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dmzoo.data.io import DataError

DECODE_AHEAD_FRAMES = 30
"""A request at most this many frames past the last one decodes on instead of seeking."""


def _import_av() -> Any:
    try:
        import av
    except ImportError as error:
        raise DataError("reading rgb.mp4 needs PyAV; install it with `pip install 'dmzoo[video]'` "
                        "(or `pip install av`)") from error
    return av


class VideoFrames:
    """The frames of ``path`` as (H, W, 3) uint8 RGB arrays; opened lazily in each process."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._container: Any = None
        self._pid: int | None = None
        self._decoder: Iterator[Any] | None = None
        self._next_index = 0

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_container"], state["_pid"], state["_decoder"] = None, None, None
        return state

    def _fail(self, problem: str) -> DataError:
        return DataError(f"{self.path}: {problem}; the video is truncated or corrupt, re-export the capture")

    def _stream(self) -> Any:
        if self._container is None or self._pid != os.getpid():
            av = _import_av()
            if not self.path.is_file():
                raise DataError(f"{self.path}: video does not exist; the capture's colour frames are this file")
            try:
                self._container = av.open(os.fspath(self.path))
            except (av.FFmpegError, OSError) as error:
                raise self._fail(f"not a readable video ({error})") from error
            if not self._container.streams.video:
                raise self._fail("has no video stream")
            self._pid, self._decoder = os.getpid(), None
        return self._container.streams.video[0]

    @property
    def size(self) -> tuple[int, int]:
        """(H, W) of the frames, from the stream header."""
        stream = self._stream()
        return int(stream.codec_context.height), int(stream.codec_context.width)

    @property
    def frame_count(self) -> int | None:
        """The frame count the container declares, or None when it does not say."""
        return int(self._stream().frames) or None

    def _index_of(self, stream: Any, pts: int) -> int:
        start = stream.start_time or 0
        return int(round(float((pts - start) * stream.time_base * stream.average_rate)))

    def frame(self, index: int, size: tuple[int, int] | None = None) -> np.ndarray:
        """Decode frame ``index`` (0-based) as RGB, area-resized to ``size`` = (H, W) when given
        (FFmpeg's scaler converts and shrinks in one pass, cheaper than converting at full size)."""
        av = _import_av()
        stream = self._stream()
        if stream.average_rate is None:
            raise self._fail("declares no frame rate, so frames cannot be found by index")
        ahead = self._next_index <= index < self._next_index + DECODE_AHEAD_FRAMES
        try:
            if self._decoder is None or not ahead:
                target = int(index / (stream.average_rate * stream.time_base)) + (stream.start_time or 0)
                self._container.seek(target, stream=stream, backward=True, any_frame=False)
                self._decoder = self._container.decode(stream)
            for frame in self._decoder:
                if frame.pts is None:
                    continue
                position = self._index_of(stream, frame.pts)
                if position < index:
                    continue
                self._next_index = position + 1
                if position > index:
                    self._decoder = None
                    raise self._fail(f"has no frame {index} (the next one is {position})")
                if size is not None:
                    frame = frame.reformat(width=size[1], height=size[0], interpolation="AREA")
                return frame.to_ndarray(format="rgb24")
        except av.FFmpegError as error:
            self._decoder = None
            raise self._fail(f"frame {index} cannot be decoded ({error})") from error
        self._decoder = None
        raise self._fail(f"ends before frame {index}")
