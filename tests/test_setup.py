"""Custom sampling bounds."""

from __future__ import annotations

import json

import pytest

from hemolib import ParameterError, parameter_space
from hemolib.parameters import read_bounds

BOUNDS = {"Rp1": (1.0, 12.0), "Rd2": (2.0, 15.0)}
"""Custom bounds: Rp1 from 1 (the study's 0.5) to 12 (the study's 10)."""


# bounds ----------------------------------------------------------------------------------


def test_with_bounds_replaces_only_the_given_parameters():
    study = parameter_space("windkessel")
    space = study.with_bounds(BOUNDS)
    assert space.bounds_dict() == study.bounds_dict() | {"Rp1": [1.0, 12.0], "Rd2": [2.0, 15.0]}
    assert study.bounds_dict()["Rp1"] == [0.5, 10.0]  # the study's space is unchanged
    assert parameter_space("windkessel", BOUNDS) == space
    assert parameter_space("windkessel", space) is space
    x = space.sample(50, seed=2)
    assert x[:, 3].min() >= 1.0 and x[:, 3].max() <= 12.0 and x[:, 3].max() > 10.0


@pytest.mark.parametrize("bounds, message", [
    ({"Rp3": (1, 2), "q": (0, 1)}, "unknown parameters Rp3, q; windkessel parameters are k1, k2"),
    ({"Rp1": (2, 1)}, r"bounds of Rp1 \[2, 1\] must be finite with lower < upper"),
    ({"Rp1": (1, 1)}, "lower < upper"),
    ({"k2": (float("nan"), -10)}, "bounds of k2 .* must be finite"),
    ({"CT1": (0, float("inf"))}, "bounds of CT1 .* must be finite"),
    ({"k1": (0, 1e8)}, "k1 is sampled in log scale, so its lower bound must be positive"),
    ({"k3": (-1, 1e5)}, "k3 is sampled in log scale"),
    ({"Rd1": (1, 2, 3)}, r"bounds of Rd1 must be a pair \[lower, upper\]"),
    ({"Rd1": "ab"}, "must be a pair"),
    ([("k1", (1, 2))], "bounds must be a mapping"),
])
def test_invalid_bounds_are_refused(bounds, message):
    with pytest.raises(ParameterError, match=message):
        parameter_space("windkessel", bounds)


def test_a_space_of_another_model_is_refused():
    with pytest.raises(ParameterError, match="structured-tree parameter space; windkessel needs"):
        parameter_space("windkessel", parameter_space("structured-tree"))


def test_read_bounds(tmp_path):
    path = tmp_path / "bounds.json"
    path.write_text(json.dumps({"k1": [2e6, 5e7], "Rp1": [1, 12]}))
    assert read_bounds(path) == {"k1": (2e6, 5e7), "Rp1": (1.0, 12.0)}
    for text, message in [("{", "is not valid JSON"), ("[1, 2]", "got list"),
                          ('{"k1": [1], "Rp1": [1, "a"], "k2": [-20, -10]}',
                           "entries of k1, Rp1 are not pairs of numbers")]:
        path.write_text(text)
        with pytest.raises(ParameterError, match=message) as info:
            read_bounds(path)
        assert "bounds.json" in str(info.value)
    with pytest.raises(ParameterError, match="cannot read the bounds file"):
        read_bounds(tmp_path / "missing.json")
