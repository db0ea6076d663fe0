"""``dmzoo export``: write a model as ONNX or TorchScript (see :mod:`dmzoo.export`)."""
from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path

from dmzoo.cli.options import COMMAND_ERRORS, add_model_argument, report_error


def main(argv: Sequence[str]) -> int:
    """``dmzoo export``; 0 = written, 2 = bad arguments or a model that does not load or export."""
    from dmzoo.export import FORMATS, export_model

    parser = argparse.ArgumentParser(prog="dmzoo export", description="Export a trained model (dynamic H, W; "
                                     "a PromptDA model at --height x --width only).")
    add_model_argument(parser, graphs=False)
    parser.add_argument("--format", choices=FORMATS, default="onnx")
    parser.add_argument("--output", help="output file (default: a .ckpt file's path with .onnx or .pt, or REF.onnx "
                                         "or REF.pt in this folder)")
    parser.add_argument("--height", type=int, default=256, help="example height the export traces (pixels)")
    parser.add_argument("--width", type=int, default=320, help="example width the export traces (pixels)")
    parser.add_argument("--output-kind", choices=("depth", "log_depth"), default="depth",
                        help="graph output: depth in metres, or log depth")
    parser.add_argument("--opset", type=int, default=18, help="ONNX opset version (18 or later)")
    parser.add_argument("--quantize", choices=("int8",), default=None,
                        help="ONNX: post-training static int8 quantisation, calibrated on --calibrate; a "
                             "different function, faster on some CPUs (see docs/benchmarks.md for its cost)")
    parser.add_argument("--calibrate", help="with --quantize: a folder with rgb/ and depth/ frames like "
                                            "those the model will see")
    parser.add_argument("--depth-scale", type=float, default=None,
                        help="--calibrate depth units per metre (default: 1000 for integer files)")
    args = parser.parse_args(list(argv))
    if args.quantize and (args.format != "onnx" or not args.calibrate):
        parser.error("--quantize int8 needs --format onnx and --calibrate DIR (frames with rgb/ and depth/)")
    suffix = ".onnx" if args.format == "onnx" else ".pt"
    output = args.output or (os.fspath(Path(args.model).with_suffix(suffix)) if Path(args.model).suffix == ".ckpt"
                             else args.model + suffix)
    try:
        path = export_model(args.model, output, args.format, (args.height, args.width), args.output_kind,
                            opset=args.opset)
        if args.quantize:
            from dmzoo.runtimes import quantize_int8

            path = quantize_int8(path, path, args.calibrate, args.depth_scale)
    except COMMAND_ERRORS as error:
        return report_error("export", error)
    print(f"wrote {path}")
    return 0
