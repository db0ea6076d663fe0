"""NYU Depth v2: the paper's semi-dense protocol and the sparse 500-point protocol (Table 3).

``protocol="semi_dense"`` (the paper) reads the official files under ``root``::

    nyu_depth_v2_labeled.mat   MATLAB v7.3 (HDF5): images, depths (filled, metres),
                               rawDepths (Kinect sensor, metres, 0 = no reading)
    splits.mat                 trainNdxs (795) and testNdxs (654), 1-based

h5py sees MATLAB arrays with the axes reversed (``images`` is N x 3 x W x H). Each frame is
cropped by 45/15/45/40 px (top/bottom/left/right) off 640x480 and resized bilinearly to 320x256
(W x H). Training: emulated sensors made from ``rawDepths``, which is also the target (the
paper's no-ground-truth strategy). Test: real ``rawDepths`` in, ``depths`` as ground truth.

``protocol="sparse"`` gives the model 500 uniformly sampled points; ``sparse_source`` says of what:

* ``"sensor"`` (default; the paper's Table 3, "pseudo-sensor data is directly sampled from real
  sensor data", no densified target): the labeled ``.mat`` as above, same crop and resize.
  Training: 500 points of ``rawDepths``, target ``rawDepths``. Test: 500 points of
  ``rawDepths`` in, ``depths`` as ground truth (``eval_input_mode="sensor"`` feeds the whole
  ``rawDepths`` instead, the literal reading of "at test time, the original sensor ... is used").
* ``"ma_karaman"`` (the protocol most later papers report): Ma & Karaman's h5 files
  (``train/<scene>/<n>.h5``, ``val/official/<n>.h5``, keys ``rgb`` 3x480x640 uint8 and ``depth``
  480x640 metres), resized to 240x320 and centre-cropped to 228x304 like their reference code.
  Their ``depth`` is colourisation-filled: input = 500 points of ``depth``, target = ``depth``,
  in training and test.

Either way the evaluation points are fixed per frame (``seeded_rng(seed, index)``: the same
points in every run) and training draws new points on every visit of a frame.
"""
from __future__ import annotations

import math
import os
import struct
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO, Literal

import h5py
import numpy as np

from dmzoo.data.augment import AugmentationConfig
from dmzoo.data.datamodule import DepthDataModule, Split
from dmzoo.data.hdf5 import Checked, read_dataset
from dmzoo.data.io import (DataError, DepthInterpolation, check_depth, require_dir, require_file, resize_depth,
                           resize_rgb_bilinear)
from dmzoo.data.registry import register_datamodule
from dmzoo.data.sources import Discovery, FrameSource, Problem, RawSample

Protocol = Literal["semi_dense", "sparse"]
SparseSource = Literal["sensor", "ma_karaman"]
SPARSE_SOURCES: tuple[str, ...] = ("sensor", "ma_karaman")

PAPER_CROP = (45, 15, 45, 40)
"""Border pixels cut off 640x480 NYUv2 frames: top, bottom, left, right (paper, Sec. 5)."""
PAPER_SIZE = (256, 320)
SPARSE_RESIZE = (240, 320)
SPARSE_CROP = (228, 304)
NYU_FRAME = (480, 640)

_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
NYU_LABELED_FRAMES = 1449
MAX_SPLIT_INDICES = 100 * NYU_LABELED_FRAMES
"""More indices than this in a splits.mat variable mean a corrupt file (read before allocating)."""
MAX_SPLIT_INDEX = 2**31 - 1
"""The largest index a splits.mat may hold (those beyond the labeled file's frames are reported per index)."""
MAX_SPLIT_BYTES = 8 * MAX_SPLIT_INDICES
"""Bytes a v7.3 splits.mat variable may take, decompressed: :data:`MAX_SPLIT_INDICES` doubles."""
NYU_FRAME_BYTES = 3 * NYU_FRAME[0] * NYU_FRAME[1] * 8
"""The most bytes one frame of an NYUv2 array can take: 480x640 colour in doubles (7.4 MB; the
labeled file's are uint8 colour and float32 depth, 0.9 and 1.2 MB)."""
MAX_FRAME_READ = 32 * NYU_FRAME_BYTES
"""Bytes one frame read from the labeled file may decompress (236 MB): the chunks it touches,
which may group up to 32 of the largest frames; a file declaring more is refused before h5py
reads it (see :mod:`dmzoo.data.hdf5`)."""


