"""Robust readers and resizers for the dataset files.

Every reader raises :class:`DataError` (a ``ValueError``) whose message starts with the file's path
and says what was expected, so a broken frame in a 100k-frame dataset can be found and fixed.
Depth readers return float32 metres with 0 meaning "no reading". Integer depth is divided by its
units per metre and its :data:`UINT16_INVALID` marker becomes 0; float depth files are metres
unless a scale is given.
"""
from __future__ import annotations

import io
import os
import struct
import tokenize
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError

PathLike = str | os.PathLike

DepthInterpolation = Literal["nearest", "bilinear"]
#: The stored value many sensors and tools write for "no reading" in 16-bit depth; read as 0.
UINT16_INVALID = 65535
#: Units per metre of integer depth files when no scale is given: millimetres.
DEFAULT_INTEGER_SCALE = 1000.0
#: (low, high) metres that the median valid depth of a frame must lie in; outside, the depth
#: scale is almost surely wrong (metres read as millimetres give ~2 mm, the reverse ~2 km).
PLAUSIBLE_DEPTH_M = (0.05, 250.0)
#: The most pixels an image or depth map may have (8192 x 8192), checked from its header before
#: any pixel is decoded: more than any RGB-D camera records, so a larger header is a corrupt or
#: crafted file (a decompression bomb). Readers take ``max_pixels``; None means this value.
MAX_IMAGE_PIXELS = 8192 * 8192


class DataError(ValueError):
    """A dataset file or folder is missing, unreadable or inconsistent; the message names it."""


def _fail(path: PathLike, problem: str, fix: str | None = None) -> DataError:
    message = f"{os.fspath(path)}: {problem}"
    if fix:
        message += f"; {fix}"
    return DataError(message)


def require_dir(path: PathLike, what: str, fix: str | None = None) -> Path:
    """Return ``path`` as a Path, or raise naming it if it is not an existing directory."""
    return _require(Path(path), Path.is_dir, "a directory", what, fix)


def require_file(path: PathLike, what: str, fix: str | None = None) -> Path:
    """Return ``path`` as a Path, or raise naming it if it is not an existing file."""
    return _require(Path(path), Path.is_file, "a file", what, fix)


def _require(path: Path, is_kind: Callable[[Path], bool], kind: str, what: str, fix: str | None) -> Path:
    if not is_kind(path):
        raise _fail(path, f"{what} {'is not ' + kind if path.exists() else 'does not exist'}", fix)
    return path


def check_image_size(source: PathLike, width: int, height: int, max_pixels: int | None = None) -> None:
    """Raise naming ``source`` unless a header's ``width`` x ``height`` is a plausible image size.

    Called before decoding, so that a crafted header cannot make a reader allocate gigabytes.
    """
    if width < 1 or height < 1:
        raise _fail(source, f"header says the image is {width}x{height} pixels (W x H); the file is corrupt")
    if width * height > (MAX_IMAGE_PIXELS if max_pixels is None else int(max_pixels)):
        raise _too_large(source, f"{width}x{height} pixels (W x H)", max_pixels)


def _too_large(source: PathLike, size: str, max_pixels: int | None) -> DataError:
    limit = MAX_IMAGE_PIXELS if max_pixels is None else int(max_pixels)
    return _fail(source, f"header says the image is {size}, more than the {limit} pixels any camera or depth "
                         "sensor gives, so the file is corrupt or crafted (a decompression bomb)",
                 "if the image is real, raise the limit (max_pixels, or dmzoo.data.io.MAX_IMAGE_PIXELS)")


class _BoundedFile(io.BufferedReader):
    """A file whose ``read(n)`` never asks for more than the bytes left in it.

    Pillow reads some chunks by the length their header claims (``fp.read(length)``), and a
    buffered read of n bytes allocates n bytes before reading: a 200-byte PNG claiming a 2 GiB
    chunk would take 2 GiB. Clamped, no read can allocate more than the file's size.
    """

    def __init__(self, path: Path) -> None:
        super().__init__(io.FileIO(path, "rb"))
        self.size = os.fstat(self.fileno()).st_size

    def read(self, size: int | None = -1) -> bytes:
        if size is not None and size >= 0:
            size = min(size, max(0, self.size - self.tell()))
        return super().read(size)


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _check_png_chunks(path: Path, handle: _BoundedFile) -> None:
    """Raise naming ``path`` if a PNG chunk claims more bytes than the file has after it.

    Reads only the 8-byte chunk headers (length, type), up to ``IEND``; other formats pass. The
    file is left at its start.
    """
    is_png = handle.read(8) == _PNG_SIGNATURE
    offset = 8
    while is_png and offset + 8 <= handle.size:
        handle.seek(offset)
        length, kind = struct.unpack(">I4s", handle.read(8))
        end = offset + 12 + length  # length, type, data, CRC
        if end > handle.size:
            raise _fail(path, f"corrupt or truncated image (PNG chunk {kind.decode('latin-1')!r} at byte {offset} "
                              f"claims {length} bytes of data and a 4-byte CRC, but only {handle.size - offset - 8} "
                              "bytes follow its header)", "re-extract or re-download this file")
        if kind == b"IEND":
            break
        offset = end
    handle.seek(0)


