"""dmzoo.viewer: the Rerun recording read back with Rerun's own reader, and the Viewer started with analytics off."""
import os
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest
from PIL import Image

import rerun as rr
from rerun.chunk import RrdReader

from dmzoo.cli import main
from dmzoo.data.layouts import open_capture
from dmzoo.inference import Intrinsics, point_cloud
from dmzoo.runtimes import CompletionSession
from dmzoo.viewer import RerunLog, _viewer_executable, viewer_environment
from fixtures import captures as F

ENTITIES = {"/world", "/world/camera", "/world/camera/rgb", "/world/camera/sensor_depth",
            "/world/camera/completed_depth", "/world/points"}


def read_rrd(path):
    """Entity path -> {column: one value per row, rows in frame order} of the recording at ``path``
    (time columns as integer nanoseconds)."""
    entities = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        columns = entities.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            column = batch.column(name)
            if pa.types.is_duration(column.type) or pa.types.is_timestamp(column.type):
                column = column.cast(pa.int64())
            columns.setdefault(name, []).extend(column.to_pylist())
    for columns in entities.values():
        if "frame" in columns:
            order = np.argsort(columns["frame"], kind="stable")
            for name in columns:
                columns[name] = [columns[name][i] for i in order]
    return entities


def packed_rgba(colours):
    """Rerun's colour component: 0xRRGGBBAA per point, opaque."""
    colours = colours.astype(np.uint32)
    return (colours[:, 0] << 24) | (colours[:, 1] << 16) | (colours[:, 2] << 8) | 0xFF


def test_predict_logs_each_frame_in_3d_and_rerun_reads_it_back(tmp_path, random_b0_checkpoint, capsys):
    capture = F.write_tum(tmp_path, frames=3)
    recording = tmp_path / "frames.rrd"
    assert main(["complete", "--checkpoint", str(random_b0_checkpoint), "--input", str(capture.root), "--layout", "tum",
                 "--output", str(tmp_path / "out"), "--rerun", str(recording)]) == 0
    assert f"wrote the Rerun recording {recording} (open it with: rerun {recording})" in capsys.readouterr().out
    logged = read_rrd(recording)
    assert ENTITIES <= set(logged) and set(logged) - ENTITIES <= {"/__properties"}
    assert logged["/world"]["ViewCoordinates:xyz"] == [[[3, 2, 5]]]  # RDF: x right, y down, z forward
    session, source = CompletionSession(random_b0_checkpoint, "torch"), open_capture("tum", capture.root)
    K = capture.K_depth
    stamps = [float(name) for name in capture.names]
    for i in range(3):
        frame = source.read(i)
        completed = session.complete(frame.rgb, frame.depth)
        camera = logged["/world/camera"]
        assert camera["frame"][i] == i
        assert camera["Pinhole:image_from_camera"][i] == [list(np.float32(K.T.reshape(-1)))]  # column-major
        assert camera["Pinhole:resolution"][i] == [[64.0, 48.0]]
        rgb = logged["/world/camera/rgb"]
        assert rgb["Image:format"][i][0]["width"] == 64 and rgb["Image:format"][i][0]["height"] == 48
        assert bytes(rgb["Image:buffer"][i][0]) == frame.rgb.tobytes()
        for entity, expected in (("sensor_depth", frame.depth), ("completed_depth", completed)):
            columns = logged[f"/world/camera/{entity}"]
            assert columns["DepthImage:meter"][i] == [1.0]
            size = columns["DepthImage:format"][i][0]
            assert (size["width"], size["height"]) == (64, 48)
            values = np.frombuffer(bytes(columns["DepthImage:buffer"][i][0]), np.float32).reshape(48, 64)
            np.testing.assert_array_equal(values, expected)
        # The completed depth logged is the one written: the PNG holds it in millimetres.
        png = np.asarray(Image.open(tmp_path / "out" / f"{capture.names[i]}_depth.png"))
        np.testing.assert_array_equal(png, np.rint(completed * 1000).astype(np.uint16))
        points = logged["/world/points"]
        xyz, colours = point_cloud(completed, frame.rgb, Intrinsics.from_any(K))
        assert len(points["Points3D:positions"][i]) == 48 * 64 == len(xyz)
        np.testing.assert_array_equal(np.array(points["Points3D:positions"][i], np.float32), xyz)
        assert points["Points3D:colors"][i] == packed_rgba(colours).tolist()
        # capture_time: seconds since the first frame's colour stamp (nanoseconds in the file).
        assert abs(camera["capture_time"][i] / 1e9 - (stamps[i] - stamps[0])) < 1e-6


