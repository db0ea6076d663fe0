"""dmzoo stream: the suffix table, playback pacing, the newest-frame policy, the report, and the CLI end to end."""
import re
import threading
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dmzoo.cli import main
from dmzoo.data.layouts import LAYOUTS, open_capture
from dmzoo.runtimes import CompletionSession
from dmzoo.stream import PLAYBACK_LAYOUTS, Playback, RealSenseCamera, StreamFrame, StreamReport, playback_layout, \
    run_stream
from fixtures import captures as F

BAG = Path(__file__).parent / "data" / "recordings" / "realsense_d435_640x480.bag"
LINE = re.compile(r"stream \((?P<mode>[^)]*)\): (?P<delivered>\d+) frame\(s\) delivered, (?P<completed>\d+) completed, "
                  r"(?P<dropped>\d+) dropped, (?P<failed>\d+) failed; (?P<fps>[\d.]+) frames/s \((?P<n>\d+) in "
                  r"(?P<seconds>[\d.]+) s\); latency from arrival to completed depth: median (?P<median>[\d.]+) ms, "
                  r"p95 (?P<p95>[\d.]+) ms; runtime torch")


def fake_frame(index):
    return StreamFrame(index, f"f{index}", np.full((4, 4, 3), index, np.uint8), np.ones((4, 4), np.float32), None,
                       None)


# ---------------------------------------------------------------------------------- the table
@pytest.mark.parametrize("suffix", sorted(PLAYBACK_LAYOUTS))
def test_a_recording_suffix_names_its_layout_or_says_it_is_missing(tmp_path, suffix):
    recording = tmp_path / f"take{suffix.upper()}"  # suffixes match in any case
    layout = PLAYBACK_LAYOUTS[suffix]
    if layout in LAYOUTS:
        assert playback_layout(recording) == layout
    else:
        suffix = re.escape(suffix.upper())
        with pytest.raises(ValueError, match=rf"take{suffix}: {suffix} recordings are read by the capture layout "
                                             rf"'{layout}', which this dmzoo does not have \(its layouts: "
                                             r"arkitscenes, .*tum\); pass --layout"):
            playback_layout(recording)


def test_a_folder_or_an_unknown_suffix_asks_for_the_layout(tmp_path):
    with pytest.raises(ValueError, match=r"is a folder: name the capture layout that reads it with --layout "
                                         r"\(arkitscenes, .*tum\)"):
        playback_layout(tmp_path)
    with pytest.raises(ValueError, match=r"take.xyz: cannot tell its capture layout from the suffix '.xyz' \(known: "
                                         r"\.bag \(realsense\), .*\); pass --layout"):
        playback_layout(tmp_path / "take.xyz")
    assert playback_layout(tmp_path, "tum") == "tum"


def test_a_ros_1_bag_plays_as_realsense_only_when_it_holds_the_sdk_topics(tmp_path):
    from fixtures.rosbags import write_bag

    assert playback_layout(Path("tests/data/recordings/realsense_d435_640x480.bag")) == "realsense"
    assert playback_layout(write_bag(tmp_path / "robot.bag").path) == "rosbag"
    with pytest.raises(ValueError, match="unknown capture layout 'kinect'; choose one of arkitscenes"):
        playback_layout(tmp_path, "kinect")