def open_image(path: PathLike, data: bytes | None = None, max_pixels: int | None = None,
                decode: bool = True) -> Image.Image:
    """Open and fully decode an image with Pillow, which (unlike OpenCV) reports truncation.

    ``data``: the image's bytes when they are not a file of their own (``path`` then names them
    in messages). The header's size is checked (:func:`check_image_size`) before decoding;
    ``decode=False`` stops after that check (the image is then good only for its header). No read
    asks for more bytes than the file holds, and a PNG's chunk lengths are checked against the
    file's size first, so a lying length is an error, not an allocation.
    """
    if data is None:
        path = Path(path)
        if not path.is_file():
            raise _fail(path, "file does not exist")
    try:
        with io.BytesIO(data) if data is not None else _BoundedFile(path) as handle:
            if isinstance(handle, _BoundedFile):
                _check_png_chunks(path, handle)
            with warnings.catch_warnings():  # sizes Pillow warns about are refused below
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                image = Image.open(handle)
            try:
                check_image_size(path, *image.size, max_pixels)
                if decode:
                    image.load()
            except BaseException:
                image.close()
                raise
    except Image.DecompressionBombError as error:  # beyond Pillow's own limit, checked as it opens
        raise _too_large(path, f"over {2 * Image.MAX_IMAGE_PIXELS} pixels", max_pixels) from error
    except UnidentifiedImageError as error:
        raise _fail(path, "not a readable image (unknown or corrupt format)",
                    "re-extract or re-download this file") from error
    except DataError:
        raise
    except (OSError, SyntaxError, ValueError, EOFError, struct.error) as error:
        raise _fail(path, f"corrupt or truncated image ({error})",
                    "re-extract or re-download this file") from error
    return image


def read_rgb(path: PathLike) -> np.ndarray:
    """Read a JPEG/PNG colour image as an (H, W, 3) uint8 RGB array.

    Grey-scale and palette images are expanded to three channels; an alpha channel is dropped.
    """
    image = open_image(path)
    if image.mode not in ("RGB", "L", "P", "RGBA", "LA", "CMYK", "YCbCr"):
        raise _fail(path, f"expected an 8-bit colour image, found Pillow mode {image.mode!r}",
                    "store colour as 8-bit RGB JPEG or PNG")
    if image.mode != "RGB":
        image = image.convert("RGB")
    return np.asarray(image, dtype=np.uint8)


def read_depth_png(path: PathLike, scale: float, invalid_value: int | None = UINT16_INVALID) -> np.ndarray:
    """Read a 16-bit single-channel PNG and return ``value / scale`` as float32 metres.

    ``scale`` is the stored value of one metre: 4000 for Matterport3D (0.25 mm units), 1000 for
    millimetres (ScanNet, most RGB-D cameras), 256 for KITTI. Stored 0 and ``invalid_value``
    (65535 by default; None keeps it as depth) become 0 (no reading).
    An 8-bit PNG is rejected: it cannot hold metric depth and usually means a visualisation
    was saved instead of the raw map.
    """
    if scale <= 0:
        raise ValueError(f"depth scale must be positive (stored units per metre), got {scale}")
    image = open_image(path)
    if image.mode in ("I;16", "I;16B", "I;16L"):
        values = np.asarray(image, dtype=np.uint16)
    elif image.mode == "I":
        values = np.asarray(image)
        if values.min() < 0 or values.max() > 65535:
            raise _fail(path, f"expected 16-bit depth values in [0, 65535], found range "
                              f"[{values.min()}, {values.max()}]")
    else:
        raise _fail(path, f"expected a 16-bit single-channel depth PNG, found Pillow mode "
                          f"{image.mode!r}", "save depth as uint16 PNG (e.g. millimetres)")
    return _integer_depth_to_metres(values, scale, invalid_value)


def _integer_depth_to_metres(values: np.ndarray, scale: float, invalid_value: int | None) -> np.ndarray:
    depth = values.astype(np.float32) / np.float32(scale)
    if invalid_value is not None:
        depth[values == invalid_value] = 0.0
    return depth


