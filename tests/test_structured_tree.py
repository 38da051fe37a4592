"""Tests of the structured-tree impedance and admittance kernel (MODEL.md section 8).

The expected values are those quoted in MODEL.md section 15.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from hemolib.errors import ParameterError
from hemolib.simulator.settings import preset
from hemolib.simulator.structured_tree import (
    StructuredTree,
    TreeParameters,
    angular_frequencies,
    poiseuille_resistance,
    structured_tree,
    tree_generations,
    tree_impedance,
)

LPA_RADIUS = 0.9
RPA_RADIUS = 1.1

SAMPLE1_STIFFNESS = (7.10651e7, -25.764, 211734.0)
SAMPLE1_TREE = TreeParameters(alpha=0.804578, beta=0.63896, lrr=33.5353, rmin=0.00943627)
SAMPLE1_LPA_HARMONICS = np.array([6.9326, 4.0458 - 3.2415j, 1.9079 - 2.7271j, 1.1081 - 1.9657j,
                                  0.7750 - 1.3933j, 0.6229 - 0.9617j])

# Parameter sets inside the sampling bounds: (k1, k2, k3), tree, root radius.
VARIED = [
    (SAMPLE1_STIFFNESS, SAMPLE1_TREE, RPA_RADIUS),
    ((1e6, -10.0, 1e5), TreeParameters(0.88, 0.72, 60.0, 0.001), LPA_RADIUS),
    ((1e8, -30.0, 8e5), TreeParameters(0.75, 0.60, 15.0, 0.01), RPA_RADIUS),
    ((3e6, -18.0, 4e5), TreeParameters(0.82, 0.66, 40.0, 0.004), LPA_RADIUS),
]


@pytest.fixture(scope="module")
def settings():
    return preset("structured-tree")


@pytest.fixture(scope="module")
def sample1_lpa(settings) -> StructuredTree:
    return structured_tree(LPA_RADIUS, SAMPLE1_TREE, *SAMPLE1_STIFFNESS, settings)


@pytest.fixture(scope="module")
def sample1_rpa(settings) -> StructuredTree:
    return structured_tree(RPA_RADIUS, SAMPLE1_TREE, *SAMPLE1_STIFFNESS, settings)


@pytest.fixture(scope="module")
def baseline():
    """``tree_impedance_numpy`` of benchmarks/tree_baseline.py."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "tree_baseline.py"
    spec = importlib.util.spec_from_file_location("tree_baseline", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.tree_impedance_numpy


def max_relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b) / np.abs(b)))


# Reference values of MODEL.md section 15 ---------------------------------------------


def test_sample1_lpa_tree(sample1_lpa):
    assert sample1_lpa.n_nodes == 143
    assert sample1_lpa.max_generation == 21
    assert sample1_lpa.resistance == pytest.approx(6.93261, rel=1e-5)
    assert sample1_lpa.y0 == pytest.approx(618.59, rel=1e-5)


def test_sample1_lpa_harmonics(sample1_lpa):
    np.testing.assert_allclose(sample1_lpa.impedance[:6].real, SAMPLE1_LPA_HARMONICS.real,
                               rtol=0, atol=1e-4)
    np.testing.assert_allclose(sample1_lpa.impedance[:6].imag, SAMPLE1_LPA_HARMONICS.imag,
                               rtol=0, atol=1e-4)


def test_sample1_rpa_tree(sample1_rpa):
    assert sample1_rpa.n_nodes == 155
    assert sample1_rpa.max_generation == 22
    assert sample1_rpa.resistance == pytest.approx(4.55999, rel=1e-5)
    assert sample1_rpa.y0 == pytest.approx(924.94, rel=1e-5)


def test_sample1_physical_frequency(settings):
    physical = dataclasses.replace(settings, tree_frequency="physical")
    tree = structured_tree(LPA_RADIUS, SAMPLE1_TREE, *SAMPLE1_STIFFNESS, physical)
    assert tree.impedance[1].real == pytest.approx(0.7769, abs=1e-4)
    assert tree.impedance[1].imag == pytest.approx(0.4539, abs=1e-4)
    assert tree.omega[1] == pytest.approx(2 * math.pi / physical.period, rel=1e-15)


