"""Deprecated: the sensor emulators moved to :mod:`dmzoo.data.emulation`; this name re-exports them."""
import warnings

from dmzoo.data.emulation import *  # noqa: F401,F403
from dmzoo.data.emulation import __all__  # noqa: F401

warnings.warn("dmzoo.data.sampling is deprecated; import from dmzoo.data.emulation instead",
              DeprecationWarning, stacklevel=2)
