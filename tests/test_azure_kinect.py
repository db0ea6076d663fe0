"""The ``azure_kinect`` layout: the real k4arecorder file against the SDK's values, crafted
recordings of every colour format and other depth modes, registration through both lens models,
and one-line errors for broken recordings."""
from __future__ import annotations

import io
import json

import numpy as np
import pytest

av = pytest.importorskip("av")

from fixtures import recordings_mkv as M  # noqa: E402
from dmzoo.data.io import DataError  # noqa: E402
from dmzoo.data.layouts import open_capture  # noqa: E402
from dmzoo.data.layouts.azure_kinect import AzureKinectSource, parse_calibration  # noqa: E402
from dmzoo.data.registration import register_color, register_depth  # noqa: E402

REAL = M.REAL_RECORDING


def packets(path, title: str) -> list[bytes]:
    with av.open(str(path)) as container:
        stream = next(s for s in container.streams.video if s.metadata.get("title") == title)
        return [bytes(packet) for packet in container.demux(stream) if packet.size]


def calibration_json(**replace) -> dict:
    """The real calibration with the cameras' ModelParameters replaced (``depth=``, ``color=``)."""
    document = json.loads(M.real_calibration())
    for camera in document["CalibrationInformation"]["Cameras"]:
        key = {"CALIBRATION_CameraLocationD0": "depth", "CALIBRATION_CameraLocationPV0": "color"}[camera["Location"]]
        if key in replace:
            camera["Intrinsics"]["ModelParameters"] = replace[key]
    return document


# ------------------------------------------------------------------------------- the real recording
def test_real_recording_depth_is_the_stored_big_endian_millimetres_at_the_sdk_device_time():
    source = open_capture("azure_kinect", REAL)
    assert len(source) == 1 and source.problems == [] and source.name(0) == "000000"
    assert source.time(0) == pytest.approx(800222e-6, abs=1e-9)  # pyk4a's depth_timestamp_usec for this file
    native = source._read(source.entries[0])
    (block,) = packets(REAL, "DEPTH")
    stored = np.frombuffer(block, ">u2").reshape(576, 640)  # b16g: big-endian, as the SDK swaps it on reading
    np.testing.assert_array_equal(native.depth, stored.astype(np.float32) / np.float32(1000))
    with av.open(str(REAL)) as container:  # FFmpeg's own gray16be decoding agrees
        stream = next(s for s in container.streams.video if s.metadata.get("title") == "DEPTH")
        decoded = next(container.decode(stream)).to_ndarray()
    np.testing.assert_array_equal(decoded, stored)
    valid = native.depth[native.depth > 0]
    assert 1.4 < float(np.median(valid)) < 1.6 and 0.7 < valid.size / native.depth.size < 0.8


def test_real_recording_colour_decodes_as_ffmpeg_decodes_it():
    native = AzureKinectSource(REAL)._read(AzureKinectSource(REAL).entries[0])
    with av.open(str(REAL)) as container:
        stream = next(s for s in container.streams.video if s.metadata.get("title") == "COLOR")
        ffmpeg = next(container.decode(stream)).to_ndarray(format="rgb24")
    assert native.rgb.shape == (720, 1280, 3) and native.rgb.dtype == np.uint8
    difference = np.abs(native.rgb.astype(int) - ffmpeg)
    assert difference.mean() < 1.5 and np.percentile(difference, 99) <= 8  # two JPEG decoders
    assert native.rgb.std() > 20  # a picture, not a flat fill


