"""The profile of simulate: parts add up to the wall time and leave the results unchanged."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from helpers import coarse_windkessel
from hemolib import simulate
from hemolib.simulator.profiling import KERNEL_PARTS, PARTS, profiling
from hemolib.simulator.settings import preset

WK = {"k1": 1e7, "k2": -20.0, "k3": 1.2e5, "Rp1": 2.0, "Rp2": 3.0, "Rd1": 8.0, "Rd2": 12.0,
      "CT1": 0.3, "CT2": 0.5}
ST = {"k1": 1e7, "k2": -20.0, "k3": 3e5, "alpha": 0.82, "beta": 0.66, "lrr": 35.0, "rmin": 0.008}
COARSE_TREE = dataclasses.replace(preset("structured-tree"), points_per_cm=5.0,
                                  steps_per_period=4096)


@pytest.mark.parametrize("model, params, settings", [
    ("windkessel", WK, coarse_windkessel()), ("structured-tree", ST, COARSE_TREE)])
def test_profile_splits_the_wall_time(model, params, settings):
    plain = simulate(model, params, settings=settings)
    with profiling() as profile:
        profiled = simulate(model, params, settings=settings)
        simulate(model, params, settings=settings)
    for name in ("pressure", "flow", "area"):  # the counters do not touch the arithmetic
        np.testing.assert_array_equal(getattr(profiled, name), getattr(plain, name))
    parts = profile.parts()
    assert list(parts) == list(PARTS)
    assert profile.runs == 2 and profile.cycles == 2 * (plain.cycles + 1)
    assert sum(parts.values()) == pytest.approx(profile.wall)
    assert all(parts[p] > 0 for p in ("lax-wendroff", "junction", "outlet", "initial state",
                                      "python"))
    assert (parts["convolution"] > 0) == (model == "structured-tree")
    assert profile.kernel() < profile.wall


def test_kernel_parts_off_books_the_kernel_as_its_rest():
    with profiling(kernel_parts=False) as profile:
        simulate("windkessel", WK, settings=coarse_windkessel())
    assert profile.seconds["kernel rest"] > 0
    assert all(profile.seconds[p] == 0 for p in KERNEL_PARTS if p != "kernel rest")


def test_nothing_is_collected_outside_a_block():
    with profiling() as profile:
        pass
    simulate("windkessel", WK, settings=coarse_windkessel())
    assert profile.runs == 0 and profile.wall == 0
