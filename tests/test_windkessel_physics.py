"""Checks of the Windkessel simulator that do not need the reference data.

Conservation laws, the Windkessel steady-flow relation, periodicity and grid
convergence, each with a tolerance derived from the discretisation.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hemolib import simulate
from hemolib.simulator.settings import MMHG, preset

PARAMS = {"k1": 1e7, "k2": -20.0, "k3": 1.2e5, "Rp1": 2.0, "Rp2": 3.0, "Rd1": 8.0, "Rd2": 12.0,
          "CT1": 0.3, "CT2": 0.5}
STIFF = PARAMS | {"k1": 8e7, "k2": -12.0, "k3": 4e5, "CT1": 0.01, "CT2": 1.1, "Rp2": 9.0}


def every_step(**changes):
    """Fast settings recording every time step, with a tight periodic test."""
    changes = {"outputs_per_period": 8192, "cycle_tolerance": 1e-12} | changes
    return dataclasses.replace(preset("windkessel"), **changes)


@pytest.fixture(scope="module", params=[PARAMS, STIFF], ids=["typical", "stiff"])
def periodic(request):
    return request.param, simulate("windkessel", request.param, settings=every_step())


def test_junction_conserves_flow_at_every_step(periodic):
    """Q_MPA(distal) = Q_LPA(proximal) + Q_RPA(proximal); the junction Newton solves to 1e-12."""
    _, r = periodic
    mismatch = r.flow[0, 2] - r.flow[1, 0] - r.flow[2, 0]
    assert np.max(np.abs(mismatch)) <= 1e-9 * np.max(np.abs(r.flow[0, 2]))


def test_windkessel_mean_pressure_is_resistance_times_mean_flow(periodic):
    """Summing the backward-Euler Windkessel update over a periodic cycle gives exactly
    mean p = (Rp + Rd) mean q; what is left is the periodicity error (SSE < 1e-12)."""
    params, r = periodic
    unit = r.settings.pressure_scale / r.settings.flow_scale / MMHG  # mmHg s/mL per ND unit
    for vessel, side in ((1, "1"), (2, "2")):
        resistance = (params["Rp" + side] + params["Rd" + side]) * unit
        p_mean = r.pressure[vessel, 2].mean()
        q_mean = r.flow[vessel, 2].mean()
        assert p_mean == pytest.approx(resistance * q_mean, rel=1e-6)


def test_mean_inflow_equals_mean_outflow(periodic):
    """The prescribed mean inflow leaves through the two outlets.

    The characteristic inlet and outlet updates of the scheme are not in
    conservation form, so node flows balance only to first order in the grid
    spacing (1.4e-5 relative at 10 points per cm, halving with each refinement,
    see ``test_mass_imbalance_is_first_order``); the tolerance 3e-5 allows for that.
    """
    _, r = periodic
    inflow = r.flow[0, 0].mean()
    outflow = r.flow[1, 2].mean() + r.flow[2, 2].mean()
    assert inflow == pytest.approx(97.2222, rel=1e-5)  # the pulse carries 87.5 mL per 0.9 s beat
    assert outflow == pytest.approx(inflow, rel=3e-5)


def test_mass_imbalance_is_first_order():
    imbalance = []
    for points in (10, 20):
        r = simulate("windkessel", PARAMS, settings=every_step(
            points_per_cm=points, steps_per_period=8192 * points // 10,
            outputs_per_period=8192 * points // 10))
        inflow = r.flow[0, 0].mean()
        imbalance.append(abs(inflow - r.flow[1, 2].mean() - r.flow[2, 2].mean()) / inflow)
    assert 1.6 < imbalance[0] / imbalance[1] < 2.4


def test_one_more_cycle_repeats_the_output_cycle(periodic):
    """One further plain cycle reproduces the output cycle in every vessel and quantity.

    The periodic test only watches the MPA inlet pressure: between the two
    tested cycles it changed by at most sqrt(SSE) at any instant. The periodic
    orbit attracts, so a further plain cycle changes less, and near the orbit
    what is left is the slow relaxation of the Windkessel charges, which moves
    pressure, flow and area of the whole network together. So no pressure, flow
    or area anywhere may change by more than sqrt(SSE) relative to the inlet
    pressure maximum (2e-9 and 2e-10 here; seen 2e-11 and 1e-12).
    """
    params, r = periodic
    extra = simulate("windkessel", params, settings=every_step(output_cycle="extra"))
    assert r.converged and extra.cycles == r.cycles + 1
    bound = np.sqrt(r.sse[-1]) / np.max(np.abs(r.pressure[0, 0]))
    for q in ("pressure", "flow", "area"):
        last, after = getattr(r, q), getattr(extra, q)
        change = np.max(np.abs(after - last), axis=-1) / np.max(np.abs(last), axis=-1)
        assert np.all(change < bound), (q, float(change.max()), bound)


def test_grid_refinement_converges():
    """Refining grid and time step together (constant CFL number) converges at first order.

    The interior Lax-Wendroff scheme is second order, but the backward-Euler
    Windkessel and the first-order characteristic boundary updates make the
    global error first order: the successive differences halve. The midpoints
    are interpolated at the exact vessel centres and each inflow sample is
    applied at its own instant, so that all grids see the same problem.
    From 10, 20 and 40 points per cm flow is not yet in its first-order regime
    (orders 1.14 pressure, 1.44 flow, 1.04 area); from 20, 40 and 80 the
    orders are 1.01, 1.10 and 0.99, and the finest difference is 4e-6 to 7e-6
    of the waveform maximum.
    """
    results = []
    for points in (20, 40, 80):
        settings = dataclasses.replace(
            preset("windkessel"), points_per_cm=points, steps_per_period=8192 * points // 10,
            truncate_vessel_length=False, midpoint="interpolate", inflow_lead_one_sample=False,
            cycle_tolerance=1e-10)
        results.append(simulate("windkessel", PARAMS, settings=settings))
    for q in ("pressure", "flow", "area"):
        coarse, medium, fine = (getattr(r, q)[:, 1] for r in results)
        d1 = np.max(np.abs(coarse - medium))
        d2 = np.max(np.abs(medium - fine))
        order = np.log2(d1 / d2)
        assert 0.8 < order < 1.3, (q, order)
        assert d2 < 1e-4 * np.max(np.abs(fine)), q
