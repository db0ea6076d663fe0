"""Shared input checks, validity mask and reduction for every dmzoo depth loss.

Conventions (the same for all losses):

* ``log_pred``: (B, 1, H, W) natural log of predicted depth in metres (the model's output).
* ``gt``: (B, 1, H, W) ground-truth depth in metres. A pixel is valid where ``gt > 0`` and
  ``gt`` is finite, and, when a ``mask`` of the same shape is given, where ``mask`` is True
  (bool) or > 0 (numeric).
* Reduction: each image's loss is taken over its own valid pixels. With ``reduction="image"``
  (the default) the batch loss is the mean over the images that have at least one valid pixel,
  so an image with few valid pixels weighs as much as a dense one. With ``"pixels"`` (the
  authors' released code) each image weighs by its number of valid pixels, which for a pointwise
  loss is exactly the mean over all valid pixels of the batch. A batch without any valid pixel gives exactly 0 with a zero gradient
  that is still connected to ``log_pred``'s graph (never NaN), so such a batch is harmless in a
  training loop.
* Under DDP, inside :func:`global_batch_mean` (``DepthCompletionSystem`` trains in it), the batch
  means are over the global batch: the denominators (valid pixels, images) are summed over the
  processes, and the loss is multiplied by their number, since DDP averages the gradients of
  the processes. One process computes what it computes without it.
* Invalid pixels never reach the arithmetic: they are replaced by neutral values before any
  ``exp``/``log``, so NaN or inf in ``log_pred`` or ``gt`` at invalid pixels cannot leak into
  the value or the gradient.
* Losses are computed in at least float32 (half and bfloat16 inputs from autocast are upcast).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Literal

import torch
import torch.distributed as dist
from torch import Tensor, nn

__all__ = ["DepthLoss", "LossInputs", "OutputsLoss", "masked_mse", "with_mask", "REDUCTIONS", "Reduction", "check_reduction",
           "batch_mean", "global_batch_mean", "prepare_inputs", "reduce_over_images"]

Reduction = Literal["image", "pixels"]
#: How a batch loss weighs its images: equally, or by their valid pixels (the authors' code).
REDUCTIONS: tuple[str, ...] = ("image", "pixels")
_GLOBAL_BATCH = ContextVar("dmzoo_losses_global_batch", default=False)


@contextmanager
def global_batch_mean() -> Iterator[None]:
    """Within it, :func:`batch_mean` (every batch reduction of the losses) is over the global batch of a DDP run.

    Each process then returns ``world_size * (its sum) / (the sum over processes of the
    denominators)``: DDP's average of the processes' gradients is the gradient of the mean over
    the global batch, as one process of the whole batch computes it. Every process must compute
    the same losses (each reduction is an all-reduce of its denominator).
    """
    token = _GLOBAL_BATCH.set(True)
    try:
        yield
    finally:
        _GLOBAL_BATCH.reset(token)


def batch_mean(total: Tensor, denominator: Tensor) -> Tensor:
    """``total / denominator`` (the denominator at least 1); inside :func:`global_batch_mean`, the
    denominator summed over the processes and the result times their number."""
    if _GLOBAL_BATCH.get() and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        denominator = denominator.detach().to(total.dtype).clone()
        dist.all_reduce(denominator)
        return total * dist.get_world_size() / denominator.clamp(min=1)
    return total / denominator.clamp(min=1)


@dataclass(frozen=True)
class LossInputs:
    """Flattened, sanitised loss inputs, one row per image.

    ``log_pred``, ``gt`` (metres) and ``log_gt`` are (B, P) with P = C*H*W. At invalid pixels
    ``log_pred`` and ``log_gt`` are exactly 0 and ``gt`` exactly 1, so every residual below is
    exactly 0 there. ``valid`` is (B, P) bool, ``count`` (B,) the number of valid pixels per
    image (in the loss dtype).
    """

    log_pred: Tensor
    gt: Tensor
    log_gt: Tensor
    valid: Tensor
    count: Tensor

    @property
    def log_residual(self) -> Tensor:
        """``log_pred - log(gt)``, 0 at invalid pixels."""
        return self.log_pred - self.log_gt

    @property
    def depth_residual(self) -> Tensor:
        """``exp(log_pred) - gt`` in metres, 0 at invalid pixels."""
        return torch.exp(self.log_pred) - self.gt


def _check_shapes(log_pred: Tensor, gt: Tensor, mask: Tensor | None) -> None:
    for field, tensor in (("log_pred", log_pred), ("gt", gt), ("mask", mask)):
        if tensor is not None and not isinstance(tensor, Tensor):
            raise ValueError(f"{field} must be a torch.Tensor, got {type(tensor).__name__}.")
    if log_pred.ndim != 4 or log_pred.shape[1] != 1:
        raise ValueError(
            f"log_pred must be (B, 1, H, W) log depth, got shape {tuple(log_pred.shape)}; "
            f"add the batch/channel axes (e.g. x[None] or x.unsqueeze(1))."
        )
    if gt.shape != log_pred.shape:
        raise ValueError(
            f"gt shape {tuple(gt.shape)} does not match log_pred shape {tuple(log_pred.shape)}; "
            f"both must be (B, 1, H, W) at the same resolution."
        )
    if mask is not None and mask.shape != log_pred.shape:
        raise ValueError(
            f"mask shape {tuple(mask.shape)} does not match log_pred shape "
            f"{tuple(log_pred.shape)}; the mask must be (B, 1, H, W) like the prediction."
        )
    if not log_pred.is_floating_point():
        raise ValueError(f"log_pred must be a floating-point tensor, got dtype {log_pred.dtype}.")
    if not gt.is_floating_point():
        raise ValueError(
            f"gt must be a floating-point tensor of depth in metres, got dtype {gt.dtype}; "
            f"convert raw sensor units first (e.g. uint16 / 4000 for Matterport PNGs)."
        )


def prepare_inputs(log_pred: Tensor, gt: Tensor, mask: Tensor | None = None) -> LossInputs:
    """Validate shapes, build the validity mask and sanitise invalid pixels (see module doc)."""
    _check_shapes(log_pred, gt, mask)
    dtype = torch.promote_types(log_pred.dtype, torch.float32)
    batch = log_pred.shape[0]
    log_pred = log_pred.to(dtype).reshape(batch, -1)
    gt = gt.to(dtype).reshape(batch, -1)
    valid = with_mask((gt > 0) & torch.isfinite(gt), None if mask is None else mask.reshape(batch, -1))
    safe_log_pred = torch.where(valid, log_pred, 0.0)
    safe_gt = torch.where(valid, gt, 1.0)
    return LossInputs(
        safe_log_pred, safe_gt, torch.log(safe_gt), valid, valid.sum(dim=1).to(dtype)
    )


def with_mask(valid: Tensor, mask: Tensor | None) -> Tensor:
    """``valid`` and, where a ``mask`` is given, its True (bool) or > 0 (numeric) pixels."""
    return valid if mask is None else valid & (mask if mask.dtype == torch.bool else mask > 0)


def masked_mse(prediction: Tensor, gt: Tensor, valid: Tensor) -> Tensor:
    """Squared error (metres squared) summed over the ``valid`` pixels of the batch, over their
    number (0 with a gradient where none is valid): the official comparison losses' reduction
    (:func:`batch_mean`: over the global batch inside :func:`global_batch_mean`)."""
    residual = torch.where(valid, gt - prediction, 0.0)
    return batch_mean(residual.square().sum(), valid.sum())


def check_reduction(reduction: object) -> str:
    """Return ``reduction`` if it is one of :data:`REDUCTIONS`, else raise naming them."""
    if reduction not in REDUCTIONS:
        raise ValueError(f"loss reduction must be 'image' (mean over images) or 'pixels' (weighted by "
                         f"valid pixels, the authors' code), got {reduction!r}")
    return str(reduction)


def reduce_over_images(per_image: Tensor, count: Tensor, reduction: Reduction = "image") -> Tensor:
    """The batch loss from per-image losses (B,) and valid counts (B,); 0 (graph-connected) if no pixel is valid.

    ``"image"``: the mean over images with ``count > 0``. ``"pixels"``: the mean weighted by
    ``count``, i.e. ``sum(per_image * count) / sum(count)``. Inside :func:`global_batch_mean` the
    sums run over the global batch (:func:`batch_mean`).
    """
    weight = (count > 0).to(per_image.dtype) if check_reduction(reduction) == "image" else count.to(per_image.dtype)
    return batch_mean((per_image * weight).sum(), weight.sum())


class DepthLoss(nn.Module):
    """Base class: ``forward(log_pred, gt, mask=None) -> scalar`` with the shared reduction.

    Subclasses implement :meth:`per_image` on sanitised :class:`LossInputs` and must return 0
    for an image without valid pixels. ``scale_invariant`` tells whether the loss ignores a
    constant added to ``log_pred`` (i.e. the global scale of the predicted depth).
    """

    scale_invariant: bool = False
    #: How the batch loss weighs images (:func:`reduce_over_images`); set by ``build_loss(reduction=...)``.
    reduction: Reduction = "image"

    def per_image(self, inputs: LossInputs) -> Tensor:
        """Loss of each image over its valid pixels, shape (B,)."""
        raise NotImplementedError(f"{type(self).__name__} must implement per_image().")

    def forward(self, log_pred: Tensor, gt: Tensor, mask: Tensor | None = None) -> Tensor:
        """Scalar loss of log depth ``log_pred`` against ``gt`` in metres (see module doc)."""
        inputs = prepare_inputs(log_pred, gt, mask)
        return reduce_over_images(self.per_image(inputs), inputs.count, self.reduction)

    def extra_repr(self) -> str:
        return f"scale_invariant={self.scale_invariant}, reduction={self.reduction!r}"


class OutputsLoss(nn.Module):
    """Base class of an official loss of a comparison model: it trains on every official output.

    ``forward(outputs, gt, mask=None) -> scalar``, with ``outputs`` what
    :meth:`~dmzoo.models.comparison.ComparisonNet.outputs` returns (official name -> N x C x H x W,
    metres) and ``gt`` in metres (0 = missing). It reduces as its official code does, whatever
    ``build_loss(reduction=...)`` says. A loss whose weights change with the epoch (MSG-CHN's)
    defines ``set_epoch(epoch)`` (0-based), which :class:`~dmzoo.module.DepthCompletionSystem`
    calls at the start of every training epoch; a loss with parameters of its own (Huang et al.'s
    boundary network) trains them with the model's optimiser.
    """

    takes_outputs: bool = True
    scale_invariant: bool = False
