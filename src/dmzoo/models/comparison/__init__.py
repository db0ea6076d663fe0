"""The paper's comparison models, each the exact function of its official code (see ``base.py``)."""
from dmzoo.models.comparison.base import DEFAULT_MIN_DEPTH, ComparisonNet, straight_through_clamp
from dmzoo.models.comparison import huang  # noqa: F401  (registers huang2019)

__all__ = ["DEFAULT_MIN_DEPTH", "ComparisonNet", "straight_through_clamp"]
