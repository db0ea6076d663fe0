"""``dmzoo complete``: complete every frame of a folder with rgb/ and depth/, or of a capture."""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from dmzoo.cli.options import (COMMAND_ERRORS, add_capture_arguments, add_rerun_argument, add_session_arguments,
                               open_viewer, report_error, session_model)


def build_parser() -> argparse.ArgumentParser:
    from dmzoo.data.layouts import LAYOUTS

    parser = argparse.ArgumentParser(
        prog="dmzoo complete", description="Complete the depth of every frame of a folder with rgb/ and depth/, "
        "or of a capture (--layout); see dmzoo.inference for the files written.",
        epilog="LightningCLI's predict (a config's DataModule, predictions kept in memory, no files): "
               "dmzoo predict --config FILE --ckpt_path CKPT")
    add_session_arguments(parser)
    parser.add_argument("--input", required=True, help="folder holding rgb/ and depth/, or a capture (--layout)")
    parser.add_argument("--output", required=True, help="folder for <stem>_depth.png, _color.png, .ply")
    parser.add_argument("--depth-scale", type=float, default=None,
                        help="input depth units per metre (default: 1000 = millimetres for integer files, "
                             "metres for float .tif/.npy)")
    parser.add_argument("--png-scale", type=float, default=1000.0,
                        help="output 16-bit PNG units per metre (1000 = millimetres)")
    parser.add_argument("--intrinsics", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"),
                        help="pinhole intrinsics of the depth grid in pixels; writes PLY point clouds")
    parser.add_argument("--layout", choices=tuple(LAYOUTS), default="folder",
                        help="the input's capture layout (see dmzoo.data.layouts); its own intrinsics "
                             "write the PLY files; --depth-scale is for 'folder' only")
    parser.add_argument("--stride", type=int, default=1, help="capture layouts: every k-th frame")
    parser.add_argument("--confidence-threshold", type=int, default=None,
                        help="capture layouts: readings below this confidence count as missing")
    parser.add_argument("--grid", choices=("depth", "rgb"), default=None,
                        help="capture layouts: colour onto the depth grid, or depth onto the colour grid "
                             "(default: the layout's own; depth for most; rgb for realsense, as rs.align to colour, "
                             "and rosbag)")
    parser.add_argument("--extrinsics", default=None, metavar="FILE",
                        help="capture layouts of separate depth and colour cameras (rosbag): the 4x4 "
                             "colour-from-depth transform in metres (.npy or text), or 'identity'")
    add_capture_arguments(parser)
    add_rerun_argument(parser)
    return parser


def main(argv: Sequence[str]) -> int:
    """``dmzoo complete``; 0 = all written, 1 = some missing or unreadable (the rest written), 2 = bad
    arguments, a model that does not load or an input that cannot be read."""
    from dmzoo.data.layouts import open_capture
    from dmzoo.data.verify import predict_options
    from dmzoo.inference import predict_capture

    args = build_parser().parse_args(list(argv))
    viewer = None
    try:
        settings, layout_options = predict_options(args.option, args.layout, "dmzoo complete")
        vars(args).update(settings)
        viewer = open_viewer(args.rerun)
        model = session_model(args.model)
        if args.depth_scale is not None:
            if args.layout != "folder":
                raise ValueError(f"--depth-scale is for the folder layout; a {args.layout} capture records its own "
                                 "depth units")
            layout_options["depth_scale"] = args.depth_scale
        if args.grid is not None:
            layout_options["grid"] = args.grid
        if args.extrinsics is not None:
            layout_options["extrinsics"] = args.extrinsics
        source = open_capture(args.layout, args.input, stride=args.stride,
                              confidence_threshold=args.confidence_threshold, **layout_options)
        report = predict_capture(model, source, args.output, png_scale=args.png_scale,
                                 intrinsics=args.intrinsics, device=args.device, align_median=args.align_median,
                                 depth_range=args.depth_range, runtime=args.runtime, on_frame=viewer)
    except COMMAND_ERRORS as error:
        return report_error("complete", error)
    finally:
        if viewer is not None:
            viewer.close()
    if args.rerun:
        print(f"wrote the Rerun recording {args.rerun} (open it with: rerun {args.rerun})")
    for line in report.missing:
        print(f"missing pair: {line}", file=sys.stderr)
    for line in report.failed:
        print(f"unreadable: {line}", file=sys.stderr)
    if report.without_ply:
        print(f"no PLY for {len(report.without_ply)} frame(s): the capture gives no intrinsics; pass "
              "--intrinsics FX FY CX CY (or the layout's intrinsics option, e.g. -o intrinsics=FILE for a folder, "
              "-o camera=freiburg1 for tum)",
              file=sys.stderr)
    print(f"wrote {len(report.written)} frame(s) to {args.output}; {len(report.missing)} missing pair(s), "
          f"{len(report.failed)} unreadable")
    return 1 if report.missing or report.failed else 0
