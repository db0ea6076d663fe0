"""The paper's comparison models, each the exact function of its official code (see ``base.py``)."""
from dmzoo.models.comparison.base import DEFAULT_MIN_DEPTH, ComparisonNet, straight_through_clamp
from dmzoo.models.comparison.msg_chn import MSGCHN  # registers msg_chn

__all__ = ["DEFAULT_MIN_DEPTH", "ComparisonNet", "straight_through_clamp"]
