"""hemolib: identifiability analysis of a 1D pulmonary blood-flow model.

Simulate pulse waves in the main, left and right pulmonary arteries with
Windkessel or structured-tree outlets (:func:`simulate`), run ensembles, build
PCA-PCE emulators, compute Sobol' indices and profile likelihoods.
"""

from .errors import (ConvergenceError, DatasetError, HemolibError, InflowError, ParameterError,
                     SettingsError, StabilityError)
from .network import Network, Vessel, pulmonary_network
from .parameters import ParameterSpace, parameter_space
from .simulator import PRESETS, CondensedResult, SimulationResult, SolverSettings, preset, simulate

__version__ = "0.1.0"

__all__ = [
    "CondensedResult", "ConvergenceError", "DatasetError", "HemolibError", "InflowError",
    "Network", "PRESETS", "ParameterError", "ParameterSpace", "SettingsError", "SimulationResult",
    "SolverSettings", "StabilityError", "Vessel", "parameter_space", "preset",
    "pulmonary_network", "simulate",
]
