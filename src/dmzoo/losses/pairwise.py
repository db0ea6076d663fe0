"""Exact pairwise log losses of the paper (Sec. 3 and Appendix A), without the N x N matrix.

With ``O`` the valid pixels of an image, ``N = |O|`` and ``e_i = log_pred_i - log(gt_i)``, the
paper's loss is ``1/N^2 * sum_{i,j in O} |log(y_i/y_j) - log(y*_i/y*_j)| = 1/N^2 sum |e_i - e_j|``
(and its square for the L2 variant). Both sums run over ordered pairs, i = j included.

* L2: ``sum_{i,j} (e_i - e_j)^2 = 2 N sum e^2 - 2 (sum e)^2``, so the loss is
  ``2 * (mean(e^2) - mean(e)^2)`` = ``2 * mean((e - mean e)^2)``: O(N). The centred form is
  evaluated because it does not cancel catastrophically when ``mean(e)`` is large (the
  uncentred one lost about 1e-3 relative in float32 with ``mean(e) = 6``).
* L1: with ``e_(1) <= ... <= e_(N)`` sorted, pixel ``e_(k)`` is larger than ``k - 1`` others and
  smaller than ``N - k``, so ``sum_{i,j} |e_i - e_j| = 2 sum_k (2k - N - 1) e_(k)`` and the loss
  is ``2/N^2 * sum_k (2k - N - 1) e_(k)``: O(N log N), exact. The gradient with respect to
  ``e_i`` is ``2 (2 rank_i - N - 1) / N^2``, which is the brute-force gradient whenever the
  ``e_i`` are distinct; with ties any order is a valid subgradient and the value is unchanged.

The images of a batch are handled together: invalid pixels are sorted to the end of their row
and contribute nothing (their residual is exactly 0), so there is no Python loop over images.
On CPU the sort uses NumPy's SIMD argsort, several times faster than ``torch.argsort`` there
(see :func:`dmzoo.ops.argsort_rows`).

Scale invariance: adding a constant to ``log_pred`` (multiplying the predicted depth by a
global factor) leaves both losses unchanged, so alone they do not determine the absolute scale
that RMSE measures. Pin it with a pointwise anchor term (e.g. ``{pairwise_log_l1: 1.0,
log_l1: 0.1}``) or align the prediction to the sensor at inference
(:func:`dmzoo.losses.align_median_log_depth`). :func:`dmzoo.losses.build_loss` warns when a
loss specification has only scale-invariant terms.
"""

from __future__ import annotations

import torch
from torch import Tensor

from dmzoo.ops import SortBackend, argsort_rows, check_sort_backend

from .base import DepthLoss, LossInputs
from .registry import register_loss

__all__ = ["PairwiseLogL1Loss", "PairwiseLogL2Loss"]


@register_loss("pairwise_log_l1")
class PairwiseLogL1Loss(DepthLoss):
    """Paper's pairwise log L1, ``1/N^2 sum_{i,j} |e_i - e_j|``, exactly, via one sort per image.

    Scale invariant (see module doc). The paper's best loss indoors (Matterport3D RMSE 0.961).
    ``sort_backend``: "auto" (NumPy on CPU, torch elsewhere), "torch" or "numpy"; all give the
    same value and gradient.
    """

    scale_invariant = True

    def __init__(self, sort_backend: SortBackend = "auto") -> None:
        super().__init__()
        self.sort_backend = check_sort_backend(sort_backend, "pairwise_log_l1")

    def per_image(self, inputs: LossInputs) -> Tensor:
        residual = inputs.log_residual  # (B, P), exactly 0 at invalid pixels
        count = inputs.count  # (B,)
        # Sort keys only: invalid pixels go last; the values are gathered so autograd sees them.
        keys = torch.where(inputs.valid, residual.detach(), torch.inf)
        sorted_residual = torch.gather(residual, 1, argsort_rows(keys, self.sort_backend))
        # 0-based rank r has weight 2(r + 1) - N - 1 = 2r + 1 - N. Positions r >= N hold the
        # invalid pixels, whose residual is exactly 0 (and whose gradient where() blocks), so
        # they need no mask.
        rank = torch.arange(residual.shape[1], device=residual.device, dtype=residual.dtype)
        weight = 2.0 * rank + (1.0 - count).unsqueeze(1)
        return 2.0 * (weight * sorted_residual).sum(dim=1) / count.clamp(min=1).square()

    def extra_repr(self) -> str:
        return f"sort_backend={self.sort_backend!r}, scale_invariant={self.scale_invariant}"


@register_loss("pairwise_log_l2")
class PairwiseLogL2Loss(DepthLoss):
    """Paper's pairwise log L2, ``1/N^2 sum_{i,j} (e_i - e_j)^2 = 2 * mean((e - mean e)^2)``.

    O(N), exact; scale invariant (see module doc).
    """

    scale_invariant = True

    def per_image(self, inputs: LossInputs) -> Tensor:
        residual = inputs.log_residual
        count = inputs.count.clamp(min=1)
        mean = (residual.sum(dim=1) / count).unsqueeze(1)
        deviation = torch.where(inputs.valid, residual - mean, 0.0)
        return 2.0 * deviation.square().sum(dim=1) / count
