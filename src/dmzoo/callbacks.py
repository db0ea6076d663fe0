"""Lightning callbacks of the training recipes: the batch-norm and learning-rate schedules, image panels.

- :class:`BatchNormSchedule`: batch norm trains in the first epoch only (paper, section 4), in the
  authors' released form (the whole network in eval mode afterwards) or the paper's wording.
- :class:`OneCycleSchedule`: a one-cycle learning rate over the whole fit (the demo config's).
- :class:`ValidationImagePanels`: every validation epoch, one panel per image
  (RGB | sensor | prediction | ground truth | |error|) sent to the logger.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import lightning as L
import numpy as np
import torch
from torch import nn

from dmzoo import colour
from dmzoo.deprecation import moved

__all__ = ["BatchNormSchedule", "OneCycleSchedule", "ValidationImagePanels", "batch_norm_layers", "depth_panel"]


#: torch's batch-norm classes (every subclass, timm's ``BatchNormAct2d`` included, is one of them).
BATCH_NORMS: tuple[type[nn.Module], ...] = (nn.BatchNorm1d, nn.BatchNorm2d, nn.BatchNorm3d, nn.LazyBatchNorm1d,
                                            nn.LazyBatchNorm2d, nn.LazyBatchNorm3d, nn.SyncBatchNorm)


def batch_norm_layers(module: nn.Module) -> list[nn.Module]:
    """Every batch-norm layer (1d/2d/3d, lazy and SyncBatchNorm: :data:`BATCH_NORMS`) inside ``module``."""
    return [m for m in module.modules() if isinstance(m, BATCH_NORMS)]


class BatchNormSchedule(L.Callback):
    """Train batch norm for ``finetune_epochs`` epochs, then switch it to its running statistics.

    Two readings of "batch norm is fine-tuned during the first epoch only" (``mode``):

    - ``"authors"`` (default): what the authors' released training loop does. Its validation,
      at the end of epoch 1, puts the network in eval mode and training never puts it back, so
      from then on the *whole network* under ``submodule`` runs in eval mode during training:
      every batch-norm layer normalises with its running statistics (which no longer update),
      its affine weight and bias keep training, and drop-connect is off.
    - ``"paper"``: the paper's wording ("afterwards these parameters are fixed"): only the
      batch-norm layers go to eval mode, their affine weight and bias are fixed too (unless
      ``freeze_affine=False``), and drop-connect stays on.

    Fixed affine weights have their gradients dropped before each optimizer step, so Adam
    leaves them unchanged (no momentum drift), and the set of parameters that DDP reduces stays
    the same (no ``find_unused_parameters``). A run resumed after the switch is switched from
    its first step. Lightning puts the module back in train mode at every epoch start and after
    every validation, so the eval mode is re-applied before each batch.

    Args:
        finetune_epochs: number of leading epochs in which batch norm trains (paper: 1).
        mode: ``"authors"`` or ``"paper"``, as above.
        freeze_affine: in ``"paper"`` mode, also fix the affine weight and bias (the paper: yes);
            ``False`` switches only the statistics. Ignored in ``"authors"`` mode, where the
            affine weights keep training.
        submodule: dotted attribute path, inside the LightningModule, of the part that follows
            the schedule (e.g. ``"model.encoder"``); ``None`` = the whole module. *Open* point:
            the paper does not say whether the decoder's SPADE normalisation is included; the
            default includes every layer, as the authors' ``model.eval()`` does.
    """

    def __init__(self, finetune_epochs: int = 1, mode: Literal["authors", "paper"] = "authors",
                 freeze_affine: bool = True, submodule: str | None = None) -> None:
        super().__init__()
        if isinstance(finetune_epochs, bool) or not isinstance(finetune_epochs, int) or finetune_epochs < 0:
            raise ValueError(f"BatchNormSchedule: finetune_epochs must be an int >= 0 (epochs in which "
                             f"batch norm trains), got {finetune_epochs!r}")
        if mode not in ("authors", "paper"):
            raise ValueError(f"BatchNormSchedule: mode must be 'authors' (the whole network in eval mode "
                             f"after the fine-tuning epochs, as the released code runs) or 'paper' (batch "
                             f"norm fixed, drop-connect on), got {mode!r}")
        self.finetune_epochs = finetune_epochs
        self.mode = mode
        self.freeze_affine = bool(freeze_affine) and mode == "paper"
        self.submodule = submodule

    def target(self, pl_module: L.LightningModule) -> nn.Module:
        """The part of ``pl_module`` this schedule controls."""
        target: nn.Module = pl_module
        for part in self.submodule.split(".") if self.submodule else ():
            if not hasattr(target, part):
                raise ValueError(f"BatchNormSchedule: submodule {self.submodule!r} not found: "
                                 f"{type(target).__name__} has no attribute {part!r}; give a dotted "
                                 f"path such as 'model.encoder' or None for the whole module")
            target = getattr(target, part)
        return target

    def layers(self, pl_module: L.LightningModule) -> list[nn.Module]:
        """The batch-norm layers this schedule controls."""
        return batch_norm_layers(self.target(pl_module))

    def frozen(self, trainer: L.Trainer) -> bool:
        """Whether batch norm runs on its running statistics in the trainer's current epoch."""
        return trainer.current_epoch >= self.finetune_epochs

    def _apply(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not (pl_module.training and self.frozen(trainer)):
            return
        if self.mode == "authors":
            self.target(pl_module).eval()
        else:
            for layer in self.layers(pl_module):
                layer.eval()

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._apply(trainer, pl_module)

    def on_train_batch_start(self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any,
                             batch_idx: int) -> None:
        self._apply(trainer, pl_module)

    def on_before_optimizer_step(self, trainer: L.Trainer, pl_module: L.LightningModule,
                                 optimizer: torch.optim.Optimizer) -> None:
        if not (self.freeze_affine and self.frozen(trainer)):
            return
        for layer in self.layers(pl_module):
            for parameter in (layer.weight, layer.bias):
                if parameter is not None:
                    parameter.grad = None


class OneCycleSchedule(L.Callback):
    """A one-cycle learning rate over the whole fit (``torch.optim.lr_scheduler.OneCycleLR``).

    The cycle spans ``trainer.estimated_stepping_batches``: warm-up to ``max_lr`` over
    ``pct_start`` of the steps, then cosine annealing to ``max_lr / final_div_factor / 25``.
    """

    def __init__(self, max_lr: float = 1e-3, pct_start: float = 0.3, final_div_factor: float = 1e3) -> None:
        super().__init__()
        self.max_lr, self.pct_start, self.final_div_factor = max_lr, pct_start, final_div_factor
        self.schedule: torch.optim.lr_scheduler.OneCycleLR | None = None

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.schedule = torch.optim.lr_scheduler.OneCycleLR(
            trainer.optimizers[0], max_lr=self.max_lr, total_steps=max(1, int(trainer.estimated_stepping_batches)),
            pct_start=self.pct_start, final_div_factor=self.final_div_factor)

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, *args) -> None:
        if self.schedule is not None and self.schedule.last_epoch + 1 < self.schedule.total_steps:
            self.schedule.step()


