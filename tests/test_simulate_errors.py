"""Bad input raises specific exceptions naming the value, the allowed range and the fix."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hemolib import (ConvergenceError, InflowError, ParameterError, SettingsError, StabilityError,
                     simulate)
from hemolib.simulator.settings import SolverSettings, preset

WK = {"k1": 1e7, "k2": -20.0, "k3": 1.2e5, "Rp1": 2.0, "Rp2": 3.0, "Rd1": 8.0, "Rd2": 12.0,
      "CT1": 0.3, "CT2": 0.5}
ST = {"k1": 1e7, "k2": -20.0, "k3": 3e5, "alpha": 0.82, "beta": 0.66, "lrr": 35.0, "rmin": 0.005}


@pytest.mark.parametrize("params, pattern", [
    (WK | {"R1": 1.0}, "unknown: R1"),
    ({k: v for k, v in WK.items() if k != "CT2"}, "missing: CT2"),
    (WK | {"k1": float("nan")}, "k1 = nan must be finite"),
    (WK | {"k3": np.inf}, "k3 = inf must be finite"),
    (WK | {"Rp1": "two"}, "not a number"),
    (WK | {"k1": 5e8}, r"k1 = 5e\+08 .* outside the sampling bounds \[1e\+06, 1e\+08\]; "
                       "pass check_bounds=False"),
    (WK | {"k2": -5.0}, r"k2 = -5 cm\^-1 is outside"),
])
def test_invalid_windkessel_parameters(params, pattern):
    with pytest.raises(ParameterError, match=pattern):
        simulate("windkessel", params)


@pytest.mark.parametrize("name", ["Rp1", "Rd2", "CT1"])
def test_non_positive_windkessel_values(name):
    with pytest.raises(ParameterError, match=f"Windkessel {name[:2]} = -1.0 .* must be positive"):
        simulate("windkessel", WK | {name: -1.0}, check_bounds=False)


def test_non_physical_stiffness():
    with pytest.raises(ParameterError, match="must be positive in every vessel"):
        simulate("windkessel", WK | {"k1": -1e7, "k2": -1.0, "k3": 1e4}, check_bounds=False)


def test_out_of_bounds_allowed_on_request():
    result = simulate("windkessel", WK | {"Rd1": 25.0}, check_bounds=False)
    assert result.converged


def test_unknown_model_and_mapping():
    with pytest.raises(SettingsError, match="unknown model 'wk'"):
        simulate("wk", WK)
    with pytest.raises(ParameterError, match="must be a mapping"):
        simulate("windkessel", list(WK.values()))


@pytest.mark.parametrize("params, pattern", [
    (ST | {"alpha": 1.2}, r"alpha = 1.2 must lie in the open interval \(0, 1\)"),
    (ST | {"beta": 0.0}, r"beta = 0.0 must lie in the open interval \(0, 1\)"),
    (ST | {"lrr": -3.0}, "lrr = -3.0 must be > 0"),
    (ST | {"rmin": 0.0}, "rmin = 0.0 cm must be > 0"),
    (ST | {"rmin": 2.0}, "must be smaller than the root radius"),
])
def test_invalid_tree_parameters(params, pattern):
    with pytest.raises(ParameterError, match=pattern):
        simulate("structured-tree", params, check_bounds=False)


def test_tree_generation_limit():
    settings = dataclasses.replace(preset("structured-tree"), max_tree_generations=10)
    with pytest.raises(ParameterError, match="generations, more than settings.max_tree_generations"):
        simulate("structured-tree", ST, settings=settings)


def test_tree_overrides_must_name_outlets():
    settings = dataclasses.replace(preset("structured-tree"), tree_overrides={"MPA": {"alpha": 0.8}})
    with pytest.raises(SettingsError, match="not terminal vessels"):
        simulate("structured-tree", ST, settings=settings)


@pytest.mark.parametrize("content, pattern", [
    ("", "is empty"),
    ("1.0 2.0\n" * 100, "exactly one column"),
    ("1.0\nabc\n" * 50, "one flow value .mL.s. per line"),
    ("1.0\n" * 99 + "nan\n", "non-finite value nan at sample 100"),
    ("1.0\n" * 10, "10 samples; at least 64"),
])
def test_malformed_inflow_files(tmp_path, content, pattern):
    path = tmp_path / "q.dat"
    path.write_text(content)
    with pytest.raises(InflowError, match=pattern):
        simulate("windkessel", WK, inflow=path)


def test_unreadable_inflow_file(tmp_path):
    with pytest.raises(InflowError, match="cannot read inflow file"):
        simulate("windkessel", WK, inflow=tmp_path / "missing.dat")


def test_inflow_array_must_be_finite():
    with pytest.raises(InflowError, match="non-finite"):
        simulate("windkessel", WK, inflow=np.full(100, np.inf))


def test_cfl_violation_raises():
    """Eight times the time step breaks the CFL condition; the reference only prints it."""
    settings = dataclasses.replace(preset("windkessel"), steps_per_period=1024, outputs_per_period=512)
    with pytest.raises(StabilityError, match=r"CFL condition violated .* \(\|u\| \+ c\) k/h = "):
        simulate("windkessel", WK | {"k1": 1e8, "k2": -10.0, "k3": 5e5}, settings=settings)


def test_cycle_cap_raises_or_flags():
    settings = dataclasses.replace(preset("windkessel-reference"), max_cycles=3)
    with pytest.raises(ConvergenceError, match="max_cycles = 3"):
        simulate("windkessel", WK, settings=settings)
    result = simulate("windkessel", WK,
                      settings=dataclasses.replace(settings, raise_on_nonconvergence=False))
    assert not result.converged and result.cycles == 3 and len(result.sse) == 2


@pytest.mark.parametrize("changes, pattern", [
    ({"inlet": "upwind"}, "settings.inlet = 'upwind' is not one of"),
    ({"density": -1.0}, "settings.density = -1.0 must be a positive"),
    ({"outputs_per_period": 500}, "must divide steps_per_period"),
    ({"max_cycles": 1}, "at least 2"),
    ({"tree_overrides": {"LPA": {"gamma": 1.0}}}, "unknown keys"),
])
def test_invalid_settings(changes, pattern):
    with pytest.raises(SettingsError, match=pattern):
        SolverSettings(**changes)


def test_windkessel_rejects_tree_inflow_quirk():
    with pytest.raises(SettingsError, match="needs structured-tree outlets"):
        simulate("windkessel", WK, settings=preset("structured-tree"))