def test_real_calibration_gives_the_sdk_intrinsics_and_conversions():
    """Intrinsics of NFOV_UNBINNED / 720P by the SDK's mode rule, and pyk4a's SDK-computed
    conversions for this calibration (tests/unit/test_calibration.py: libk4a's outputs, mm)."""
    calibration = AzureKinectSource(REAL).entries[0].recording.calibration
    depth, color = calibration.depth, calibration.color
    # ModelParameters cx, cy, fx, fy normalised by the 1024x1024 sensor; NFOV unbinned crops (192, 180).
    np.testing.assert_allclose([depth.fx, depth.fy, depth.cx, depth.cy],
                               [504.60764, 504.73251, 332.78107, 348.82971], atol=1e-4)
    # 4096x3072 sensor scaled to 1280x960, 120 rows cropped from the top for 720p.
    np.testing.assert_allclose([color.fx, color.fy, color.cx, color.cy],
                               [611.79535, 611.92698, 639.30434, 365.85290], atol=1e-4)
    assert (depth.p1, depth.p2) == (pytest.approx(2.0557534e-05), pytest.approx(-7.2104158e-05))  # JSON [13], [12]
    assert color.metric_radius == 1.7 and depth.metric_radius == pytest.approx(1.74)  # 0 in the JSON -> the default
    x, y = color.unproject(np.array([250.0]), np.array([300.0]))
    point_color = np.array([x[0], y[0], 1.0]) * 250.0
    np.testing.assert_allclose(point_color, [-154.5365753173828, -26.12171173095703, 250.0], atol=1e-3)
    depth_from_color = np.linalg.inv(calibration.T_color_from_depth)
    point_depth = depth_from_color[:3, :3] @ point_color / 1000 + depth_from_color[:3, 3]
    np.testing.assert_allclose(point_depth * 1000, [-122.29087829589844, -45.17741394042969, 243.19528198242188],
                               atol=1e-3)
    T = calibration.T_color_from_depth
    u, v = color.project((T[:3, :3] @ point_depth + T[:3, 3])[:, None])
    np.testing.assert_allclose([u[0], v[0]], [250.0, 300.0], atol=1e-4)
    far = T[:3, :3] @ np.array([1031.4664306640625, 1325.8529052734375, 2117.6611328125]) / 1000 + T[:3, 3]
    np.testing.assert_allclose(far * 1000, [1000.0, 1500.0, 2000.0], atol=1e-3)  # Rt translation is metres


def test_mode_intrinsics_match_what_the_sdk_printed_for_other_devices():
    # transformation.exe on a recording (github.com/panispani/3DReconstruct, pointCloudGen/calib.md):
    # raw ModelParameters and the SDK's NFOV_UNBINNED depth and 1080P colour intrinsics it printed.
    depth = [0.5122697949409485, 0.49451231956481934, 0.4921168386936188, 0.4921667277812958, 3.1305770874023438,
             2.324939012527466, 0.1304156482219696, 3.458651542663574, 3.350114583969116, 0.6629416346549988, 0, 0,
             -0.0000511557373101823, 0.00008132171933539212]
    color = [0.4967627227306366, 0.5108628273010254, 0.470907062292099, 0.6274453997612, 0.7227460145950317,
             -2.8855903148651123, 1.6327226161956787, 0.6021990180015564, -2.7196261882781982, 1.565053105354309, 0, 0,
             -0.0001431911950930953, 0.0007828465895727277]
    calibration = parse_calibration(json.dumps(calibration_json(depth=depth, color=color)).encode(), "NFOV_UNBINNED",
                                    "1080P", "test")
    d, c = calibration.depth, calibration.color
    np.testing.assert_allclose([d.cx, d.cy, d.fx, d.fy], [332.064270, 325.880615, 503.927643, 503.978729], atol=2e-5)
    np.testing.assert_allclose([c.cx, c.cy, c.fx, c.fy], [953.284424, 555.142456, 904.141541, 903.521362], atol=2e-5)
    tangential = (round(d.p1, 6), round(d.p2, 6), round(c.p1, 6), round(c.p2, 6))
    assert tangential == (0.000081, -0.000051, 0.000783, -0.000143)  # the printed p1, p2: JSON [13], [12]
    # Open3D's intrinsic for another device's 1080P colour (github.com/etiennedub/pyk4a issue #35).
    color = [0.49665233492851257, 0.50851589441299438, 0.47886967658996582, 0.6384580135345459, 0.32674625515937805,
             -2.3125674724578857, 1.3249306678771973, 0.21215163171291351, -2.1464962959289551, 1.2583736181259155, 0,
             0, -0.00038163267890922725, 0.000783831172157079]
    c = parse_calibration(json.dumps(calibration_json(color=color)).encode(), "NFOV_UNBINNED", "1080P", "test").color
    np.testing.assert_allclose([c.fx, c.fy, c.cx, c.cy], [919.42980957, 919.3795166, 953.07250977, 551.76287842],
                               atol=2e-5)


