"""Bistable-metamaterial impact absorber: the discrete element chain of the paper (MODEL.md)."""
from .parameters import ChainParameters, DAMPED, MATERIALS, UNDAMPED
from .simulation import DEFAULT_RTOL, ChainSimulation, IntegrationError

__version__ = "0.1.0"
__all__ = ["ChainParameters", "ChainSimulation", "DAMPED", "DEFAULT_RTOL", "IntegrationError",
           "MATERIALS", "UNDAMPED", "__version__"]
