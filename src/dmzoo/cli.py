"""The ``dmzoo`` command line: ``dmzoo --help`` lists every command (:data:`COMMANDS`).

Training and evaluation (LightningCLI; one shipped config per paper setting, ``dmzoo configs list``)::

    dmzoo fit      --config matterport_dm_lrn_b4 [--trainer.precision 32-true]   # a shipped config by name
    dmzoo fit      --config recipes/configs/matterport_dm_lrn_b4.yaml               # or any config file
    dmzoo fit      --config ... --ckpt_path last        # resume from the newest intact checkpoint
    dmzoo validate|test --config ... --ckpt_path <file.ckpt>
    dmzoo test     --config ... --model dm_lrn_b4.mp3d  # trained weights by name (downloaded once)
    dmzoo predict  --config ... --ckpt_path <file.ckpt> # Lightning's predict on the config's DataModule
    dmzoo fit      --config ... --print_config          # the resolved config, then exit

``--model TAG`` (a pretrained tag, ``dmzoo.list_models(pretrained=True)``) stands for
``--model.model TAG --model.pretrained true``. The model is ``DepthCompletionSystem`` (or a
subclass) chosen by ``class_path``; its ``model`` and
``loss`` arguments are checked against the registries while the config is parsed, and the
DataModule is any ``LightningDataModule`` by ``class_path`` (the dmzoo ones are listed when a
name is wrong). The resolved config is written beside the logs (``config.yaml`` in the log
folder) and checkpoints go to ``<trainer.default_root_dir>/checkpoints`` with ``last.ckpt``
saved every epoch, which is what ``--ckpt_path last`` resumes from. Checkpoints are written
atomically, and ``last`` means the newest readable checkpoint of that folder: if ``last.ckpt`` is
truncated or older than an epoch checkpoint, a warning names both files. A ``--ckpt_path`` file is
read weights-only; it must be a checkpoint of a dmzoo class, and model settings given on the
command line or in a config must agree with it. Errors are printed as one line, exit status 2.
Unless a config or the command line sets ``trainer.precision``, it is
:func:`dmzoo.precision.default_precision`: ``bf16-mixed`` where the GPU (or, without one, the CPU)
computes bf16 natively, else ``32-true``.

Other subcommands::

    dmzoo verify-data <dataset> <root> [...]            # see dmzoo.data.verify
    dmzoo export  --model dm_lrn_b4.mp3d | --checkpoint run.ckpt --format onnx|torchscript [--output model.onnx]
                  [--quantize int8 --calibrate <folder with rgb/ depth/>]
    dmzoo convert dm-lrn_b4.pth dm_lrn_b4.ckpt          # an authors' release file -> checkpoint
    dmzoo configs list                                  # the shipped configs
    dmzoo models [--pretrained] [PATTERN]               # the models, or the trained weights with their licences
    dmzoo configs copy matterport_dm_lrn_b4 my.yaml     # a shipped config, to edit
    dmzoo recipe mp3d_table [--data-root ...]           # a paper recipe (see dmzoo.recipes)
    dmzoo predict --model dm_lrn_b4.mp3d | --checkpoint run.ckpt --input <folder with rgb/ depth/> --output <folder>
                  [--intrinsics FX FY CX CY] [--depth-scale 1000] [--png-scale 1000]
                  [--layout tum|redwood|stray|arkitscenes|scannet_sens|realsense] [--stride K]
                  [--confidence-threshold C] [--grid depth|rgb] [-o KEY=VALUE ...]
                  [--runtime auto|torch|onnxruntime|openvino]

``dmzoo predict`` runs the folder prediction of :mod:`dmzoo.inference`, unless it is given
LightningCLI options (``--config``, ``--ckpt_path``, ``--data...``, ``--trainer...``) and no
``--input``: then it is LightningCLI's ``predict`` on a config's DataModule.
"""
from __future__ import annotations

import argparse
import logging
import os
import re
import sys
import textwrap
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn, TextIO

import lightning as L
import yaml
from lightning.fabric.plugins import CheckpointIO
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from dmzoo.checkpoint_io import CheckpointError, newest_intact_checkpoint, read_lightning_checkpoint
from dmzoo.data.io import require_dir
from dmzoo.data.registry import datamodule_class_paths
from dmzoo.distributed import GlobalBatch
from dmzoo.models import list_models, pretrained_info
from dmzoo.module import DepthCompletionSystem
from dmzoo.plugins import SafeCheckpointIO
from dmzoo.precision import default_precision
from dmzoo.recipes import CONFIG_DIR, RECIPES, config_path, list_configs