@pytest.mark.parametrize(("mode", "size", "principal"), [
    ("NFOV_2X2BINNED", (288, 320), (0.51296979 * 512 - 96.5, 0.51692355 * 512 - 90.5)),
    ("NFOV_UNBINNED", (576, 640), (0.51296979 * 1024 - 192.5, 0.51692355 * 1024 - 180.5)),
    ("WFOV_2X2BINNED", (512, 512), (0.51296979 * 512 - 0.5, 0.51692355 * 512 - 0.5)),
    ("WFOV_UNBINNED", (1024, 1024), (0.51296979 * 1024 - 0.5, 0.51692355 * 1024 - 0.5)),
    ("PASSIVE_IR", (1024, 1024), (0.51296979 * 1024 - 0.5, 0.51692355 * 1024 - 0.5)),
])
def test_each_depth_mode_crops_and_scales_the_calibration_as_the_sdk(mode, size, principal):
    lens = parse_calibration(M.real_calibration(), mode, "720P", "test").depth
    scale = 512 if "2X2" in mode else 1024
    assert lens.size == size
    np.testing.assert_allclose([lens.cx, lens.cy, lens.fx, lens.fy],
                               [*principal, 0.49278089 * scale, 0.49290285 * scale], atol=1e-4)


@pytest.mark.parametrize(("resolution", "grid", "crop_rows"), [
    ("720P", (1280, 960), 120), ("1080P", (1920, 1440), 180), ("1440P", (2560, 1920), 240),
    ("1536P", (2048, 1536), 0), ("2160P", (3840, 2880), 360), ("3072P", (4096, 3072), 0)])
def test_each_colour_resolution_crops_the_4_3_sensor_as_the_sdk(resolution, grid, crop_rows):
    lens = parse_calibration(M.real_calibration(), "NFOV_UNBINNED", resolution, "test").color
    width, height = grid
    assert lens.size == (height - 2 * crop_rows, width)
    np.testing.assert_allclose([lens.cx, lens.cy, lens.fx, lens.fy],
                               [0.49984714 * width - 0.5, 0.50661761 * height - crop_rows - 0.5, 0.47796512 * width,
                                0.63742393 * height], atol=1e-3)


def test_a_16_9_colour_calibration_is_widened_to_the_4_3_sensor_first():
    document = calibration_json()
    color = next(c for c in document["CalibrationInformation"]["Cameras"] if c["Location"].endswith("PV0"))
    color["SensorWidth"], color["SensorHeight"] = 4096, 2304
    color["Intrinsics"]["ModelParameters"][:4] = [0.5, 0.5, 0.47, 0.84]
    lens = parse_calibration(json.dumps(document).encode(), "NFOV_UNBINNED", "720P", "test").color
    # (0.5 * 2304 + 384) / 3072 = 0.5 of the 4:3 sensor; fy 0.84 * 2304 / 3072 = 0.63.
    np.testing.assert_allclose([lens.cx, lens.cy, lens.fx, lens.fy],
                               [0.5 * 1280 - 0.5, 0.5 * 960 - 120.5, 0.47 * 1280, 0.63 * 960], atol=1e-9)


def test_a_lens_model_that_bends_back_is_valid_only_up_to_where_it_does():
    document = calibration_json()
    depth = next(c for c in document["CalibrationInformation"]["Cameras"] if c["Location"].endswith("D0"))
    depth["Intrinsics"]["ModelParameters"][4:10] = [-1.0, 0, 0, 0, 0, 0]  # r (1 - r^2): turns at r = 0.577
    lens = parse_calibration(json.dumps(document).encode(), "WFOV_UNBINNED", "720P", "test").depth
    assert 0.55 < lens.metric_radius < 0.577  # where the slope 1 - 3 r^2 falls below 0.05
    u, v = lens.project(np.array([[0.5, 0.7], [0.0, 0.0], [1.0, 1.0]]))
    assert np.isfinite(u[0]) and np.isnan(u[1]) and np.isnan(v[1])  # r = 0.7 would land back inside r = 0.577


# ------------------------------------------------------------------------------- crafted recordings
@pytest.mark.parametrize(("color_format", "depth_mode"), [
    ("NV12", "NFOV_2X2BINNED"), ("YUY2", "WFOV_2X2BINNED"), ("BGRA", "NFOV_2X2BINNED"), ("MJPG", "NFOV_UNBINNED")])
