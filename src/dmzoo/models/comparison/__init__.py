"""The paper's comparison models, each the exact function of its official code (see ``base.py``)."""
from dmzoo.models.comparison.base import DEFAULT_MIN_DEPTH, ComparisonNet, straight_through_clamp
from dmzoo.models.comparison.van_gansbeke import VanGansbeke2019  # registers van_gansbeke2019
from dmzoo.models.comparison.msg_chn import MSGCHN  # registers msg_chn

#: Registered name -> class of every comparison model (the protocol card reads their attributes).
MODEL_CLASSES: dict[str, type[ComparisonNet]] = {}

__all__ = ["DEFAULT_MIN_DEPTH", "MODEL_CLASSES", "ComparisonNet", "straight_through_clamp"]