__all__ = ["COMMANDS", "DATAMODULES", "DmzooArgumentParser", "DmzooCLI", "configs_main", "export_main", "main",
           "predict_folder_main", "recipe_main", "resolve_config_names", "resolve_model_tags", "stream_main"]

#: The dmzoo DataModules, by the short name ``dmzoo verify-data`` uses.
DATAMODULES: dict[str, str] = datamodule_class_paths()
#: Every command of ``dmzoo --help``, by group: name -> one line.
COMMANDS: dict[str, dict[str, str]] = {
    "train and evaluate (LightningCLI: --config NAME|FILE, dmzoo COMMAND --help for all options)": {
        "fit": "train a model on a config: dmzoo fit --config demo (dmzoo configs list)",
        "validate": "evaluate a checkpoint on a config's validation split: --config FILE --ckpt_path CKPT",
        "test": "evaluate on a config's test split: --ckpt_path CKPT, or --model TAG for trained weights",
        "recipe": "reproduce a table of the paper: dmzoo recipe mp3d_table [--data-root DIR]",
    },
    "your data": {
        "verify-data": "check a dataset or a capture before training: dmzoo verify-data folder my_frames",
        "predict": "complete every frame of a folder or a capture: --model TAG | --checkpoint CKPT --input DIR "
                   "--output DIR (with --config FILE instead of --input: Lightning's predict)",
        "stream": "complete frames as they arrive, keeping up: --camera realsense | --playback FILE, with --out "
                  "DIR and --rerun [FILE.rrd]",
    },
    "models and export": {
        "export": "write a model as ONNX or TorchScript: --model TAG | --checkpoint CKPT",
        "convert": "turn an authors' release file into a dmzoo checkpoint: dmzoo convert dm-lrn_b4.pth out.ckpt",
        "configs": "list the shipped configs (dmzoo configs list), or copy one to edit (configs copy NAME FILE)",
        "models": "list the models, or with --pretrained the trained weights (TAG) with their licences",
    },
}
HELP_WIDTH = 100
#: Options that make ``dmzoo predict`` LightningCLI's predict (without ``--input``): exact, or prefixes.
LIGHTNING_PREDICT_OPTIONS = ("-c", "--config", "--ckpt_path", "--print_config")
LIGHTNING_PREDICT_PREFIXES = ("--config=", "--ckpt_path=", "--print_config=", "--data", "--trainer", "--model.",
                              "--checkpoint.", "--seed_everything", "--return_predictions")
#: ``ckpt_path`` values that Lightning resolves itself rather than naming a file.
SPECIAL_CKPT_PATHS = ("best", "hpc", "registry")
PACKAGE_DIR = Path(__file__).resolve().parent
#: Module settings that may differ from a checkpoint's: they do not change what the weights mean.
RUNTIME_SETTINGS = frozenset({"pretrained", "compile_model", "channels_last"})


class DmzooArgumentParser(LightningArgumentParser):
    """LightningCLI's parser, whose errors about the DataModule list the dmzoo DataModules."""

    def error(self, message: str, ex: Exception | None = None) -> NoReturn:
        cause = _user_error(ex)
        if cause is not None and cause is not ex:
            message = f"{cause} (while parsing: {message.splitlines()[0]})"
        if 'key "data"' in message:
            choices = "\n".join(f"  {path}   ({name})" for name, path in DATAMODULES.items())
            message = (f"{message}\nvalid DataModule class_path choices (or any LightningDataModule "
                       f"subclass by its import path):\n{choices}")
        super().error(message, ex)


def _checkpoint_dir(default_root_dir: str | os.PathLike | None) -> str:
    return os.path.join(os.fspath(default_root_dir) if default_root_dir else os.getcwd(), "checkpoints")


