"""The LightningCLI of dmzoo: :class:`DmzooCLI`, which ``dmzoo fit|validate|test|predict`` and
:func:`dmzoo.run` build, its parser, and the Lightning notices it keeps quiet.

``--config`` takes a shipped config's name (``dmzoo configs list``) as well as a file, and
``--model TAG`` (a pretrained tag) stands for ``--model.model TAG --model.pretrained true``.
Checkpoints go to ``<trainer.default_root_dir>/checkpoints``; ``--ckpt_path last`` resumes from
the newest intact one there. A ``--ckpt_path`` file is read weights-only, must hold a dmzoo class,
and model settings given explicitly must agree with it.
"""
from __future__ import annotations

import logging
import os
import re
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

import lightning as L
import yaml
from lightning.fabric.plugins import CheckpointIO
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from dmzoo.checkpoint_io import CheckpointError, newest_intact_checkpoint, read_lightning_checkpoint
from dmzoo.data.io import require_dir
from dmzoo.data.registry import datamodule_class_paths
from dmzoo.deprecation import renamed
from dmzoo.distributed import GlobalBatch, with_sync_batchnorm
from dmzoo.module import DepthCompletionSystem
from dmzoo.plugins import SafeCheckpointIO
from dmzoo.precision import default_precision
from dmzoo.recipes import config_path
from dmzoo.reference import lightning_arguments

__all__ = ["BANNER_LINES", "DATAMODULES", "DmzooArgumentParser", "DmzooCLI", "quiet_lightning_notices",
           "resolve_config_names", "resolve_model_references", "user_error"]

#: The dmzoo DataModules, by the short name ``dmzoo verify-data`` uses.
DATAMODULES: dict[str, str] = datamodule_class_paths()
#: ``ckpt_path`` values that Lightning resolves itself rather than naming a file.
SPECIAL_CKPT_PATHS = ("best", "hpc", "registry")
PACKAGE_DIR = Path(__file__).resolve().parent
#: Module settings that may differ from a checkpoint's: they do not change what the weights mean.
RUNTIME_SETTINGS = frozenset({"pretrained", "compile_model", "channels_last"})
#: The end of ``dmzoo fit --help`` (and validate, test, predict).
SUBCOMMAND_EPILOG = ("--verbose: also print Lightning's accelerator banner and tips. `dmzoo --help` lists every "
                     "command; a folder or capture of frames is completed by `dmzoo complete`.")


