"""Structured-tree simulations without the reference data: switches and invariants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hemolib import simulate
from hemolib.simulator.settings import preset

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


def test_physical_preset_runs_and_differs():
    physical = simulate("structured-tree", ST, settings=preset("structured-tree-physical"))
    reference = simulate("structured-tree", ST)
    assert physical.converged
    # same mean flow split (zero frequency is unaffected by the frequency scaling) ...
    assert physical.flow[1, 1].mean() == pytest.approx(reference.flow[1, 1].mean(), rel=1e-2)
    # ... but a different pulse shape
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
