"""Re-evaluating profiles with a simulator, here a cheap stand-in: the emulators themselves."""

from __future__ import annotations

import numpy as np
import pytest

from hemolib import parameter_space
from hemolib.emulator import PCAPCE, EmulatorSet
from hemolib.identifiability import EmulatedDesign, ProfileOptions, run_study
from hemolib.identifiability.simulated import pde_profiles
from hemolib.simulator_check import compare, profile_points, reevaluate


@pytest.fixture(scope="module")
def study():
    space = parameter_space("structured-tree")
    x = space.sample(300, seed=4)
    u = space.to_unit(x)
    t = np.linspace(0, 1, 32)
    series = {"P1": 20 + 4 * u[:, 2:3] * np.sin(3 * t) + 2 * u[:, 3:4] * t + u[:, 5:6] * t**2,
              "Q2": 30 + 5 * u[:, 3:4] * np.cos(t) + u[:, 2:3] * t,
              "Q3": 30 + 3 * u[:, 5:6] * np.cos(2 * t) + u[:, 0:1] * t}
    series["A2"] = series["Q2"] / 10
    series["A3"] = series["Q3"] / 10
    ems = EmulatorSet(space, {q: PCAPCE(space, 5, 2).fit(x, y) for q, y in series.items()})
    truth = space.sample(1, seed=9)
    data = {q: v[0] for q, v in ems.predict(truth).items()}
    results = run_study(ems, data, designs=("D1", "D3"), subsets={"d": ("k1", "k2", "rmin", "beta")},
                        start_at_truth=True, truth=space.to_theta(truth[0]), options=ProfileOptions(n_points=11),
                        n_starts=2, progress=False)
    return space, ems, data, results


def test_stand_in_simulator_reproduces_the_emulator_profiles(study):
    space, ems, data, results = study
    calls = []

    def simulate_table(params):
        calls.append(len(params))
        return ems.predict(params)

    simulated = reevaluate(results, space, data, simulate_table)
    assert len(calls) == 1  # one ensemble for all designs and parameters
    for result in results:
        for index, prof in result.profiles.items():
            sim = simulated[result.design][index]
            np.testing.assert_allclose(sim.grid, prof.grid)
            np.testing.assert_allclose(sim.nll, prof.nll, rtol=1e-9, atol=1e-9)
    summary = compare({r.design: r.profiles for r in results}, simulated, space)
    assert set(summary) == {"D1", "D3"} and set(summary["D3"]) == {"k3", "alpha", "lrr"}
    for design in summary.values():
        for entry in design.values():
            assert entry["agree"] and entry["max_abs_diff_dnll"] < 1e-8
            for e, m in zip(entry["emulator_ci"], entry["simulator_ci"]):
                assert (e is None and m is None) or e == pytest.approx(m, rel=1e-9)


def test_stride_and_failed_simulations(study):
    space, ems, data, results = study
    points = profile_points(results, stride=4)
    assert len(points) < len(profile_points(results, stride=1))

    def failing(params):
        out = ems.predict(params)
        for q in out:
            out[q][::3] = np.nan  # every third simulation fails
        return out

    simulated = reevaluate(results, space, data, failing, stride=4)
    for design, profiles in simulated.items():
        for index, sim in profiles.items():
            prof = next(r for r in results if r.design == design).profiles[index]
            centre = int(np.argmin(np.abs(prof.grid - prof.mle)))
            assert prof.grid[centre] in sim.grid  # the MLE's grid point is always kept
            assert sim.grid.size <= -(-prof.grid.size // 4) + 1
        assert any(np.isnan(sim.nll).any() for sim in profiles.values())  # failures kept as NaN
    summary = compare({r.design: r.profiles for r in results}, simulated, space)
    assert all(e["simulator_class"] in ("identifiable", "practically non-identifiable",
                                        "non-identifiable")
               for d in summary.values() for e in d.values())


class StandIn:
    """The emulated design with the interface of a simulated one."""

    def __init__(self, emulators, outputs):
        self.design = EmulatedDesign(emulators, outputs)
        self.dim, self.lower, self.upper = self.design.dim, self.design.lower, self.design.upper
        self.simulations = 0

    def values(self, theta):
        self.simulations += 1
        return self.design.values(theta)

    def jacobian(self, theta, columns):
        return self.design.evaluate(theta)[1][:, list(columns)]


def test_pde_profiles_of_a_stand_in_simulator_match_the_emulator_profiles(study):
    """Profiling the emulators as if they were the simulator gives the emulator profiles:
    the same classes, each closed end within 10 % of the interval's width (the summary's
    criterion) and in fact within 1 %."""
    space, ems, data, results = study
    pde = pde_profiles(results, data, n_points=15, progress=False,
                       simulator=lambda model, outputs, settings: StandIn(ems, outputs))
    summary = compare({r.design: r.profiles for r in results},
                      reevaluate(results, space, data, ems.predict), space, pde)
    for result in results:
        for index, prof in result.profiles.items():
            mine = pde[result.design][index]
            assert mine.simulations > 0
            entry = summary[result.design][space.names[index]]
            assert entry["agree_pde"] and entry["pde_class"] == prof.interval.classification
            assert all(e in (None, True) for e in entry["ends_within"])
            for e, p in ((prof.interval.lower, mine.interval.lower),
                         (prof.interval.upper, mine.interval.upper)):
                assert (e is None) == (p is None)
                if e is not None:
                    assert abs(e - p) <= 0.01 * (prof.grid[-1] - prof.grid[0])
