"""Pointwise (per-pixel) losses of the paper's Appendix A, plus BerHu.

``l1``/``l2`` compare depth in metres (``exp(log_pred)`` against ``gt``); ``log_l1``/``log_l2``
compare log depth (``log_pred`` against ``log(gt)``). ``l2`` and ``log_l2`` are mean squared
errors (not their square roots). None of them is scale invariant: they pin the global scale of
the prediction, which is why a small pointwise term anchors a pairwise loss.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor

from .base import DepthLoss, LossInputs
from .registry import register_loss

__all__ = ["L1Loss", "L2Loss", "LogL1Loss", "LogL2Loss", "BerHuLoss"]


def _masked_mean(values: Tensor, inputs: LossInputs) -> Tensor:
    """Per-image mean of ``values`` (B, P) over valid pixels; ``values`` must be 0 at invalid."""
    return values.sum(dim=1) / inputs.count.clamp(min=1)


@register_loss("l1")
class L1Loss(DepthLoss):
    """Mean absolute depth error ``|exp(log_pred) - gt|`` in metres."""

    def per_image(self, inputs: LossInputs) -> Tensor:
        return _masked_mean(inputs.depth_residual.abs(), inputs)


@register_loss("l2")
class L2Loss(DepthLoss):
    """Mean squared depth error ``(exp(log_pred) - gt)^2`` in square metres."""

    def per_image(self, inputs: LossInputs) -> Tensor:
        return _masked_mean(inputs.depth_residual.square(), inputs)


@register_loss("log_l1")
class LogL1Loss(DepthLoss):
    """Mean absolute log-depth error ``|log_pred - log(gt)|`` (the authors' first-release loss)."""

    def per_image(self, inputs: LossInputs) -> Tensor:
        return _masked_mean(inputs.log_residual.abs(), inputs)


@register_loss("log_l2")
class LogL2Loss(DepthLoss):
    """Mean squared log-depth error ``(log_pred - log(gt))^2`` (the paper's best loss on KITTI)."""

    def per_image(self, inputs: LossInputs) -> Tensor:
        return _masked_mean(inputs.log_residual.square(), inputs)


@register_loss("berhu")
class BerHuLoss(DepthLoss):
    """Reverse Huber (BerHu) loss of Laina et al. (2016): L1 for small residuals, L2 beyond ``c``.

    ``berhu(r) = |r|`` if ``|r| <= c`` else ``(r^2 + c^2) / (2c)`` (continuous at ``|r| = c``).

    Threshold rule (a choice, the paper gives none): ``c = threshold_fraction * max |r|`` with the
    maximum over the valid pixels of each image (``threshold_scope="image"``, default) or of the
    whole batch (``"batch"``, Laina et al.'s rule). ``c`` is treated as a constant (detached), as
    is usual: the threshold is re-chosen from the data each step, it is not something to learn.
    ``domain="depth"`` (default) takes ``r`` in metres, ``exp(log_pred) - gt``; ``domain="log"``
    takes ``r = log_pred - log(gt)``.
    """

    def __init__(
        self,
        threshold_fraction: float = 0.2,
        threshold_scope: Literal["image", "batch"] = "image",
        domain: Literal["depth", "log"] = "depth",
    ) -> None:
        super().__init__()
        if not 0.0 < float(threshold_fraction) <= 1.0:
            raise ValueError(
                f"berhu: threshold_fraction must be in (0, 1], got {threshold_fraction!r}; "
                f"0.2 is the usual value."
            )
        if threshold_scope not in ("image", "batch"):
            raise ValueError(
                f"berhu: threshold_scope must be 'image' or 'batch', got {threshold_scope!r}."
            )
        if domain not in ("depth", "log"):
            raise ValueError(f"berhu: domain must be 'depth' or 'log', got {domain!r}.")
        self.threshold_fraction = float(threshold_fraction)
        self.threshold_scope = threshold_scope
        self.domain = domain

    def per_image(self, inputs: LossInputs) -> Tensor:
        residual = inputs.depth_residual if self.domain == "depth" else inputs.log_residual
        abs_residual = residual.abs()
        max_abs = abs_residual.detach().amax(dim=1, keepdim=True)  # invalid pixels are 0
        if self.threshold_scope == "batch":
            max_abs = max_abs.amax(dim=0, keepdim=True)
        threshold = self.threshold_fraction * max_abs
        # Clamp only the divisor: where c == 0 every residual is 0 and takes the L1 branch.
        divisor = 2.0 * threshold.clamp(min=torch.finfo(residual.dtype).tiny)
        quadratic = (residual.square() + threshold.square()) / divisor
        penalty = torch.where(abs_residual <= threshold, abs_residual, quadratic)
        return _masked_mean(penalty, inputs)

    def extra_repr(self) -> str:
        return (
            f"threshold_fraction={self.threshold_fraction}, threshold_scope={self.threshold_scope!r}, "
            f"domain={self.domain!r}, scale_invariant={self.scale_invariant}"
        )