def test_sample1_full_precision(reference_dir, settings):
    row = np.load(reference_dir / "st_testdata.npz")["params"][0]
    tree = TreeParameters(*row[3:7])
    lpa = structured_tree(LPA_RADIUS, tree, *row[:3], settings)
    rpa = structured_tree(RPA_RADIUS, tree, *row[:3], settings)
    assert lpa.resistance == pytest.approx(6.93261, rel=1e-6)
    assert rpa.resistance == pytest.approx(4.55999, rel=1e-6)
    assert lpa.y0 == pytest.approx(618.59, rel=1e-5)
    assert rpa.y0 == pytest.approx(924.94, rel=1e-5)


def test_sample50_deep_trees(reference_dir, settings):
    row = np.load(reference_dir / "st_testdata.npz")["params"][49]
    tree = TreeParameters(*row[3:7])
    lpa = structured_tree(LPA_RADIUS, tree, *row[:3], settings)
    rpa = structured_tree(RPA_RADIUS, tree, *row[:3], settings)
    assert (lpa.n_nodes, lpa.max_generation) == (329, 39)
    assert (rpa.n_nodes, rpa.max_generation) == (346, 40)
    assert lpa.resistance == pytest.approx(32.412, rel=2e-5)
    assert rpa.resistance == pytest.approx(21.085, rel=2e-5)


# Internal consistency ----------------------------------------------------------------


@pytest.mark.parametrize("stiffness, tree, radius", VARIED)
def test_zero_frequency_is_poiseuille_sum(stiffness, tree, radius, settings):
    result = structured_tree(radius, tree, *stiffness, settings)
    assert result.resistance == pytest.approx(poiseuille_resistance(radius, tree, settings),
                                              rel=1e-10)
    assert result.impedance[0].imag == 0.0


@pytest.mark.parametrize("stiffness, tree, radius", VARIED)
def test_kernel_integrates_to_zero_frequency_admittance(stiffness, tree, radius, settings):
    result = structured_tree(radius, tree, *stiffness, settings)
    assert result.kernel.shape == (settings.steps_per_period,)
    assert settings.time_step * result.kernel.sum() == pytest.approx(
        1.0 / result.resistance, rel=1e-10)


@pytest.mark.parametrize("stiffness, tree, radius", VARIED)
def test_generation_count_before_building(stiffness, tree, radius, settings):
    result = structured_tree(radius, tree, *stiffness, settings)
    assert tree_generations(radius, tree) == result.max_generation