# -------------------------------------------------------------------------------- pacing
class FakeClock:
    """A clock that only the fake sleep moves."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now

    def sleep(self, seconds):
        assert seconds > 0
        self.now += seconds


def test_playback_delivers_each_frame_at_its_recorded_time(tmp_path):
    capture = F.write_tum(tmp_path, frames=4)
    source = open_capture("tum", capture.root)
    stamps = [float(name) for name in capture.names]
    assert [source.time(i) for i in range(4)] == stamps  # the TUM layout's time is the colour stamp
    clock = FakeClock()
    delivered = [(frame.name, clock.now - 100.0) for frame in Playback(source, clock=clock, sleep=clock.sleep)]
    assert [name for name, _ in delivered] == capture.names
    np.testing.assert_allclose([at for _, at in delivered], [t - stamps[0] for t in stamps], atol=1e-9)
    clock = FakeClock()
    assert [clock.now - 100.0 for _ in Playback(source, fps=10, clock=clock, sleep=clock.sleep)] == \
        pytest.approx([0.0, 0.1, 0.2, 0.3])
    clock = FakeClock()
    assert [clock.now for _ in Playback(source, realtime=False, clock=clock, sleep=clock.sleep)] == [100.0] * 4


def test_a_layout_without_times_plays_at_fps_or_offline(tmp_path):
    source = open_capture("redwood", F.write_redwood(tmp_path, frames=2).root)
    with pytest.raises(ValueError, match="the redwood layout records no frame times, so it cannot be played at its "
                                         "recorded rate; pass --fps N to play N frames per second, or --no-realtime"):
        Playback(source)
    assert [frame.name for frame in Playback(source, fps=1000)] == ["000000", "000001"]


# ------------------------------------------------------------------------- keeping up
def test_a_slow_consumer_completes_the_newest_frame_and_drops_the_ones_it_missed():
    started, all_delivered = threading.Event(), threading.Event()

    def source():
        yield fake_frame(0)
        assert started.wait(10)  # the consumer holds frame 0 ...
        yield from (fake_frame(i) for i in range(1, 5))
        all_delivered.set()  # ... until frames 1 to 4 have all arrived (runs after frame 4 is put)

    completed = []

    def slow(rgb, depth):
        started.set()
        assert all_delivered.wait(10)
        completed.append(int(rgb[0, 0, 0]))
        return depth

    report = run_stream(source(), slow)
    assert completed == [0, 4]  # frame 0, then only the newest: 1, 2 and 3 were replaced unread
    assert (report.delivered, report.completed, report.dropped, report.failed) == (5, 2, 3, [])
    assert len(report.latencies) == 2 and report.seconds > 0


def test_no_realtime_waits_for_the_consumer_and_completes_every_frame():
    completed = []

    def slow(rgb, depth):
        threading.Event().wait(0.005)
        completed.append(int(rgb[0, 0, 0]))
        return depth

    report = run_stream((fake_frame(i) for i in range(6)), slow, realtime=False)
    assert completed == list(range(6)) and (report.delivered, report.completed, report.dropped) == (6, 6, 0)


def test_frames_the_model_refuses_are_counted_and_the_source_is_closed_at_the_limit():
    closed = []

    def source():
        try:
            yield from (fake_frame(i) for i in range(100))
        finally:
            closed.append(True)

    def refuse_odd(rgb, depth):
        if rgb[0, 0, 0] % 2:
            raise ValueError("no depth reading")
        return depth

    report = run_stream(source(), refuse_odd, realtime=False, limit=4)
    assert closed == [True]
    assert (report.delivered, report.completed, report.dropped) == (4, 2, 0)
    assert report.failed == ["f1: no depth reading", "f3: no depth reading"]


def test_the_report_line_gives_counts_rate_and_latency_percentiles():
    report = StreamReport(True, delivered=5, completed=4, dropped=1, latencies=[0.1, 0.2, 0.3, 0.4], seconds=2.0)
    assert report.line() == ("stream (realtime: newest frame kept): 5 frame(s) delivered, 4 completed, 1 dropped, "
                             "0 failed; 2.00 frames/s (4 in 2.00 s); latency from arrival to completed depth: "
                             "median 250.0 ms, p95 385.0 ms")
    assert StreamReport(False, delivered=1, failed=["a: x"]).line() == (
        "stream (no-realtime: every frame completed): 1 frame(s) delivered, 0 completed, 0 dropped, 1 failed; "
        "no frame completed")


# ------------------------------------------------------------------------------------ the CLI
def test_stream_plays_a_capture_and_writes_what_the_session_completes(tmp_path, random_b0_checkpoint, capsys):
    capture = F.write_tum(tmp_path, frames=3)
    out = tmp_path / "out"
    assert main(["stream", "--checkpoint", str(random_b0_checkpoint), "--playback", str(capture.root), "--layout", "tum",
                 "--no-realtime", "--out", str(out), "--ply"]) == 0
    printed = capsys.readouterr().out
    line = LINE.search(printed)
    assert line and line["mode"] == "no-realtime: every frame completed", printed
    assert (int(line["delivered"]), int(line["completed"]), int(line["dropped"]), int(line["failed"])) == (3, 3, 0, 0)
    fps, seconds = float(line["fps"]), float(line["seconds"])  # printed to 0.01
    assert 3 / (seconds + 0.005) - 0.005 <= fps <= 3 / (seconds - 0.005) + 0.005
    assert float(line["median"]) <= float(line["p95"])
    assert f"wrote 3 frame(s) to {out}" in printed
    session = CompletionSession(random_b0_checkpoint, "torch")
    source = open_capture("tum", capture.root)
    for i, name in enumerate(capture.names):
        frame = source.read(i)
        expected = np.rint(session.complete(frame.rgb, frame.depth) * 1000).astype(np.uint16)
        np.testing.assert_array_equal(np.asarray(Image.open(out / f"{name}_depth.png")), expected)
        header = (out / f"{name}.ply").read_bytes()[:300]
        assert b"element vertex 3072\n" in header  # every pixel of the 48 x 64 completed depth
    assert sorted(path.name for path in out.iterdir()) == sorted(
        [f"{name}_depth.png" for name in capture.names] + [f"{name}.ply" for name in capture.names])


def test_stream_in_realtime_counts_every_frame_it_was_given(tmp_path, random_b0_checkpoint, capsys):
    capture = F.write_tum(tmp_path, frames=5)
    out = tmp_path / "out"
    assert main(["stream", "--checkpoint", str(random_b0_checkpoint), "--playback", str(capture.root), "--layout", "tum",
                 "--out", str(out)]) == 0
    line = LINE.search(capsys.readouterr().out)
    delivered, completed, dropped = (int(line[key]) for key in ("delivered", "completed", "dropped"))
    assert line["mode"] == "realtime: newest frame kept" and delivered == 5 and completed + dropped == 5
    assert completed >= 1 and int(line["n"]) == completed
    written = sorted(path.name.removesuffix("_depth.png") for path in out.iterdir())
    assert len(written) == completed and set(written) <= set(capture.names)
    assert capture.names[-1] in written  # the newest frame is never dropped


def test_stream_plays_a_ros2_bag_by_its_suffix(tmp_path, random_b0_checkpoint, capsys):
    from fixtures import rosbags as R

    R.write_bag(tmp_path / "take", "mcap", frames=3)
    assert main(["stream", "--checkpoint", str(random_b0_checkpoint), "--playback", str(tmp_path / "take" / "take.mcap"),
                 "--no-realtime", "--frames", "2"]) == 0
    line = LINE.search(capsys.readouterr().out)
    assert (int(line["delivered"]), int(line["completed"]), int(line["dropped"])) == (2, 2, 0)


RECORDINGS = Path(__file__).parent / "data" / "recordings"


@pytest.mark.parametrize("recording, options, frames", [
    # The D435 bag was recorded at 6 fps: its 2 depth frames are 0.10 s from the one colour frame.
    ("realsense_d435_640x480.bag", ["-o", "max_time_difference=0.3"], 2),
    ("azure_kinect_nfov_720p.mkv", [], 1),
])
def test_stream_plays_the_real_recordings_end_to_end(tmp_path, random_b0_checkpoint, capsys, recording, options, frames):
    out = tmp_path / "out"
    path = RECORDINGS / recording
    assert main(["stream", "--checkpoint", str(random_b0_checkpoint), "--playback", str(path), *options, "--no-realtime",
                 "--out", str(out), "--ply"]) == 0
    line = LINE.search(capsys.readouterr().out)
    assert (int(line["delivered"]), int(line["completed"]), int(line["dropped"]), int(line["failed"])) == (
        frames, frames, 0, 0)
    layout = playback_layout(path)
    source = open_capture(layout, path, **({"max_time_difference": 0.3} if options else {}))
    session = CompletionSession(random_b0_checkpoint, "torch")
    frame = source.read(0)
    expected = np.rint(session.complete(frame.rgb, frame.depth) * 1000).astype(np.uint16)
    np.testing.assert_array_equal(np.asarray(Image.open(out / f"{source.name(0).replace('/', '_')}_depth.png")),
                                  expected)
    assert len(list(out.glob("*.ply"))) == frames


@pytest.mark.parametrize("arguments, message", [
    (["--camera", "realsense", "--no-realtime"], "--no-realtime is for --playback: a live camera does not wait"),
    (["--playback", "take.bag", "--ply"], "--ply writes into the --out folder; pass --out DIR"),
])
def test_stream_rejects_options_that_do_not_go_together(random_b0_checkpoint, capsys, arguments, message):
    with pytest.raises(SystemExit) as exited:
        main(["stream", "--checkpoint", str(random_b0_checkpoint), *arguments])
    assert exited.value.code == 2 and message in capsys.readouterr().err


def test_a_datamodule_option_that_does_nothing_in_stream_is_named_with_stream(random_b0_checkpoint, capsys):
    assert main(["stream", "--checkpoint", str(random_b0_checkpoint), "--playback", str(BAG), "-o",
                 "val_fraction=0.2"]) == 2
    assert ("dmzoo stream: error: option(s) 'val_fraction' of RGBDFolderDataModule do nothing in dmzoo stream, "
            "which reads frames with") in capsys.readouterr().err


def test_stream_from_a_camera_says_when_none_is_connected(random_b0_checkpoint, capsys):
    import pyrealsense2 as rs
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    assert main(["stream", "--checkpoint", str(random_b0_checkpoint), "--camera", "realsense"]) == 2
    assert ("dmzoo stream: error: no RealSense camera is connected (the RealSense SDK finds no device): plug one into "
            "a USB 3 port and check that `rs-enumerate-devices` lists it, or play a recording with --playback "
            "FILE.bag") in capsys.readouterr().err


def test_the_camera_source_aligns_scales_and_stops_through_the_sdk():
    """The live path on the SDK's own playback of a real D435 recording (one frame set, 640x480)."""
    frames = list(RealSenseCamera(recording=BAG))  # make install installs pyrealsense2 (the realsense extra)
    assert len(frames) == 1
    frame = frames[0]
    assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (480, 640) and frame.depth.dtype == np.float32
    # Aligned to colour: the colour camera's intrinsics; metres at the D435's 1 mm depth scale.
    np.testing.assert_allclose(frame.intrinsics[[0, 1, 0, 1], [0, 1, 2, 2]], [613.204, 613.419, 319.939, 239.183],
                               atol=1e-3)
    valid = frame.depth[frame.depth > 0]
    assert valid.size > 0.2 * frame.depth.size and 0.1 < np.median(valid) < 10
    np.testing.assert_allclose(valid / np.float32(0.001), np.rint(valid / np.float32(0.001)), atol=2e-3)
    assert frame.time == pytest.approx(360.981765)  # the SDK's milliseconds, in seconds
