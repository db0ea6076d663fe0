"""``DepthCompletionSystem``: the Lightning system that trains and evaluates any zoo model.

``DepthCompletionModule`` is its old name: it still imports (with a ``DeprecationWarning``), and
checkpoints and configs whose ``class_path`` is ``dmzoo.module.DepthCompletionModule`` still load.
"""
from __future__ import annotations

import functools
import os
import warnings
from collections.abc import Iterable, Mapping
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Literal

import lightning as L
import torch
from lightning.pytorch.plugins.precision import MixedPrecision

from dmzoo.checkpoint_io import read_lightning_checkpoint
from dmzoo.deprecation import renamed
from dmzoo.losses import build_loss, list_losses
from dmzoo.losses.base import global_batch_mean
from dmzoo.metrics import build_metrics
from dmzoo.models import create_model, list_models
from dmzoo.ops import completed_depth


#: ``DepthCompletionSystem(optimizer=...)``: the optimiser classes by name.
OPTIMIZERS: dict[str, type[torch.optim.Optimizer]] = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW}
#: ``DepthCompletionSystem(lr_schedule=...)``: the learning-rate schedules by name, each with its
#: defaults (``lr_schedule_kwargs`` overrides them). ``plateau`` halves the rate when validation
#: RMSE has not improved for 5 epochs (Van Gansbeke et al.'s schedule); ``step`` halves it every
#: 5 epochs; ``multistep`` multiplies it by ``gamma`` after each epoch of ``milestones`` (MSG-CHN's
#: official trainer steps its StepLR at the start of each epoch, so its rate halves after epochs
#: 4, 9, 14, ...: the MSG-CHN configs give those milestones). All step once per epoch, at its end.
LR_SCHEDULES: dict[str, tuple[type, dict[str, Any]]] = {
    "plateau": (torch.optim.lr_scheduler.ReduceLROnPlateau, {"mode": "min", "factor": 0.5, "patience": 5}),
    "step": (torch.optim.lr_scheduler.StepLR, {"step_size": 5, "gamma": 0.5}),
    "multistep": (torch.optim.lr_scheduler.MultiStepLR, {"milestones": [4, 9, 14, 19, 24, 29, 34, 39, 44, 49],
                                                         "gamma": 0.5}),
}
#: The validation metric ``lr_schedule="plateau"`` follows.
PLATEAU_MONITOR = "val/rmse"


class ModelName(str):
    """Type of the ``model`` argument: a registered model name (``dmzoo.list_models()``).

    Plain strings are accepted everywhere; the annotation lets the ``dmzoo`` command line check
    the name while it parses a config, before anything is built.
    """


class CheckedLossSpec(str):
    """Type of the ``loss`` argument: a :data:`~dmzoo.losses.composite.LossSpec` (a loss name or a
    mapping name -> weight) that the command line checks while it parses a config.

    Like :class:`ModelName`, it only exists so that the command line validates losses at parse time.
    """


def check_model_name(value: object) -> str:
    """Return ``value`` if it names a registered model or pretrained tag, else raise listing them
    (a checkpoint or graph file says how to start from its weights instead)."""
    if isinstance(value, (str, Path)) and Path(value).suffix in (".ckpt", ".onnx"):
        raise ValueError(f"model takes a registered name or a pretrained tag, and {os.fspath(value)!r} is a file: "
                         "start from a checkpoint's weights with init_weights=FILE (dmzoo fit --model FILE), or "
                         "load the trained system with dmzoo.reference.load_system(FILE)")
    if not isinstance(value, str) or value not in list_models() + list_models(pretrained=True):
        raise ValueError(f"unknown model {value!r}; valid choices: {', '.join(list_models())}, "
                         f"or a pretrained tag: {', '.join(list_models(pretrained=True))}")
    return str(value)


