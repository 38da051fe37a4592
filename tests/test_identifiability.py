"""Profile likelihoods: analytic cases, classification, bounds and MLE recovery."""

from __future__ import annotations

import numpy as np
import pytest

from hemolib import parameter_space
from hemolib.emulator import PCAPCE, EmulatorSet
from hemolib.identifiability import (CLASSES, THRESHOLD, EmulatedDesign, confidence_interval,
                                     fit_mle, make_problem, profile, profile_range, rank_warning,
                                     run_study, summary_rows)


class Linear:
    """y = A theta on the box [-50, 50]^P: an exactly Gaussian likelihood."""

    def __init__(self, matrix):
        self.matrix = np.asarray(matrix, dtype=float)
        self.dim = self.matrix.shape[1]
        self.lower = np.full(self.dim, -50.0)
        self.upper = np.full(self.dim, 50.0)

    def evaluate(self, theta):
        return self.matrix @ theta, self.matrix


def test_linear_gaussian_profile_and_interval():
    """For a linear model with unit weights, PL(theta_i) - min = (theta_i - t)^2 / (2 s_i^2)
    with s_i^2 = [(A^T A)^-1]_ii, so the interval is t +- s_i sqrt(chi2_1(0.95))."""
    rng = np.random.default_rng(0)
    a = 10 * rng.normal(size=(40, 3))
    truth = np.array([2.0, -3.0, 4.0])
    data = a @ truth + 0.5 * rng.normal(size=40)
    data += 50.0 - data.mean()  # a positive block mean for the weights
    problem = make_problem(Linear(a), data, [40])
    w = problem.weights[0]
    fit = fit_mle(problem, n_starts=3)
    covariance = np.linalg.inv((a * w).T @ (a * w))
    for i in range(3):
        prof = profile(problem, fit, i, n_points=101)
        analytic = fit.nll + (prof.grid - fit.theta[i]) ** 2 / (2 * covariance[i, i])
        np.testing.assert_allclose(prof.nll, analytic, rtol=1e-6, atol=1e-8)
        interval = confidence_interval(prof)
        half = np.sqrt(2 * THRESHOLD * covariance[i, i])
        grid_step = prof.grid[1] - prof.grid[0]
        assert interval.classification == "identifiable"
        # linear interpolation of a parabola between grid points: error below a grid step^2
        assert interval.lower == pytest.approx(fit.theta[i] - half, abs=grid_step**2)
        assert interval.upper == pytest.approx(fit.theta[i] + half, abs=grid_step**2)


def test_redundant_pair_is_non_identifiable():
    """y depends on theta_0 + theta_1 only: both profiles are flat."""
    a = 20 * np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 1.0], [1.0, 1.0, 3.0], [3.0, 3.0, 1.0]])
    data = a @ np.array([0.3, 0.2, 1.0])
    problem = make_problem(Linear(a), data, [4])
    fit = fit_mle(problem, n_starts=3)
    classes = []
    for i in range(3):
        prof = profile(problem, fit, i, n_points=41)
        classes.append(confidence_interval(prof).classification)
    assert classes[:2] == ["non-identifiable", "non-identifiable"]
    assert classes[2] == "identifiable"
    assert fit.rank == 2


def test_one_sided_profile_is_practically_non_identifiable():
    from hemolib.identifiability import Profile

    grid = np.linspace(0, 1, 11)
    prof = Profile(0, grid, 10 * grid**2, np.zeros((11, 1)), np.ones(11), 0.0, 0.0)
    interval = confidence_interval(prof)
    assert interval.classification == CLASSES[1]
    assert interval.lower is None and interval.upper == pytest.approx(np.sqrt(THRESHOLD / 10), abs=0.01)


def test_profile_range_handles_negative_values_and_bounds():
    assert profile_range(-20.0, -30.0, -10.0) == (-30.0, -10.0)
    assert profile_range(-12.0, -30.0, -10.0) == (-18.0, -10.0)
    assert profile_range(4.0, 0.5, 10.0) == (2.0, 6.0)
    assert profile_range(15.0, 13.8, 18.4) == (13.8, 18.4)
    assert profile_range(2.0, 0.0, 3.0, full=True) == (0.0, 3.0)


