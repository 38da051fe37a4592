"""Parameter spaces: bounds, coordinates and Latin-hypercube sampling."""

from __future__ import annotations

import numpy as np
import pytest

from hemolib import BoundsError, ParameterError, SettingsError, parameter_space
from hemolib.parameters import unit_text, with_unit


@pytest.mark.parametrize("model, names", [
    ("windkessel", ("k1", "k2", "k3", "Rp1", "Rp2", "Rd1", "Rd2", "CT1", "CT2")),
    ("structured-tree", ("k1", "k2", "k3", "alpha", "beta", "lrr", "rmin")),
])
def test_names_and_log_flags(model, names):
    space = parameter_space(model)
    assert space.names == names
    assert [space.names[i] for i in np.flatnonzero(space.log_scaled)] == ["k1", "k3"]


def test_theta_bounds_match_the_study():
    wk = parameter_space("windkessel").theta_bounds
    np.testing.assert_allclose(wk[0], [13.81551, 18.42068], atol=1e-5)
    np.testing.assert_allclose(wk[2], [10.30895, 13.12236], atol=1e-5)
    st = parameter_space("structured-tree").theta_bounds
    np.testing.assert_allclose(st[2], [11.51293, 13.59237], atol=1e-5)


@pytest.mark.parametrize("model", ["windkessel", "structured-tree"])
def test_coordinate_round_trips(model):
    space = parameter_space(model)
    x = space.sample(50, seed=3)
    np.testing.assert_allclose(space.from_unit(space.to_unit(x)), x, rtol=1e-13)
    u = space.to_unit(space.bounds.T)
    np.testing.assert_allclose(u, [[-1.0] * space.dim, [1.0] * space.dim], atol=1e-13)


@pytest.mark.parametrize("model", ["windkessel", "structured-tree"])
def test_theta_bounds_map_back_onto_the_bounds_exactly(model):
    """exp(log(1e8)) rounds past 1e8: a fit at k1's upper bound must still be simulated."""
    space = parameter_space(model)
    assert np.exp(np.log(1e8)) > 1e8  # the rounding the mapping repairs
    lower, upper = space.from_theta(space.theta_bounds.T)
    assert np.array_equal(lower, space.lower) and np.array_equal(upper, space.upper)
    space.validate(space.as_dict(upper), check_bounds=True)
    inside = space.from_theta(space.theta_bounds[:, 1] - 1e-6)
    assert np.all(inside < space.upper)


@pytest.mark.parametrize("model", ["windkessel", "structured-tree"])
def test_latin_hypercube_sample(model):
    space = parameter_space(model)
    n = 40
    x = space.sample(n, seed=7)
    np.testing.assert_array_equal(x, space.sample(n, seed=7))
    assert not np.array_equal(x, space.sample(n, seed=8))
    u = (space.to_unit(x) + 1) / 2  # uniform in [0, 1] per column, one point per stratum
    strata = np.floor(u * n).astype(int)
    for column in strata.T:
        assert sorted(column) == list(range(n))
    lo, hi = space.bounds.T
    assert np.all((x >= lo) & (x <= hi))


def test_log_uniform_k1():
    x = parameter_space("windkessel").sample(4000, seed=1)
    # a log-uniform k1 on [1e6, 1e8] has half its mass below 1e7
    assert np.mean(x[:, 0] < 1e7) == pytest.approx(0.5, abs=0.01)


def test_validation_and_errors():
    space = parameter_space("structured-tree")
    with pytest.raises(ParameterError, match="has no parameter 'R1'"):
        space.index("R1")
    with pytest.raises(ParameterError, match="expected 7 values"):
        space.as_dict(np.zeros(3))
    with pytest.raises(ParameterError, match="at least 1"):
        space.sample(0, seed=1)
    with pytest.raises(SettingsError):
        parameter_space("tree")


@pytest.mark.parametrize("unit, text, quantity", [
    ("1 (x 9.66e-4 cm^5/dyn)", "non-dimensional, x 9.66e-4 cm^5/dyn",
     "5 (non-dimensional, x 9.66e-4 cm^5/dyn)"),
    ("1", "dimensionless", "5 (dimensionless)"),
    ("g cm^-1 s^-2", "g cm^-1 s^-2", "5 g cm^-1 s^-2"),
])
def test_units_as_a_reader_says_them(unit, text, quantity):
    assert unit_text(unit) == text
    assert with_unit(5.0, unit) == quantity


def test_bounds_message_names_the_library_switch():
    space = parameter_space("windkessel")
    params = dict(zip(space.names, space.sample(1, seed=0)[0])) | {"CT1": 5.0}
    with pytest.raises(BoundsError) as info:
        space.validate(params)
    assert str(info.value) == ("parameter CT1 = 5 (non-dimensional, x 9.66e-4 cm^5/dyn) is outside "
                               "the sampling bounds [1e-05, 1.2]; pass check_bounds=False to "
                               "simulate outside them")
    assert str(info.value.spelled("--no-bounds")).endswith("pass --no-bounds to simulate outside them")
    assert space.validate(params, check_bounds=False)[space.index("CT1")] == 5.0