def depth_panel(rgb: torch.Tensor, sensor: torch.Tensor, pred: torch.Tensor, gt: torch.Tensor,
                cmap: str = "turbo", error_cmap: str = "magma") -> np.ndarray:
    """One (H, 5W, 3) uint8 panel: RGB | sensor | prediction | ground truth | |error|.

    ``rgb`` (3, H, W) in [0, 1]; ``sensor``, ``pred``, ``gt`` (1, H, W) in metres (0 = missing
    for sensor and gt). The three depth maps share one colour range, the 1st..99th percentile
    of the valid ground truth (of the prediction when there is none); the error map spans 0 to
    its own 99th percentile over valid ground truth. Missing pixels are black.
    """
    image = (rgb.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255 + 0.5).astype(np.uint8)
    sensor_m, pred_m, gt_m = (t.detach().float()[0].cpu().numpy() for t in (sensor, pred, gt))
    valid = gt_m > 0
    reference = gt_m[valid] if valid.any() else pred_m[np.isfinite(pred_m)]
    vmin, vmax = (np.percentile(reference, [1, 99]) if reference.size else (0.0, 1.0))
    error = np.where(valid, np.abs(pred_m - gt_m), np.nan)
    error_max = float(np.percentile(error[valid], 99)) if valid.any() else 1.0
    tiles = [image,
             colour.colourise(np.where(sensor_m > 0, sensor_m, np.nan), vmin, vmax, cmap),
             colour.colourise(pred_m, vmin, vmax, cmap),
             colour.colourise(np.where(valid, gt_m, np.nan), vmin, vmax, cmap),
             colour.colourise(error, 0.0, error_max, error_cmap)]
    return np.concatenate(tiles, axis=1)


