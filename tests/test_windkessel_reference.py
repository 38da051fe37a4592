"""Agreement of the Windkessel simulator with the reference implementation's data.

Measure: max|hemolib - reference| / max|reference| per waveform. Reference
mode (plain cycles from rest, as the reference) must agree to 1e-8 with the
same cycle counts: an implementation following the model specification reaches
about 1e-11, so anything larger is a bug. The accelerated default follows
another path to the periodic state; the reference itself stops up to 1.5e-5
(pressure, area) and 2e-4 (flow) short of the exact orbit, which bounds the
achievable agreement: 1e-4 for pressure and area, 1e-3 for flow.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import load_reference, relative_error, row_params
from hemolib import ConvergenceError, simulate
from hemolib.simulator.settings import preset

N_TEST_ROWS = 97
QUANTITIES = ("pressure", "flow", "area")
FAST_TOLERANCE = {"pressure": 1e-4, "flow": 1e-3, "area": 1e-4}


@pytest.fixture(scope="module")
def testdata(reference_dir):
    return load_reference(reference_dir, "wk_testdata.npz")


@pytest.fixture(scope="module")
def runs(reference_dir):
    return load_reference(reference_dir, "wk_reference_runs.npz")


@pytest.fixture(scope="module")
def reference_cycles(reference_dir):
    check = json.loads((reference_dir / "reproduction_check.json").read_text())
    return [row["cycles"] for row in check["wk"]]


@pytest.mark.parametrize("row", range(N_TEST_ROWS))
def test_test_set_reference_mode(row, testdata, reference_cycles, reference_inflow):
    result = simulate("windkessel", row_params(testdata, row), inflow=reference_inflow,
                      settings=preset("windkessel-reference"))
    assert result.cycles == reference_cycles[row]
    condensed = result.condensed()
    np.testing.assert_allclose(condensed.t, testdata["t"], rtol=1e-12)
    for q in QUANTITIES:
        assert relative_error(getattr(condensed, q), testdata[q][row]) <= 1e-8, q


@pytest.mark.parametrize("row", range(N_TEST_ROWS))
def test_test_set_fast_default(row, testdata, reference_inflow):
    result = simulate("windkessel", row_params(testdata, row), inflow=reference_inflow)
    assert result.converged
    condensed = result.condensed()
    for q in QUANTITIES:
        assert relative_error(getattr(condensed, q), testdata[q][row]) <= FAST_TOLERANCE[q], q


@pytest.mark.parametrize("mode", ["windkessel-reference", "windkessel"])
def test_full_resolution_runs(mode, runs, reference_inflow):
    for row in np.flatnonzero(runs["ok"]):
        result = simulate("windkessel", row_params(runs, row), inflow=reference_inflow,
                          settings=preset(mode))
        np.testing.assert_allclose(result.t, runs["t"], rtol=1e-12)
        np.testing.assert_allclose(result.x, runs["x"], atol=1e-12)
        if mode == "windkessel-reference":
            assert result.cycles == runs["cycles"][row]
        for q in QUANTITIES:
            tol = 1e-8 if mode == "windkessel-reference" else FAST_TOLERANCE[q]
            assert relative_error(getattr(result, q), runs[q][row]) <= tol, (row, q)


def test_reference_scheme_balances_mean_flow_only_to_first_order(runs):
    """The reference's own output cycles show the mean inflow/outflow imbalance that
    test_windkessel_physics measures for hemolib (1e-6 to 3e-5 relative): its
    characteristic boundary updates are not in conservation form."""
    flow = runs["flow"][runs["ok"]]
    inflow = flow[:, 0, 0].mean(axis=-1)
    imbalance = np.abs(inflow - flow[:, 1, 2].mean(axis=-1) - flow[:, 2, 2].mean(axis=-1)) / inflow
    assert np.all((imbalance > 1e-6) & (imbalance < 1e-4))


def test_capped_run_raises_in_reference_mode(runs, reference_inflow):
    """Run 8 hits the reference's 100-cycle cap; hemolib raises instead of returning it."""
    (capped,) = np.flatnonzero(~runs["converged"])
    with pytest.raises(ConvergenceError, match="max_cycles = 100"):
        simulate("windkessel", row_params(runs, capped), inflow=reference_inflow,
                 settings=preset("windkessel-reference"))
