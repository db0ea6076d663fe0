"""``dmzoo stream``: complete frames as a camera or a played-back recording delivers them (see :mod:`dmzoo.stream`)."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

from dmzoo.cli.options import (COMMAND_ERRORS, add_capture_arguments, add_rerun_argument, add_session_arguments,
                               open_viewer, report_error, session_model)


def main(argv: Sequence[str]) -> int:
    """``dmzoo stream``; 0 = every delivered frame completed or dropped, 1 = some failed or could not be
    read, 2 = bad arguments, a model that does not load or a source that did not start."""
    from dmzoo import stream
    from dmzoo.data.layouts import LAYOUTS, open_capture
    from dmzoo.data.verify import predict_options
    from dmzoo.runtimes import CompletionSession

    suffixes = ", ".join(f"{suffix} {name}" for suffix, name in stream.PLAYBACK_LAYOUTS.items())
    parser = argparse.ArgumentParser(
        prog="dmzoo stream", description="Complete depth frame by frame as a camera or a recording played at its "
        "recorded rate delivers it, completing the newest frame and dropping older ones rather than falling "
        "behind; at the end, one line gives frames delivered, completed and dropped, frames per second and "
        "latency. Ctrl-C stops.")
    add_session_arguments(parser)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--camera", choices=stream.CAMERAS, help="a live camera (realsense: through pyrealsense2)")
    source.add_argument("--playback", metavar="FILE", help="a recording that a capture layout reads, played at its "
                                                           "recorded rate")
    parser.add_argument("--layout", choices=sorted(LAYOUTS),
                        help=f"the capture layout of --playback (default by suffix: {suffixes}; a folder needs it)")
    add_capture_arguments(parser)
    parser.add_argument("--realtime", action=argparse.BooleanOptionalAction, default=True,
                        help="pace --playback at its recorded rate and drop the frames the model cannot keep up "
                             "with (default); --no-realtime completes every frame as fast as it can (offline)")
    parser.add_argument("--fps", type=float, default=None,
                        help="--playback: play N frames per second instead of the recorded times; --camera: the "
                             "stream rate (default 30)")
    parser.add_argument("--width", type=int, default=640, help="--camera: stream width in pixels (default 640)")
    parser.add_argument("--height", type=int, default=480, help="--camera: stream height in pixels (default 480)")
    parser.add_argument("--serial", help="--camera: the camera's serial number (default: the first connected)")
    parser.add_argument("--frames", type=int, default=None, help="stop after N frames delivered")
    parser.add_argument("--out", metavar="DIR", help="folder for each completed frame's <name>_depth.png")
    parser.add_argument("--png-scale", type=float, default=1000.0,
                        help="--out: 16-bit PNG units per metre (1000 = millimetres)")
    parser.add_argument("--ply", action="store_true", help="--out: also <name>.ply point clouds (frames with "
                                                           "intrinsics)")
    add_rerun_argument(parser)
    args = parser.parse_args(list(argv))
    if args.ply and not args.out:
        parser.error("--ply writes into the --out folder; pass --out DIR")
    if args.camera and not args.realtime:
        parser.error("--no-realtime is for --playback: a live camera does not wait for the model")
    if args.frames is not None and args.frames < 1:
        parser.error(f"--frames must be at least 1, got {args.frames}")
    outputs: list[Any] = []
    try:
        if args.camera:
            if args.option:
                raise ValueError("-o options are for --playback (a capture layout's options)")
            frames: Any = stream.RealSenseCamera(args.width, args.height, args.fps or 30, args.serial)
            size, depth_range = (args.height, args.width), args.depth_range
        else:
            layout = stream.playback_layout(args.playback, args.layout)
            settings, layout_options = predict_options(args.option, layout, "dmzoo stream")
            depth_range = settings.pop("depth_range", args.depth_range)
            settings.pop("depth_scale", None)  # the layout knows its depth units
            capture = open_capture(layout, args.playback, **settings, **layout_options)
            frames = stream.Playback(capture, realtime=args.realtime, fps=args.fps)
            size = capture.read(0).depth.shape
        if args.out:
            outputs.append(stream.FrameFiles(args.out, args.png_scale, args.ply))
        viewer = open_viewer(args.rerun)
        if viewer is not None:
            outputs.append(viewer)
        session = CompletionSession(session_model(args.model), args.runtime, args.align_median, args.device)

        def complete(rgb, depth):
            return session.complete(rgb, depth, depth_range=depth_range)

        def on_frame(frame):
            for output in outputs:
                output(frame)

        stream.warm_up(complete, *size)
        report = stream.run_stream(frames, complete, on_frame, realtime=args.realtime, limit=args.frames)
    except COMMAND_ERRORS as error:
        return report_error("stream", error)
    finally:
        for output in outputs:
            getattr(output, "close", lambda: None)()
    unreadable = getattr(frames, "unreadable", [])
    for line in unreadable:
        print(f"unreadable: {line}", file=sys.stderr)
    for line in report.failed:
        print(f"failed: {line}", file=sys.stderr)
    for output in outputs:
        if getattr(output, "without_ply", None):
            print(f"no PLY for {len(output.without_ply)} frame(s): the source gives no intrinsics", file=sys.stderr)
        if isinstance(output, stream.FrameFiles):
            print(f"wrote {len(output.written)} frame(s) to {output.out}")
    if args.rerun:
        print(f"wrote the Rerun recording {args.rerun} (open it with: rerun {args.rerun})")
    print(f"{report.line()}; runtime {session.runtime}")
    return 1 if report.failed or unreadable else 0