class DmzooCLI(LightningCLI):
    """LightningCLI for ``DepthCompletionSystem`` with the checkpointing that resuming relies on.

    A ``checkpoint`` group (``ModelCheckpoint`` arguments, ``save_last`` on by default) is always
    present; its ``dirpath`` follows ``trainer.default_root_dir``, so ``--ckpt_path last`` finds the
    previous run's ``last.ckpt`` even though each run logs into a new version folder. So is a
    ``global_batch`` group (:class:`~dmzoo.distributed.GlobalBatch`): ``data.init_args.batch_size``
    is the global batch, split over ``trainer.devices`` x ``trainer.num_nodes``. A
    ``--config`` that names no file but a shipped config (``matterport_dm_lrn_b4``) reads that
    config, and ``trainer.precision`` defaults to :func:`~dmzoo.precision.default_precision`.
    """

    def __init__(self, args: Sequence[str] | Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        kwargs["trainer_defaults"] = {"precision": default_precision(), **kwargs.get("trainer_defaults", {})}
        kwargs.setdefault("save_config_kwargs", {"overwrite": True})
        kwargs.setdefault("parser_kwargs", {"prog": "dmzoo", "description": "dmzoo fit | validate | test | predict "
                                            "--config: LightningCLI on a config. `dmzoo --help` lists every command."})
        quiet_lightning_notices()
        super().__init__(DepthCompletionSystem, L.LightningDataModule, subclass_mode_model=True,
                         subclass_mode_data=True, parser_class=DmzooArgumentParser, args=args,
                         auto_configure_optimizers=False, **kwargs)

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults({"checkpoint.save_last": True})
        parser.add_lightning_class_args(GlobalBatch, "global_batch")
        parser.link_arguments("trainer.default_root_dir", "checkpoint.dirpath", compute_fn=_checkpoint_dir)

    def before_instantiate_classes(self) -> None:
        """Check the data root before the model is built, which may download encoder weights."""
        settings = self.config[self.subcommand] if self.subcommand else self.config
        root = getattr(getattr(settings.get("data"), "init_args", None), "root", None)
        if root is not None:
            require_dir(root, "data root", "pass the dataset folder with --data.init_args.root")

    def parse_arguments(self, parser: LightningArgumentParser, args: Any) -> None:
        """Parse ``args`` (default ``sys.argv[1:]``) with shipped config names and ``--model TAG`` resolved.

        Done here as Lightning does it, but without its warning about ``args`` given beside a
        command line: dmzoo always hands the parser the arguments it means (the command line it
        read, or the mapping that :func:`dmzoo.run` builds), so that warning never applies.
        """
        if isinstance(args, Mapping):
            self._command_line = []
            self.config = parser.parse_object(args)
            return
        self._command_line = resolve_model_tags(resolve_config_names(sys.argv[1:] if args is None else args))
        self.config = parser.parse_args(self._command_line)

    def _instantiate_trainer(self, config: dict[str, Any], callbacks: list[L.Callback]) -> L.Trainer:
        """The Trainer, with :class:`~dmzoo.plugins.SafeCheckpointIO` unless a config names a CheckpointIO."""
        plugins = config.get("plugins") or []
        plugins = list(plugins) if isinstance(plugins, (list, tuple)) else [plugins]
        if not any(isinstance(plugin, CheckpointIO) for plugin in plugins):
            config["plugins"] = [*plugins, SafeCheckpointIO()]
        return super()._instantiate_trainer(config, callbacks)

    def _parse_ckpt_path(self) -> None:
        """Resolve ``--ckpt_path last``, read the checkpoint safely, and take its model settings.

        Lightning's own version imports whatever class the checkpoint names and lets the
        checkpoint silently override the command line; here the class must be dmzoo's and a
        setting given explicitly must agree with the checkpoint.
        """
        subcommand = self.config.get("subcommand")
        if not subcommand:
            return
        settings = self.config[subcommand]
        ckpt_path = settings.get("ckpt_path")
        if ckpt_path == "last":
            found = newest_intact_checkpoint(_checkpoint_dir(settings.trainer.default_root_dir))
            if found is None:
                return  # Lightning warns that there is nothing to resume and starts afresh
            ckpt_path = settings.ckpt_path = os.fspath(found)
        if not ckpt_path or ckpt_path in SPECIAL_CKPT_PATHS or str(ckpt_path).startswith("registry:"):
            return
        hparams = dict(read_lightning_checkpoint(ckpt_path).get("hyper_parameters") or {})
        hparams.pop("_instantiator", None)
        if not hparams:
            return
        self._check_agreement(ckpt_path, hparams, settings.model)
        if "_class_path" in hparams:
            hparams = {"class_path": hparams.pop("_class_path"), "dict_kwargs": hparams}
        self.config = self.parser.parse_object({subcommand: {"model": hparams}}, self.config)

    def _check_agreement(self, ckpt_path: str, saved: Mapping[str, Any], model: Any) -> None:
        """Raise when a model setting given on the command line or in a config differs from the checkpoint's."""
        given = getattr(model, "init_args", None) or {}
        conflicts = [f"{key}={_plain(given[key])!r} (checkpoint: {_plain(saved[key])!r})"
                     for key in sorted(self._explicit_model_settings() - RUNTIME_SETTINGS)
                     if key in saved and key in given and _plain(given[key]) != _plain(saved[key])]
        if conflicts:
            raise CheckpointError(f"checkpoint {ckpt_path!r} disagrees with the model settings given: "
                                  f"{'; '.join(conflicts)}. The checkpoint's values would be used; drop "
                                  f"these settings, or pass a checkpoint trained with them")

    def _explicit_model_settings(self) -> set[str]:
        """Names of the model's init arguments set by ``--model.*`` options or a ``--config`` file."""
        names = {match.group(1) for arg in self._command_line
                 if (match := re.match(r"--model\.(?:init_args\.)?(\w+)", arg))}
        for config_file in self.config[self.config.subcommand].get("config") or []:
            model = (yaml.safe_load(Path(str(config_file)).read_text()) or {}).get("model")
            if isinstance(model, Mapping):
                names |= set(model.get("init_args") or {}) | set(model)
        return names - {"class_path", "init_args", "dict_kwargs"}


def resolve_config_names(args: Sequence[str]) -> list[str]:
    """``args`` with each ``--config NAME`` that is no file but a shipped config replaced by its path."""
    resolved = list(args)
    for index, arg in enumerate(resolved):
        if arg == "--config" and index + 1 < len(resolved):
            resolved[index + 1] = _config_file(resolved[index + 1])
        elif arg.startswith("--config="):
            resolved[index] = "--config=" + _config_file(arg.removeprefix("--config="))
    return resolved


def resolve_model_tags(args: Sequence[str]) -> list[str]:
    """``args`` with each ``--model TAG`` (a pretrained tag) as ``--model.model TAG --model.pretrained true``."""
    tags = set(list_models(pretrained=True))
    resolved: list[str] = []
    index = 0
    while index < len(args):
        arg, value = args[index], None
        if arg == "--model" and index + 1 < len(args) and args[index + 1] in tags:
            value, index = args[index + 1], index + 2
        elif arg.startswith("--model=") and arg.removeprefix("--model=") in tags:
            value, index = arg.removeprefix("--model="), index + 1
        else:
            resolved.append(arg)
            index += 1
            continue
        resolved += ["--model.model", value, "--model.pretrained", "true"]
    return resolved


def _config_file(value: str) -> str:
    return value if Path(value).exists() else os.fspath(config_path(value))


def _plain(value: Any) -> Any:
    """A setting in comparable form: tuples as lists, namespaces and mappings as dicts."""
    if hasattr(value, "as_dict"):
        value = value.as_dict()
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _user_error(error: BaseException | None) -> BaseException | None:
    """The error in the chain of causes that says what the user has to fix, or None for a bug.

    jsonargparse and Lightning wrap the errors of dmzoo classes in their own: the outermost
    ``ValueError``/``OSError``/``RuntimeError`` raised by dmzoo's code (a
    :class:`~dmzoo.data.io.DataError`, a :class:`~dmzoo.checkpoint_io.CheckpointError`, a failed
    download) is the message; else the deepest ``ValueError``/``OSError`` or Lightning
    ``MisconfigurationException`` (e.g. a CUDA accelerator without a GPU).
    """
    chain = []
    while error is not None and error not in chain:
        chain.append(error)
        error = error.__cause__ or error.__context__
    for candidate in chain:
        if isinstance(candidate, (ValueError, OSError, RuntimeError)) and _raised_in_dmzoo(candidate):
            return candidate
    return next((candidate for candidate in reversed(chain)
                 if isinstance(candidate, (ValueError, OSError, MisconfigurationException))), None)


def _raised_in_dmzoo(error: BaseException) -> bool:
    frame = error.__traceback__
    while frame is not None and frame.tb_next is not None:
        frame = frame.tb_next
    return frame is not None and Path(frame.tb_frame.f_code.co_filename).is_relative_to(PACKAGE_DIR)


# ------------------------------------------------------------------------------------- notices
#: Lightning notices that say nothing about a dmzoo run, each silenced by its exact text. Why:
#: the TensorBoard one announces a packaging change of Lightning 1.9 (dmzoo logs to CSV without
#: TensorBoard, by design); the pytree one is Lightning's own use of an API that this torch deprecates.
QUIET_WARNINGS = (r"Starting from v1\.9\.0, `tensorboardX` has been removed as a dependency",
                  r"`isinstance\(treespec, LeafSpec\)` is deprecated")
#: Start of Lightning's log line that advertises a cloud logging service, not about the run.
QUIET_LOG_LINES = ("💡 Tip: For seamless cloud logging",)


class _DropLines(logging.Filter):
    """Drops log records whose message starts with one of :data:`QUIET_LOG_LINES`."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(QUIET_LOG_LINES)


def quiet_lightning_notices() -> None:
    """Silence the Lightning notices of :data:`QUIET_WARNINGS` and :data:`QUIET_LOG_LINES`, nothing else."""
    for message in QUIET_WARNINGS:
        warnings.filterwarnings("ignore", message=message)
    for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
        logger = logging.getLogger(name)
        if not any(isinstance(existing, _DropLines) for existing in logger.filters):
            logger.addFilter(_DropLines())


def print_help(file: TextIO | None = None) -> None:
    """``dmzoo --help``: every command, one line each, by group, and the pretrained tags."""
    file = file or sys.stdout
    lines = ["usage: dmzoo COMMAND [OPTIONS]    (dmzoo COMMAND --help: the command's options)", "",
             *textwrap.wrap("Depth completion with DM-LRN (Senushkin et al., arXiv 2005.08607): RGB and a sensor's "
                            "semi-dense depth in, dense depth out.", HELP_WIDTH)]
    width = max(len(name) for group in COMMANDS.values() for name in group) + 4
    for group, commands in COMMANDS.items():
        lines += ["", f"{group}:"]
        for name, text in commands.items():
            lines += textwrap.wrap(text, HELP_WIDTH, initial_indent=f"  {name}".ljust(width),
                                   subsequent_indent=" " * (width + 2))
    tags = ", ".join(list_models(pretrained=True))
    lines += ["", "trained weights by name (TAG, downloaded once into the torch hub cache; licences: dmzoo models "
              "--pretrained):",
              *textwrap.wrap(tags, HELP_WIDTH, initial_indent="  ", subsequent_indent="  "),
              "", "first steps:", "  dmzoo predict --model dm_lrn_b4.mp3d --input my_frames --output completed",
              "  dmzoo verify-data folder my_frames"]
    print("\n".join(lines), file=file)


# ------------------------------------------------------------------------------------- export
def export_main(argv: Sequence[str]) -> int:
    """``dmzoo export``: write a checkpoint's model as ONNX or TorchScript; returns the exit status."""
    from dmzoo.export import FORMATS, export_model

    parser = argparse.ArgumentParser(prog="dmzoo export", description="Export a trained model (dynamic H, W; "
                                     "a PromptDA model at --height x --width only).")
    _add_weights_arguments(parser)
    parser.add_argument("--format", choices=FORMATS, default="onnx")
    parser.add_argument("--output", help="output file (default: the checkpoint with .onnx or .pt)")
    parser.add_argument("--height", type=int, default=256, help="example height the export traces (pixels)")
    parser.add_argument("--width", type=int, default=320, help="example width the export traces (pixels)")
    parser.add_argument("--output-kind", choices=("depth", "log_depth"), default="depth",
                        help="graph output: depth in metres, or log depth")
    parser.add_argument("--opset", type=int, default=18, help="ONNX opset version (18 or later)")
    parser.add_argument("--quantize", choices=("int8",), default=None,
                        help="ONNX: post-training static int8 quantisation, calibrated on --calibrate; a "
                             "different function, faster on some CPUs (see docs/design.md for its cost)")
    parser.add_argument("--calibrate", help="with --quantize: a folder with rgb/ and depth/ frames like "
                                            "those the model will see")
    parser.add_argument("--depth-scale", type=float, default=None,
                        help="--calibrate depth units per metre (default: 1000 for integer files)")
    args = parser.parse_args(list(argv))
    if args.quantize and (args.format != "onnx" or not args.calibrate):
        parser.error("--quantize int8 needs --format onnx and --calibrate DIR (frames with rgb/ and depth/)")
    suffix = ".onnx" if args.format == "onnx" else ".pt"
    output = args.output or (os.fspath(Path(args.checkpoint).with_suffix(suffix)) if args.checkpoint
                             else args.model + suffix)
    try:
        path = export_model(args.checkpoint or args.model, output, args.format, (args.height, args.width),
                            args.output_kind, opset=args.opset)
        if args.quantize:
            from dmzoo.runtimes import quantize_int8

            path = quantize_int8(path, path, args.calibrate, args.depth_scale)
    except (ValueError, OSError) as error:
        print(f"dmzoo export: error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


def _add_weights_arguments(parser: argparse.ArgumentParser) -> None:
    """``--model TAG`` or ``--checkpoint FILE``: exactly one source of trained weights."""
    weights = parser.add_mutually_exclusive_group(required=True)
    weights.add_argument("--model", metavar="TAG", choices=list_models(pretrained=True),
                         help="trained weights by name, downloaded once into the torch hub cache: "
                              f"{', '.join(list_models(pretrained=True))}")
    weights.add_argument("--checkpoint", help="the .ckpt file of a DepthCompletionSystem (dmzoo fit, dmzoo convert)")


def _add_session_arguments(parser: argparse.ArgumentParser) -> None:
    """The weights (:func:`_add_weights_arguments`) and how they run: ``--runtime``, ``--device``,
    ``--align-median`` (``dmzoo predict`` and ``dmzoo stream``; :func:`_session_model`)."""
    from dmzoo.runtimes import RUNTIMES

    _add_weights_arguments(parser)
    parser.add_argument("--runtime", choices=("auto", *RUNTIMES), default=None,
                        help="what runs a --checkpoint: auto (default; $DMZOO_RUNTIME replaces it) is the "
                             "fastest installed on the CPU, the exported graph cached beside the checkpoint "
                             "(see dmzoo.runtimes); a --model tag runs on PyTorch")
    parser.add_argument("--device", default=None, help="e.g. cpu or cuda (default: cpu)")
    parser.add_argument("--align-median", action=argparse.BooleanOptionalAction, default=None,
                        help="median-align to the sensor (default: the checkpoint's setting)")


def _session_model(args: argparse.Namespace) -> Any:
    """The model :func:`_add_session_arguments` names: a checkpoint file runs as its exported graph
    under ``auto`` (a :class:`~dmzoo.runtimes.CompletionSession` decides), a tag as a loaded module."""
    from dmzoo.inference import load_module

    return args.checkpoint if args.checkpoint else load_module(args.model)


def _add_capture_arguments(parser: argparse.ArgumentParser) -> None:
    """``-o KEY=VALUE`` layout options and reading settings, and the input depth-range check."""
    from dmzoo.data.io import PLAUSIBLE_DEPTH_M

    parser.add_argument("-o", "--option", "--layout-option", dest="option", action="append", default=[],
                        metavar="KEY=VALUE", help="a capture layout option or a reading setting, by name as in verify-data, "
                             "e.g. -o camera=freiburg2")
    parser.add_argument("--depth-range", type=float, nargs=2, metavar=("LOW", "HIGH"), default=PLAUSIBLE_DEPTH_M,
                        help="metres the median input depth of a frame must lie in (default: %(default)s)")
    parser.add_argument("--no-depth-range", dest="depth_range", action="store_const", const=None,
                        help="do not check the input depth units")


def _open_viewer(target: str | None) -> Any:
    """What ``--rerun [FILE.rrd]`` asks for: nothing (None), a recording into FILE.rrd, or (no FILE) a Rerun Viewer."""
    if target is None:
        return None
    from dmzoo.viewer import RerunLog

    return RerunLog(target or None)


def _is_lightning_predict(args: Sequence[str]) -> bool:
    """Whether ``dmzoo predict ARGS`` is LightningCLI's predict: LightningCLI options, and no ``--input``."""
    if any(arg == "--input" or arg.startswith("--input=") for arg in args):
        return False
    return any(arg in LIGHTNING_PREDICT_OPTIONS or arg.startswith(LIGHTNING_PREDICT_PREFIXES) for arg in args)


# ---------------------------------------------------------------------------- folder predict
def predict_folder_main(argv: Sequence[str]) -> int:
    """``dmzoo predict --input``: complete a folder of frames; 0 = all written, 1 = some missing or
    unreadable (the rest written), 2 = bad arguments."""
    from dmzoo.data.layouts import LAYOUTS, open_capture
    from dmzoo.data.verify import predict_options
    from dmzoo.inference import predict_capture, predict_folder

    parser = argparse.ArgumentParser(
        prog="dmzoo predict", description="Complete the depth of every frame of a folder with rgb/ and depth/, "
        "or of a capture (--layout); see dmzoo.inference for the files written.",
        epilog="LightningCLI's predict (a config's DataModule, predictions kept in memory, no files): "
               "dmzoo predict --config FILE --ckpt_path CKPT; its options: dmzoo predict --config FILE --help")
    _add_session_arguments(parser)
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
                             "(default: the layout's own; depth for most; rgb for realsense, as rs.align to colour, and rosbag)")
    parser.add_argument("--extrinsics", default=None, metavar="FILE",
                        help="capture layouts of separate depth and colour cameras (rosbag): the 4x4 "
                             "colour-from-depth transform in metres (.npy or text), or 'identity'")
    _add_capture_arguments(parser)
    parser.add_argument("--rerun", nargs="?", const="", metavar="FILE.rrd",
                        help="also log every frame to a Rerun recording FILE.rrd (open it with `rerun FILE.rrd`), or "
                             "without FILE to a Rerun Viewer it starts; needs pip install 'dmzoo[viewer]'; see "
                             "dmzoo.viewer")
    args = parser.parse_args(list(argv))
    viewer = None
    try:
        settings, layout_options = predict_options(args.option, args.layout)
        vars(args).update(settings)
        viewer = _open_viewer(args.rerun)
        model = _session_model(args)
        if args.layout == "folder":
            report = predict_folder(model, args.input, args.output, depth_scale=args.depth_scale,
                                    png_scale=args.png_scale, intrinsics=args.intrinsics, device=args.device,
                                    align_median=args.align_median, depth_range=args.depth_range,
                                    runtime=args.runtime, on_frame=viewer)
        else:
            if args.grid is not None:
                layout_options["grid"] = args.grid
            if args.extrinsics is not None:
                layout_options["extrinsics"] = args.extrinsics
            source = open_capture(args.layout, args.input, stride=args.stride,
                                  confidence_threshold=args.confidence_threshold, **layout_options)
            report = predict_capture(model, source, args.output, png_scale=args.png_scale,
                                     intrinsics=args.intrinsics, device=args.device, align_median=args.align_median,
                                     depth_range=args.depth_range, runtime=args.runtime, on_frame=viewer)
    except (ValueError, OSError) as error:
        print(f"dmzoo predict: error: {error}", file=sys.stderr)
        return 2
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
              "--intrinsics FX FY CX CY (or the layout's intrinsics option, e.g. -o camera=freiburg1)",
              file=sys.stderr)
    print(f"wrote {len(report.written)} frame(s) to {args.output}; {len(report.missing)} missing pair(s), "
          f"{len(report.failed)} unreadable")
    return 1 if report.missing or report.failed else 0