class ValidationImagePanels(L.Callback):
    """Log RGB | sensor | prediction | ground truth | |error| panels once per validation epoch.

    It takes the first ``num_images`` images of the validation loader (in order, so the same
    images every epoch) and the predictions that ``validation_step`` returns
    (``{"log_depth": ...}``), so nothing is computed twice. Panels go to the first logger that
    can take images: TensorBoard (``experiment.add_image``), loggers with ``log_image`` (W&B,
    Neptune), MLflow (``experiment.log_image``); otherwise, and always when ``save_dir`` is set,
    they are written as PNG files ``<dir>/epoch=<E>-<i>.png`` with ``<dir>`` = ``save_dir`` or
    ``<log_dir>/val_panels``. Only rank 0 logs.

    Args:
        num_images: panels per epoch.
        save_dir: folder for the PNG files (``None``: only when no logger takes images).
        cmap, error_cmap: matplotlib colour maps of depth and of the error.
    """

    def __init__(self, num_images: int = 4, save_dir: str | None = None, cmap: str = "turbo",
                 error_cmap: str = "magma") -> None:
        super().__init__()
        if num_images < 1:
            raise ValueError(f"ValidationImagePanels: num_images must be >= 1, got {num_images}")
        from matplotlib import colormaps

        for name in (cmap, error_cmap):
            if name not in colormaps:
                raise ValueError(f"ValidationImagePanels: unknown matplotlib colour map {name!r}; use one "
                                 f"of matplotlib.colormaps, e.g. 'turbo', 'viridis', 'magma'")
        self.num_images, self.save_dir, self.cmap, self.error_cmap = num_images, save_dir, cmap, error_cmap
        self._panels: list[np.ndarray] = []

    def on_validation_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._panels = []

    def on_validation_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any,
                                batch: Any, batch_idx: int, dataloader_idx: int = 0) -> None:
        if trainer.sanity_checking or dataloader_idx != 0 or len(self._panels) >= self.num_images:
            return
        if not isinstance(outputs, dict) or "log_depth" not in outputs:
            raise ValueError("ValidationImagePanels needs validation_step to return {'log_depth': "
                             f"tensor}}, got {type(outputs).__name__}; use DepthCompletionSystem or "
                             "return the log prediction from your validation_step")
        pred = outputs["log_depth"].float().exp()
        for i in range(min(pred.shape[0], self.num_images - len(self._panels))):
            self._panels.append(depth_panel(batch["rgb"][i], batch["depth"][i], pred[i], batch["gt"][i],
                                            self.cmap, self.error_cmap))

    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or not self._panels or not trainer.is_global_zero:
            return
        epoch, step = trainer.current_epoch, trainer.global_step
        sent = False
        for logger in trainer.loggers:
            experiment = getattr(logger, "experiment", None)
            if hasattr(experiment, "add_image"):  # TensorBoard
                for i, panel in enumerate(self._panels):
                    experiment.add_image(f"val/panel_{i}", panel, step, dataformats="HWC")
                sent = True
            elif hasattr(logger, "log_image"):  # W&B, Neptune
                logger.log_image(key="val/panels", images=list(self._panels), step=step)
                sent = True
            elif hasattr(experiment, "log_image") and hasattr(logger, "run_id"):  # MLflow
                for i, panel in enumerate(self._panels):
                    experiment.log_image(logger.run_id, panel, f"val_panels/epoch={epoch}-{i}.png")
                sent = True
        if sent and self.save_dir is None:
            return
        folder = Path(self.save_dir) if self.save_dir else Path(trainer.log_dir or trainer.default_root_dir) / "val_panels"
        folder.mkdir(parents=True, exist_ok=True)
        from PIL import Image

        for i, panel in enumerate(self._panels):
            Image.fromarray(panel).save(folder / f"epoch={epoch}-{i}.png")


__getattr__ = moved(__name__, {"colourise": "dmzoo.colour"})