def test_every_colour_format_and_depth_mode_reads_its_own_frames(tmp_path, color_format, depth_mode):
    recording = M.write_azure_mkv(tmp_path / "a.mkv", frames=3, color_format=color_format, depth_mode=depth_mode)
    source = AzureKinectSource(tmp_path)  # the folder holding it
    assert [source.name(i) for i in range(3)] == ["000000", "000001", "000002"] and source.problems == []
    for index in range(3):
        assert source.time(index) == pytest.approx(recording.times[index], abs=1e-9)
        native = source._read(source.entries[index])
        np.testing.assert_array_equal(native.depth, recording.depth_mm[index] / np.float32(1000))
        assert native.rgb.shape == (720, 1280, 3)
        tolerance = 0 if color_format == "BGRA" else 3
        np.testing.assert_allclose(native.rgb.reshape(-1, 3).mean(0), M.color_of(index), atol=tolerance)
        assert int(np.ptp(native.rgb.reshape(-1, 3), axis=0).max()) <= 2 * tolerance
    strided = AzureKinectSource(recording.path, stride=2)
    assert [strided.name(i) for i in range(len(strided))] == ["000000", "000002"]


def test_depth_is_paired_with_colour_after_the_depth_delay(tmp_path):
    # 20 ms after its colour frame is more than half a 30 fps period: only the delay tag pairs them.
    recording = M.write_azure_mkv(tmp_path / "a.mkv", frames=2, depth_delay_ns=20_000_000)
    source = AzureKinectSource(recording.path)
    assert len(source) == 2 and source.problems == []
    assert [source.time(i) for i in range(2)] == pytest.approx(recording.times, abs=1e-9)
    assert source.time(0) == pytest.approx((M.START_OFFSET_NS + 20_000_000) * 1e-9)


def render_plane(lens, normal: np.ndarray, distance: float) -> np.ndarray:
    """Depth (along the optical axis) of the plane normal . P = distance seen through ``lens``."""
    v, u = np.mgrid[0:lens.size[0], 0:lens.size[1]].astype(np.float64)
    x, y = lens.unproject(u, v)
    return distance / (normal[0] * x + normal[1] * y + normal[2])


def test_registered_depth_of_a_slanted_plane_is_within_a_millimetre_through_both_lenses(tmp_path):
    calibration = parse_calibration(M.real_calibration(), "NFOV_UNBINNED", "720P", "test")
    normal, distance = np.array([-0.2, 0.1, 1.0]), 1.1  # Z = 1.1 + 0.2 X - 0.1 Y (depth camera, metres)
    depth = np.nan_to_num(np.rint(render_plane(calibration.depth, normal, distance) * 1000)).astype(">u2")
    recording = M.write_azure_mkv(tmp_path / "plane.mkv", frames=1, depth_mode="NFOV_UNBINNED",
                                  depth_payloads=[depth.tobytes()])
    frame = AzureKinectSource(recording.path, grid="rgb").read(0)
    T = calibration.T_color_from_depth
    normal_color = T[:3, :3] @ normal
    truth = render_plane(calibration.color, normal_color, distance + normal_color @ T[:3, 3])
    covered = frame.depth > 0
    assert covered.mean() > 0.6
    error = np.abs(frame.depth - truth)[covered]
    assert np.mean(error < 1e-3) >= 0.99, np.percentile(error, [50, 99])
    np.testing.assert_allclose(frame.intrinsics, calibration.color.K)
    # Without the lens models (pinhole reprojection) the same frame misses by more.
    pinhole = register_depth(depth.astype(np.float32) / 1000, calibration.depth.K, calibration.color.K, T, (720, 1280))
    assert np.mean(np.abs(pinhole - truth)[pinhole > 0] < 1e-3) < 0.9


def test_colour_on_the_depth_grid_is_sampled_where_the_colour_lens_images_each_depth_pixel(tmp_path):
    calibration = parse_calibration(M.real_calibration(), "NFOV_2X2BINNED", "720P", "test")
    v, u = np.mgrid[0:720, 0:1280]
    coded = np.stack([np.rint(u * 255 / 1279), np.rint(v * 255 / 719), np.zeros_like(u)], -1).astype(np.uint8)
    depth = np.full((288, 320), 1000, ">u2")
    recording = M.write_azure_mkv(tmp_path / "coded.mkv", frames=1, color_format="BGRA",
                                  depth_payloads=[depth.tobytes()], images=[coded])
    frame = AzureKinectSource(recording.path).read(0)
    assert frame.rgb.shape == (288, 320, 3)
    np.testing.assert_allclose(frame.intrinsics, calibration.depth.K)
    rays = calibration.depth.pixel_rays().centres
    T = calibration.T_color_from_depth
    points = T[:3, :3] @ np.stack([rays[0].ravel(), rays[1].ravel(), np.ones(rays[0].size)]) + T[:3, 3:4]
    expected_u, expected_v = (axis.reshape(288, 320) for axis in calibration.color.project(points))
    inside = (expected_u > 2) & (expected_u < 1277) & (expected_v > 2) & (expected_v < 717)
    assert inside.mean() > 0.8
    found_u, found_v = frame.rgb[..., 0] * (1279 / 255), frame.rgb[..., 1] * (719 / 255)
    assert np.abs(found_u - expected_u)[inside].max() <= 3 and np.abs(found_v - expected_v)[inside].max() <= 3
    pinhole = register_color(frame.rgb, np.ones((288, 320)), calibration.depth.K, calibration.color.K, T)
    assert pinhole.shape == frame.rgb.shape and np.abs(pinhole.astype(int) - frame.rgb).max() > 6


