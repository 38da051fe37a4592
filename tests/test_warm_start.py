"""Warm starts: the same periodic state as a cold start, in fewer cycles; checked problems."""

from __future__ import annotations

import dataclasses
import functools
import pickle

import numpy as np
import pytest

from helpers import coarse_windkessel
from hemolib import SettingsError, parameter_space, simulate
from hemolib.network import pulmonary_network
from hemolib.simulator.settings import preset

WK = {"k1": 1e7, "k2": -20.0, "k3": 1.2e5, "Rp1": 2.0, "Rp2": 3.0, "Rd1": 8.0, "Rd2": 12.0,
      "CT1": 0.3, "CT2": 0.5}
ST = {"k1": 1e7, "k2": -20.0, "k3": 3e5, "alpha": 0.82, "beta": 0.66, "lrr": 35.0, "rmin": 0.008}
COARSE_TREE = dataclasses.replace(preset("structured-tree"), points_per_cm=5.0,
                                  steps_per_period=4096)
CASES = {
    "windkessel": ("windkessel", WK, coarse_windkessel()),
    "structured-tree": ("structured-tree", ST, COARSE_TREE),
    # from rest, plain cycles, the convolution memory dropped in a cold start's first cycle
    "structured-tree-reference": ("structured-tree", ST, dataclasses.replace(
        preset("structured-tree-reference"), points_per_cm=5.0, steps_per_period=4096)),
}


def stepped(model: str, params: dict, name: str, fraction: float = 1e-3) -> dict:
    """``params`` with parameter ``name`` moved by ``fraction`` of its theta' range."""
    space = parameter_space(model)
    theta = space.to_theta(np.array([params[n] for n in space.names]))
    i = space.index(name)
    lo, hi = space.theta_bounds[i]
    theta[i] += fraction * (hi - lo)
    return space.as_dict(space.from_theta(theta))


def wider_rpa():
    """The pulmonary network with a 1.12 cm RPA (the grid is the same)."""
    vessels = list(pulmonary_network().vessels)
    vessels[2] = dataclasses.replace(vessels[2], radius=1.12)
    return dataclasses.replace(pulmonary_network(), vessels=tuple(vessels))


def inlet_change(a, b) -> float:
    """The periodic test's measure between two results [mmHg^2]."""
    return float(np.sum((a.pressure[0, 0] - b.pressure[0, 0]) ** 2))


@functools.lru_cache(maxsize=None)
def base_run(name: str):
    model, params, settings = CASES[name]
    return model, params, settings, simulate(model, params, settings=settings)


@pytest.fixture(params=list(CASES))
def case(request):
    return base_run(request.param)


@pytest.mark.parametrize("name, parameter", [
    ("windkessel", "k3"), ("windkessel", "Rd2"), ("windkessel", "CT1"),
    ("structured-tree", "k3"), ("structured-tree", "lrr"),
    ("structured-tree-reference", "alpha")])
def test_warm_start_reaches_the_cold_periodic_state_in_fewer_cycles(name, parameter):
    """A Jacobian's forward step (1e-3 of a range): warm and cold agree within the tolerance,
    both lie within it of the exact orbit (a tight solve), and the warm start needs fewer
    cycles."""
    model, params, settings, base = base_run(name)
    moved = stepped(model, params, parameter)
    cold = simulate(model, moved, settings=settings)
    warm = simulate(model, moved, settings=settings, warm_start=base)
    exact = simulate(model, moved, warm_start=warm, settings=dataclasses.replace(
        settings, cycle_tolerance=1e-14, max_cycles=60, acceleration="anderson"))
    tol = settings.cycle_tolerance
    assert warm.converged and warm.params == cold.params
    assert inlet_change(warm, cold) < tol
    assert inlet_change(warm, exact) < tol and inlet_change(cold, exact) < tol
    assert warm.cycles < cold.cycles
    for quantity in ("pressure", "flow", "area"):
        a, b = getattr(warm, quantity), getattr(cold, quantity)
        assert np.max(np.abs(a - b)) < 1e-3 * np.max(np.abs(b))


def test_warm_start_at_the_same_parameters_passes_at_once(case):
    model, params, settings, base = case
    again = simulate(model, params, settings=settings, warm_start=base.end_state)
    assert again.cycles == (1 if settings.output_cycle == "last-tested" else 2)
    assert inlet_change(again, base) < settings.cycle_tolerance


def test_end_state_is_small_and_picklable(case):
    model, params, settings, base = case
    state = base.end_state
    nodes = base.end_state.u_offset.shape[1]
    assert state.u_offset.shape == (2, nodes) and state.params == base.params
    if model == "windkessel":
        assert state.history_offset is None
    else:
        assert state.history_offset.shape == (2, settings.steps_per_period)
    copy = pickle.loads(pickle.dumps(state))
    assert len(pickle.dumps(state)) < 8 * (state.u_offset.size + 2 * settings.steps_per_period) \
        + 4000
    again = simulate(model, params, settings=settings, warm_start=copy)
    np.testing.assert_array_equal(
        again.pressure, simulate(model, params, settings=settings, warm_start=base).pressure)


def test_tolerance_may_differ():
    model, params, settings = CASES["windkessel"]
    base = simulate(model, params, settings=settings)
    tight = dataclasses.replace(settings, cycle_tolerance=1e-9, name="tight")
    result = simulate(model, stepped(model, params, "Rp1"), settings=tight, warm_start=base)
    assert result.converged and result.sse[-1] < 1e-9


@pytest.mark.parametrize("change, pattern", [
    (dict(settings=coarse_windkessel(profile_exponent=8.0)), r"settings\.profile_exponent"),
    (dict(settings=coarse_windkessel(density=1.06)), r"settings\.density"),
    (dict(inflow=np.full(4096, 90.0)), "inflow_sha256"),
    (dict(network=wider_rpa()), "network"),
])
def test_warm_start_of_another_problem_is_refused(change, pattern):
    model, params, settings = CASES["windkessel"]
    base = simulate(model, params, settings=settings)
    options = dict(settings=settings) | change
    with pytest.raises(SettingsError, match=f"another problem .*{pattern}"):
        simulate(model, params, warm_start=base, **options)


def test_warm_start_of_another_model_is_refused():
    model, params, settings = CASES["structured-tree"]
    base = simulate(model, params, settings=settings)
    with pytest.raises(SettingsError, match="another problem .*model"):
        simulate("windkessel", WK, settings=coarse_windkessel(), warm_start=base)
    with pytest.raises(SettingsError, match="must be a SimulationResult, a PeriodicState"):
        simulate(model, params, settings=settings, warm_start=base.pressure)
