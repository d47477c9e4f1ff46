"""Bistable-metamaterial impact absorber: the discrete element chain of the paper (docs/model.md)."""
from pathlib import Path as _Path

from .numba_cache import clear_if_stale as _clear_if_stale

_clear_if_stale(_Path(__file__).resolve().parent)  # before any compiled function loads

from .parameters import (DAMPED, DEFAULT_READING, MATERIALS, READINGS, UNDAMPED, ChainParameters,
                         reading)
from .layout import StateLayout
from .simulation import DEFAULT_RTOL, ChainSimulation, IntegrationError

__version__ = "0.1.0"
__all__ = ["ChainParameters", "ChainSimulation", "DAMPED", "DEFAULT_READING", "DEFAULT_RTOL",
           "IntegrationError", "MATERIALS", "READINGS", "StateLayout", "UNDAMPED", "__version__",
           "reading"]