# ------------------------------------------------------------------------------------ stream
def stream_main(argv: Sequence[str]) -> int:
    """``dmzoo stream``: complete frames as a camera or a played-back recording delivers them (see
    :mod:`dmzoo.stream`); 0 = every delivered frame completed or dropped, 1 = some failed or could
    not be read, 2 = bad arguments or a source that did not start."""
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
    _add_session_arguments(parser)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--camera", choices=stream.CAMERAS, help="a live camera (realsense: through pyrealsense2)")
    source.add_argument("--playback", metavar="FILE", help="a recording that a capture layout reads, played at its "
                                                           "recorded rate")
    parser.add_argument("--layout", choices=sorted(LAYOUTS),
                        help=f"the capture layout of --playback (default by suffix: {suffixes}; a folder needs it)")
    _add_capture_arguments(parser)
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
    parser.add_argument("--rerun", nargs="?", const="", metavar="FILE.rrd",
                        help="log every completed frame to a Rerun recording FILE.rrd, or without FILE to a Rerun "
                             "Viewer it starts; needs pip install 'dmzoo[viewer]'; see dmzoo.viewer")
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
        viewer = _open_viewer(args.rerun)
        if viewer is not None:
            outputs.append(viewer)
        session = CompletionSession(_session_model(args), args.runtime, args.align_median, args.device)

        def complete(rgb, depth):
            return session.complete(rgb, depth, depth_range=depth_range)

        def on_frame(frame):
            for output in outputs:
                output(frame)

        stream.warm_up(complete, *size)
        report = stream.run_stream(frames, complete, on_frame, realtime=args.realtime, limit=args.frames)
    except (ValueError, OSError) as error:
        print(f"dmzoo stream: error: {error}", file=sys.stderr)
        return 2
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


