"""KITTI depth-completion metrics (the official devkit's protocol) as a torchmetrics ``Metric``."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from dmzoo.metrics.functional import KITTI_KEYS, kitti_per_image

__all__ = ["KittiDepthMetrics"]


class KittiDepthMetrics(Metric):
    """The KITTI devkit's metrics: computed per image over its valid pixels, then averaged.

    ``update(pred, gt)`` takes depth in metres, (B,1,H,W) or (B,H,W), gt = 0 where invalid.
    ``compute()`` returns float64 scalars: ``rmse``, ``mae`` in millimetres; ``irmse``,
    ``imae`` in 1/km; ``silog`` (raw devkit value, log metres); ``abs_rel``, ``sq_rel``
    (fractions, devkit definitions). See :func:`dmzoo.metrics.functional.kitti_per_image`.

    Args:
        fill_invalid: fill prediction pixels <= 0 before scoring exactly as the devkit's
            ``interpolateBackground`` does (:func:`dmzoo.metrics.functional.kitti_fill_invalid`:
            interior gaps of a row take the nearer of the two bounding depths, border gaps the
            nearest depth of the row, empty rows above/below take the first/last non-empty
            row). With False, a prediction <= 0 at a valid ground-truth pixel raises ValueError.
        **kwargs: passed to ``torchmetrics.Metric``.

    States are float64 sums of the per-image values and an int64 image count, reduced with
    "sum" under DDP.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, fill_invalid: bool = True, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.fill_invalid = bool(fill_invalid)
        self.add_state(
            "per_image_sums", default=torch.zeros(len(KITTI_KEYS), dtype=torch.float64), dist_reduce_fx="sum"
        )
        self.add_state("images", default=torch.tensor(0, dtype=torch.int64), dist_reduce_fx="sum")

    def update(self, pred: Tensor, gt: Tensor) -> None:
        """Add a batch: pred and gt depth in metres, (B,1,H,W) or (B,H,W)."""
        per_image = kitti_per_image(pred, gt, fill_invalid=self.fill_invalid)
        self.per_image_sums += torch.stack([per_image[key].sum() for key in KITTI_KEYS])
        self.images += per_image["rmse"].numel()

    def compute(self) -> dict[str, Tensor]:
        """Mean over all images seen since the last reset of each per-image metric."""
        if int(self.images) == 0:
            raise ValueError("KittiDepthMetrics.compute: no image was added; call update(pred, gt) first")
        means = self.per_image_sums / self.images.double()
        return dict(zip(KITTI_KEYS, means.unbind(0)))
