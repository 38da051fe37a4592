"""The 1D network solver: settings, inflow, kernels, outlets and ``simulate``."""

from .result import CondensedResult, SimulationResult
from .run import simulate
from .settings import PRESETS, SolverSettings, preset
from .warm import PeriodicState

__all__ = ["CondensedResult", "PRESETS", "PeriodicState", "SimulationResult", "SolverSettings",
           "preset", "simulate"]
