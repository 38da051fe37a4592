"""Custom networks and sampling bounds reach the simulator."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from helpers import coarse_windkessel
from hemolib import BoundsError, ParameterError, parameter_space, simulate
from hemolib.network import Network, Vessel, pulmonary_network, study_network
from hemolib.parameters import read_bounds

COARSE = coarse_windkessel()
PARAMS = {"k1": 1e7, "k2": -20, "k3": 1e5, "Rp1": 2, "Rp2": 2, "Rd1": 8, "Rd2": 8,
          "CT1": 0.3, "CT2": 0.3}
BOUNDS = {"Rp1": (1.0, 12.0), "Rd2": (2.0, 15.0)}
"""Custom bounds: Rp1 from 1 (the study's 0.5) to 12 (the study's 10)."""


def longer_rpa() -> Network:
    """The built-in network with the RPA 20 % longer, renamed."""
    mpa, lpa, rpa = pulmonary_network().vessels
    return Network((mpa, lpa, dataclasses.replace(rpa, name="RPA+", length=1.2 * rpa.length)))


# networks --------------------------------------------------------------------------------


def test_a_custom_network_reaches_the_simulator(tmp_path):
    network = longer_rpa()
    path = tmp_path / "net.json"
    network.to_json(path)
    assert Network.from_json(path) == network
    builtin = simulate("windkessel", PARAMS, settings=COARSE)
    custom = simulate("windkessel", PARAMS, settings=COARSE, network=network)
    from_file = simulate("windkessel", PARAMS, settings=COARSE, network=path)
    assert custom.network == network and custom.vessel_names == ("MPA", "LPA", "RPA+")
    assert builtin.network == pulmonary_network()
    assert not np.allclose(custom.pressure, builtin.pressure, rtol=1e-3)
    assert custom.x[2, 2] == pytest.approx(1.2 * builtin.x[2, 2], rel=0.05)
    np.testing.assert_array_equal(from_file.pressure, custom.pressure)
    np.testing.assert_array_equal(from_file.flow, custom.flow)
    custom.to_npz(tmp_path / "r.npz")
    with np.load(tmp_path / "r.npz") as data:
        assert Network.from_dict(json.loads(str(data["network"]))) == network


def test_the_default_network_is_the_builtin_one():
    default = simulate("windkessel", PARAMS, settings=COARSE)
    explicit = simulate("windkessel", PARAMS, settings=COARSE, network=pulmonary_network(),
                        bounds=parameter_space("windkessel"))
    np.testing.assert_array_equal(default.pressure, explicit.pressure)


@pytest.mark.parametrize("vessels", [
    (Vessel("MPA", 4.3, 1.35),),
    (Vessel("MPA", 4.3, 1.35, (1, 2)), Vessel("L", 2.5, 0.9, (3, 4)), Vessel("R", 5.75, 1.1),
     Vessel("L1", 1.0, 0.5), Vessel("L2", 1.0, 0.5)),
    (Vessel("MPA", 4.3, 1.35, (2, 1)), Vessel("L", 2.5, 0.9), Vessel("R", 5.75, 1.1)),
])
def test_a_network_of_another_topology_is_refused(vessels):
    network = Network(vessels)
    with pytest.raises(ParameterError, match="the models need the study's topology: 3 vessels"):
        simulate("windkessel", PARAMS, settings=COARSE, network=network)


@pytest.mark.parametrize("text, message", [
    ("{not json", "is not valid JSON"),
    ('{"vessels": [{"name": "MPA", "radius": 1.0}]}', "KeyError: 'length'"),
    ('{"vessel": []}', "KeyError: 'vessels'"),
    ('[1, 2]', "must be"),
])
def test_a_malformed_network_file_is_named(tmp_path, text, message):
    path = tmp_path / "bad-net.json"
    path.write_text(text)
    with pytest.raises(ParameterError, match=message) as info:
        study_network(path)
    assert "bad-net.json" in str(info.value)
    with pytest.raises(ParameterError, match="bad-net.json"):
        simulate("windkessel", PARAMS, settings=COARSE, network=path)


def test_a_missing_network_file_is_named(tmp_path):
    with pytest.raises(ParameterError, match="cannot read the network file .*missing.json"):
        study_network(tmp_path / "missing.json")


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


def test_simulate_checks_the_custom_bounds():
    inside_study_only = PARAMS | {"Rp1": 0.7}
    simulate("windkessel", inside_study_only, settings=COARSE)
    with pytest.raises(BoundsError, match=r"Rp1 = 0.7 .* outside the sampling bounds \[1, 12\]"):
        simulate("windkessel", inside_study_only, settings=COARSE, bounds=BOUNDS)
    inside_custom_only = PARAMS | {"Rp1": 11.0}
    with pytest.raises(BoundsError, match=r"bounds \[0.5, 10\]"):
        simulate("windkessel", inside_custom_only, settings=COARSE)
    assert simulate("windkessel", inside_custom_only, settings=COARSE, bounds=BOUNDS).converged
