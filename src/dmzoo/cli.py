"""The ``dmzoo`` command line.

Training and evaluation (LightningCLI; see ``recipes/configs/`` for one config per paper setting)::

    dmzoo fit      --config recipes/configs/matterport_dm_lrn_b4.yaml [--trainer.precision bf16-mixed]
    dmzoo fit      --config ... --ckpt_path last        # resume an interrupted fit
    dmzoo validate|test|predict --config ... --ckpt_path <file.ckpt>
    dmzoo fit      --config ... --print_config          # the resolved config, then exit

The model is ``DepthCompletionModule`` (or a subclass) chosen by ``class_path``; its ``model`` and
``loss`` arguments are checked against the registries while the config is parsed, and the
DataModule is any ``LightningDataModule`` by ``class_path`` (the dmzoo ones are listed when a
name is wrong). The resolved config is written beside the logs (``config.yaml`` in the log
folder) and checkpoints go to ``<trainer.default_root_dir>/checkpoints`` with ``last.ckpt``
saved every epoch, which is what ``--ckpt_path last`` resumes from.

Other subcommands::

    dmzoo verify-data <dataset> <root> [...]            # see dmzoo.data.verify
    dmzoo export  --checkpoint run.ckpt --format onnx|torchscript [--output model.onnx]
    dmzoo convert dm-lrn_b4.pth dm_lrn_b4.ckpt          # an authors' release file -> checkpoint
    dmzoo predict --checkpoint run.ckpt --input <folder with rgb/ depth/> --output <folder>
                  [--intrinsics FX FY CX CY] [--depth-scale 1000] [--png-scale 1000]
                  [--layout tum|redwood|stray|arkitscenes|scannet_sens] [--stride K]
                  [--confidence-threshold C] [--grid depth|rgb] [-o KEY=VALUE ...]

``dmzoo predict`` with ``--input`` runs the folder prediction of :mod:`dmzoo.inference`;
without it, it is LightningCLI's ``predict`` on a config's DataModule.
"""
from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import lightning as L
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from dmzoo.module import DepthCompletionModule

__all__ = ["DATAMODULES", "DmzooArgumentParser", "DmzooCLI", "export_main", "main", "predict_folder_main"]

#: The dmzoo DataModules, by the short name ``dmzoo verify-data`` uses.
DATAMODULES: dict[str, str] = {
    "sample": "dmzoo.data.sample.MotorcycleDataModule",
    "matterport": "dmzoo.data.matterport.MatterportDataModule",
    "scannet": "dmzoo.data.scannet.ScanNetDataModule",
    "nyuv2": "dmzoo.data.nyuv2.NYUv2DataModule",
    "kitti": "dmzoo.data.kitti.KittiDepthCompletionDataModule",
    "folder": "dmzoo.data.folder.RGBDFolderDataModule",
}
EXTRA_SUBCOMMANDS = ("verify-data", "export", "convert")


class DmzooArgumentParser(LightningArgumentParser):
    """LightningCLI's parser, whose errors about the DataModule list the dmzoo DataModules."""

    def error(self, message: str, ex: Exception | None = None) -> NoReturn:
        if 'key "data"' in message:
            choices = "\n".join(f"  {path}   ({name})" for name, path in DATAMODULES.items())
            message = (f"{message}\nvalid DataModule class_path choices (or any LightningDataModule "
                       f"subclass by its import path):\n{choices}")
        super().error(message, ex)


def _checkpoint_dir(default_root_dir: str | os.PathLike | None) -> str:
    return os.path.join(os.fspath(default_root_dir) if default_root_dir else os.getcwd(), "checkpoints")


class DmzooCLI(LightningCLI):
    """LightningCLI for ``DepthCompletionModule`` with the checkpointing that resuming relies on.

    A ``checkpoint`` group (``ModelCheckpoint`` arguments, ``save_last`` on by default) is always
    present; its ``dirpath`` follows ``trainer.default_root_dir``, so ``--ckpt_path last`` finds the
    previous run's ``last.ckpt`` even though each run logs into a new version folder.
    """

    def __init__(self, args: Sequence[str] | None = None, **kwargs: Any) -> None:
        kwargs.setdefault("save_config_kwargs", {"overwrite": True})
        kwargs.setdefault("parser_kwargs", {"description": __doc__.split("\n\n")[0] + " Also: dmzoo "
                                            "verify-data | export | convert | predict --input (see dmzoo.cli)."})
        super().__init__(DepthCompletionModule, L.LightningDataModule, subclass_mode_model=True,
                         subclass_mode_data=True, parser_class=DmzooArgumentParser, args=args,
                         auto_configure_optimizers=False, **kwargs)

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults({"checkpoint.save_last": True})
        parser.link_arguments("trainer.default_root_dir", "checkpoint.dirpath", compute_fn=_checkpoint_dir)