def test_stream_logs_the_frames_it_completed(tmp_path, random_b0_checkpoint, capsys):
    capture = F.write_tum(tmp_path, frames=3)
    recording = tmp_path / "live.rrd"
    assert main(["stream", "--checkpoint", str(random_b0_checkpoint), "--playback", str(capture.root), "--layout", "tum",
                 "--no-realtime", "--rerun", str(recording)]) == 0
    assert "3 completed" in capsys.readouterr().out
    logged = read_rrd(recording)
    assert logged["/world/camera/completed_depth"]["frame"] == [0, 1, 2]
    assert [len(row) for row in logged["/world/points"]["Points3D:positions"]] == [48 * 64] * 3


def test_a_frame_without_intrinsics_is_logged_without_a_camera_model(tmp_path):
    from dmzoo.inference import CompletedFrame

    path = tmp_path / "bare.rrd"
    with RerunLog(path) as log:
        log(CompletedFrame("a", 0, np.zeros((2, 3, 3), np.uint8), np.zeros((2, 3), np.float32),
                           np.full((2, 3), 1.5, np.float32), None))
    logged = read_rrd(path)
    assert {"/world/camera/rgb", "/world/camera/completed_depth"} <= set(logged)
    assert "/world/camera" not in logged and "/world/points" not in logged
    with pytest.raises(ValueError, match=r"bare.txt: a Rerun recording is a .rrd file; name it e.g. bare.rrd"):
        RerunLog(tmp_path / "bare.txt")


# ----------------------------------------------------------------------------------- analytics
def test_the_viewer_environment_turns_analytics_off_unless_the_user_chose():
    assert viewer_environment({"HOME": "/h"}) == {"HOME": "/h", "CI": "1"}
    assert viewer_environment({"CI": "true"}) == {"CI": "true"}  # the user's own CI is kept
    assert viewer_environment({"FORCE_RERUN_ANALYTICS": "1"}) == {"FORCE_RERUN_ANALYTICS": "1"}  # turned on


@pytest.mark.parametrize("user, viewer_ci", [({}, "1"), ({"FORCE_RERUN_ANALYTICS": "1"}, None)])
def test_the_viewer_is_started_with_analytics_off_and_this_process_keeps_its_environment(monkeypatch, user,
                                                                                         viewer_ci):
    monkeypatch.delenv("CI", raising=False)
    monkeypatch.delenv("FORCE_RERUN_ANALYTICS", raising=False)
    for key, value in user.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setenv("DISPLAY", ":0")
    started = []
    monkeypatch.setattr(rr, "spawn", lambda **kwargs: started.append((os.environ.get("CI"), kwargs)))
    log = RerunLog()
    assert started == [(viewer_ci, {"executable_path": _viewer_executable(), "recording": log.recording})]
    assert "CI" not in os.environ  # only the Viewer saw it
    log.close()


def test_without_a_display_the_viewer_is_not_started_and_the_error_says_how(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(rr, "spawn", lambda **kwargs: pytest.fail("spawned a viewer without a display"))
    with pytest.raises(ValueError, match=r"needs a display, and neither DISPLAY nor WAYLAND_DISPLAY is set; save a "
                                         r"recording with --rerun out.rrd and open it with `rerun out.rrd`"):
        RerunLog()


def test_the_installed_viewer_program_keeps_no_analytics_in_dmzoos_environment(tmp_path):
    """The real ``rerun`` program, in an empty home: under the environment dmzoo starts it with, its
    analytics write nothing (no config, no event queue); without it they do (the check can fail)."""
    executable = _viewer_executable()
    assert executable is not None, "rerun-sdk installs the rerun program beside Python; reinstall dmzoo[viewer]"

    def files_written(environment, home):
        home.mkdir()
        base = {key: value for key, value in os.environ.items()
                if key not in ("CI", "FORCE_RERUN_ANALYTICS") and not key.startswith("RERUN")}
        base.update(HOME=str(home), XDG_CONFIG_HOME=str(home / "config"), XDG_DATA_HOME=str(home / "data"))
        subprocess.run([executable, "analytics", "config"], env=environment(base), capture_output=True, timeout=60,
                       check=True)
        return sorted(str(path.relative_to(home)) for path in home.rglob("*") if path.is_file())

    assert files_written(viewer_environment, tmp_path / "dmzoo") == []
    written = files_written(dict, tmp_path / "plain")
    assert "config/rerun/analytics.json" in written
    assert any(path.startswith("data/rerun/analytics/") for path in written)

