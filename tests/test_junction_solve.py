"""The structured solve of a static-pressure junction's Newton step equals general elimination."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import coarse_windkessel
from hemolib.network import pulmonary_network
from hemolib.simulator import kernels
from hemolib.simulator.engine import CycleEngine
from hemolib.simulator.grid import build_grid
from hemolib.simulator.run import _windkessel_outlets, inflow_schedule, lumped_state

WK = {"k1": 1e7, "k2": -20.0, "k3": 1.2e5, "Rp1": 2.0, "Rp2": 3.0, "Rd1": 8.0, "Rd2": 12.0,
      "CT1": 0.3, "CT2": 0.5}


@pytest.fixture(scope="module")
def engine():
    settings, network = coarse_windkessel(), pulmonary_network()
    grid = build_grid(network, settings, WK["k1"], WK["k2"], WK["k3"])
    schedule = inflow_schedule(np.full(settings.steps_per_period, 9.0), settings, 0.0)
    return CycleEngine(grid, _windkessel_outlets(network, WK, settings), schedule, settings,
                       network.names, memory_from=0)


@pytest.mark.parametrize("seed", range(5))
def test_static_junction_solve_matches_elimination(engine, seed):
    rng = np.random.default_rng(seed)
    g = engine.grid
    u = lumped_state(engine, engine.settings).u * (1.0 + 0.05 * rng.standard_normal((2, g.n_nodes)))
    u[1] += rng.uniform(-5.0, 5.0, g.n_nodes)  # flows of either sign
    half = np.vstack([0.5 * (u[:, 1:] + u[:, :-1]), rng.uniform(-1, 1, (2, g.n_nodes - 1))])
    jd, nodes = np.empty((3, 10)), np.empty(3, dtype=np.int64)
    kernels._junction_data(g.junctions[0], u, half, g.off, g.ncell, engine.geo, jd, nodes)
    x = np.array([jd[s, c] for s in range(3) for c in (1, 0)]) * (1 + 1e-3 * rng.standard_normal(6))
    res, jac, lev = np.empty(6), np.empty((6, 6)), np.empty((3, 6))
    kernels._junction_residual(x, jd, engine.consts, 0, res, jac, lev, True)
    general, structured = res.copy(), res.copy()
    assert kernels._solve(jac.copy(), general, 6)
    assert kernels._solve_static_junction(jac.copy(), structured)
    np.testing.assert_allclose(structured, general, rtol=1e-12, atol=1e-14 * np.abs(general).max())
    np.testing.assert_allclose(jac @ structured, res, rtol=1e-10, atol=1e-12 * np.abs(res).max())
