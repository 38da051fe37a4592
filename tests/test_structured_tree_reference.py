"""Agreement of the structured-tree simulator with the reference implementation's data.

Reference mode reproduces the reference build (its leftover inflow sample
included) to 1e-8 at all points with the same cycle counts; an implementation
following the specification reaches 2.7e-10. The upstream test set was made
by a build with other leftover values and differs from this reference build by
up to 5.2e-5, hence 1e-4 there. The accelerated default with the partitioned
convolution follows another path to the periodic state (tolerance 1e-2 mmHg^2,
5e-5 from the exact orbit): 1e-3.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import load_reference, relative_error, row_params
from hemolib import simulate
from hemolib.simulator.settings import preset

QUANTITIES = ("pressure", "flow", "area")
N_TEST_ROWS = 100


@pytest.fixture(scope="module")
def testdata(reference_dir):
    return load_reference(reference_dir, "st_testdata.npz")


@pytest.fixture(scope="module")
def runs(reference_dir):
    return load_reference(reference_dir, "st_reference_runs.npz")


@pytest.mark.parametrize("mode, tolerance", [("structured-tree-reference", 1e-8),
                                             ("structured-tree", 1e-3)])
def test_full_resolution_runs(mode, tolerance, runs, reference_inflow):
    for row in range(runs["params"].shape[0]):
        result = simulate("structured-tree", row_params(runs, row), inflow=reference_inflow,
                          settings=preset(mode))
        np.testing.assert_allclose(result.t, runs["t"], rtol=1e-12)
        if mode == "structured-tree-reference":
            assert result.cycles == runs["cycles"][row]
        for q in QUANTITIES:
            assert relative_error(getattr(result, q), runs[q][row]) <= tolerance, (row, q)


@pytest.mark.parametrize("mode, tolerance", [("structured-tree-reference", 1e-4),
                                             ("structured-tree", 1e-3)])
@pytest.mark.parametrize("row", range(N_TEST_ROWS))
def test_test_set(row, mode, tolerance, testdata, reference_inflow):
    result = simulate("structured-tree", row_params(testdata, row), inflow=reference_inflow,
                      settings=preset(mode))
    condensed = result.condensed()
    np.testing.assert_allclose(condensed.t, testdata["t"], rtol=1e-12)
    for q in QUANTITIES:
        assert relative_error(getattr(condensed, q), testdata[q][row]) <= tolerance, q
