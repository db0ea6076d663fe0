"""MSG-CHN's official training loss: masked MSE on its three outputs, weighted by the epoch.

Li et al. (WACV 2020) train every hourglass at first and then, step by step, the last one alone
(their README and trainer): with the trainer's 1-based epochs, ``output_d14``, ``output_d12``
and ``output_d11`` weigh 1 / 1 / 1 in epochs 1-5, 0.1 / 0.1 / 1 in epochs 6-10, and from epoch
11 on ``output_d11`` alone. Each term is the official ``MSELoss``: the squared error in metres
summed over the pixels where the ground truth is not 0 (and finite), over the whole batch, divided by their
number (each image weighs by its valid pixels; a batch without any gives 0 here, where the
official code divides 0 by 0).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor

from .base import OutputsLoss, masked_mse, with_mask
from .registry import register_loss

__all__ = ["MSGCHNLoss", "OFFICIAL_SCHEDULE", "OUTPUTS"]

#: The official outputs the loss trains on, finest first.
OUTPUTS = ("output_d11", "output_d12", "output_d14")
#: The official schedule: ``(first 0-based epoch, {output: weight})``, in increasing epochs.
OFFICIAL_SCHEDULE: tuple[tuple[int, dict[str, float]], ...] = (
    (0, {"output_d11": 1.0, "output_d12": 1.0, "output_d14": 1.0}),
    (5, {"output_d11": 1.0, "output_d12": 0.1, "output_d14": 0.1}),
    (10, {"output_d11": 1.0}),
)


@register_loss("msg_chn_mse")
class MSGCHNLoss(OutputsLoss):
    """MSG-CHN's loss: per-output masked MSE (metres), weighted by the epoch's stage of ``schedule``.

    Args:
        schedule: ``(first 0-based epoch, {output name: weight})`` pairs in increasing epochs,
            the first at epoch 0; an output a stage leaves out weighs 0 there. Default: the
            official one, :data:`OFFICIAL_SCHEDULE`.
    """

    def __init__(self, schedule: Sequence[tuple[int, Mapping[str, float]]] = OFFICIAL_SCHEDULE) -> None:
        super().__init__()
        self.schedule = self._checked(schedule)
        self.epoch = 0

    @staticmethod
    def _checked(schedule: Sequence[tuple[int, Mapping[str, float]]]) -> tuple[tuple[int, dict[str, float]], ...]:
        stages = tuple((int(start), {str(k): float(w) for k, w in dict(weights).items()}) for start, weights in schedule)
        starts = [start for start, _ in stages]
        if not stages or starts[0] != 0 or any(b <= a for a, b in zip(starts, starts[1:])):
            raise ValueError(f"msg_chn_mse schedule must start at epoch 0 and increase, got first epochs {starts}")
        for start, weights in stages:
            unknown = sorted(set(weights) - set(OUTPUTS))
            if unknown:
                raise ValueError(f"msg_chn_mse schedule at epoch {start} names unknown outputs {unknown}; "
                                 f"MSG-CHN's are {', '.join(OUTPUTS)}")
            if any(w < 0 for w in weights.values()) or not any(w > 0 for w in weights.values()):
                raise ValueError(f"msg_chn_mse schedule at epoch {start}: weights must be >= 0 with one > 0, "
                                 f"got {weights}")
        return stages

    def set_epoch(self, epoch: int) -> None:
        """Use the weights of 0-based ``epoch`` (the system calls it at every training epoch start)."""
        if epoch < 0:
            raise ValueError(f"epoch must be >= 0 (0-based), got {epoch}")
        self.epoch = int(epoch)

    @property
    def weights(self) -> dict[str, float]:
        """``{output: weight}`` of the current epoch."""
        return next(weights for start, weights in reversed(self.schedule) if self.epoch >= start)

    def forward(self, outputs: Mapping[str, Tensor], gt: Tensor, mask: Tensor | None = None) -> Tensor:
        """The weighted masked MSE of the outputs against ``gt`` (metres, 0 = missing); a ``mask``
        (True or > 0 where usable) removes pixels as well."""
        weights = {name: w for name, w in self.weights.items() if w > 0}
        missing = sorted(set(weights) - set(outputs))
        if missing:
            raise ValueError(f"msg_chn_mse needs MSG-CHN's official outputs {missing}, got {sorted(outputs)}; "
                             "pass model.outputs(rgb, depth) of msg_chn")
        for name in weights:
            if outputs[name].shape != gt.shape:
                raise ValueError(f"msg_chn_mse: {name} has shape {tuple(outputs[name].shape)} but gt has "
                                 f"{tuple(gt.shape)}; both must be N x 1 x H x W at the same size")
        dtype = torch.promote_types(gt.dtype, torch.float32)
        gt = gt.to(dtype)
        valid = with_mask((gt != 0) & torch.isfinite(gt), mask)
        terms = [w * masked_mse(outputs[name].to(dtype), gt, valid) for name, w in weights.items()]
        return sum(terms[1:], terms[0])

    def extra_repr(self) -> str:
        return f"epoch={self.epoch}, weights={self.weights}"