# ------------------------------------------------------------------------------- broken recordings
def one_line_error(path, fragment: str, root=None) -> None:
    with pytest.raises(DataError) as info:
        AzureKinectSource(root or path).read(0)
    message = str(info.value)
    assert "\n" not in message and str(path) in message and fragment in message, message


def test_missing_parts_of_a_recording_are_one_line_errors_naming_the_file(tmp_path):
    one_line_error(M.write_azure_mkv(tmp_path / "nocal.mkv", calibration=None).path,
                   "has no calibration.json attachment")
    one_line_error(M.write_azure_mkv(tmp_path / "nodepth.mkv", tracks=("COLOR",)).path, "no DEPTH track")
    one_line_error(M.write_azure_mkv(tmp_path / "nocolour.mkv", tracks=("DEPTH",)).path, "no COLOR track")
    one_line_error(M.write_azure_mkv(tmp_path / "noperiod.mkv", period=False).path, "declares no frame duration")
    one_line_error(M.write_azure_mkv(tmp_path / "mode.mkv", depth_mode_tag="NFOV_3X3").path,
                   "depth mode (tag K4A_DEPTH_MODE) is 'NFOV_3X3'")
    unknown = M.write_azure_mkv(tmp_path / "fourcc.mkv").path
    unknown.write_bytes(unknown.read_bytes().replace(b"NV12", b"ZZZZ"))
    one_line_error(unknown, "COLOR track's codec is not one FFmpeg knows")
    junk = tmp_path / "junk.mkv"
    junk.write_bytes(b"not a recording" * 100)
    one_line_error(junk, "not a readable Matroska recording")
    (tmp_path / "two").mkdir()
    for name in ("a.mkv", "b.mkv"):
        M.write_azure_mkv(tmp_path / "two" / name)
    one_line_error(tmp_path / "two", "holds 2 .mkv files")


@pytest.mark.parametrize(("calibration", "fragment"), [
    (b"{not json", "calibration.json is not JSON"),
    (b"\xff\xfe\x00", "calibration.json is not JSON"),
    (b'{"CalibrationInformation": {}}', "has no CalibrationInformation.Cameras"),
    ("drop:Intrinsics", "has no depth camera.Intrinsics"),
    ("short:ModelParameters", "depth camera.Intrinsics.ModelParameters is not a list of 14 or more finite numbers"),
    ("set:Rt", "colour camera.Rt.Rotation is not a rotation matrix"),
    ("set:SensorWidth", "depth camera sensor is 640x1024; the depth camera's is 1024x1024"),
    ("set:Location", "has no camera with Location CALIBRATION_CameraLocationD0"),
    ("set:ModelType", "colour camera has lens model \"['x']\"; the SDK projects only with"),
    ("set:focal", "depth camera has focal lengths 1e+30, 0.4929 and principal point 0.513, 0.5169 (in sensor sizes)"),
    ("set:tilt", "colour camera.Rt.Rotation turns it 90 degrees from the depth camera"),
    ("set:baseline", "colour camera.Rt.Translation is 5 m from the depth camera's origin"),
    ("set:MetricRadius", "depth camera has MetricRadius 100, tangential terms"),
])
def test_a_bad_calibration_is_a_one_line_error_naming_the_field(tmp_path, calibration, fragment):
    if isinstance(calibration, str):
        document = calibration_json()
        depth, color = sorted(document["CalibrationInformation"]["Cameras"], key=lambda c: c["Location"])
        action = calibration.split(":")[0]
        if action == "drop":
            del depth["Intrinsics"]
        elif action == "short":
            depth["Intrinsics"]["ModelParameters"] = depth["Intrinsics"]["ModelParameters"][:5]
        else:
            {"set:Rt": lambda: color["Rt"].update(Rotation=[2, 0, 0, 0, 1, 0, 0, 0, 1]),
             "set:SensorWidth": lambda: depth.update(SensorWidth=640),
             "set:Location": lambda: depth.update(Location={"D0": True}),
             "set:ModelType": lambda: color["Intrinsics"].update(ModelType=["x"]),
             "set:focal": lambda: depth["Intrinsics"]["ModelParameters"].__setitem__(2, 1e30),
             "set:tilt": lambda: color["Rt"].update(Rotation=[1, 0, 0, 0, 0, -1, 0, 1, 0]),
             "set:baseline": lambda: color["Rt"].update(Translation=[5, 0, 0]),
             "set:MetricRadius": lambda: depth.update(MetricRadius=100)}[calibration]()
        calibration = json.dumps(document).encode()
    one_line_error(M.write_azure_mkv(tmp_path / "cal.mkv", calibration=calibration).path, fragment)