@pytest.fixture(scope="module")
def emulated():
    """Emulators of smooth synthetic series, standing in for the fitted PCEs."""
    space = parameter_space("windkessel")
    x = space.sample(800, seed=2)
    u = space.to_unit(x)
    t = np.linspace(0, 1, 32)
    series = {
        "P1": 20 + 5 * u[:, :1] * np.sin(3 * t) + 3 * u[:, 3:4] * t + 2 * u[:, 4:5] * t**2,
        "Q2": 40 + 10 * u[:, 5:6] * np.cos(2 * t) + 4 * u[:, 7:8] * t + u[:, 2:3],
        "Q3": 40 + 8 * u[:, 6:7] * np.cos(2 * t) + 4 * u[:, 8:9] * t ** 2 + u[:, 1:2],
    }
    ems = {q: PCAPCE(space, 5, 3).fit(x, y) for q, y in series.items()}
    return space, EmulatorSet(space, ems, 800, None)


def test_design_model_matches_emulators(emulated):
    space, ems = emulated
    design = EmulatedDesign(ems, ("P1", "Q2", "Q3"))
    x = space.sample(3, seed=5)
    for row in x:
        values, jac = design.evaluate(space.to_theta(row))
        np.testing.assert_allclose(design.values(space.to_theta(row)), values, rtol=1e-12)
        expected, jacobians = ems.jacobian(row[None])
        np.testing.assert_allclose(values, np.concatenate([expected[q][0] for q in design.outputs]),
                                   rtol=1e-12)
        np.testing.assert_allclose(jac, np.concatenate([jacobians[q][0] for q in design.outputs]),
                                   rtol=1e-10, atol=1e-12)


def test_mle_recovers_truth_for_d3_subset_c(emulated):
    """Emulator-generated data, Windkessel subset (c): the free k3, Rp2, Rd2, CT2 to 1e-6."""
    space, ems = emulated
    truth = space.sample(1, seed=8)[0]
    theta_true = space.to_theta(truth)
    design = EmulatedDesign(ems, ("P1", "Q2", "Q3"))
    data, _ = design.evaluate(theta_true)
    fixed = [space.index(n) for n in ("k1", "k2", "Rp1", "Rd1", "CT1")]
    problem = make_problem(design, data, design.block_sizes, fixed=fixed, theta_fixed=theta_true)
    fit = fit_mle(problem, n_starts=5, seed=1)
    free = problem.free
    np.testing.assert_allclose(fit.theta[free], theta_true[free], rtol=1e-6)


def test_study_profiles_stay_in_bounds_and_summarise(emulated):
    space, ems = emulated
    truth = space.to_theta(space.sample(1, seed=3)[0])
    data = {q: v[0] for q, v in ems.predict(space.from_theta(truth)[None]).items()}
    with pytest.warns(UserWarning, match="flat by construction"):
        results = run_study(ems, data, designs=("D1", "P1+Q2"), subsets={"a": (), "x": ("k1", "k2")},
                            true_theta=truth, n_points=21, n_starts=2, progress=False)
    lo, hi = space.theta_bounds.T
    for result in results:
        for prof in result.profiles.values():
            finite = np.isfinite(prof.theta).all(axis=1)
            assert np.all(prof.theta[finite] >= lo - 1e-12) and np.all(prof.theta[finite] <= hi + 1e-12)
            assert np.all(prof.grid >= lo[prof.index]) and np.all(prof.grid <= hi[prof.index])
    rows = summary_rows(results, space, dataset=7)
    assert len(rows) == 9 + 7 + 9 + 7
    assert {r["class"] for r in rows} <= set(CLASSES)
    row = rows[0]
    assert row["dataset"] == 7 and row["design"] == "D1" and row["param"] == "k1"
    assert row["range"] == pytest.approx([1e6, 1e8])  # natural units: ln k1 spans its bounds


def test_rank_warning():
    assert rank_warning(9, 5, "D1") and rank_warning(4, 15, "D3") is None