def check_loss_spec(value: object) -> str | dict[str, Any]:
    """Return ``value`` if :func:`~dmzoo.losses.build_loss` accepts it, else raise listing the losses."""
    names = [value] if isinstance(value, str) else list(value) if isinstance(value, Mapping) else None
    unknown = [n for n in names or [] if n not in list_losses()]
    if names is None or unknown:
        raise ValueError(f"unknown loss {unknown[0] if unknown else value!r}; valid choices: "
                         f"{', '.join(list_losses())} (or a mapping of them to weights)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        build_loss(dict(value) if isinstance(value, Mapping) else value)
    return str(value) if isinstance(value, str) else dict(value)


def _register_cli_types() -> None:
    """Teach jsonargparse (LightningCLI's parser) to validate :class:`ModelName` and :class:`CheckedLossSpec`."""
    try:
        from jsonargparse.typing import register_type
    except ImportError:  # jsonargparse is a dependency; without it there is no CLI to serve
        return
    register_type(ModelName, serializer=str, deserializer=check_model_name)
    register_type(CheckedLossSpec, serializer=lambda v: v, deserializer=check_loss_spec)


_register_cli_types()


def fused_adam_supported(parameters: Iterable[torch.Tensor]) -> bool:
    """Whether PyTorch's fused Adam kernel takes every one of ``parameters``: floating point, on
    a device it supports (the CPU, CUDA, ...).

    The fused kernel updates each parameter in one pass instead of Adam's several elementwise
    passes, with the same update to float rounding; it is the faster step on the CPU. Each
    (device, dtype) of the parameters is asked once, by a fused step on a one-element tensor.
    """
    kinds = {(p.device, p.dtype) for p in parameters}
    return all(dtype.is_floating_point and _fused_adam_steps(device, dtype) for device, dtype in kinds)


@functools.lru_cache(maxsize=None)
def _fused_adam_steps(device: torch.device, dtype: torch.dtype) -> bool:
    """Whether ``torch.optim.Adam(fused=True)`` steps a tensor of ``device`` and ``dtype`` (torch
    refuses unsupported ones with a RuntimeError at the step, not at construction)."""
    probe = torch.zeros(1, device=device, dtype=dtype, requires_grad=True)
    probe.grad = torch.zeros_like(probe)
    try:
        torch.optim.Adam([probe], fused=True).step()
    except RuntimeError:
        return False
    return True


def keep_kernel_choice(optimizer: torch.optim.Optimizer) -> None:
    """Keep the optimiser's kernel (``fused``, ``foreach``) when a resumed run loads its state.

    ``Optimizer.load_state_dict`` takes each group's settings from the checkpoint, kernel flags
    included, so a run saved with the fused step would resume fused where this run chose the
    plain one (under mixed precision with gradient clipping).
    """
    chosen = [{key: group.get(key) for key in ("fused", "foreach")} for group in optimizer.param_groups]

    def restore(loaded: torch.optim.Optimizer) -> None:
        for group, flags in zip(loaded.param_groups, chosen):
            group.update(flags)

    optimizer.register_load_state_dict_post_hook(restore)


class DepthCompletionSystem(L.LightningModule):
    """Trains a registered dmzoo model with a named loss and logs the paper's metrics.

    Args:
        model: registered model name (``dmzoo.list_models()``), e.g. ``dm_lrn_b4``.
        loss: a loss name (``dmzoo.losses.list_losses()``) or a weighted mapping such as
            ``{"pairwise_log_l1": 1.0, "log_l1": 0.1}``.
        lr, betas, weight_decay: the optimiser's settings; the paper uses Adam with 1e-4, (0.9, 0.999)
            and none. Each of the model's ``parameter_groups()`` trains at ``lr`` times its ``lr_scale``.
            The optimiser runs PyTorch's fused kernel where it supports the parameters' device
            (:func:`fused_adam_supported`).
        pretrained: for a plain model name, encoder weights: ``False``, ``True`` (ImageNet: the
            authors' start on their build), ``"timm"`` / ``"timm:<name>.<tag>"`` or a local file
            (see :func:`dmzoo.create_model`). For a pretrained tag (``dm_lrn_b4.mp3d``), ``True`` starts
            from the authors' trained weights. Not reapplied by :meth:`load_from_checkpoint`,
            whose weights come from the checkpoint.
        init_weights: starting weights of the whole model, read weights-only (an authors' release
            file, a dmzoo checkpoint or a state dict): the start of a fine-tune.
        model_kwargs: constructor overrides of the model (e.g. ``{"decoder_width": 128}``).
        align_median: at validation, test and prediction, shift each log prediction so its
            median over the valid sensor pixels equals the sensor's (no ground truth used). Pins
            the global scale that pairwise losses leave free.
        metrics: ``"indoor"`` or ``"kitti"``; ``None`` takes the DataModule's ``metric_kind``
            (``"indoor"`` when it has none).
        channels_last: keep the model's weights in channels-last memory format, which is
            faster on CPUs and on tensor-core GPUs (docs/design.md, "Speed").
        loss_reduction: how the loss weighs the images of a batch: ``"image"`` (each equally) or
            ``"pixels"`` (by their valid pixels: the mean over every valid pixel of the batch, as
            the authors' code computes its losses; the recipes use it). Under DDP the training
            loss is the mean over the global batch (:func:`~dmzoo.losses.base.global_batch_mean`).
        compile_model: opt-in ``torch.compile`` of the network for training and inference: ``False``,
            ``True`` (default options) or a mapping of ``torch.compile`` keyword arguments (e.g.
            ``{"mode": "max-autotune"}``). The compiled wrapper is not a submodule, so
            checkpoints keep the plain parameter names and load with or without compilation. An
            official loss of a comparison model trains through ``model.outputs``, which is not compiled.
        optimizer: ``"adam"`` (the paper's; ``weight_decay`` is added to the gradient, L2 style) or
            ``"adamw"`` (decoupled weight decay, Loshchilov and Hutter: each step also shrinks the
            weights by ``lr * weight_decay``; PromptDA's authors fine-tune with it). The two are
            the same at ``weight_decay`` 0.
        lr_schedule: ``None`` (a constant rate, the paper's), or a schedule of :data:`LR_SCHEDULES`
            (``"plateau"`` on validation RMSE, ``"step"``, ``"multistep"``), stepped once per epoch; without
            validation batches ``"plateau"`` keeps the rate.
        lr_schedule_kwargs: arguments of the schedule, over its defaults (e.g. ``{"patience": 3}``).
        eval_fp32: compute validation, test and prediction in float32 even when the trainer
            trains under mixed precision (``bf16-mixed``, ``16-mixed``), so that a checkpoint
            prints the same numbers whichever precision, and so whichever machine, evaluates it
            (``default_precision()`` picks bf16 only where the hardware has it). ``False``
            evaluates under the trainer's autocast: faster on bf16 hardware, and its numbers
            then differ from a float32 re-test by bf16 rounding (about 1e-4 relative).
    """

    def __init__(self, model: ModelName = "dm_lrn_b0", loss: CheckedLossSpec = "log_l1",
                 lr: float = 1e-4, betas: tuple[float, float] = (0.9, 0.999),
                 weight_decay: float = 0.0, pretrained: bool | str = False,
                 model_kwargs: Mapping[str, Any] | None = None, align_median: bool = False,
                 metrics: str | None = None, channels_last: bool = False,
                 compile_model: bool | Mapping[str, Any] = False,
                 init_weights: str | None = None, loss_reduction: Literal["image", "pixels"] = "image",
                 optimizer: Literal["adam", "adamw"] = "adam", eval_fp32: bool = True,
                 lr_schedule: Literal["plateau", "step", "multistep"] | None = None,
                 lr_schedule_kwargs: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        check_model_name(model)
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"unknown optimizer {optimizer!r}; choose one of {sorted(OPTIMIZERS)} "
                             "(the paper uses 'adam')")
        if lr_schedule is not None and lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"unknown lr_schedule {lr_schedule!r}; choose one of {sorted(LR_SCHEDULES)}, "
                             "or null for a constant rate (the paper's)")
        if not lr > 0 or not all(0.0 <= beta < 1.0 for beta in betas) or not weight_decay >= 0:
            raise ValueError(f"{OPTIMIZERS[optimizer].__name__} needs lr > 0, betas in [0, 1) and weight_decay >= 0, "
                             f"got lr={lr}, betas={tuple(betas)}, weight_decay={weight_decay}; the paper uses lr 1e-4")
        self.save_hyperparameters()
        self.model = create_model(model, pretrained=pretrained, checkpoint_path=init_weights,
                                  **dict(model_kwargs or {}))
        if channels_last:
            self.model.to(memory_format=torch.channels_last)
        self.loss = build_loss(dict(loss) if isinstance(loss, Mapping) else loss, reduction=loss_reduction)
        self.metric_kind: str | None = metrics
        self.val_metrics = self.test_metrics = None
        if compile_model:
            options = dict(compile_model) if isinstance(compile_model, Mapping) else {}
            # Stored outside nn.Module's registry: no second copy of the weights in state_dict.
            self.__dict__["_compiled_model"] = torch.compile(self.model, **options)

    @property
    def net(self) -> torch.nn.Module:
        """The network that the loops call: the ``torch.compile`` wrapper if enabled, else ``model``."""
        return self.__dict__.get("_compiled_model", self.model)

    @classmethod
    def load_from_checkpoint(cls, checkpoint_path: str | Path, **kwargs: Any) -> DepthCompletionSystem:
        """Rebuild the module from a checkpoint; encoder weights are not fetched again.

        The file is always read weights-only (a ``weights_only`` argument is ignored), so a
        crafted checkpoint cannot run code; an unusable file raises
        :class:`~dmzoo.checkpoint_io.CheckpointError` naming it.
        """
        kwargs.setdefault("pretrained", False)
        kwargs.setdefault("init_weights", None)  # the starting weights are in the checkpoint
        kwargs.pop("weights_only", None)
        saved = read_lightning_checkpoint(checkpoint_path)
        if "model" in kwargs:  # Lightning merges kwargs into the saved hparams: compare first
            cls._check_checkpoint_model(saved, kwargs["model"])
        return super().load_from_checkpoint(checkpoint_path, weights_only=True, **kwargs)

    @staticmethod
    def _check_checkpoint_model(checkpoint: Mapping[str, Any], model: str) -> None:
        saved = (checkpoint.get("hyper_parameters") or {}).get("model")
        if saved is not None and saved != model:
            raise ValueError(f"checkpoint is of model {saved!r} but this module is {model!r}; "
                             f"build the module with model={saved!r} (or load it with "
                             f"DepthCompletionSystem.load_from_checkpoint, which reads the model from "
                             f"the checkpoint)")

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Refuse a checkpoint of another model with a message naming both (before weights load)."""
        self._check_checkpoint_model(checkpoint, self.hparams.model)

    # ----------------------------------------------------------------------------- set-up
    def _attached_trainer(self) -> L.Trainer | None:
        """The Trainer this system is attached to, or None (where Lightning's ``trainer`` raises)."""
        try:
            return self.trainer
        except RuntimeError:
            return None

    def setup(self, stage: str) -> None:
        """Build the metrics (of the DataModule's ``metric_kind`` unless one was given)."""
        if self.metric_kind is None:
            datamodule = getattr(self._attached_trainer(), "datamodule", None)
            self.metric_kind = getattr(datamodule, "metric_kind", "indoor")
        if self.val_metrics is None:
            self.val_metrics = build_metrics(self.metric_kind)
            self.test_metrics = build_metrics(self.metric_kind)

    def on_fit_start(self) -> None:
        """Refuse Lightning's own batch-norm swap, which ``Trainer(sync_batchnorm=True)`` alone makes.

        It puts ``torch.nn.SyncBatchNorm`` in place of each layer: GPU-only, and it drops the
        activation of timm's ``BatchNormAct2d``. :class:`dmzoo.distributed.SyncBatchNorm`, passed as
        a Trainer plugin (``dmzoo fit`` and :func:`dmzoo.run` pass it for ``trainer.sync_batchnorm:
        true``), keeps every layer.
        """
        swapped = [name for name, module in self.named_modules() if type(module) is torch.nn.SyncBatchNorm]
        if swapped:
            raise ValueError(f"batch norm was swapped for torch.nn.SyncBatchNorm (layer {swapped[0]!r}), which runs "
                             "on GPUs only and drops the activation of timm's BatchNormAct2d; pass "
                             "Trainer(sync_batchnorm=True, plugins=[dmzoo.distributed.SyncBatchNorm()]) instead")

    def fused_step_allowed(self) -> bool:
        """Whether the attached trainer lets the optimiser unscale gradients inside its fused step.

        Lightning's mixed-precision plugins (``16-mixed``, ``bf16-mixed``) refuse gradient clipping
        with such an optimiser: clipping must see unscaled gradients before the step. There the
        plain Adam runs, whose update is the fused one's to float rounding.
        """
        trainer = self._attached_trainer()
        if trainer is None:
            return True
        clips = bool(trainer.gradient_clip_val)
        return not (clips and isinstance(trainer.precision_plugin, MixedPrecision))

    def configure_optimizers(self) -> torch.optim.Optimizer | dict[str, Any]:
        """Adam (or AdamW) over the model's parameter groups, and the loss's own parameters (a
        training-only network of an official loss) at the base rate; with ``lr_schedule``, its
        scheduler, stepped per epoch."""
        groups = [{"params": group["params"], "lr": self.hparams.lr * group["lr_scale"]}
                  for group in self.model.parameter_groups()]
        loss_parameters = list(self.loss.parameters())
        if loss_parameters:
            groups.append({"params": loss_parameters, "lr": self.hparams.lr})
        fused = self.fused_step_allowed() and fused_adam_supported(self.parameters())
        optimizer = OPTIMIZERS[self.hparams.optimizer](
            groups, lr=self.hparams.lr, betas=tuple(self.hparams.betas),
            weight_decay=self.hparams.weight_decay, fused=fused or None)
        keep_kernel_choice(optimizer)
        schedule = self.hparams.get("lr_schedule")
        if schedule is None:
            return optimizer
        scheduler_class, defaults = LR_SCHEDULES[schedule]
        scheduler = scheduler_class(optimizer, **{**defaults, **dict(self.hparams.get("lr_schedule_kwargs") or {})})
        config: dict[str, Any] = {"scheduler": scheduler, "interval": "epoch"}
        if schedule == "plateau":
            config.update(monitor=PLATEAU_MONITOR, strict=False)
        return {"optimizer": optimizer, "lr_scheduler": config}

    def on_train_epoch_start(self) -> None:
        """Tell an official loss whose weights follow the epoch (MSG-CHN's) which epoch this is."""
        for term in self.loss.losses.values():
            if hasattr(term, "set_epoch"):
                term.set_epoch(self.current_epoch)

    # ---------------------------------------------------------------------------- forward
    def forward(self, rgb: torch.Tensor, depth: torch.Tensor,
                mask: torch.Tensor | None = None, **extra: torch.Tensor) -> torch.Tensor:
        """Log depth (N x 1 x H x W) from RGB in [0, 1] and sensor depth in metres."""
        return self.net(rgb, depth, mask, **extra)

    def extra_inputs(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """The keyword inputs of the model found in ``batch`` (Huang et al.'s normals and boundaries)."""
        return {name: batch[name] for name in getattr(self.model, "extra_inputs", ()) if name in batch}

    def infer(self, rgb: torch.Tensor, depth: torch.Tensor, **extra: torch.Tensor) -> torch.Tensor:
        """Log depth as used for evaluation and prediction (median-aligned if configured; in
        float32 with ``eval_fp32``, whatever autocast the trainer runs)."""
        return self._evaluation_forward({"rgb": rgb, "depth": depth, **extra}, outputs=False)[0]

    def _forward(self, batch: Mapping[str, Any], outputs: bool
                 ) -> tuple[torch.Tensor, Mapping[str, torch.Tensor] | None]:
        """``(log prediction, official outputs or None)``; with ``outputs`` (an official loss of a
        comparison model, which trains on every official output) through ``model.outputs``."""
        extra = self.extra_inputs(batch)
        if not outputs:
            return self.net(batch["rgb"], batch["depth"], **extra), None
        if not hasattr(self.model, "outputs"):
            raise ValueError(f"the loss {self.hparams.loss!r} trains on a comparison model's official outputs, "
                             f"which {self.hparams.model!r} does not have; pick a loss on log depth "
                             "(dmzoo.losses.list_losses())")
        official = self.model.outputs(batch["rgb"], batch["depth"], **extra)
        return self.model.log_depth(official), official

    def _evaluation_forward(self, batch: Mapping[str, Any], outputs: bool,
                            output: Literal["depth", "log_depth"] = "log_depth"
                            ) -> tuple[torch.Tensor, Mapping[str, torch.Tensor] | None]:
        """:meth:`_forward` in float32 with ``eval_fp32``, median-aligned if configured, as log
        depth or (``output="depth"``) metres (:func:`~dmzoo.ops.completed_depth`)."""
        device = batch["rgb"].device.type
        with torch.autocast(device, enabled=False) if self.hparams.eval_fp32 else nullcontext():
            log_depth, official = self._forward(batch, outputs)
        return completed_depth(log_depth, batch["depth"], self.hparams.align_median, output), official

    # -------------------------------------------------------------------------- the loops
    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor:
        """The loss of the global batch: under DDP each process returns its share, scaled for DDP's
        gradient average (:func:`~dmzoo.losses.base.global_batch_mean`), and the logged value is
        their mean over the processes, the loss of the global batch."""
        log_pred, official = self._forward(batch, self.loss.takes_outputs)
        with global_batch_mean():
            total, terms = self.loss(log_pred, batch["gt"], outputs=official)
        size = batch["rgb"].shape[0]
        self.log("train/loss", total, prog_bar=True, batch_size=size, sync_dist=True)
        if len(terms) > 1:
            self.log_dict({f"train/{k}": v for k, v in terms.items()}, prog_bar=True,
                          batch_size=size, sync_dist=True)
        return total

    def _evaluate(self, batch: dict[str, Any], stage: str, metrics) -> dict[str, torch.Tensor]:
        log_pred, official = self._evaluation_forward(batch, self.loss.takes_outputs)
        total, _ = self.loss(log_pred, batch["gt"], outputs=official)
        self.log(f"{stage}/loss", total, batch_size=batch["rgb"].shape[0], sync_dist=True)
        metrics.update(log_pred.float().exp(), batch["gt"])
        return {"log_depth": log_pred.detach()}

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> dict[str, torch.Tensor]:
        """Updates the metrics; returns ``{"log_depth": ...}`` for callbacks (image panels)."""
        return self._evaluate(batch, "val", self.val_metrics)

    def test_step(self, batch: dict[str, Any], batch_idx: int) -> dict[str, torch.Tensor]:
        return self._evaluate(batch, "test", self.test_metrics)

    def _log_metrics(self, stage: str, metrics) -> None:
        values = metrics.compute()
        self.log_dict({f"{stage}/{k}": v for k, v in values.items()},
                      prog_bar=False)
        metrics.reset()

    def on_validation_epoch_end(self) -> None:
        self._log_metrics("val", self.val_metrics)

    def on_test_epoch_end(self) -> None:
        self._log_metrics("test", self.test_metrics)

    def predict_step(self, batch: dict[str, Any], batch_idx: int) -> dict[str, Any]:
        """``{"depth": completed depth in metres (N x 1 x H x W), "name": sample ids}``.

        Raises ``ValueError`` naming the frames when a prediction is not finite (corrupt weights).
        """
        depth = self._evaluation_forward(batch, outputs=False, output="depth")[0]
        finite = torch.isfinite(depth).flatten(1).all(dim=1)
        if not finite.all():
            names = batch.get("name") or list(range(len(finite)))
            bad = [str(names[i]) for i in torch.nonzero(~finite).flatten().tolist()]
            raise ValueError(f"non-finite predicted depth for frame(s) {', '.join(bad)} of batch {batch_idx}; the "
                             "model's weights are probably corrupt: check the checkpoint")
        return {"depth": depth, "name": batch.get("name")}


# Old names, still importable with a DeprecationWarning (old checkpoints and configs name the first).
__getattr__ = renamed(__name__, globals(), {"DepthCompletionModule": "DepthCompletionSystem",
                                           "LossSpec": "CheckedLossSpec"})