def read_depth_array(path: PathLike, scale: float | None = None,
                     invalid_value: int | None = UINT16_INVALID) -> np.ndarray:
    """Read a depth map from .png, .npy or 16-bit/float TIFF as float32 metres.

    Args:
        scale: stored units per metre. None: :data:`DEFAULT_INTEGER_SCALE` (millimetres) for
            integer files, metres for float files (float TIFF/.npy usually hold metres).
        invalid_value: integer "no reading" marker, read as 0 (None keeps it as depth).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        values = _read_npy(path)
    elif suffix in (".tif", ".tiff"):
        values = _read_tiff(path)
    elif suffix == ".png":
        return read_depth_png(path, DEFAULT_INTEGER_SCALE if scale is None else scale, invalid_value)
    else:
        raise _fail(path, f"unsupported depth file type {suffix!r}", "use .png, .tif, .tiff or .npy")
    values = np.squeeze(values)
    if values.ndim != 2 or not (np.issubdtype(values.dtype, np.integer) or np.issubdtype(values.dtype, np.floating)):
        raise _fail(path, f"expected a 2-D numeric depth map, found shape {values.shape} "
                          f"dtype {values.dtype}")
    check_image_size(path, values.shape[1], values.shape[0])
    if np.issubdtype(values.dtype, np.integer):
        depth = _integer_depth_to_metres(values, DEFAULT_INTEGER_SCALE if scale is None else scale, invalid_value)
    else:
        depth = values.astype(np.float32) / np.float32(1.0 if scale is None else scale)
    check_depth(depth, path)
    return depth


def _read_npy(path: Path) -> np.ndarray:
    """A ``.npy`` array, memory-mapped: nothing is copied before its shape has been checked."""
    if not path.is_file():
        raise _fail(path, "file does not exist")
    try:
        values = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError, SyntaxError, TypeError, OverflowError, tokenize.TokenError) as error:
        raise _fail(path, f"not a readable .npy array ({type(error).__name__}: {error})") from error
    if not isinstance(values, np.ndarray):  # an .npz archive
        values.close()
        raise _fail(path, "is an .npz archive, not one .npy array", "save the depth map with np.save")
    return values


def _read_tiff(path: Path) -> np.ndarray:
    """A TIFF decoded by OpenCV, after Pillow has read its header's size (OpenCV would allocate any size).

    Pillow reads through :class:`_BoundedFile`: it tries every format it knows, and some read a length
    from their header in one call (a GIMP brush's comment length, for one).
    """
    if not path.is_file():
        raise _fail(path, "file does not exist")
    try:
        with warnings.catch_warnings():  # only the size is wanted: Pillow's tag warnings are noise here
            warnings.simplefilter("ignore")
            with _BoundedFile(path) as handle, Image.open(handle) as header:
                size = header.size
    except Image.DecompressionBombError as error:
        raise _too_large(path, f"over {2 * Image.MAX_IMAGE_PIXELS} pixels", None) from error
    except (OSError, SyntaxError, ValueError, EOFError, struct.error) as error:
        raise _fail(path, f"not a readable TIFF image ({error})") from error
    check_image_size(path, *size)
    values = cv2.imread(os.fspath(path), cv2.IMREAD_UNCHANGED)
    if values is None:
        raise _fail(path, "not a readable TIFF image")
    return values


def check_depth_plausible(depth: np.ndarray, source: PathLike,
                          depth_range: tuple[float, float] | None = PLAUSIBLE_DEPTH_M) -> None:
    """Raise naming ``source`` when a depth map (metres) has no valid reading or implausible units.

    The median of the valid (> 0) depth must lie in ``depth_range`` metres; None skips that test
    (for data that really is that near or far).
    """
    valid = depth[depth > 0]
    if valid.size == 0:
        raise _fail(source, "depth has no valid reading (every pixel is 0 or invalid)",
                    "remove the frame, or check that the depth file is the raw sensor map")
    if depth_range is None:
        return
    low, high = depth_range
    median = float(np.median(valid))
    if not low <= median <= high:
        raise _fail(source, f"median depth is {median:.4g} m, outside the plausible {low:g}-{high:g} m, so the "
                            f"depth scale (units per metre) is probably wrong",
                    "set the depth scale (e.g. 1000 for millimetres, 1 for metres), or disable the check "
                    "with depth_range=None if this depth is right")


def check_depth(depth: np.ndarray, source: PathLike) -> None:
    """Raise naming ``source`` if a depth map has NaN/inf or negative values."""
    finite = np.isfinite(depth)
    if not finite.all():
        raise _fail(source, f"depth has {int((~finite).sum())} non-finite values (NaN or inf)",
                    "store missing depth as 0")
    if (depth < 0).any():
        raise _fail(source, f"depth has negative values (min {float(depth.min()):.4g})",
                    "store missing depth as 0, valid depth as positive distances")


def resize_rgb(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an (H, W, 3) uint8 image to ``size`` = (height, width).

    Area averaging when shrinking (no aliasing), bilinear when enlarging.
    """
    height, width = size
    if rgb.shape[:2] == (height, width):
        return rgb
    shrinking = height < rgb.shape[0] or width < rgb.shape[1]
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(rgb, (width, height), interpolation=interpolation)


def resize_rgb_bilinear(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an (H, W, 3) uint8 image bilinearly (the NYUv2 protocol of the paper)."""
    height, width = size
    if rgb.shape[:2] == (height, width):
        return rgb
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_LINEAR)


def resize_depth(depth: np.ndarray, size: tuple[int, int],
                 interpolation: DepthInterpolation = "nearest") -> np.ndarray:
    """Resize a float32 depth map (metres, 0 = missing) to ``size`` = (height, width).

    ``"nearest"`` never invents depth values. ``"bilinear"`` interpolates only between valid
    readings: an output pixel whose bilinear footprint touches a missing reading becomes 0 instead
    of a blend of depth and zero (plain bilinear would put phantom surfaces at every hole edge).
    """
    height, width = size
    if depth.shape[:2] == (height, width):
        return depth
    if interpolation == "nearest":
        return cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
    if interpolation != "bilinear":
        raise ValueError(f"depth interpolation must be 'nearest' or 'bilinear', got {interpolation!r}")
    valid = (depth > 0).astype(np.float32)
    blended = cv2.resize(depth, (width, height), interpolation=cv2.INTER_LINEAR)
    coverage = cv2.resize(valid, (width, height), interpolation=cv2.INTER_LINEAR)
    # Coverage is exactly 1 only where every contributing source pixel was valid; allow float
    # rounding of the bilinear weights.
    return np.where(coverage > 1.0 - 1e-4, blended, np.float32(0.0)).astype(np.float32)


def check_intrinsics(K: np.ndarray, source: PathLike, field: str, size: tuple[int, int] | None = None,
                     size_field: str = "width and height") -> np.ndarray:
    """``K`` as a 3x3 float64 pinhole matrix, or raise naming ``source`` and its ``field``.

    The entries must be finite and the focal lengths ``fx = K[0, 0]``, ``fy = K[1, 1]`` positive
    (pixels); ``size`` = (H, W) of the grid the matrix belongs to, when the file gives one (in its
    ``size_field``), must be positive. Layouts call this once, when indexing, so a bad file fails before any frame.
    """
    matrix = np.asarray(K, dtype=np.float64)
    if matrix.shape != (3, 3):
        raise _fail(source, f"{field} must be a 3x3 matrix, found shape {matrix.shape}")
    if not np.isfinite(matrix).all():
        raise _fail(source, f"{field} holds NaN or inf: {matrix.tolist()}", "write the camera's calibration")
    if not (matrix[0, 0] > 0 and matrix[1, 1] > 0):
        raise _fail(source, f"{field} has focal lengths fx={matrix[0, 0]:g}, fy={matrix[1, 1]:g}; they must be "
                            "positive pixels", "write the camera's calibration")
    if size is not None and not (size[0] >= 1 and size[1] >= 1):
        raise _fail(source, f"{size_field} of the image {field} belongs to are {size[1]} and {size[0]}; they "
                            "must be positive pixels", "write the size of the images the matrix belongs to")
    return matrix


def check_sizes(rgb_path: PathLike, rgb_shape: tuple[int, ...], depth_path: PathLike,
                depth_shape: tuple[int, ...], *, exact: bool, aspect_tolerance: float = 0.01) -> None:
    """Raise naming both files unless the colour and depth grids agree.

    ``exact``: the (H, W) must be equal. Otherwise they may differ in resolution (one is resized
    onto the other) but must share the aspect ratio within ``aspect_tolerance`` (relative).
    """
    if tuple(rgb_shape[:2]) == tuple(depth_shape[:2]):
        return
    cross_gap = abs(rgb_shape[0] * depth_shape[1] - rgb_shape[1] * depth_shape[0])
    if exact or cross_gap > aspect_tolerance * rgb_shape[0] * depth_shape[1]:
        expectation = "the same size" if exact else "the same aspect ratio"
        raise _fail(depth_path, f"depth is {depth_shape[0]}x{depth_shape[1]} but its colour image "
                                f"{os.fspath(rgb_path)} is {rgb_shape[0]}x{rgb_shape[1]}; they must have "
                                f"{expectation} (are they from the same frame?)")
