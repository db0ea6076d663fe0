"""The paper's comparison models, each the exact function of its official code (see ``base.py``).

``huang2019`` (Huang et al. 2019), ``van_gansbeke2019`` (Van Gansbeke et al. 2019) and ``msg_chn``
(Li et al. 2020, MSG-CHN): importing this package registers them.
"""
from dmzoo.models.comparison.base import DEFAULT_MIN_DEPTH, ComparisonNet, straight_through_clamp
from dmzoo.models.comparison.huang import HuangNet
from dmzoo.models.comparison.msg_chn import MSGCHN
from dmzoo.models.comparison.van_gansbeke import VanGansbeke2019

#: Registered name -> class of every comparison model (the protocol card reads their attributes).
MODEL_CLASSES: dict[str, type[ComparisonNet]] = {"huang2019": HuangNet, "msg_chn": MSGCHN,
                                                  "van_gansbeke2019": VanGansbeke2019}

__all__ = ["DEFAULT_MIN_DEPTH", "MODEL_CLASSES", "MSGCHN", "ComparisonNet", "HuangNet", "VanGansbeke2019",
           "straight_through_clamp"]
