"""Van Gansbeke et al. 2019's official training loss, ``gansbeke_mse``, on the four official outputs.

A masked mean squared error in square metres against the ground truth, on each of the
``van_gansbeke2019`` outputs, weighted 1 / 0.1 / 0.1 / 0.1 (the official ``--wpred``, ``--wlid``,
``--wrgb`` and ``--wguide``): the fused depth ``out``, the local depth (channel 0 of
``lidar_out``; its confidence channel is not supervised), the global depth ``precise_depth``
and the guidance map ``global_features``, which is regressed onto the ground-truth depth too.
Each term is the mean over every valid pixel of the batch (gt > 0), so an image weighs by its
valid pixels, as the official criterion reduces it. Official code: CC BY-NC 4.0; this is
dmzoo's own code.
"""
from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from .base import OutputsLoss, masked_mse, with_mask
from .registry import register_loss

__all__ = ["GansbekeMSELoss"]


@register_loss("gansbeke_mse")
class GansbekeMSELoss(OutputsLoss):
    """``wpred * mse(out) + wlid * mse(lidar_out[:, 0]) + wrgb * mse(precise_depth) + wguide * mse(global_features)``.

    ``mse`` is the mean of ``(prediction - gt)^2`` over the batch's valid pixels: gt > 0 and
    finite, and the ``mask`` where given. A batch without a valid pixel gives 0 with a gradient
    (the official code gives NaN there).

    Args:
        wpred, wlid, wrgb, wguide: weights of the fused, local, global and guidance terms
            (the official defaults 1, 0.1, 0.1, 0.1).
    """

    #: Official output name -> the constructor argument weighing its term.
    TERMS = {"out": "wpred", "lidar_out": "wlid", "precise_depth": "wrgb", "global_features": "wguide"}

    def __init__(self, wpred: float = 1.0, wlid: float = 0.1, wrgb: float = 0.1, wguide: float = 0.1) -> None:
        super().__init__()
        given = {"wpred": wpred, "wlid": wlid, "wrgb": wrgb, "wguide": wguide}
        for name, value in given.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not value >= 0:
                raise ValueError(f"gansbeke_mse: {name} must be a number >= 0, got {value!r}")
        self.weights = {output: float(given[arg]) for output, arg in self.TERMS.items()}

    def terms(self, outputs: Mapping[str, Tensor], gt: Tensor, mask: Tensor | None = None) -> dict[str, Tensor]:
        """Each output's unweighted masked MSE (square metres), by official name."""
        missing = [name for name in self.TERMS if name not in outputs]
        if missing:
            raise ValueError(f"gansbeke_mse needs van_gansbeke2019's official outputs {list(self.TERMS)}; "
                             f"missing {missing}: pass model.outputs(rgb, depth)")
        if gt.ndim != 4 or gt.shape[1] != 1 or gt.shape[-2:] != outputs["out"].shape[-2:] \
                or gt.shape[0] != outputs["out"].shape[0]:
            raise ValueError(f"gt must be N x 1 x H x W like outputs['out'] {tuple(outputs['out'].shape)}, "
                             f"got {tuple(gt.shape)}")
        if mask is not None and mask.shape != gt.shape:
            raise ValueError(f"mask must have gt's shape {tuple(gt.shape)}, got {tuple(mask.shape)}")
        dtype = torch.promote_types(gt.dtype, torch.float32)
        gt = gt.to(dtype)
        valid = with_mask((gt > 0) & torch.isfinite(gt), mask)
        return {name: masked_mse(outputs[name][:, 0:1].to(dtype), gt, valid) for name in self.TERMS}

    def forward(self, outputs: Mapping[str, Tensor], gt: Tensor, mask: Tensor | None = None) -> Tensor:
        """The weighted sum of :meth:`terms`."""
        return sum(self.weights[name] * value for name, value in self.terms(outputs, gt, mask).items())

    def extra_repr(self) -> str:
        return ", ".join(f"{self.TERMS[name]}={weight}" for name, weight in self.weights.items())