def is_matlab_v73(path: str | os.PathLike) -> bool:
    """True when ``path`` is an HDF5-based (v7.3) MAT file: HDF5 signature after the userblock."""
    with open(path, "rb") as handle:
        head = handle.read(520)
    return head[:8] == _HDF5_SIGNATURE or head[512:520] == _HDF5_SIGNATURE


def read_splits(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read ``splits.mat`` (MATLAB v5 or v7.3) as 0-based ``{"train": ..., "test": ...}`` indices."""
    path = require_file(path, "NYUv2 splits.mat", "download splits.mat from the NYU Depth v2 page")
    result = {}
    keys = ("trainNdxs", "testNdxs")
    if is_matlab_v73(path):
        fix = (f"re-download splits.mat from the NYU Depth v2 page (its trainNdxs and testNdxs are at most "
               f"{NYU_LABELED_FRAMES} numbers each)")
        try:
            with h5py.File(path, "r") as handle:
                raw = {key: read_dataset(path, handle[key], key, MAX_SPLIT_BYTES, fix) for key in keys if key in handle}
        except DataError:
            raise
        except (OSError, ValueError, TypeError, KeyError, IndexError, RuntimeError, NotImplementedError, OverflowError,
                AttributeError, MemoryError) as error:  # h5py on a corrupt file
            raise DataError(f"{path}: not a readable MAT file ({type(error).__name__}: {error})") from error
    else:
        raw = read_matlab_v5(path, keys)
    for split, key in (("train", "trainNdxs"), ("test", "testNdxs")):
        if key not in raw:
            raise DataError(f"{path}: MAT file has no variable {key!r}; expected NYUv2's splits.mat")
        values = np.asarray(raw[key]).ravel()  # numbers: read_matlab_v5 and read_dataset return no others
        bad = ~np.isfinite(values) | (values != np.round(values)) | (values < 1) | (values > MAX_SPLIT_INDEX)
        if bad.any():
            raise DataError(f"{path}: {key} must hold whole 1-based MATLAB indices (1 to {MAX_SPLIT_INDEX}), "
                            f"found {values[bad][0]}")
        indices = values.astype(np.int64)
        result[split] = indices - 1
    return result


_MI_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 9: "f8", 12: "i8", 13: "u8"}
"""MATLAB v5 numeric data types (miINT8 ... miUINT64) as NumPy type codes."""
_MI_INT8, _MI_INT32, _MI_UINT32, _MI_MATRIX, _MI_COMPRESSED = 1, 5, 6, 14, 15
_MX_NUMERIC = range(6, 16)
"""MATLAB array classes mxDOUBLE_CLASS (6) ... mxUINT64_CLASS (15): the numeric ones."""
_MX_COMPLEX = 0x800
MAX_V5_VARIABLE = 8 * MAX_SPLIT_INDICES + 4096
"""Bytes a variable read from a MATLAB v5 file may take (its indices as doubles and its headers)."""


def read_matlab_v5(path: Path, names: Sequence[str]) -> dict[str, np.ndarray]:
    """The real numeric variables ``names`` of a MATLAB v5 (or v7, compressed) MAT file, as 1-D arrays.

    Read by the format's own rules rather than with ``scipy.io.loadmat``, whose compiled reader
    crashes the process (a segmentation fault) on some crafted files: every length is checked
    against what the file holds before it is used, a compressed variable is inflated to at most
    :data:`MAX_V5_VARIABLE` bytes, and other variables are skipped unread. Values come in
    MATLAB's (column-major) order. Reading stops once every name is found.
    """
    found: dict[str, np.ndarray] = {}
    with open(path, "rb") as handle:
        size = os.fstat(handle.fileno()).st_size
        header = handle.read(128)
        if len(header) < 128 or header[126:128] not in (b"IM", b"MI"):
            raise _v5_error(path, f"it is {size} bytes with no MATLAB v5 header (128 bytes ending in the "
                                  "byte-order mark 'IM' or 'MI') and no HDF5 (v7.3) signature")
        order = "<" if header[126:128] == b"IM" else ">"
        version = struct.unpack(order + "H", header[124:126])[0]
        if version != 0x0100:
            raise _v5_error(path, f"header version is {version:#06x}, expected 0x0100")
        offset = 128
        while offset < size and len(found) < len(names):
            if size - offset < 8:
                raise _v5_error(path, f"it ends inside the tag of the element at byte {offset}")
            kind, length = struct.unpack(order + "2I", handle.read(8))
            where = f"element at byte {offset}"
            if length > size - offset - 8:
                raise _v5_error(path, f"{where} claims {length} bytes, but only {size - offset - 8} follow its tag")
            if kind == _MI_MATRIX:
                body = handle.read(min(length, MAX_V5_VARIABLE))
                whole = length <= MAX_V5_VARIABLE
            elif kind == _MI_COMPRESSED:
                body, whole = _inflate_matrix(path, handle, length, order, where)
            else:
                raise _v5_error(path, f"{where} is of type {kind}, not a variable (miMATRIX 14 or miCOMPRESSED 15)")
            name, values = _parse_matrix(path, body, whole, order, where, names)
            if values is not None and name not in found:
                found[name] = values
            offset += 8 + length
            handle.seek(offset)
    return found


def _v5_error(path: Path, problem: str) -> DataError:
    return DataError(f"{path}: not a readable MATLAB v5 MAT file: {problem}; re-download splits.mat from the "
                     "NYU Depth v2 page")


def _inflate_matrix(path: Path, handle: BinaryIO, length: int, order: str, where: str) -> tuple[bytearray, bool]:
    """Inflate a miCOMPRESSED element of ``length`` bytes to the miMATRIX body inside it.

    Returns the body (at most :data:`MAX_V5_VARIABLE` bytes) and whether it is all of it.
    """
    inflater = zlib.decompressobj()
    limit = 8 + MAX_V5_VARIABLE + 1
    out = bytearray()
    left = length
    try:
        while left and len(out) < limit and not inflater.eof:
            chunk = handle.read(min(left, 1 << 16))
            left -= len(chunk)
            out += inflater.decompress(chunk, limit - len(out))
    except zlib.error as error:
        raise _v5_error(path, f"compressed {where} is not a valid zlib stream ({error})") from error
    if len(out) < 8:
        raise _v5_error(path, f"compressed {where} inflates to {len(out)} bytes, less than a tag")
    kind, claimed = struct.unpack(order + "2I", bytes(out[:8]))
    if kind != _MI_MATRIX:
        raise _v5_error(path, f"compressed {where} holds an element of type {kind}, not a variable (miMATRIX 14)")
    if claimed <= MAX_V5_VARIABLE and len(out) - 8 < claimed:
        raise _v5_error(path, f"compressed {where} claims {claimed} bytes, but inflates to {len(out) - 8}")
    del out[:8], out[min(claimed, MAX_V5_VARIABLE):]  # in place: no second copy of up to MAX_V5_VARIABLE bytes
    return out, claimed <= MAX_V5_VARIABLE


def _parse_matrix(path: Path, body: bytes | bytearray, whole: bool, order: str, where: str,
                  names: Sequence[str]) -> tuple[str, np.ndarray | None]:
    """The name of the miMATRIX ``body`` and, when it is one of ``names``, its real numeric values.

    ``whole``: False when ``body`` is only the start of a variable too large to read.
    """
    def element(position: int, what: str) -> tuple[int, bytes, int]:
        """(type, data, position of the next element) of the sub-element at ``position``."""
        if position + 8 > len(body):
            raise _v5_error(path, f"{where} ends inside the tag of its {what}")
        word = struct.unpack_from(order + "I", body, position)[0]
        if word >> 16:  # the small element format: byte count in the upper 16 bits, data in the tag
            kind, count, start, after = word & 0xFFFF, word >> 16, position + 4, position + 8
            if count > 4:
                raise _v5_error(path, f"{where}: its {what} is a small element of {count} bytes (at most 4)")
        else:
            kind, count = struct.unpack_from(order + "2I", body, position)
            start, after = position + 8, position + 8 + (count + 7) // 8 * 8
        if start + count > len(body):
            raise _v5_error(path, f"{where}: its {what} claims {count} bytes, but the variable ends "
                                  f"{len(body) - start} bytes after its tag")
        return kind, body[start:start + count], after

    kind, flags, position = element(0, "array flags")
    if kind != _MI_UINT32 or len(flags) != 8:
        raise _v5_error(path, f"{where}: array flags are {len(flags)} bytes of type {kind}, expected 8 of miUINT32")
    flags_word = struct.unpack(order + "I", flags[:4])[0]
    kind, dims, position = element(position, "dimensions")
    if kind != _MI_INT32 or len(dims) < 8 or len(dims) % 4:
        raise _v5_error(path, f"{where}: dimensions are {len(dims)} bytes of type {kind}, expected 2 or more miINT32")
    shape = [int(value) for value in np.frombuffer(dims, order + "i4")]
    kind, raw_name, position = element(position, "name")
    if kind != _MI_INT8:
        raise _v5_error(path, f"{where}: its name is of type {kind}, expected miINT8")
    try:
        name = raw_name.decode("ascii")
    except UnicodeDecodeError:
        raise _v5_error(path, f"{where}: its name is not ASCII ({raw_name[:64]!r})") from None
    if name not in names:
        return name, None
    if not whole:
        raise _v5_error(path, f"variable {name!r} takes more than {MAX_V5_VARIABLE} bytes, more than "
                              f"{MAX_SPLIT_INDICES} indices take; NYUv2 has {NYU_LABELED_FRAMES} frames")
    if flags_word & 0xFF not in _MX_NUMERIC or flags_word & _MX_COMPLEX:
        raise _v5_error(path, f"variable {name!r} is not a real numeric array (MATLAB class {flags_word & 0xFF}"
                              f"{', complex' if flags_word & _MX_COMPLEX else ''}); expected 1-based indices")
    if min(shape) < 0 or math.prod(shape) > MAX_SPLIT_INDICES:
        raise _v5_error(path, f"variable {name!r} has dimensions {shape}; NYUv2 has {NYU_LABELED_FRAMES} frames")
    kind, data, _ = element(position, "values")
    if kind not in _MI_DTYPES:
        raise _v5_error(path, f"variable {name!r} holds values of type {kind}, not a numeric MATLAB type")
    dtype = np.dtype(order + _MI_DTYPES[kind])
    if len(data) != math.prod(shape) * dtype.itemsize:
        raise _v5_error(path, f"variable {name!r} holds {len(data)} bytes of {dtype.name}, but its dimensions "
                              f"{shape} need {math.prod(shape) * dtype.itemsize}")
    return name, np.frombuffer(data, dtype).astype(np.float64)


def crop_and_resize(rgb: np.ndarray, depths: Sequence[np.ndarray], crop: tuple[int, int, int, int],
                    size: tuple[int, int], interpolation: DepthInterpolation) -> tuple[np.ndarray, list[np.ndarray]]:
    """Cut ``crop`` = (top, bottom, left, right) pixels off, then resize bilinearly to ``size``."""
    top, bottom, left, right = crop
    height, width = rgb.shape[:2]
    rows, cols = slice(top, height - bottom), slice(left, width - right)
    return (resize_rgb_bilinear(np.ascontiguousarray(rgb[rows, cols]), size),
            [resize_depth(np.ascontiguousarray(depth[rows, cols]), size, interpolation) for depth in depths])


class _LabeledFile:
    """The labeled .mat, opened lazily once per process (h5py handles do not survive fork)."""

    KEYS = ("images", "depths", "rawDepths")

    def __init__(self, path: Path) -> None:
        self.path = path
        self._handle: h5py.File | None = None
        self._pid: int | None = None
        self._checked: Checked = set()

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path, "_handle": None, "_pid": None, "_checked": set()}

    def handle(self) -> h5py.File:
        if self._handle is None or self._pid != os.getpid():
            try:
                self._handle = h5py.File(self.path, "r")
            except OSError as error:
                raise DataError(f"{self.path}: not a readable MATLAB v7.3 (HDF5) file ({error}); "
                                "re-download nyu_depth_v2_labeled.mat") from error
            self._pid = os.getpid()
        return self._handle

    def count(self) -> int:
        """Number of frames, after checking the variables and their MATLAB (reversed) shapes."""
        try:
            return self._count()
        except (OSError, RuntimeError, KeyError, TypeError) as error:  # h5py on a corrupt file
            raise DataError(f"{self.path}: not a readable MATLAB v7.3 (HDF5) file ({type(error).__name__}: "
                            f"{error}); re-download nyu_depth_v2_labeled.mat") from error

    def _count(self) -> int:
        handle = self.handle()
        for key in self.KEYS:
            if key not in handle:
                raise DataError(f"{self.path}: variable {key!r} is missing; expected the NYUv2 labeled "
                                "dataset (images, depths, rawDepths)")
            if not isinstance(handle[key], h5py.Dataset):
                raise DataError(f"{self.path}: variable {key!r} is not an array but an HDF5 "
                                f"{type(handle[key]).__name__}; re-download nyu_depth_v2_labeled.mat")
        count = handle["images"].shape[0]
        expected = {"images": (count, 3, NYU_FRAME[1], NYU_FRAME[0]),
                    "depths": (count, NYU_FRAME[1], NYU_FRAME[0]),
                    "rawDepths": (count, NYU_FRAME[1], NYU_FRAME[0])}
        for key, shape in expected.items():
            if tuple(handle[key].shape) != shape:
                raise DataError(f"{self.path}: {key!r} has h5py shape {tuple(handle[key].shape)}, expected "
                                f"{shape} (MATLAB order reversed: H x W x ... x N stored as N x ... x W x H)")
        return count

    def frame(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        handle = self.handle()
        fix = "re-download nyu_depth_v2_labeled.mat"

        def read(key: str) -> np.ndarray:
            return read_dataset(self.path, handle[key], key, MAX_FRAME_READ, fix, index=index, checked=self._checked)
        try:
            rgb = np.ascontiguousarray(read("images").transpose(2, 1, 0))
            depth = np.ascontiguousarray(read("depths").T, dtype=np.float32)
            raw = np.ascontiguousarray(read("rawDepths").T, dtype=np.float32)
        except DataError:
            raise
        except (OSError, RuntimeError, KeyError, TypeError, ValueError) as error:  # h5py on a corrupt file
            raise DataError(f"{self.path}: frame {index + 1} is not readable ({type(error).__name__}: {error}); "
                            "re-download nyu_depth_v2_labeled.mat") from error
        for key, value in (("depths", depth), ("rawDepths", raw)):
            check_depth(value, f"{self.path}[{key}][{index}]")
        return rgb, raw, depth


class NYUv2LabeledSource(FrameSource):
    """Frames of the labeled set, cropped and resized; sensor = rawDepths, gt = depths."""

    def __init__(self, labeled: _LabeledFile, indices: np.ndarray, crop: tuple[int, int, int, int],
                 image_size: tuple[int, int], interpolation: DepthInterpolation) -> None:
        self.labeled = labeled
        self.indices = [int(i) for i in indices]
        self.crop = crop
        self.image_size = image_size
        self.interpolation = interpolation

    def __len__(self) -> int:
        return len(self.indices)

    def name(self, index: int) -> str:
        return f"labeled/{self.indices[index] + 1:04d}"  # MATLAB's 1-based frame number

    def load(self, index: int) -> RawSample:
        frame = self.indices[index]
        rgb, raw, depth = self.labeled.frame(frame)
        rgb, (raw, depth) = crop_and_resize(rgb, (raw, depth), self.crop, self.image_size, self.interpolation)
        return RawSample(name=self.name(index), rgb=rgb, sensor=raw, gt=depth,
                         key=f"{self.labeled.path}#{frame}")


def discover_labeled(labeled_path: Path, splits_path: Path, split: Literal["train", "test"],
                     crop: tuple[int, int, int, int], image_size: tuple[int, int],
                     interpolation: DepthInterpolation, hint: str = "") -> Discovery:
    """The labeled frames of ``split`` (``splits.mat``), cropped and resized: rawDepths, depths.

    ``hint`` is added to the fix of a missing labeled file.
    """
    require_file(labeled_path, "NYUv2 labeled dataset",
                 f"download nyu_depth_v2_labeled.mat into the root or pass labeled_file{hint}")
    labeled = _LabeledFile(labeled_path)
    count = labeled.count()
    indices = read_splits(splits_path)[split]
    problems = [Problem(f"{splits_path}", f"index {i + 1} is beyond the {count} frames of {labeled_path}")
                for i in indices if i >= count]
    indices = indices[indices < count]
    return Discovery(NYUv2LabeledSource(labeled, indices, crop, image_size, interpolation), problems)


class NYUv2SparseSource(FrameSource):
    """Ma & Karaman h5 frames: resize to 240x320, centre crop; ``depth`` is the ground truth."""

    has_sensor = False

    def __init__(self, root: Path, files: list[Path], image_size: tuple[int, int],
                 interpolation: DepthInterpolation) -> None:
        self.root = root
        self.files = files
        self.image_size = image_size
        self.interpolation = interpolation

    def __len__(self) -> int:
        return len(self.files)

    def name(self, index: int) -> str:
        return self.files[index].relative_to(self.root).with_suffix("").as_posix()

    def load(self, index: int) -> RawSample:
        path = self.files[index]
        fix = "re-download the Ma & Karaman NYUv2 h5 files"
        try:
            with h5py.File(path, "r") as handle:
                if "rgb" not in handle or "depth" not in handle:
                    raise DataError(f"{path}: expected h5 keys 'rgb' and 'depth', found {sorted(handle)}")
                rgb = read_dataset(path, handle["rgb"], "rgb", NYU_FRAME_BYTES, fix)
                depth = read_dataset(path, handle["depth"], "depth", NYU_FRAME_BYTES, fix).astype(np.float32)
        except OSError as error:
            raise DataError(f"{path}: not a readable HDF5 file ({error})") from error
        if rgb.shape != (3, *NYU_FRAME) or rgb.dtype != np.uint8:
            raise DataError(f"{path}: 'rgb' must be 3x480x640 uint8, found {rgb.shape} {rgb.dtype}")
        if depth.shape != NYU_FRAME:
            raise DataError(f"{path}: 'depth' is {depth.shape[0]}x{depth.shape[1]}, the rgb is 480x640")
        check_depth(depth, path)
        rgb = resize_rgb_bilinear(np.ascontiguousarray(rgb.transpose(1, 2, 0)), SPARSE_RESIZE)
        depth = resize_depth(depth, SPARSE_RESIZE, self.interpolation)
        (crop_h, crop_w), (h, w) = self.image_size, SPARSE_RESIZE
        top, left = (h - crop_h) // 2, (w - crop_w) // 2
        rows, cols = slice(top, top + crop_h), slice(left, left + crop_w)
        return RawSample(name=self.name(index), rgb=np.ascontiguousarray(rgb[rows, cols]), sensor=None,
                         gt=np.ascontiguousarray(depth[rows, cols]), key=os.fspath(path))


@register_datamodule("nyuv2")
class NYUv2DataModule(DepthDataModule):
    """NYU Depth v2 under the paper's semi-dense protocol or the sparse 500-point protocol.

    Validation uses the test split (NYUv2 has no official validation split). See the module
    doc for what each protocol and sparse source reads.

    Args:
        root: folder with ``nyu_depth_v2_labeled.mat`` and ``splits.mat`` (semi_dense, and
            sparse from ``"sensor"``), or the ``nyudepthv2`` folder with ``train/`` and ``val/``
            (sparse from ``"ma_karaman"``).
        protocol: ``"semi_dense"`` (Table 3, left) or ``"sparse"`` (Table 3, right: 500 points).
        sparse_source: where the sparse protocol's points come from: ``"sensor"`` (default, the
            paper's: the labeled ``rawDepths``, which is also the training target; test ground
            truth ``depths``) or ``"ma_karaman"`` (Ma & Karaman's h5 ``depth``, filled, also the
            target). Not used by semi_dense.
        labeled_file, splits_file: file names (or paths) inside ``root``.
        crop: (top, bottom, left, right) border crop of the labeled frames.
        image_size: working (H, W); default 256x320 (labeled frames) or the 228x304 centre crop
            (ma_karaman).
        depth_interpolation: resize of depth maps; default ``"bilinear"`` for the labeled frames
            (the paper resizes bilinearly; here only between valid readings, see
            :func:`~dmzoo.data.io.resize_depth`), ``"nearest"`` for ma_karaman (their code).
        input_mode, eval_input_mode, emulator, emulator_kwargs: default to the protocol's:
            semi_dense ``emulate_from_sensor`` / ``sensor`` with ``felzenszwalb`` (the paper's
            text; ``"blurred_noise"`` is the authors' released corruption); sparse from sensor
            ``emulate_from_sensor`` / ``emulate_from_sensor_with_gt``, from ma_karaman
            ``emulate_from_gt`` for both, with ``uniform`` and ``num_points=500``.
        augment: training augmentation; off by default, as in the paper.
        **kwargs: shared options of :class:`~dmzoo.data.datamodule.DepthDataModule`.
    """

    dataset_name = "NYUv2"
    metric_kind = "indoor"

    _DEFAULTS: dict[tuple[str, str | None], dict[str, Any]] = {
        ("semi_dense", None): {"input_mode": "emulate_from_sensor", "eval_input_mode": "sensor",
                               "emulator": "felzenszwalb", "emulator_kwargs": {}, "image_size": PAPER_SIZE,
                               "depth_interpolation": "bilinear"},
        ("sparse", "sensor"): {"input_mode": "emulate_from_sensor", "eval_input_mode": "emulate_from_sensor_with_gt",
                               "emulator": "uniform", "emulator_kwargs": {"num_points": 500},
                               "image_size": PAPER_SIZE, "depth_interpolation": "bilinear"},
        ("sparse", "ma_karaman"): {"input_mode": "emulate_from_gt", "eval_input_mode": "emulate_from_gt",
                                   "emulator": "uniform", "emulator_kwargs": {"num_points": 500},
                                   "image_size": SPARSE_CROP, "depth_interpolation": "nearest"},
    }

    def __init__(self, root: str | os.PathLike, *, protocol: Protocol = "semi_dense",
                 sparse_source: SparseSource = "sensor",
                 labeled_file: str | os.PathLike = "nyu_depth_v2_labeled.mat",
                 splits_file: str | os.PathLike = "splits.mat", crop: Sequence[int] = PAPER_CROP,
                 image_size: Sequence[int] | None = None, depth_interpolation: DepthInterpolation | None = None,
                 input_mode: str | None = None, eval_input_mode: str | None = None,
                 emulator: Any = None, emulator_kwargs: dict[str, Any] | None = None,
                 augment: bool | AugmentationConfig | Mapping[str, Any] = False, **kwargs: Any) -> None:
        if protocol not in ("semi_dense", "sparse"):
            raise ValueError(f"protocol must be 'semi_dense' or 'sparse', got {protocol!r}")
        if sparse_source not in SPARSE_SOURCES:
            raise ValueError(f"sparse_source must be 'sensor' (the paper: points of the labeled rawDepths, "
                             f"rawDepths as the training target) or 'ma_karaman' (points of the filled depth "
                             f"of Ma & Karaman's h5 files, also the target), got {sparse_source!r}")
        defaults = self._DEFAULTS[(protocol, sparse_source if protocol == "sparse" else None)]
        super().__init__(root, input_mode=input_mode or defaults["input_mode"],
                         eval_input_mode=eval_input_mode or defaults["eval_input_mode"],
                         emulator=emulator or defaults["emulator"],
                         emulator_kwargs=defaults["emulator_kwargs"] if emulator_kwargs is None and emulator is None
                         else emulator_kwargs, augment=augment, **kwargs)
        self.protocol = protocol
        self.sparse_source = sparse_source
        self._reads_h5 = protocol == "sparse" and sparse_source == "ma_karaman"
        self.labeled_path = self.root / labeled_file
        self.splits_path = self.root / splits_file
        crop = tuple(int(v) for v in crop)
        if len(crop) != 4 or min(crop) < 0 or crop[0] + crop[1] >= NYU_FRAME[0] or crop[2] + crop[3] >= NYU_FRAME[1]:
            raise ValueError(f"crop must be (top, bottom, left, right) >= 0 leaving part of 480x640, got {crop}")
        self.crop: tuple[int, int, int, int] = crop  # type: ignore[assignment]
        size = tuple(int(v) for v in (image_size or defaults["image_size"]))
        if self._reads_h5 and (size[0] > SPARSE_RESIZE[0] or size[1] > SPARSE_RESIZE[1]):
            raise ValueError(f"ma_karaman image_size is a centre crop of 240x320 and cannot exceed it, got {size}")
        self.image_size: tuple[int, int] = size  # type: ignore[assignment]
        self.depth_interpolation = depth_interpolation or defaults["depth_interpolation"]
        if self.depth_interpolation not in ("nearest", "bilinear"):
            raise ValueError(f"depth_interpolation must be 'nearest' or 'bilinear', got {self.depth_interpolation!r}")
        self._check_modes_possible(has_sensor=not self._reads_h5, has_gt=True)

    def discover(self, split: Split) -> Discovery:
        if self._reads_h5:
            return self._discover_sparse(split)
        h5_hint = " (for Ma & Karaman's h5 files pass sparse_source='ma_karaman')" if self.protocol == "sparse" else ""
        return discover_labeled(self.labeled_path, self.splits_path, "train" if split == "train" else "test",
                                self.crop, self.image_size, self.depth_interpolation, hint=h5_hint)

    def _discover_sparse(self, split: str) -> Discovery:
        folder = require_dir(self.root / ("train" if split == "train" else "val"),
                             f"NYUv2 sparse {split} folder", "pass the nyudepthv2 folder of Ma & Karaman")
        files = sorted(folder.rglob("*.h5"))
        return Discovery(NYUv2SparseSource(self.root, files, self.image_size, self.depth_interpolation))

    @property
    def splits(self) -> tuple[str, ...]:
        return ("train", "test")