@pytest.mark.parametrize("variant", [
    {},
    {"tree_frequency": "physical"},
    {"pries_single_precision": False},
])
@pytest.mark.parametrize("stiffness, tree, radius", VARIED[:3])
def test_numba_matches_numpy_baseline(stiffness, tree, radius, variant, settings, baseline):
    changed = dataclasses.replace(settings, **variant)
    fast = tree_impedance(radius, tree, *stiffness, changed)
    slow = baseline(radius, tree, *stiffness, changed)
    assert fast.shape == (changed.steps_per_period // 2 + 1,)
    assert max_relative_difference(fast, slow) < 1e-12


def test_frequency_grids(sample1_lpa, settings):
    harmonics = np.arange(settings.steps_per_period // 2 + 1)
    nd_period = settings.period / settings.time_scale
    np.testing.assert_allclose(sample1_lpa.omega, 2 * np.pi * harmonics / nd_period, rtol=1e-15)
    np.testing.assert_allclose(sample1_lpa.frequency, harmonics / settings.period, rtol=1e-15)
    np.testing.assert_array_equal(sample1_lpa.omega, angular_frequencies(settings))


def test_physical_impedance_units(sample1_lpa, settings):
    scale = settings.density * settings.gravity * settings.length_scale / settings.flow_scale
    np.testing.assert_allclose(sample1_lpa.impedance_physical, sample1_lpa.impedance * scale,
                               rtol=1e-15)
    assert sample1_lpa.zero_frequency_admittance == pytest.approx(1 / sample1_lpa.resistance)


def test_single_precision_literals_are_a_small_effect(sample1_lpa, settings):
    double = dataclasses.replace(settings, pries_single_precision=False)
    exact = tree_impedance(LPA_RADIUS, SAMPLE1_TREE, *SAMPLE1_STIFFNESS, double)
    difference = max_relative_difference(sample1_lpa.impedance, exact)
    assert 0.0 < difference < 1e-6


def test_result_is_read_only(sample1_lpa):
    with pytest.raises(ValueError):
        sample1_lpa.kernel[0] = 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        sample1_lpa.n_nodes = 0


# Validation ---------------------------------------------------------------------------


def sample1_with(**changes) -> TreeParameters:
    return dataclasses.replace(SAMPLE1_TREE, **changes)


@pytest.mark.parametrize("name, value", [
    ("alpha", 0.0), ("alpha", 1.0), ("alpha", 1.3), ("alpha", -0.5), ("alpha", math.nan),
    ("beta", 0.0), ("beta", 1.0), ("beta", math.inf),
    ("lrr", 0.0), ("lrr", -3.0), ("lrr", math.nan),
    ("rmin", 0.0), ("rmin", -0.01), ("rmin", math.inf),
])
def test_invalid_tree_parameters(name, value):
    with pytest.raises(ParameterError, match=name):
        sample1_with(**{name: value})


@pytest.mark.parametrize("rmin", [LPA_RADIUS, 2 * LPA_RADIUS])
def test_rmin_not_below_root_radius(rmin, settings):
    tree = sample1_with(rmin=rmin)
    with pytest.raises(ParameterError, match="rmin"):
        structured_tree(LPA_RADIUS, tree, *SAMPLE1_STIFFNESS, settings)
    with pytest.raises(ParameterError, match="rmin"):
        poiseuille_resistance(LPA_RADIUS, tree, settings)


@pytest.mark.parametrize("radius", [0.0, -1.0, math.nan, math.inf])
def test_invalid_root_radius(radius, settings):
    with pytest.raises(ParameterError, match="root radius"):
        structured_tree(radius, SAMPLE1_TREE, *SAMPLE1_STIFFNESS, settings)


@pytest.mark.parametrize("index", [0, 1, 2])
@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_stiffness(index, value, settings):
    stiffness = list(SAMPLE1_STIFFNESS)
    stiffness[index] = value
    with pytest.raises(ParameterError, match=f"k{index + 1}"):
        structured_tree(LPA_RADIUS, SAMPLE1_TREE, *stiffness, settings)


def test_non_positive_wall_stiffness(settings):
    with pytest.raises(ParameterError, match="stiffness"):
        structured_tree(LPA_RADIUS, SAMPLE1_TREE, -1e6, -10.0, 0.0, settings)


def test_generation_cap(sample1_lpa, settings):
    at_cap = dataclasses.replace(settings, max_tree_generations=sample1_lpa.max_generation)
    assert structured_tree(LPA_RADIUS, SAMPLE1_TREE, *SAMPLE1_STIFFNESS,
                           at_cap).n_nodes == sample1_lpa.n_nodes
    below = dataclasses.replace(settings, max_tree_generations=sample1_lpa.max_generation - 1)
    with pytest.raises(ParameterError, match="max_tree_generations"):
        structured_tree(LPA_RADIUS, SAMPLE1_TREE, *SAMPLE1_STIFFNESS, below)
    with pytest.raises(ParameterError, match="max_tree_generations"):
        poiseuille_resistance(LPA_RADIUS, SAMPLE1_TREE, below)


def test_nearly_unit_scale_factor_is_rejected_before_building(settings):
    tree = sample1_with(alpha=1.0 - 1e-9)
    with pytest.raises(ParameterError, match="generations"):
        structured_tree(LPA_RADIUS, tree, *SAMPLE1_STIFFNESS, settings)


def test_segments_below_pries_range(settings):
    with pytest.raises(ParameterError, match="Pries"):
        structured_tree(LPA_RADIUS, sample1_with(rmin=1e-5), *SAMPLE1_STIFFNESS, settings)