def test_blocks_and_headers_of_the_wrong_size_are_one_line_errors(tmp_path):
    short = M.write_azure_mkv(tmp_path / "short.mkv", frames=1, depth_payloads=[bytes(100)]).path
    one_line_error(short, "frame 000000: depth block has 100 bytes, but depth mode NFOV_2X2BINNED is 320x288x2")
    one_line_error(M.write_azure_mkv(tmp_path / "odd.mkv", color_size=(9999, 7777)).path,
                   "COLOR track is 9999x7777, not an Azure Kinect colour resolution (1280x720, 1920x1080")
    one_line_error(M.write_azure_mkv(tmp_path / "huge.mkv", color_size=(100000, 100000)).path,
                   "COLOR track declares no frame size FFmpeg accepts")
    one_line_error(M.write_azure_mkv(tmp_path / "depth.mkv", depth_size=(640, 576)).path,
                   "DEPTH track is 'b16g' 640x576; depth mode NFOV_2X2BINNED records 'b16g' 320x288")
    one_line_error(M.write_azure_mkv(tmp_path / "vast.mkv", depth_size=(65535, 65535)).path,
                   "DEPTH track declares no frame size FFmpeg accepts")


def test_a_truncated_recording_keeps_its_whole_frames_and_says_it_is_truncated(tmp_path):
    path = M.write_azure_mkv(tmp_path / "cut.mkv", frames=2).path
    data = path.read_bytes()
    path.write_bytes(data[:-1000])  # inside the last depth block
    source = AzureKinectSource(path)
    assert len(source) == 1 and source.read(0).depth.shape == (288, 320)
    assert any("truncated" in problem.message and problem.path == str(path) for problem in source.problems)
    path.write_bytes(data[:len(data) // 4])  # inside the first frame
    one_line_error(path, "no depth frame in the DEPTH track (file ends")


# ------------------------------------------------------------------------------- command line
def test_verify_data_reads_the_real_recording_file(tmp_path):
    from dmzoo.data.verify import main

    out = io.StringIO()
    assert main(["azure_kinect", str(REAL)], out=out) == 0, out.getvalue()
    text = out.getvalue()
    assert "frame sizes (H x W) after loading: 576x640" in text and "predict  yes: 1 frame" in text


def test_predict_completes_a_recording_file_and_writes_its_point_clouds(tmp_path, capsys):
    import lightning as L
    import torch

    from dmzoo.cli import main
    from dmzoo.module import DepthCompletionSystem

    torch.manual_seed(0)
    module = DepthCompletionSystem(model="lrn_b0")
    checkpoint = tmp_path / "lrn.ckpt"
    torch.save({"epoch": 0, "global_step": 0, "pytorch-lightning_version": L.__version__,
                "state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams)}, checkpoint)
    recording = M.write_azure_mkv(tmp_path / "rec.mkv", frames=1)
    out = tmp_path / "out"
    assert main(["complete", "--checkpoint", str(checkpoint), "--runtime", "torch", "--layout", "azure_kinect",
                 "--input", str(recording.path), "--output", str(out)]) == 0
    assert f"wrote 1 frame(s) to {out}" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["000000.ply", "000000_color.png", "000000_depth.png"]
    assert b"element vertex" in (out / "000000.ply").read_bytes()[:300]  # the layout's intrinsics