# ------------------------------------------------------------------------ models
def models_main(argv: Sequence[str]) -> int:
    """``dmzoo models [--pretrained] [PATTERN]``: the registered models, or the pretrained tags with
    the licence of their weights, what they were trained on and where they download from."""
    parser = argparse.ArgumentParser(prog="dmzoo models", description="The models of the zoo and their trained "
                                     "weights.")
    parser.add_argument("pattern", nargs="?", default="*", help="shell-style pattern of the names (e.g. 'dm_lrn_*')")
    parser.add_argument("--pretrained", action="store_true",
                        help="list the trained weights (TAG) instead, each with its licence and source")
    args = parser.parse_args(list(argv))
    if not args.pretrained:
        print("\n".join(list_models(args.pattern)))
        return 0
    licences = list_models(args.pattern, pretrained=True, licences=True)
    width = max(map(len, licences), default=0) + 2
    for name, licence in licences.items():
        info = pretrained_info(name)
        print(f"{name:<{width}}licence: {licence}; trained on {info.trained_on}; {info.url}")
    return 0


# ------------------------------------------------------------------------ configs and recipes
def configs_main(argv: Sequence[str]) -> int:
    """``dmzoo configs list | copy NAME DEST``: the shipped configs; returns the exit status."""
    parser = argparse.ArgumentParser(prog="dmzoo configs", description="The configs that ship with dmzoo.")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("list", help="print each shipped config's name and its first comment line")
    copy = commands.add_parser("copy", help="write a shipped config to a file, to edit")
    copy.add_argument("name", help="a shipped config's name (see 'dmzoo configs list')")
    copy.add_argument("dest", type=Path, help="the file, or a folder to put NAME.yaml in")
    copy.add_argument("--force", action="store_true", help="overwrite an existing file")
    args = parser.parse_args(list(argv))
    if args.command == "list":
        for name in list_configs():
            first = (CONFIG_DIR / f"{name}.yaml").read_text().splitlines()[0].lstrip("# ")
            print(f"{name:<24} {first}")
        return 0
    if args.name not in list_configs():
        print(f"dmzoo configs: error: no shipped config {args.name!r}; shipped configs: "
              f"{', '.join(list_configs())}", file=sys.stderr)
        return 2
    dest = args.dest / f"{args.name}.yaml" if args.dest.is_dir() else args.dest
    if dest.exists() and not args.force:
        print(f"dmzoo configs: error: {dest} exists; pass --force to overwrite it", file=sys.stderr)
        return 2
    dest.write_text((CONFIG_DIR / f"{args.name}.yaml").read_text())
    print(f"wrote {dest}")
    return 0


