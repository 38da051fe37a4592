"""Structured-tree simulations without the reference data: switches and invariants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hemolib import simulate
from hemolib.network import pulmonary_network
from hemolib.simulator.settings import MMHG, preset
from hemolib.simulator.wall import stiffness

ST = {"k1": 1e7, "k2": -20.0, "k3": 3e5, "alpha": 0.82, "beta": 0.66, "lrr": 35.0, "rmin": 0.005}


def test_partitioned_convolution_equals_direct_sum():
    """Same model and path, only the convolution algorithm differs: round-off level agreement."""
    base = dataclasses.replace(preset("structured-tree-reference"), max_cycles=4,
                               raise_on_nonconvergence=False)
    direct = simulate("structured-tree", ST, settings=base)
    fast = simulate("structured-tree", ST, settings=dataclasses.replace(base, convolution="partitioned"))
    for q in ("pressure", "flow", "area"):
        a, b = getattr(fast, q), getattr(direct, q)
        assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(b)), q


def test_same_trees_as_explicit_overrides():
    """Overriding both trees with the shared values changes nothing; a real override does."""
    same = {"LPA": {"alpha": ST["alpha"]}, "RPA": {"lrr": ST["lrr"]}}
    base = simulate("structured-tree", ST)
    override = simulate("structured-tree", ST,
                        settings=dataclasses.replace(preset("structured-tree"), tree_overrides=same))
    np.testing.assert_array_equal(base.pressure, override.pressure)
    stiffer_rpa = dataclasses.replace(preset("structured-tree"), tree_overrides={"RPA": {"rmin": 0.009}})
    changed = simulate("structured-tree", ST, settings=stiffer_rpa)
    # a larger rmin cuts off the most resistive small arteries: more flow goes to the RPA
    assert changed.flow[2, 1].mean() > 1.05 * base.flow[2, 1].mean()


BEAT_MEAN_FLOW = 87.5 / 0.9
"""Mean inflow [mL/s]: the built-in pulse carries 87.5 mL per 0.9 s beat."""


def storage_bound(result) -> float:
    """Bound on the change of the blood the vessels hold over the output cycle, per beat volume.

    Each term of the last periodic test value SSE is the squared change of the
    MPA inlet pressure at one instant between the two tested cycles, so at the
    cycle's end it changed by at most sqrt(SSE) [mmHg]. Taking that change in
    every vessel, the tube law A = A0 (1 + p/f)^2 with f = (4/3)(k1 exp(k2 r0) + k3)
    turns it into a volume change sum_v 2 A0 L (1 + p/f)/f dp [mL].
    """
    dp = np.sqrt(result.sse[-1]) * MMHG
    params = result.params
    volume = 0.0
    for i, vessel in enumerate(pulmonary_network().vessels):
        f = 4 / 3 * stiffness(vessel.radius, params["k1"], params["k2"], params["k3"])
        p_mean = result.pressure[i, 1].mean() * MMHG
        volume += 2 * vessel.area * vessel.length * (1 + p_mean / f) / f * dp
    return volume / (result.settings.period * BEAT_MEAN_FLOW)


def test_physical_preset_runs_and_differs():
    """The physical preset changes the pulse but not the mean flow mass conservation fixes.

    Over a periodic cycle the mean flow through every cross-section equals the
    mean inflow, whatever the trees do with the other frequencies. It holds up
    to the blood stored over the output cycle (:func:`storage_bound`: 5e-5 for
    the physical preset, whose last test value is 1.3e-4 mmHg^2, 1e-7 for the
    default one) and the first-order imbalance of the non-conservative inlet and
    outlet updates, 1.4e-5 for the Windkessel runs on this grid
    (``test_windkessel_physics``), allowed as 2e-5; the default preset's inflow
    sample at t = m T (the LPA admittance instead of 0) moves the mean inflow
    by 2e-7. Seen: 6e-7 at most.

    The split between LPA and RPA is set by the zero-frequency tree impedances,
    which the frequency scaling leaves unchanged, but the 1D equations are
    nonlinear, so the pulse shape also moves the mean split: 9e-4 seen, 2e-3
    allowed.
    """
    physical = simulate("structured-tree", ST, settings=preset("structured-tree-physical"))
    reference = simulate("structured-tree", ST)
    for result in (physical, reference):
        assert result.converged
        tolerance = storage_bound(result) + 2e-5
        assert result.flow[0, 1].mean() == pytest.approx(BEAT_MEAN_FLOW, rel=tolerance)
        outflow = result.flow[1, 2].mean() + result.flow[2, 2].mean()
        assert outflow == pytest.approx(BEAT_MEAN_FLOW, rel=tolerance)
    lpa_share = [r.flow[1, 1].mean() / r.flow[0, 1].mean() for r in (physical, reference)]
    assert lpa_share[0] == pytest.approx(lpa_share[1], rel=2e-3)
    # the pulse shape differs
    assert np.max(np.abs(physical.pressure - reference.pressure)) > 0.5


def test_cycle_cap_reported():
    settings = dataclasses.replace(preset("structured-tree-reference"), max_cycles=2,
                                   raise_on_nonconvergence=False)
    result = simulate("structured-tree", ST, settings=settings)
    assert not result.converged and result.cycles == 2


def test_condensed_uses_every_32nd_instant():
    result = simulate("structured-tree", ST)
    c = result.condensed()
    np.testing.assert_allclose(c.t, (1 + 32 * np.arange(32)) * 0.9 / 1024)
    np.testing.assert_array_equal(c.pressure, result.pressure[:, 1, ::32])