class DmzooArgumentParser(LightningArgumentParser):
    """LightningCLI's parser, whose errors about the DataModule list the dmzoo DataModules."""

    def error(self, message: str, ex: Exception | None = None) -> NoReturn:
        cause = user_error(ex)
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
    The Trainer writes checkpoints through :class:`~dmzoo.plugins.SafeCheckpointIO` unless a
    config names a ``CheckpointIO``.

    Args:
        args: the command line (default ``sys.argv[1:]``) or a config mapping (:func:`dmzoo.run`).
        verbose: also print Lightning's accelerator banner and tips (:data:`BANNER_LINES`).
        kwargs: as ``LightningCLI``'s.
    """

    def __init__(self, args: Sequence[str] | Mapping[str, Any] | None = None, verbose: bool = False,
                 **kwargs: Any) -> None:
        kwargs["trainer_defaults"] = {"precision": default_precision(), **kwargs.get("trainer_defaults", {})}
        kwargs.setdefault("save_config_kwargs", {"overwrite": True})
        kwargs.setdefault("parser_kwargs", {"prog": "dmzoo", "description": "dmzoo fit | validate | test | predict "
                                            "--config: LightningCLI on a config.",
                                            **{name: {"epilog": SUBCOMMAND_EPILOG} for name in self.subcommands()}})
        quiet_lightning_notices(verbose)
        super().__init__(DepthCompletionSystem, L.LightningDataModule, subclass_mode_model=True,
                         subclass_mode_data=True, parser_class=DmzooArgumentParser, args=args,
                         auto_configure_optimizers=False, **kwargs)

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        parser.add_lightning_class_args(ModelCheckpoint, "checkpoint")
        parser.set_defaults({"checkpoint.save_last": True})
        parser.add_lightning_class_args(GlobalBatch, "global_batch")
        parser.link_arguments("trainer.default_root_dir", "checkpoint.dirpath", compute_fn=_checkpoint_dir)

    def parse_arguments(self, parser: LightningArgumentParser, args: Any) -> None:
        """Parse ``args`` (default ``sys.argv[1:]``), then take the settings of its ``--ckpt_path``.

        Shipped config names and ``--model REF`` (:func:`resolve_model_references`) are resolved
        first. Unlike Lightning's own parsing, there is no warning about ``args`` given beside a
        command line: dmzoo always hands the parser the arguments it means (the command line it read, or the mapping that
        :func:`dmzoo.run` builds). The checkpoint is taken here (:meth:`_take_checkpoint_settings`),
        before Lightning reads ``ckpt_path`` itself: Lightning then finds a checked dmzoo checkpoint,
        reads it weights-only once more and takes the same settings.
        """
        if isinstance(args, Mapping):
            self._command_line: list[str] = []
            self.config = parser.parse_object(args)
        else:
            self._command_line = resolve_model_references(resolve_config_names(sys.argv[1:] if args is None else args))
            self.config = parser.parse_args(self._command_line)
        self._take_checkpoint_settings(parser)

    def before_instantiate_classes(self) -> None:
        """Check the data root before the model is built, which may download encoder weights."""
        settings = self.config[self.subcommand] if self.subcommand else self.config
        root = getattr(getattr(settings.get("data"), "init_args", None), "root", None)
        if root is not None:
            require_dir(root, "data root", "pass the dataset folder with --data.init_args.root")

    def instantiate_trainer(self, **kwargs: Any) -> L.Trainer:
        """The Trainer, with :class:`~dmzoo.plugins.SafeCheckpointIO` unless a config names a CheckpointIO, and
        dmzoo's batch-norm sync plugin where ``trainer.sync_batchnorm`` is set."""
        settings = self.config_init[self.subcommand] if self.subcommand else self.config_init
        trainer = settings.get("trainer") or {}
        plugins = kwargs.get("plugins", trainer.get("plugins")) or []
        plugins = list(plugins) if isinstance(plugins, (list, tuple)) else [plugins]
        if not any(isinstance(plugin, CheckpointIO) for plugin in plugins):
            plugins.append(SafeCheckpointIO())
        kwargs["plugins"] = with_sync_batchnorm(plugins, kwargs.get("sync_batchnorm", trainer.get("sync_batchnorm")))
        return super().instantiate_trainer(**kwargs)

    def _take_checkpoint_settings(self, parser: LightningArgumentParser) -> None:
        """Resolve ``--ckpt_path last``, read the checkpoint safely, and take its model settings.

        The class the checkpoint names must be dmzoo's, and a model setting given explicitly must
        agree with the checkpoint (Lightning would let the checkpoint override it silently).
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
        self.config = parser.parse_object({subcommand: {"model": hparams}}, self.config)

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


#: What ``--model VALUE`` may also be for LightningCLI (``DepthCompletionSystem``, a class path, a
#: config file or inline YAML/JSON): unless it names a ``.ckpt`` or ``.onnx`` file, a value with
#: capitals, braces or a colon, or naming a config file, is not a model reference.
_NOT_A_REFERENCE = re.compile(r".*[A-Z{:].*|.*\.(ya?ml|json)", re.DOTALL)
_FILE_REFERENCE = re.compile(r"[^\n{]*\.(ckpt|onnx)")


def resolve_model_references(args: Sequence[str]) -> list[str]:
    """``args`` with each ``--model REFERENCE`` (a registered name, a pretrained tag or a ``.ckpt``
    file; :func:`dmzoo.reference.lightning_arguments`) as the ``--model.*`` arguments it stands for;
    a class path or a config file after ``--model`` stays LightningCLI's."""
    resolved: list[str] = []
    index = 0
    while index < len(args):
        arg, value = args[index], None
        if arg == "--model" and index + 1 < len(args):
            value, step = args[index + 1], 2
        elif arg.startswith("--model="):
            value, step = arg.removeprefix("--model="), 1
        if value is None or (_NOT_A_REFERENCE.fullmatch(value) and not _FILE_REFERENCE.fullmatch(value)):
            resolved.append(arg)
            index += 1
            continue
        resolved += lightning_arguments(value)
        index += step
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


def user_error(error: BaseException | None) -> BaseException | None:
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
#: Lightning warnings that say nothing about a dmzoo run, each silenced by its exact text. Why:
#: the TensorBoard one announces a packaging change of Lightning 1.9 (dmzoo logs to CSV without
#: TensorBoard, by design); the pytree one is Lightning's own use of an API that this torch deprecates.
QUIET_WARNINGS = (r"Starting from v1\.9\.0, `tensorboardX` has been removed as a dependency",
                  r"`isinstance\(treespec, LeafSpec\)` is deprecated")
#: Lightning's log lines that open a run without saying anything about it: the accelerator banner
#: ("GPU available: False, used: False", "TPU available: ...", and on a GPU "LOCAL_RANK: 0 -
#: CUDA_VISIBLE_DEVICES: [0]") and the tips advertising Lightning's cloud services.
BANNER_LINES = re.compile(r"[A-Z]PU available: |LOCAL_RANK: \d+ - CUDA_VISIBLE_DEVICES|💡 Tip: ")
#: The loggers Lightning writes those lines to.
BANNER_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero",
                  "lightning.pytorch.accelerators.cuda")


class _DropBanner(logging.Filter):
    """Drops the log records of :data:`BANNER_LINES`."""

    def filter(self, record: logging.LogRecord) -> bool:
        return BANNER_LINES.match(record.getMessage()) is None


_DROP_BANNER = _DropBanner()


def quiet_lightning_notices(verbose: bool = False) -> None:
    """Silence the warnings of :data:`QUIET_WARNINGS` and, unless ``verbose``, the lines of
    :data:`BANNER_LINES` (``verbose`` shows them again); nothing else."""
    for message in QUIET_WARNINGS:
        warnings.filterwarnings("ignore", message=message)
    for name in BANNER_LOGGERS:
        logger = logging.getLogger(name)
        if verbose:
            logger.removeFilter(_DROP_BANNER)
        else:
            logger.addFilter(_DROP_BANNER)


# The old name, still importable with a DeprecationWarning.
__getattr__ = renamed(__name__, globals(), {"resolve_model_tags": "resolve_model_references"})