def recipe_main(argv: Sequence[str]) -> int:
    """``dmzoo recipe NAME [ARGS]``: run one of :mod:`dmzoo.recipes`; returns the exit status."""
    import importlib

    if not argv or argv[0] not in RECIPES:
        listing = "\n".join(f"  {name:<20} {text}" for name, text in RECIPES.items())
        given = f"unknown recipe {argv[0]!r}" if argv and not argv[0].startswith("-") else "name a recipe"
        print(f"usage: dmzoo recipe NAME [--help | ARGS]\ndmzoo recipe: error: {given}; recipes:\n{listing}",
              file=sys.stderr)
        return 2
    importlib.import_module(f"dmzoo.recipes.{argv[0]}").main(list(argv[1:]))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dmzoo`` console script; returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print_help(sys.stdout if args else sys.stderr)
        return 0 if args else 2
    if args[0] == "verify-data":
        from dmzoo.data.verify import main as verify_main

        return verify_main(args[1:])
    if args and args[0] == "export":
        return export_main(args[1:])
    if args and args[0] == "configs":
        return configs_main(args[1:])
    if args[0] == "models":
        return models_main(args[1:])
    if args and args[0] == "recipe":
        return recipe_main(args[1:])
    if args and args[0] == "convert":
        from dmzoo.convert import main as convert_main

        return convert_main(args[1:])
    if args[0] == "predict" and not _is_lightning_predict(args[1:]):
        return predict_folder_main(args[1:])
    if args[0] == "stream":
        return stream_main(args[1:])
    try:
        DmzooCLI(args=None if argv is None else args)
    except Exception as error:
        cause = _user_error(error)
        if cause is None:
            raise
        command = f"dmzoo {args[0]}" if args and not args[0].startswith("-") else "dmzoo"
        print(f"{command}: error: {cause}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
