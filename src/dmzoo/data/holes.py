"""Deprecated: hole statistics moved to :mod:`dmzoo.data.emulation.holes`; this name re-exports them."""
import warnings

from dmzoo.data.emulation.holes import *  # noqa: F401,F403
from dmzoo.data.emulation.holes import __all__  # noqa: F401

warnings.warn("dmzoo.data.holes is deprecated; import from dmzoo.data.emulation.holes instead",
              DeprecationWarning, stacklevel=2)
