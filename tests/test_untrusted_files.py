"""Crafted and broken capture files: bounded memory, one-line errors naming the file and field.

Each test writes a tiny crafted file (a header that promises gigabytes, a zlib bomb, a NaN in a
calibration); every one is a regression test of something found by hand or by ``fuzz/``.
"""
from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from fixtures import captures as C
from fixtures import datasets as F
from dmzoo.data.folder import RGBDFolderDataModule
from dmzoo.data.io import MAX_IMAGE_PIXELS, DataError, read_depth_array, read_depth_png, read_rgb
from dmzoo.data.layouts import open_capture
from dmzoo.data.layouts.arkitscenes import read_pincam
from dmzoo.data.layouts.redwood import read_open3d_intrinsics
from dmzoo.data.layouts.tum import read_file_list, read_intrinsics_file
from dmzoo.data.verify import main as verify_main
from dmzoo.data.verify import predict_options

# Byte offsets in a .sens file written by the fixture (sensor name of 19 bytes).
_SENS_SIZES = 4 + 8 + 19 + 4 * 64 + 8      # colour width, colour height, depth width, depth height (uint32)
_SENS_FRAMES = _SENS_SIZES + 16 + 4 + 8     # the first frame's header (16 floats, 4 uint64)


def verify(argv: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    return verify_main(argv, out=out), out.getvalue()


def crafted_sens(root: Path, *, depth_size: tuple[int, int] = (48, 64), depth_payload: bytes | None = None) -> Path:
    """A one-frame .sens whose header claims ``depth_size`` (H, W) and whose depth bytes are ``depth_payload``."""
    path = C.write_sens(root, frames=1).root / "scene0000_00" / "scene0000_00.sens"
    data = bytearray(path.read_bytes())
    struct.pack_into("<2I", data, _SENS_SIZES + 8, depth_size[1], depth_size[0])
    if depth_payload is not None:
        color_bytes, depth_bytes = struct.unpack_from("<2Q", data, _SENS_FRAMES + 64 + 16)
        start = _SENS_FRAMES + 96 + color_bytes
        struct.pack_into("<Q", data, _SENS_FRAMES + 64 + 24, len(depth_payload))
        data[start:start + depth_bytes] = depth_payload
    path.write_bytes(bytes(data))
    return path


def png_header_only(path: Path, width: int, height: int, bit_depth: int = 16) -> Path:
    """A grey PNG whose IHDR claims ``width`` x ``height`` and whose IDAT holds a few zero rows."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    header = struct.pack(">2I5B", width, height, bit_depth, 0, 0, 0, 0)
    rows = zlib.compress(b"\0" * (1 + width * bit_depth // 8) * 4)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", rows) + chunk(b"IEND", b""))
    return path


# ---------------------------------------------------------------------------------- .sens bombs
def test_sens_header_claiming_65535x65535_depth_is_a_problem_of_the_file(tmp_path):
    path = crafted_sens(tmp_path, depth_size=(65535, 65535))
    status, text = verify(["scannet_sens", str(tmp_path)])
    assert status == 1
    assert f"depth size in the header: {path}: header says the image is 65535x65535 pixels (W x H), more than " \
           f"the {MAX_IMAGE_PIXELS} pixels" in text


def test_sens_depth_is_inflated_only_to_the_size_the_header_promises(tmp_path):
    bomb = zlib.compress(b"\0" * (100 * 48 * 64 * 2))  # a 100x zlib bomb for the claimed 48x64 depth
    crafted_sens(tmp_path / "bomb", depth_payload=bomb)
    with pytest.raises(DataError, match=r"scene0000_00.sens frame 0: depth decompresses to more than 6144 bytes, "
                                        r"expected 48x64x2 = 6144; the file is corrupt"):
        open_capture("scannet_sens", tmp_path / "bomb").read(0)
    crafted_sens(tmp_path / "short", depth_payload=zlib.compress(b"\0" * 100))
    with pytest.raises(DataError, match=r"depth decompresses to 100 bytes, expected 48x64x2 = 6144"):
        open_capture("scannet_sens", tmp_path / "short").read(0)
    crafted_sens(tmp_path / "cut", depth_payload=zlib.compress(b"\0" * 6144)[:-6])
    with pytest.raises(DataError, match=r"its zlib stream is cut short"):
        open_capture("scannet_sens", tmp_path / "cut").read(0)


def test_sens_size_limit_is_settable_and_reading_stays_bounded_past_it(tmp_path):
    crafted_sens(tmp_path, depth_size=(20000, 20000), depth_payload=zlib.compress(b"\0" * 6144))
    source = open_capture("scannet_sens", tmp_path)
    assert len(source) == 0 and "header says the image is 20000x20000" in str(source.problems[0])
    lifted = open_capture("scannet_sens", tmp_path, max_pixels=20000 * 20000)
    with pytest.raises(DataError, match=r"depth decompresses to 6144 bytes, expected 20000x20000x2 = 800000000"):
        lifted.read(0)  # inflating stops at the payload's end: no 800 MB buffer
    status, text = verify(["scannet_sens", str(tmp_path), "-o", f"max_pixels={20000 * 20000}"])
    assert status == 1 and "expected 20000x20000x2" in text


def test_sens_raw_depth_of_the_wrong_length_names_the_frame(tmp_path):
    path = crafted_sens(tmp_path, depth_payload=b"\1\0" * 10)
    data = bytearray(path.read_bytes())
    struct.pack_into("<i", data, _SENS_SIZES - 4, 0)  # depth_compression_type 0: raw_ushort
    path.write_bytes(bytes(data))
    with pytest.raises(DataError, match=r"scene0000_00.sens frame 0: raw depth has 20 bytes, expected 48x64x2"):
        open_capture("scannet_sens", tmp_path).read(0)


# ------------------------------------------------------------------------------ image bombs
@pytest.mark.parametrize("size", [(9000, 9000), (30000, 30000)])  # under and over Pillow's own bomb limit
def test_png_whose_header_claims_a_huge_image_is_refused_before_decoding(tmp_path, size):
    path = png_header_only(tmp_path / "depth.png", *size)
    claim = f"{size[0]}x{size[1]} pixels" if size[0] * size[1] < 2 * Image.MAX_IMAGE_PIXELS else "over"
    with pytest.raises(DataError, match=rf"{path}: header says the image is {claim}.* more than the {MAX_IMAGE_PIXELS} "
                                        r"pixels .*decompression bomb\); if the image is real, raise the limit"):
        read_depth_png(path, 1000.0)
    rgb = png_header_only(tmp_path / "rgb.png", *size, bit_depth=8)
    with pytest.raises(DataError, match=rf"{rgb}: header says the image is {claim}"):
        read_rgb(rgb)


def test_png_bomb_is_a_problem_of_its_frame_in_verify_fit_and_predict(tmp_path, caplog):
    from dmzoo.inference import predict_folder
    from dmzoo.module import DepthCompletionSystem

    files = F.write_rgbd_folder(tmp_path / "frames", 5)
    bomb = png_header_only(files["frame_0001"]["depth"], 30000, 30000)
    status, text = verify(["folder", str(tmp_path / "frames")])
    assert status == 1 and f"{bomb}: header says the image is over " in text
    datamodule = RGBDFolderDataModule(tmp_path / "frames", val_fraction=0.2, skip_bad_frames=True, augment=False)
    datamodule.setup("fit")
    names = [datamodule.datasets["train"][i]["name"] for i in range(len(datamodule.datasets["train"]))]
    assert "frame_0001" not in names and "skipped frame frame_0001" in caplog.text
    report = predict_folder(DepthCompletionSystem(model="lrn_b0"), tmp_path / "frames", tmp_path / "out")
    assert len(report.written) == 4 and report.failed[0].startswith(f"frame_0001: {bomb}: header says the image is over")


def test_tiff_and_npy_headers_are_checked_before_any_pixel_is_read(tmp_path):
    tiff = tmp_path / "depth.tif"
    entries = [(256, 4, 1, 60000), (257, 4, 1, 60000), (258, 3, 1, 16), (259, 3, 1, 1), (262, 3, 1, 1),
               (273, 4, 1, 8), (277, 3, 1, 1), (278, 4, 1, 60000), (279, 4, 1, 16)]
    ifd = struct.pack("<H", len(entries)) + b"".join(struct.pack("<HHII", *entry) for entry in entries)
    tiff.write_bytes(b"II*\0" + struct.pack("<I", 24) + b"\0" * 16 + ifd + b"\0" * 4)
    with pytest.raises(DataError, match=rf"{tiff}: header says the image is over 178956970 pixels"):
        read_depth_array(tiff)
    npy = tmp_path / "depth.npy"
    header = "{'descr': '<u2', 'fortran_order': False, 'shape': (100000, 100000), }".ljust(117) + "\n"
    npy.write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + b"\0" * 64)
    with pytest.raises(DataError, match=rf"{npy}: not a readable .npy array"):
        read_depth_array(npy)  # 20 GB promised, 64 bytes there: refused without allocating
    big = np.lib.format.open_memmap(tmp_path / "big.npy", mode="w+", dtype=np.uint8, shape=(9000, 9000))
    del big  # a sparse 81 MB file: as large as its header says, but nothing written
    with pytest.raises(DataError, match=r"big.npy: header says the image is 9000x9000 pixels"):
        read_depth_array(tmp_path / "big.npy")


# ------------------------------------------------------------------------------- intrinsics
def _redwood_with(tmp_path: Path, **fields: object) -> Path:
    capture = C.write_redwood(tmp_path, frames=5)
    path = capture.root / "camera_intrinsic.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **fields}))
    return path


def test_redwood_width_zero_and_nan_matrix_name_the_file_and_field(tmp_path):
    path = _redwood_with(tmp_path / "zero", width=0)
    status, text = verify(["redwood", str(path.parent)])
    assert status == 1
    assert f'{path}: fields "width" and "height" of the image field "intrinsic_matrix" belongs to are 0 and 48' in text
    path = _redwood_with(tmp_path / "nan", intrinsic_matrix=[float("nan"), 0, 0, 0, 58.0, 0, 31.5, 23.5, 1])
    status, text = verify(["redwood", str(path.parent)])
    assert status == 1 and f'{path}: field "intrinsic_matrix" holds NaN or inf' in text
    with pytest.raises(DataError, match='field "intrinsic_matrix" holds NaN'):
        len(open_capture("redwood", path.parent))  # what predict indexes first: one line, exit status 2


def test_every_layout_checks_its_intrinsics_when_indexing(tmp_path):
    pincam = tmp_path / "a.pincam"
    pincam.write_text("64 48 53 nan 31.7 23.9\n")
    with pytest.raises(DataError, match=rf"{pincam}: fx fy cx cy \(values 3 to 6\) holds NaN"):
        read_pincam(pincam)
    pincam.write_text("0 48 53 53 31.7 23.9\n")
    with pytest.raises(DataError, match=r"width and height \(the first two values\) are 0 and 48"):
        read_pincam(pincam)
    capture = C.write_arkitscenes(tmp_path, frames=3)
    bad = next(capture.root.rglob("*.pincam"))
    bad.write_text("64 48 0 53 31.7 23.9\n")
    source = open_capture("arkitscenes", capture.root)
    assert len(source) == 2 and f"{bad}: fx fy cx cy (values 3 to 6) has focal lengths fx=0" in str(source.problems[0])
    calibration = tmp_path / "calib.txt"
    calibration.write_text("525.0 525.0 inf 239.5\n")
    with pytest.raises(DataError, match=rf"{calibration}: 'fx fy cx cy' \(the first line\) holds NaN or inf"):
        read_intrinsics_file(calibration)
    matrix = tmp_path / "camera_matrix.csv"
    matrix.write_text("144.0,0.0,79.5\n0.0,-144.0,59.5\n0.0,0.0,1.0\n")
    from dmzoo.data.layouts.stray import read_camera_matrix_csv
    with pytest.raises(DataError, match=r"the camera matrix has focal lengths fx=144, fy=-144"):
        read_camera_matrix_csv(matrix)
    path = crafted_sens(tmp_path / "sens")
    data = bytearray(path.read_bytes())
    struct.pack_into("<f", data, 4 + 8 + 19 + 2 * 64, float("nan"))  # intrinsic_depth fx
    path.write_bytes(bytes(data))
    assert "header field intrinsic_depth holds NaN" in str(open_capture("scannet_sens", tmp_path / "sens").problems[0])


def test_predict_intrinsics_must_be_finite():
    from dmzoo.inference import Intrinsics

    with pytest.raises(ValueError, match=r"intrinsics fx, fy, cx, cy must be finite pixels, got fx=500.0, fy=500.0, "
                                         r"cx=nan"):
        Intrinsics.from_any([500.0, 500.0, float("nan"), 240.0])


def test_text_files_that_are_not_text_name_the_file(tmp_path):
    listing = tmp_path / "rgb.txt"
    listing.write_bytes(b"1305031102.175 rgb/a.png\n\xff\xfe\n")
    with pytest.raises(DataError, match=rf"{listing}: TUM file list is not readable text"):
        read_file_list(listing)
    listing.write_text("nan rgb/a.png\n")
    with pytest.raises(DataError, match=rf"{listing}:1: timestamp nan is not a finite number of seconds"):
        read_file_list(listing)
    camera = tmp_path / "camera_intrinsic.json"
    camera.write_text("[" * 100000)
    with pytest.raises(DataError, match=rf"{camera}: not an Open3D PinholeCameraIntrinsic JSON \(RecursionError"):
        read_open3d_intrinsics(camera)
    camera.write_text('{"width": 1e400, "height": 48, "intrinsic_matrix": [1, 0, 0, 0, 1, 0, 0, 0, 1]}')
    with pytest.raises(DataError, match=r"\(OverflowError"):
        read_open3d_intrinsics(camera)


# ------------------------------------------------------------------------------- -o options
def test_o_sends_each_key_to_the_layout_or_the_datamodule_by_name(tmp_path):
    capture = C.write_tum(tmp_path, frames=5)
    calibration = tmp_path / "calib.txt"
    calibration.write_text("525.0 525.0 319.5 239.5\n")
    status, text = verify(["tum", str(capture.root), "-o", f"intrinsics_file={calibration}", "-o", "stride=2",
                           "-o", "val_fraction=0.4"])
    assert status == 0, text
    assert [line.split()[:2] for line in text.splitlines()[2:5]] == [["train", "2"], ["val", "1"], ["test", "1"]]
    status, text = verify(["tum", str(capture.root), "-o", "focal=500"])
    assert status == 2
    assert "unknown option(s) 'focal': -o takes an argument of RGBDFolderDataModule (depth_scale, " in text
    assert "; options of the 'tum' layout: camera, intrinsics_file, max_difference, offset" in text
    settings, layout = predict_options(["stride=2", "camera=freiburg1", "depth_range=(0.1, 9)"], "tum")
    assert settings == {"stride": 2, "depth_range": (0.1, 9)} and layout == {"camera": "freiburg1"}
    with pytest.raises(ValueError, match=r"option\(s\) 'batch_size' of RGBDFolderDataModule do nothing in dmzoo "
                                         r"complete, which reads frames with stride, confidence_threshold"):
        predict_options(["batch_size=4"], "tum")
    with pytest.raises(ValueError, match=r"unknown option\(s\) 'camera': -o takes an argument of "
                                         r"RGBDFolderDataModule \([^)]*\)$"):
        predict_options(["camera=freiburg1"], "folder")


# --------------------------------------------------------------------------- what a root is for
def test_one_frame_capture_is_usable_for_predict_and_says_why_not_for_fit(tmp_path):
    capture = C.write_tum(tmp_path, frames=1)
    status, text = verify(["tum", str(capture.root)])
    assert status == 0, text
    assert "  predict  yes: 1 frame (dmzoo complete)" in text
    assert "  fit      no: the val split has no usable frames (1 usable frame in all; it needs one for each split" in text
    assert text.rstrip().endswith("usable for predict (not fit, test): no problems found.")
    capture = C.write_redwood(tmp_path / "ten", frames=10)
    status, text = verify(["redwood", str(capture.root), "-o", "val_fraction=0.2"])
    assert status == 0 and "  fit      yes: 8 training frames and 2 validation frames" in text
    assert "  test     yes: 2 test frames" in text and text.rstrip().endswith("usable: no problems found.")


# ---------------------------------------------------------------------------- fuzzer findings
def test_npy_header_that_is_not_a_python_literal_names_the_file(tmp_path):
    """fuzz/depth_npy: numpy's header parser raised tokenize.TokenError."""
    path = tmp_path / "depth.npy"
    header = "{'descr': '<u2', 'fortran_order': False, 'shape': (2, 2".ljust(117) + "\n"
    path.write_bytes(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + b"\0" * 8)
    with pytest.raises(DataError, match=rf"{path}: not a readable .npy array \(TokenError"):
        read_depth_array(path)


def test_checkpoint_whose_pickle_calls_an_allowed_function_wrongly_is_a_checkpoint_error(tmp_path):
    """fuzz/checkpoint: torch's weights-only unpickler let a TypeError out of a rebuild call."""
    import zipfile

    from dmzoo.checkpoint_io import CheckpointError, read_lightning_checkpoint

    path = tmp_path / "last.ckpt"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("archive/data.pkl", b"\x80\x02ctorch._utils\n_rebuild_tensor_v2\n)R.")
        archive.writestr("archive/version", b"3\n")
        archive.writestr("archive/byteorder", b"little")
    with pytest.raises(CheckpointError, match=rf"checkpoint '{path}' is not a readable torch file \(TypeError\)"):
        read_lightning_checkpoint(path)


@pytest.mark.parametrize("length, problem", [
    (2, "it is 2 bytes with no MATLAB v5 header"), (127, "it is 127 bytes with no MATLAB v5 header"),
    (132, "it ends inside the tag of the element at byte 128"),
    (200, "element at byte 128 claims 376 bytes, but only 64 follow its tag")])
def test_truncated_splits_mat_names_the_file(tmp_path, length, problem):
    """fuzz/nyuv2_mat: scipy's MatReadError, IndexError and TypeError escaped read_splits on these cuts."""
    from scipy.io import savemat

    from dmzoo.data.nyuv2 import read_splits

    path = tmp_path / "splits.mat"
    savemat(path, {"trainNdxs": np.arange(1.0, 40.0)[:, None], "testNdxs": np.array([[2.0]])})
    path.write_bytes(path.read_bytes()[:length])
    with pytest.raises(DataError, match=rf"{path}: not a readable MATLAB v5 MAT file: {problem}.*; re-download "
                                        r"splits.mat from the NYU Depth v2 page$"):
        read_splits(path)


def test_labeled_mat_with_a_corrupt_heap_names_the_file(tmp_path):
    """fuzz/nyuv2_mat: h5py's RuntimeError (bad local heap signature) escaped the labeled file's checks."""
    from dmzoo.data.nyuv2 import _LabeledFile

    path = F.write_matlab_v73(tmp_path / "nyu_depth_v2_labeled.mat", {"images": np.zeros((2, 2, 3, 1), np.uint8)})
    path.write_bytes(path.read_bytes().replace(b"HEAP", b"PAEH"))
    with pytest.raises(DataError, match=rf"{path}: not a readable MATLAB v7.3 \(HDF5\) file \(RuntimeError: .*"
                                        r"bad local heap signature"):
        _LabeledFile(path).count()


FUZZ_FINDINGS = Path(__file__).parent / "data" / "fuzz"
"""Inputs the fuzzer found, one folder per target (fuzz/run_all.py --ci replays them first)."""


@pytest.mark.parametrize("name, problem", [
    ("scipy-unboundlocalerror.mat", "element at byte 128 claims 1881160366 bytes, but only 152 follow its tag"),
    ("scipy-segfault.mat", "variable 'trainNdxs' holds values of type 0, not a numeric MATLAB type")])
def test_splits_mat_that_breaks_scipys_reader_names_the_file(tmp_path, name, problem):
    """fuzz/nyuv2_mat: scipy's loadmat raised UnboundLocalError on one of these 288-byte files and died of a
    segmentation fault on the other (a values element of type 0); the v5 reader checks every tag first."""
    from dmzoo.data.nyuv2 import read_splits

    path = tmp_path / "splits.mat"
    path.write_bytes((FUZZ_FINDINGS / "nyuv2_mat" / name).read_bytes())
    with pytest.raises(DataError, match=rf"{path}: not a readable MATLAB v5 MAT file: {problem}"):
        read_splits(path)


@pytest.mark.parametrize("compress", [False, True])
def test_splits_mat_v5_reader_matches_scipy(tmp_path, compress):
    """The v5 reader against scipy's loadmat: every numeric storage type, row and column vectors, other
    variables skipped."""
    from scipy.io import loadmat, savemat

    from dmzoo.data.nyuv2 import read_matlab_v5, read_splits

    rng = np.random.default_rng(0)
    for dtype in (np.float64, np.float32, np.uint8, np.int16, np.uint16, np.int32, np.uint32, np.int64, np.uint64):
        train = rng.integers(1, 120, size=(7, 1)).astype(dtype)
        path = tmp_path / f"{np.dtype(dtype).name}.mat"
        savemat(path, {"scenes": "kitchen", "images": np.ones((3, 4)), "trainNdxs": train, "testNdxs": train[:3].T},
                do_compression=compress)
        reference = loadmat(path)
        values = read_matlab_v5(path, ("trainNdxs", "testNdxs"))
        for key in ("trainNdxs", "testNdxs"):
            assert values[key].dtype == np.float64
            np.testing.assert_array_equal(values[key], reference[key].ravel(order="F"))
        np.testing.assert_array_equal(read_splits(path)["train"], train.ravel().astype(np.int64) - 1)


def test_splits_mat_v5_reader_reads_doubles_stored_as_small_integers(tmp_path):
    """MATLAB stores whole doubles in the smallest integer type that holds them (here miUINT16 in an
    mxDOUBLE_CLASS array, patched into scipy's output); their values are the indices."""
    from scipy.io import savemat

    from dmzoo.data.nyuv2 import read_splits

    path = tmp_path / "splits.mat"
    savemat(path, {"trainNdxs": np.array([[1], [795], [1449]], np.uint16), "testNdxs": np.array([[2]], np.uint16)})
    data = bytearray(path.read_bytes())
    flags = [index for index in range(len(data)) if data[index:index + 16] == struct.pack("<4I", 6, 8, 11, 0)]
    assert len(flags) == 2
    for start in flags:
        data[start + 8] = 6  # array flags: mxUINT16_CLASS -> mxDOUBLE_CLASS; the values stay miUINT16
    path.write_bytes(bytes(data))
    splits = read_splits(path)
    assert splits["train"].tolist() == [0, 794, 1448] and splits["test"].tolist() == [1]


def test_splits_mat_variable_larger_than_any_split_is_refused_inflating_at_most_its_bound(tmp_path):
    """A compressed 20 MB variable (a zlib bomb in a 30 kB file) is inflated only to MAX_V5_VARIABLE bytes:
    skipped when it is not a split, refused when it is; indices must be whole and at least 1."""
    import tracemalloc

    from scipy.io import savemat

    from dmzoo.data.nyuv2 import MAX_V5_VARIABLE, read_splits

    path = tmp_path / "splits.mat"
    bomb = np.ones((2_500_000, 1))
    savemat(path, {"rawDepths": bomb, "trainNdxs": [[1.0]], "testNdxs": [[2.0]]}, do_compression=True)
    tracemalloc.start()
    try:
        assert read_splits(path)["test"].tolist() == [1]
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert path.stat().st_size < 100_000 and peak < 3 * MAX_V5_VARIABLE < bomb.nbytes / 5
    savemat(path, {"trainNdxs": bomb, "testNdxs": [[2.0]]}, do_compression=True)
    with pytest.raises(DataError, match=rf"{path}: not a readable MATLAB v5 MAT file: variable 'trainNdxs' takes "
                                        rf"more than {MAX_V5_VARIABLE} bytes, more than 144900 indices take"):
        read_splits(path)
    for bad in (0.0, 2.5, np.nan):
        savemat(path, {"trainNdxs": [[1.0], [bad]], "testNdxs": [[2.0]]})
        with pytest.raises(DataError, match=rf"{path}: trainNdxs must hold whole 1-based MATLAB indices \(1 to "
                                            rf"2147483647\), found {bad}"):
            read_splits(path)


def deflated_zeros(mebibytes: int) -> bytes:
    """A zlib stream of ``mebibytes`` MiB of zeros (1 kB per MiB), built without deflating them: one
    MiB deflated up to a full flush (which resets the window, so the block stands alone), repeated."""
    zero = bytes(1 << 20)
    deflater = zlib.compressobj(9)
    header = (deflater.compress(zero) + deflater.flush(zlib.Z_FULL_FLUSH))[:2]
    block = deflater.compress(zero) + deflater.flush(zlib.Z_FULL_FLUSH)
    checksum = 1
    for _ in range(mebibytes):
        checksum = zlib.adler32(zero, checksum)
    return header + block * mebibytes + b"\x03\x00" + checksum.to_bytes(4, "big")  # an empty final block


def test_v73_mat_chunk_that_inflates_beyond_the_readers_bound_is_refused_before_h5py_inflates_it(tmp_path):
    """h5py inflates a compressed chunk to whatever its stream holds (here it returns the labeled frame
    after inflating all 64 MiB). A 40 kB splits.mat whose trainNdxs declares one chunk of 4096x1024 doubles
    (32 MiB, 29 times MAX_SPLIT_BYTES) is refused from its layout; a 72 kB labeled file whose depths chunk
    is one 1.2 MB frame, as NYUv2's, but holds a stream of 64 MiB is refused after inflating 1.2 MB of it;
    both errors name the file, the variable and the bound."""
    import tracemalloc

    import h5py

    from dmzoo.data.nyuv2 import MAX_SPLIT_BYTES, _LabeledFile, read_splits

    assert len(zlib.decompress(deflated_zeros(3))) == 3 << 20
    splits = tmp_path / "splits.mat"
    with h5py.File(splits, "w") as handle:
        handle.create_dataset("testNdxs", data=[[2.0]])
        train = handle.create_dataset("trainNdxs", shape=(1, 2), maxshape=(None, None), chunks=(4096, 1024),
                                      dtype="f8", compression="gzip")
        train.id.write_direct_chunk((0, 0), deflated_zeros(32))
    labeled = tmp_path / "nyu_depth_v2_labeled.mat"
    with h5py.File(labeled, "w") as handle:
        handle.create_dataset("images", shape=(1, 3, 640, 480), dtype="u1")
        handle.create_dataset("rawDepths", shape=(1, 640, 480), dtype="f4")
        depths = handle.create_dataset("depths", shape=(1, 640, 480), chunks=(1, 640, 480), dtype="f4",
                                       compression="gzip")
        depths.id.write_direct_chunk((0, 0, 0), deflated_zeros(64))
    assert splits.stat().st_size < 50_000 and labeled.stat().st_size < 100_000
    tracemalloc.start()
    try:
        with pytest.raises(DataError, match=rf"^{splits}: 'trainNdxs' is stored in chunks of h5py shape \(4096, "
                                            rf"1024\) \(33554432 bytes each, decompressed\), so this read "
                                            rf"decompresses 33554432 bytes, more than the {MAX_SPLIT_BYTES} bytes "
                                            r"this reader allows; re-download splits.mat from the NYU Depth v2 page"):
            read_splits(splits)
        source = _LabeledFile(labeled)
        try:
            assert source.count() == 1
            with pytest.raises(DataError, match=rf"^{labeled}: 'depths' chunk at \(0, 0, 0\) inflates to more than "
                                                r"the 1228800 bytes its chunk shape \(1, 640, 480\) holds; "
                                                r"re-download nyu_depth_v2_labeled.mat$"):
                source.frame(0)
        finally:
            source.handle().close()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20  # the colour frame and at most one depth chunk, not the 64 MiB the stream holds


def test_v73_labeled_file_deflated_in_frame_chunks_reads_every_frame_inflating_each_chunk_once(tmp_path,
                                                                                              monkeypatch):
    """The other side of the bound: chunks of one frame, deflated, shuffled and checksummed (fletcher32
    after deflate, so the checked stream is the chunk less its checksum) read as written; the streams a
    frame read has inflated to check them are not inflated again on the next read of that frame."""
    from types import SimpleNamespace

    import h5py

    from dmzoo.data import hdf5
    from dmzoo.data.nyuv2 import _LabeledFile

    inflated = []
    monkeypatch.setattr(hdf5, "zlib", SimpleNamespace(error=zlib.error, decompressobj=lambda: inflated.append(1)
                                                      or zlib.decompressobj()))
    rgb = np.stack([F.smooth_rgb(480, 640, n) for n in range(2)])
    depths, raw = F.nyu_ramp_depths(2)
    labeled = tmp_path / "nyu_depth_v2_labeled.mat"
    with h5py.File(labeled, "w") as handle:
        for key, frames in (("images", rgb.transpose(0, 3, 2, 1)), ("depths", depths.transpose(0, 2, 1)),
                            ("rawDepths", raw.transpose(0, 2, 1))):
            handle.create_dataset(key, data=frames, chunks=(1, *frames.shape[1:]), compression="gzip",
                                  shuffle=True, fletcher32=True)
    source = _LabeledFile(labeled)
    try:
        assert source.count() == 2
        for index in (1, 0, 1):
            frame_rgb, frame_raw, frame_depth = source.frame(index)
            np.testing.assert_array_equal(frame_rgb, rgb[index])
            np.testing.assert_array_equal(frame_depth, depths[index])
            np.testing.assert_array_equal(frame_raw, raw[index])
        assert len(inflated) == 6  # three variables of two frames, though frame 1 was read twice
        assert sorted(source._checked) == [(key, (index, 0, 0, 0) if key == "images" else (index, 0, 0))
                                           for key in ("depths", "images", "rawDepths") for index in (0, 1)]
    finally:
        source.handle().close()


def test_png_chunk_claiming_more_than_the_file_holds_is_refused_unread(tmp_path):
    """fuzz/depth_png: a 196-byte PNG whose IDAT claims 1 GiB made Pillow allocate it (fp.read(length));
    chunk lengths are now checked against the file's size, and no read asks for more than the file has."""
    import tracemalloc

    from dmzoo.data.io import _BoundedFile

    crash = tmp_path / "depth.png"
    crash.write_bytes((FUZZ_FINDINGS / "depth_png" / "idat-claims-1gib.png").read_bytes())
    lying = png_header_only(tmp_path / "rgb.png", 16, 12, bit_depth=8)
    data = bytearray(lying.read_bytes())
    struct.pack_into(">I", data, 33, 2**31 - 1)  # the IDAT chunk's length; its zlib stream stays complete
    lying.write_bytes(bytes(data))
    tracemalloc.start()
    try:
        with pytest.raises(DataError, match=rf"{crash}: corrupt or truncated image \(PNG chunk 'IDAT' at byte 33 "
                                            r"claims 1073741864 bytes of data and a 4-byte CRC, but only 155 bytes "
                                            r"follow its header\); re-extract or re-download this file$"):
            read_depth_png(crash, 1000.0)
        with pytest.raises(DataError, match=rf"{lying}: corrupt or truncated image \(PNG chunk 'IDAT' at byte 33 "
                                            r"claims 2147483647 bytes"):
            read_rgb(lying)
        with _BoundedFile(crash) as handle:  # what any Pillow plugin reads through: at most what is left
            handle.seek(100)
            assert handle.read(2**31) == crash.read_bytes()[100:] and handle.read(2**31) == b""
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20
    truncated = tmp_path / "cut.png"
    truncated.write_bytes(png_header_only(tmp_path / "whole.png", 16, 12).read_bytes()[:-14])  # in IDAT's CRC
    with pytest.raises(DataError, match=rf"{truncated}: corrupt or truncated image \(PNG chunk 'IDAT' at byte 33 "
                                        r"claims \d+ bytes of data and a 4-byte CRC, but only \d+ bytes follow"):
        read_depth_png(truncated, 1000.0)


def test_tiff_read_by_pillow_as_another_format_reads_no_more_than_the_file_has(tmp_path):
    """fuzz/depth_tiff: this 44-byte file is a GIMP brush to Pillow, whose header's comment length
    (1 GiB) Pillow read in one call (MemoryError); through _BoundedFile it reads the 16 bytes there."""
    import tracemalloc

    path = tmp_path / "depth.tif"
    path.write_bytes((FUZZ_FINDINGS / "depth_tiff" / "gbr-comment-length.tif").read_bytes())
    tracemalloc.start()
    try:
        with pytest.raises(DataError, match=rf"{path}: header says the image is over 178956970 pixels"):
            read_depth_array(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 << 20


def test_checkpoint_whose_pickle_has_a_malformed_persistent_id_is_a_checkpoint_error(tmp_path):
    """fuzz/checkpoint: torch's loader raised AssertionError ("saved_id must be a tuple") on this file."""
    from dmzoo.checkpoint_io import CheckpointError, read_lightning_checkpoint

    path = tmp_path / "last.ckpt"
    path.write_bytes((FUZZ_FINDINGS / "checkpoint" / "persistent-id-not-a-tuple.ckpt").read_bytes())
    with pytest.raises(CheckpointError, match=rf"checkpoint '{path}' is not a readable torch file \(AssertionError\)"):
        read_lightning_checkpoint(path)


def test_labeled_mat_whose_variable_is_not_an_array_names_the_file(tmp_path):
    """fuzz/nyuv2_mat: in this file 'images' is an HDF5 committed datatype, and h5py's AttributeError
    ('Datatype' object has no attribute 'shape') escaped the labeled file's checks."""
    from dmzoo.data.nyuv2 import _LabeledFile, read_splits

    path = tmp_path / "splits.mat"
    path.write_bytes((FUZZ_FINDINGS / "nyuv2_mat" / "labeled-images-is-a-datatype.mat").read_bytes())
    with pytest.raises(DataError, match=rf"{path}: MAT file has no variable 'trainNdxs'"):
        read_splits(path)
    labeled = _LabeledFile(path)
    try:
        with pytest.raises(DataError, match=rf"{path}: variable 'images' is not an array but an HDF5 Datatype; "
                                            r"re-download nyu_depth_v2_labeled.mat"):
            labeled.count()
    finally:
        labeled.handle().close()


def test_realsense_focal_length_that_float32_cannot_hold_names_the_camera_info(tmp_path):
    """fuzz/realsense_bag: camera_info's fx was 5.4e-308, positive as float64 and 0 in the float32 the
    SDK keeps, so the field of view was 0 and a division by it raised ZeroDivisionError."""
    from dmzoo.data.layouts.realsense import RealSenseSource

    path = tmp_path / "recording.bag"
    path.write_bytes((FUZZ_FINDINGS / "realsense_bag" / "camera-info-fx-below-float32.bag").read_bytes())
    with pytest.raises(DataError, match=rf"^{path} /device_0/sensor_0/Depth_0/info/camera_info: K \(float32, as the "
                                        r"SDK keeps it\) has focal lengths fx=0, fy=9.76079; they must be positive"):
        RealSenseSource(path, max_time_difference=1.0).read(0)