# ------------------------------------------------------------------------------------- export
def export_main(argv: Sequence[str]) -> int:
    """``dmzoo export``: write a checkpoint's model as ONNX or TorchScript; returns the exit status."""
    from dmzoo.export import FORMATS, export_model

    parser = argparse.ArgumentParser(prog="dmzoo export", description="Export a trained model (dynamic H, W).")
    parser.add_argument("--checkpoint", required=True, help="the .ckpt file of a DepthCompletionModule")
    parser.add_argument("--format", choices=FORMATS, default="onnx")
    parser.add_argument("--output", help="output file (default: the checkpoint with .onnx or .pt)")
    parser.add_argument("--height", type=int, default=256, help="example height the export traces (pixels)")
    parser.add_argument("--width", type=int, default=320, help="example width the export traces (pixels)")
    parser.add_argument("--output-kind", choices=("depth", "log_depth"), default="depth",
                        help="graph output: depth in metres, or log depth")
    parser.add_argument("--opset", type=int, default=18, help="ONNX opset version")
    args = parser.parse_args(list(argv))
    output = args.output or os.fspath(Path(args.checkpoint).with_suffix(".onnx" if args.format == "onnx" else ".pt"))
    try:
        path = export_model(args.checkpoint, output, args.format, (args.height, args.width), args.output_kind,
                            opset=args.opset)
    except ValueError as error:
        print(f"dmzoo export: error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


# ---------------------------------------------------------------------------- folder predict
def predict_folder_main(argv: Sequence[str]) -> int:
    """``dmzoo predict --input``: complete a folder of frames; 0 = all written, 1 = some missing or
    unreadable (the rest written), 2 = bad arguments."""
    from dmzoo.data.layouts import LAYOUTS, open_capture
    from dmzoo.data.verify import parse_option
    from dmzoo.inference import load_module, predict_capture, predict_folder

    parser = argparse.ArgumentParser(prog="dmzoo predict", description="Complete the depth of a folder "
                                     "with rgb/ and depth/ (see dmzoo.inference for the files written).")
    parser.add_argument("--checkpoint", required=True, help="the .ckpt file of a DepthCompletionModule")
    parser.add_argument("--input", required=True, help="folder holding rgb/ and depth/")
    parser.add_argument("--output", required=True, help="folder for <stem>_depth.png, _color.png, .ply")
    parser.add_argument("--depth-scale", type=float, default=1000.0,
                        help="input depth units per metre (1000 = millimetre PNGs)")
    parser.add_argument("--png-scale", type=float, default=1000.0,
                        help="output 16-bit PNG units per metre (1000 = millimetres)")
    parser.add_argument("--intrinsics", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"),
                        help="pinhole intrinsics of the depth grid in pixels; writes PLY point clouds")
    parser.add_argument("--device", default=None, help="e.g. cpu or cuda (default: cpu)")
    parser.add_argument("--align-median", action=argparse.BooleanOptionalAction, default=None,
                        help="median-align to the sensor (default: the checkpoint's setting)")
    parser.add_argument("--layout", choices=("folder", *LAYOUTS), default="folder",
                        help="the input's capture layout (see dmzoo.data.layouts); its own intrinsics "
                             "write the PLY files; --depth-scale is for 'folder' only")
    parser.add_argument("--stride", type=int, default=1, help="capture layouts: every k-th frame")
    parser.add_argument("--confidence-threshold", type=int, default=None,
                        help="capture layouts: readings below this confidence count as missing")
    parser.add_argument("--grid", choices=("depth", "rgb"), default="depth",
                        help="capture layouts: colour onto the depth grid, or depth onto the colour grid")
    parser.add_argument("-o", "--layout-option", action="append", default=[], metavar="KEY=VALUE",
                        help="a capture layout option, e.g. -o camera=freiburg2")
    args = parser.parse_args(list(argv))
    try:
        module = load_module(args.checkpoint)
        if args.layout == "folder":
            report = predict_folder(module, args.input, args.output, depth_scale=args.depth_scale,
                                    png_scale=args.png_scale, intrinsics=args.intrinsics, device=args.device,
                                    align_median=args.align_median)
        else:
            source = open_capture(args.layout, args.input, stride=args.stride,
                                  confidence_threshold=args.confidence_threshold, grid=args.grid,
                                  **dict(parse_option(text) for text in args.layout_option))
            report = predict_capture(module, source, args.output, png_scale=args.png_scale,
                                     intrinsics=args.intrinsics, device=args.device, align_median=args.align_median)
    except ValueError as error:
        print(f"dmzoo predict: error: {error}", file=sys.stderr)
        return 2
    for line in report.missing:
        print(f"missing pair: {line}", file=sys.stderr)
    for line in report.failed:
        print(f"unreadable: {line}", file=sys.stderr)
    print(f"wrote {len(report.written)} frame(s) to {args.output}; {len(report.missing)} missing pair(s), "
          f"{len(report.failed)} unreadable")
    return 1 if report.missing or report.failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dmzoo`` console script; returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "verify-data":
        from dmzoo.data.verify import main as verify_main

        return verify_main(args[1:])
    if args and args[0] == "export":
        return export_main(args[1:])
    if args and args[0] == "convert":
        from dmzoo.convert import main as convert_main

        return convert_main(args[1:])
    if args and args[0] == "predict" and any(a == "--input" or a.startswith("--input=") for a in args[1:]):
        return predict_folder_main(args[1:])
    DmzooCLI(args=None if argv is None else args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
