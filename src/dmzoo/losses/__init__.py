"""Depth-completion losses: a name registry, the paper's Appendix A losses, weighted sums.

Every loss takes ``(log_pred, gt, mask=None)``: the model's natural-log depth (B, 1, H, W),
ground truth in metres (valid where > 0 and finite) and an optional extra validity mask, and
returns a scalar, averaged per image over its valid pixels and then over the images that have
any (or weighted by each image's valid pixels: ``build_loss(spec, reduction="pixels")``). Registered names: ``l1``, ``l2``, ``log_l1``, ``log_l2``, ``pairwise_log_l1``,
``pairwise_log_l2``, ``berhu``, and the official losses of the comparison models on their official
outputs: ``gansbeke_mse`` (``van_gansbeke2019``), ``msg_chn_mse`` (``msg_chn``) and
``huang_boundary_consistency`` (``huang2019``).
"""

from .base import DepthLoss, LossInputs, OutputsLoss, prepare_inputs, reduce_over_images
from .composite import ScaleInvariantLossWarning, WeightedLoss, build_loss
from .huang import HuangBoundaryConsistencyLoss  # registers huang_boundary_consistency
from .msg_chn import MSGCHNLoss
from .pairwise import PairwiseLogL1Loss, PairwiseLogL2Loss
from .pointwise import BerHuLoss, L1Loss, L2Loss, LogL1Loss, LogL2Loss
from .registry import get_loss, list_losses, register_loss, registered_name
from .van_gansbeke import GansbekeMSELoss
from dmzoo.ops import align_median_log_depth

__all__ = [
    "BerHuLoss",
    "DepthLoss",
    "L1Loss",
    "L2Loss",
    "LogL1Loss",
    "LogL2Loss",
    "LossInputs",
    "OutputsLoss",
    "PairwiseLogL1Loss",
    "PairwiseLogL2Loss",
    "ScaleInvariantLossWarning",
    "WeightedLoss",
    "align_median_log_depth",
    "build_loss",
    "get_loss",
    "list_losses",
    "prepare_inputs",
    "reduce_over_images",
    "register_loss",
    "registered_name",
]
