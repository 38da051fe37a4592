"""Warm starts: a simulation's periodic state as the initial state of another.

Runs at neighbouring parameters (a finite-difference Jacobian, the next point
of a profile, a chain of ensemble samples) have neighbouring periodic states.
A cold start begins at the periodic orbit of a lumped model of the network
(:mod:`hemolib.simulator.lumped`), which gets the slow parts of the state (the
mean pressure, the outlets' charge) right but not the waves. A warm start
begins at the lumped orbit of its own parameters plus the neighbour's offset
from the lumped orbit of the neighbour's parameters: the neighbour's periodic
state moved by the lumped model's change between the two parameter sets.
Near parameters this leaves fewer cycles to the periodic test than either the
lumped orbit or the neighbour's state alone (the slow outlet modes, which the
neighbour's state alone gets wrong by the parameter change, take most of the
cycles).

:class:`PeriodicState` holds the offsets, small and picklable; it is valid for
the same *problem* only: the same model, network and inflow, and the same
settings but those that only steer how the periodic state is approached
(:data:`START_FIELDS`), which :func:`check_warm_start` checks.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from ..errors import SettingsError
from ..network import Network
from .settings import SolverSettings

START_FIELDS = ("name", "cycle_tolerance", "max_cycles", "raise_on_nonconvergence",
                "acceleration", "anderson_memory", "output_cycle", "initial_state",
                "initial_flow", "tree_memory_first_cycle")
"""Settings that do not change the cycle map, only the start and the stopping of the
iteration towards its fixed point: a warm start may come from a run whose settings
differ in these (e.g. another ``cycle_tolerance``)."""


@dataclass(frozen=True, eq=False)
class PeriodicState:
    """The solver state at the end of a simulation's output cycle, as offsets from the lumped
    model's state at the same parameters.

    Attributes
    ----------
    problem : str
        What defines the cycle map (see :func:`problem_key`).
    params : dict
        The parameters it belongs to (natural units).
    converged : bool
        Whether its simulation passed the periodic test.
    u_offset : numpy.ndarray
        (2, nodes) non-dimensional area and flow at every grid node, less the
        lumped state's.
    history_offset : numpy.ndarray or None
        (O, M) non-dimensional outlet pressure of every structured-tree outlet
        over the last period, entry j belonging to step j (mod M), less the
        lumped orbit's; None for Windkessel outlets, whose state is the outlet
        node's.
    """

    problem: str
    params: dict
    converged: bool
    u_offset: np.ndarray
    history_offset: np.ndarray | None


def problem_key(model: str, settings: SolverSettings, network: Network,
                inflow: np.ndarray) -> str:
    """JSON text naming a simulation problem: model, settings but :data:`START_FIELDS`,
    network and the sha256 of the inflow samples ``inflow`` [mL/s]."""
    fields = {k: v for k, v in settings.to_dict().items() if k not in START_FIELDS}
    digest = hashlib.sha256(np.ascontiguousarray(inflow, dtype=float).tobytes()).hexdigest()
    return json.dumps({"model": model, "settings": fields, "network": network.to_dict(),
                       "inflow_sha256": digest}, sort_keys=True)


def check_warm_start(state: PeriodicState, problem: str) -> None:
    """Raise :class:`SettingsError` unless ``state`` belongs to ``problem``, naming what differs."""
    if state.problem == problem:
        return
    mine, theirs = json.loads(problem), json.loads(state.problem)
    differs = [k for k in ("model", "network", "inflow_sha256") if mine[k] != theirs[k]]
    differs += [f"settings.{k}" for k in mine["settings"]
                if mine["settings"][k] != theirs["settings"].get(k)]
    raise SettingsError(
        f"the warm start belongs to another problem ({', '.join(differs) or 'settings'} "
        "differ): a warm start needs the same model, network, inflow and settings (only "
        f"{', '.join(f for f in START_FIELDS if f != 'name')} may differ); start cold "
        "(warm_start=None) instead")


def as_warm_start(value) -> PeriodicState | None:
    """The state of ``value``: a :class:`PeriodicState`, a
    :class:`~hemolib.simulator.result.SimulationResult` (its ``end_state``) or None."""
    if value is None or isinstance(value, PeriodicState):
        return value
    if not hasattr(value, "end_state"):
        raise SettingsError(f"warm_start must be a SimulationResult, a PeriodicState or None, "
                            f"not {type(value).__name__}")
    if value.end_state is None:
        raise SettingsError("warm_start is a SimulationResult without an end state (made by "
                            "hand, not by simulate); start cold (warm_start=None) instead")
    return value.end_state

