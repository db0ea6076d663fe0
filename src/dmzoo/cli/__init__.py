"""The ``dmzoo`` command: :data:`COMMANDS` is the table that ``dmzoo --help`` prints and :func:`main` dispatches by.

Each command lives in a module of its own and runs as ``function(argv) -> exit status``. The
LightningCLI behind ``dmzoo fit|validate|test|predict`` is :mod:`dmzoo.lightning_cli`; its public
names import from here as well.
"""
from __future__ import annotations

import importlib
import sys
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TextIO

__all__ = ["COMMANDS", "Command", "DmzooArgumentParser", "DmzooCLI", "main", "print_help", "resolve_config_names",
           "resolve_model_references"]


@dataclass(frozen=True)
class Command:
    """One command of ``dmzoo``: its name, its group and one line in ``dmzoo --help``, and what runs it.

    ``target`` is ``"module:function"``, imported only when the command runs, so that ``dmzoo
    --help`` or ``dmzoo models`` does not import Lightning.
    """

    name: str
    group: str
    summary: str
    target: str

    def handler(self) -> Callable[[list[str]], int]:
        module, function = self.target.split(":")
        return getattr(importlib.import_module(module), function)


TRAIN = "train and evaluate (LightningCLI: --config NAME|FILE, dmzoo COMMAND --help for all options)"
DATA = "your data"
MODELS = "models and export"
#: Every command of ``dmzoo``, in the order of ``dmzoo --help``.
COMMANDS: tuple[Command, ...] = (
    Command("fit", TRAIN, "train a model on a config: dmzoo fit --config demo (dmzoo configs list)",
            "dmzoo.cli.train:fit"),
    Command("validate", TRAIN, "evaluate a checkpoint on a config's validation split: --config FILE --ckpt_path CKPT",
            "dmzoo.cli.train:validate"),
    Command("test", TRAIN, "evaluate on a config's test split: --ckpt_path CKPT, or --model REF (a tag, a .ckpt)",
            "dmzoo.cli.train:test"),
    Command("predict", TRAIN, "Lightning's predict on a config's DataModule: --config FILE --ckpt_path CKPT",
            "dmzoo.cli.train:predict"),
    Command("recipe", TRAIN, "reproduce a table of the paper: dmzoo recipe mp3d_table [--data-root DIR]",
            "dmzoo.cli.recipe:main"),
    Command("verify-data", DATA, "check a dataset or a capture before training: dmzoo verify-data folder my_frames",
            "dmzoo.data.verify:main"),
    Command("complete", DATA, "complete every frame of a folder or a capture: --model REF --input DIR --output DIR",
            "dmzoo.cli.complete:main"),
    Command("stream", DATA, "complete frames as they arrive, keeping up: --model REF --camera realsense | "
                            "--playback FILE, with --out DIR and --rerun [FILE.rrd]", "dmzoo.cli.stream:main"),
    Command("export", MODELS, "write a model as ONNX or TorchScript: --model REF", "dmzoo.cli.export:main"),
    Command("convert", MODELS, "turn an authors' release file into a dmzoo checkpoint: dmzoo convert dm-lrn_b4.pth "
                               "out.ckpt", "dmzoo.convert:main"),
    Command("configs", MODELS, "list the shipped configs (dmzoo configs list), or copy one to edit (configs copy "
                               "NAME FILE)", "dmzoo.cli.catalogue:configs"),
    Command("models", MODELS, "list the models, or with --pretrained the trained weights (TAG) with their licences",
            "dmzoo.cli.catalogue:models"),
)
HELP_WIDTH = 100
#: Names of :mod:`dmzoo.lightning_cli` that import from here, on first use (Lightning is slow to import).
_LIGHTNING_NAMES = ("DmzooArgumentParser", "DmzooCLI", "resolve_config_names", "resolve_model_references",
                    "resolve_model_tags")


def __getattr__(name: str) -> Any:
    if name not in _LIGHTNING_NAMES:
        raise AttributeError(f"module 'dmzoo.cli' has no attribute {name!r}")
    return getattr(importlib.import_module("dmzoo.lightning_cli"), name)


def print_help(file: TextIO | None = None) -> None:
    """``dmzoo --help``: every command of :data:`COMMANDS`, one line each, by group, and the pretrained tags."""
    from dmzoo.models import list_models

    file = file or sys.stdout
    lines = ["usage: dmzoo COMMAND [OPTIONS]    (dmzoo COMMAND --help: the command's options)", "",
             *textwrap.wrap("Depth completion with DM-LRN (Senushkin et al., arXiv 2005.08607): RGB and a sensor's "
                            "semi-dense depth in, dense depth out.", HELP_WIDTH)]
    width = max(len(command.name) for command in COMMANDS) + 4
    groups = dict.fromkeys(command.group for command in COMMANDS)
    for group in groups:
        lines += ["", f"{group}:"]
        for command in (command for command in COMMANDS if command.group == group):
            lines += textwrap.wrap(command.summary, HELP_WIDTH, initial_indent=f"  {command.name}".ljust(width),
                                   subsequent_indent=" " * (width + 2))
    tags = ", ".join(list_models(pretrained=True))
    notes = ("REF (--model of complete, stream and export): a registered name (dmzoo models), a pretrained tag, a "
             ".ckpt file or an exported .onnx graph. --verbose (fit, validate, test, predict): also Lightning's "
             "accelerator banner and tips.")
    lines += ["", *textwrap.wrap(notes, HELP_WIDTH), "",
              "trained weights by name (TAG, downloaded once into the torch hub cache; licences: dmzoo models "
              "--pretrained):",
              *textwrap.wrap(tags, HELP_WIDTH, initial_indent="  ", subsequent_indent="  "),
              "", "first steps:", "  dmzoo complete --model dm_lrn_b4.mp3d --input my_frames --output completed",
              "  dmzoo verify-data folder my_frames"]
    print("\n".join(lines), file=file)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dmzoo`` console script: the command of :data:`COMMANDS` that ``argv`` names."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print_help(sys.stdout if args else sys.stderr)
        return 0 if args else 2
    command = next((command for command in COMMANDS if command.name == args[0]), None)
    if command is None:
        print(f"dmzoo: error: unknown command {args[0]!r}; commands: "
              f"{', '.join(command.name for command in COMMANDS)} (dmzoo --help)", file=sys.stderr)
        return 2
    return command.handler()(args[1:])
