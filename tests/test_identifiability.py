"""Profile likelihoods: analytic cases, nonlinear and multimodal problems, repair, intervals,
classification, quality checks, files and studies with known answers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import least_squares

from hemolib import parameter_space
from hemolib.emulator import PCAPCE, EmulatorSet
from hemolib.errors import HemolibError, IdentifiabilityError
from hemolib.identifiability import (CLASSES, THRESHOLD, EmulatedDesign, Fit, Problem,
                                     ProfileOptions, check_profile, find_jumps, fit_mle,
                                     load_studies, make_problem, profile, profile_problem,
                                     local_fit, profile_range, rank_warning, restrict_profile,
                                     run_study, save_studies, summary_rows)
from hemolib.identifiability.optimize import least_squares_fit

PLAIN_WALK = ProfileOptions(probe_every=0, n_screen=0, n_seeds=0, max_rounds=0)
"""Only the warm-started walk, without any repair."""


class Model:
    """A Python model (values and Jacobian of theta) on a box."""

    def __init__(self, function, lower, upper):
        self.function = function
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.dim = self.lower.size

    def evaluate(self, theta):
        return self.function(np.asarray(theta, dtype=float))


def linear(matrix, bound=50.0):
    """y = A theta on [-bound, bound]^P: an exactly Gaussian likelihood."""
    matrix = np.asarray(matrix, dtype=float)
    p = matrix.shape[1]
    return Model(lambda theta: (matrix @ theta, matrix), np.full(p, -bound), np.full(p, bound))


def unit_problem(model, n_data):
    """Residuals (0 - values) with unit weights: -LL = |values|^2 / 2."""
    return Problem(model, np.zeros(n_data), np.eye(n_data), np.arange(model.dim), np.zeros(model.dim))


def two_branch(eps=1.0, delta=0.05):
    """-LL = [(b^2 - 1)^2 + eps (b - a)^2 + delta (a - 1)^2] / 2 over a, b in [-2, 2].

    For fixed a the nuisance b has two valleys near +1 and -1; the one nearer a is lower,
    and the valley at +1 vanishes for a < -0.27. The profile of a is continuous with a
    kink at a = 0, but a walk from the MLE (a = b = 1) stays in the +1 valley past the
    kink and falls into the other when it vanishes: a jump.
    """
    root_eps, root_delta = np.sqrt(eps), np.sqrt(delta)

    def function(theta):
        a, b = theta
        values = -np.array([b * b - 1, root_eps * (b - a), root_delta * (a - 1)])
        jac = -np.array([[0.0, 2 * b], [-root_eps, root_eps], [root_delta, 0.0]])
        return values, jac

    return Model(function, [-2.0, -2.0], [2.0, 2.0])


def brute_profile(problem, index, grid, n_starts=40, seed=0):
    """Independent profile: at each value the best of scipy least_squares from many starts."""
    others = problem.free[problem.free != index]
    lo, hi = problem.model.lower[others], problem.model.upper[others]
    rng = np.random.default_rng(seed)
    nll, thetas = [], []
    for value in grid:
        best = (np.inf, None)
        for x0 in lo + (hi - lo) * rng.random((n_starts, others.size)):
            theta = problem.theta_fixed.copy()
            theta[index] = value
            sub = problem.with_free(others, theta)
            result = least_squares(sub.residuals, x0, jac=sub.jacobian, bounds=(lo, hi),
                                   xtol=1e-14, ftol=1e-14, gtol=1e-14)
            if result.cost < best[0]:
                best = (result.cost, sub.full(result.x))
        nll.append(best[0])
        thetas.append(best[1])
    return np.array(nll), np.array(thetas)


# --- analytic and nonlinear problems ---------------------------------------------------


@pytest.mark.parametrize("share_within_round", [True, False])
def test_linear_gaussian_interval_ends_are_analytic(share_within_round):
    """For y = A theta with unit weights, PL(theta_i) - min = (theta_i - t)^2 / (2 s_i^2) with
    s_i^2 = [(A^T A)^-1]_ii: the interval is t +- s_i sqrt(2 delta), to 1e-6 (rounds whose
    paths share their solutions at once or only after the round)."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(40, 3))
    data = a @ np.array([2.0, -3.0, 4.0]) + 0.5 * rng.normal(size=40)
    problem = Problem(linear(a), data, np.eye(40), np.arange(3), np.zeros(3))
    fit = fit_mle(problem, n_starts=3)
    covariance = np.linalg.inv(a.T @ a)
    result = profile_problem(problem, fit, options=ProfileOptions(
        n_points=21, share_within_round=share_within_round))
    for i, prof in result.profiles.items():
        finite = np.isfinite(prof.nll)
        analytic = fit.nll + (prof.grid[finite] - fit.theta[i]) ** 2 / (2 * covariance[i, i])
        np.testing.assert_allclose(prof.nll[finite], analytic, rtol=1e-8, atol=1e-8)
        half = np.sqrt(2 * THRESHOLD * covariance[i, i])
        assert prof.interval.classification == "identifiable"
        assert prof.interval.lower == pytest.approx(fit.theta[i] - half, abs=1e-6)
        assert prof.interval.upper == pytest.approx(fit.theta[i] + half, abs=1e-6)
        assert prof.interval.contains(fit.theta[i]) and not prof.interval.disjoint


def test_nonlinear_profile_points_are_conditional_optima():
    """y = A exp(-b t) + c: every point equals an independent multistart least_squares
    (-LL to 1e-8 relative, parameters to 1e-5)."""
    t = np.linspace(0, 5, 30)

    def function(theta):
        amplitude, rate, offset = theta
        e = np.exp(-rate * t)
        return amplitude * e + offset, np.column_stack([e, -amplitude * t * e, np.ones_like(t)])

    model = Model(function, [0.1, 0.05, -2.0], [5.0, 3.0, 2.0])
    data = function(np.array([2.0, 0.7, 0.5]))[0] + 0.02 * np.random.default_rng(1).normal(size=t.size)
    problem = Problem(model, data, 10.0 * np.eye(t.size), np.arange(3), np.zeros(3))
    fit = fit_mle(problem, n_starts=5)
    for index in range(3):
        prof = profile(problem, fit, index, ProfileOptions(n_points=9))
        assert np.isfinite(prof.nll).all()
        nll, thetas = brute_profile(problem, index, prof.grid, n_starts=30)
        np.testing.assert_allclose(prof.nll, nll, rtol=1e-8)
        np.testing.assert_allclose(prof.theta, thetas, rtol=1e-5, atol=1e-5)


def test_two_branch_valley_plain_walk_jumps_robust_profile_does_not():
    problem = unit_problem(two_branch(), 3)
    fit = fit_mle(problem, n_starts=6)
    assert fit.theta == pytest.approx([1.0, 1.0], abs=1e-6) and fit.nll == pytest.approx(0, abs=1e-12)
    plain = profile(problem, fit, 0, dataclasses.replace(PLAIN_WALK, n_points=81))
    assert find_jumps(plain.grid, plain.nll).size >= 1  # the walk falls from one valley into the other
    robust = profile(problem, fit, 0, ProfileOptions(n_points=81))
    assert robust.jumps().size == 0
    nll, _ = brute_profile(problem, 0, robust.grid, n_starts=20)
    np.testing.assert_allclose(robust.nll, nll, rtol=1e-7, atol=1e-10)
    # the walk overstates the profile where it follows the wrong valley
    shared = np.isin(plain.grid, robust.grid)
    assert np.max(plain.nll[shared] - robust.nll[np.isin(robust.grid, plain.grid)]) > 0.1


@pytest.mark.parametrize("share_within_round", [True, False])
def test_non_global_mle_is_replaced_and_says_so(share_within_round):
    problem = unit_problem(two_branch(), 3)
    x, nll = least_squares_fit(problem, np.array([-1.0, -1.0]))  # the poorer valley's optimum
    poor = Fit(problem.full(x), nll, True, 1, np.append(problem.full(x), nll)[None], 2)
    assert nll > 0.01
    result = profile_problem(problem, poor, options=ProfileOptions(
        n_points=21, share_within_round=share_within_round))
    assert result.replaced >= 1
    assert result.fit.nll == pytest.approx(0.0, abs=1e-10)
    assert result.fit.theta == pytest.approx([1.0, 1.0], abs=1e-6)
    assert all(p.mle_replaced and p.nll_mle == pytest.approx(0.0, abs=1e-10)
               for p in result.profiles.values())


def test_profile_minimum_away_from_supplied_mle_gives_the_right_interval():
    """A supplied 'MLE' 5 standard errors off (its -LL above the threshold): the interval
    comes from the profile's own minimum."""
    rng = np.random.default_rng(2)
    a = rng.normal(size=(30, 2))
    data = a @ np.array([1.0, 2.0]) + 0.3 * rng.normal(size=30)
    problem = Problem(linear(a, 20.0), data, np.eye(30), np.arange(2), np.zeros(2))
    best = fit_mle(problem, n_starts=2)
    s = np.sqrt(np.linalg.inv(a.T @ a)[0, 0])
    off = best.theta + np.array([5 * s, 0.0])
    supplied = Fit(off, problem.nll(off), True, 1, np.append(off, problem.nll(off))[None], 2)
    assert supplied.nll - best.nll > THRESHOLD
    prof = profile(problem, supplied, 0, ProfileOptions(n_points=31))
    half = np.sqrt(2 * THRESHOLD) * s
    assert prof.interval.classification == "identifiable"
    assert prof.interval.lower == pytest.approx(best.theta[0] - half, abs=1e-6)
    assert prof.interval.upper == pytest.approx(best.theta[0] + half, abs=1e-6)


def test_redundant_pair_is_non_identifiable_and_rank_two():
    """y depends on theta_0 + theta_1 = 0 only: both profiles are flat over the bounds, where
    the other can always compensate."""
    a = 20 * np.array([[1.0, 1.0, 0.0], [2.0, 2.0, 1.0], [1.0, 1.0, 3.0], [3.0, 3.0, 1.0]])
    problem = make_problem(linear(a), a @ np.array([0.3, -0.3, 1.0]), [4])
    fit = fit_mle(problem, n_starts=3)
    result = profile_problem(problem, fit, options=ProfileOptions(n_points=11))
    classes = [result.profiles[i].interval.classification for i in range(3)]
    assert classes == ["non-identifiable", "non-identifiable", "identifiable"]
    assert result.profiles[0].interval.open_lower == "range end" == result.profiles[0].interval.open_upper
    assert fit.rank == 2


def test_one_sided_profile_is_practically_non_identifiable():
    """y = theta^3 near theta = 0 on [0, 2]: flat towards the lower bound, steep above."""
    model = Model(lambda th: (np.array([5 * th[0] ** 3]), np.array([[15 * th[0] ** 2]])), [0.0], [2.0])
    problem = Problem(model, np.array([0.0]), np.eye(1), np.arange(1), np.zeros(1))
    fit = Fit(np.array([0.0]), 0.0, True, 1, np.zeros((1, 2)), 1)
    prof = profile(problem, fit, 0, ProfileOptions(n_points=21))
    assert prof.interval.classification == CLASSES[1]
    assert prof.interval.lower is None and prof.interval.open_lower == "range end"
    assert prof.interval.upper == pytest.approx((2 * THRESHOLD / 25) ** (1 / 6), rel=1e-7)


def test_failed_fits_next_to_a_crossing_leave_the_end_open_and_flagged():
    """-LL = 2 (theta - c)^2, the model failing for theta in (1.5, 3): the crossings are at
    c +- 0.98."""
    def problem_centred_at(c):
        def function(theta):
            if 1.5 < theta[0] < 3.0:
                return np.full(4, np.nan), np.full((4, 1), np.nan)
            return np.full(4, theta[0] - c), np.ones((4, 1))

        fit = Fit(np.array([c]), 0.0, True, 1, np.zeros((1, 2)), 1)
        return unit_problem(Model(function, [-5.0], [5.0]), 4), fit

    half = np.sqrt(THRESHOLD / 2)
    prof = profile(*problem_centred_at(0.0), 0, ProfileOptions(n_points=41))
    assert prof.interval.lower == pytest.approx(-half, abs=1e-6)
    assert prof.interval.upper == pytest.approx(half, abs=1e-6)
    assert prof.failed > 0  # the gap is away from the crossings
    prof = profile(*problem_centred_at(1.0), 0, ProfileOptions(n_points=41))  # upper one in the gap
    assert prof.interval.lower == pytest.approx(1 - half, abs=1e-6)
    assert prof.interval.upper is None and prof.interval.open_upper == "failed fits"
    assert prof.interval.classification == CLASSES[1]


def test_every_fit_failing_is_a_clear_error():
    model = Model(lambda th: (np.full(3, np.nan), np.full((3, 2), np.nan)), [0.0, 0.0], [1.0, 1.0])
    problem = unit_problem(model, 3)
    fit = Fit(np.array([0.5, 0.5]), 0.0, True, 1, np.zeros((1, 3)), 2)
    with pytest.raises(IdentifiabilityError, match="every fit of the profile"):
        profile(problem, fit, 0, ProfileOptions(n_points=5))
    with pytest.raises(IdentifiabilityError, match="not free"):
        profile(problem.with_free(np.array([1]), fit.theta), fit, 0)


def test_corrupted_point_is_flagged_by_check_profile():
    problem = unit_problem(two_branch(), 3)
    fit = fit_mle(problem, n_starts=4)
    prof = profile(problem, fit, 0, ProfileOptions(n_points=21))
    assert check_profile(problem, prof, every=1).largest < 1e-6
    k = 15
    theta, nll = prof.theta.copy(), prof.nll.copy()
    theta[k, 1] = -theta[k, 1] + 0.3  # into the other valley, off its optimum
    nll[k] = problem.nll(theta[k])
    corrupted = dataclasses.replace(prof, theta=theta, nll=nll)
    check = check_profile(problem, corrupted, every=1)
    assert check.improvement[list(check.points).index(k)] > 0.01
    assert check.largest == pytest.approx(nll[k] - prof.nll[k], rel=1e-6)


def test_profile_range_handles_negative_values_and_bounds():
    assert profile_range(-20.0, -30.0, -10.0, "study") == (-30.0, -10.0)
    assert profile_range(-12.0, -30.0, -10.0, "study") == (-18.0, -10.0)
    assert profile_range(4.0, 0.5, 10.0, "study") == (2.0, 6.0)
    assert profile_range(15.0, 13.8, 18.4, "study") == (13.8, 18.4)
    assert profile_range(2.0, 0.0, 3.0) == (0.0, 3.0)
    with pytest.raises(IdentifiabilityError, match="unknown profile range"):
        profile_range(2.0, 0.0, 3.0, "window")
    with pytest.raises(IdentifiabilityError, match="n_points"):
        ProfileOptions(n_points=2)


def test_restricted_profile_equals_the_study_window_profile():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(30, 2))
    data = a @ np.array([3.0, 2.0]) + 2.0 * rng.normal(size=30)
    problem = Problem(linear(a, 10.0), data, np.eye(30), np.arange(2), np.zeros(2))
    fit = fit_mle(problem, n_starts=2)
    whole = profile(problem, fit, 0, ProfileOptions(n_points=21))
    lo, hi = profile_range(fit.theta[0], -10.0, 10.0, "study")
    window = restrict_profile(problem, whole, lo, hi)
    direct = profile(problem, fit, 0, ProfileOptions(range="study", n_points=21))
    assert window.range == direct.range == "study"
    assert window.grid[0] == pytest.approx(lo) and window.grid[-1] == pytest.approx(hi)
    for end in ("lower", "upper"):
        a_end, b_end = getattr(window.interval, end), getattr(direct.interval, end)
        assert (a_end is None and b_end is None) or a_end == pytest.approx(b_end, abs=1e-6)
    assert window.interval.classification == direct.interval.classification


def test_find_jumps_on_refined_grids():
    grid = np.array([0.0, 1.0, 2.0, 2.1, 3.0, 4.0])
    assert find_jumps(grid, grid ** 2).size == 0  # steep, but no step steeper than both neighbours
    jumped = np.array([1.0, 1.01, 1.02, 1.03, 0.5, 0.51])  # a flat profile falling by 0.53
    assert find_jumps(grid, jumped).tolist() == [3]
    assert find_jumps(grid, np.array([1.0, 1.01, 1.02, 1.03, 0.99, 1.0])).size == 0  # below 0.05
    with_nan = jumped.copy()
    with_nan[1] = np.nan
    assert find_jumps(grid, with_nan).tolist() == [3]


def test_rank_warning():
    assert rank_warning(9, 5, "D1") and rank_warning(4, 15, "D3") is None


# --- emulated designs ---------------------------------------------------------------


@pytest.fixture(scope="module")
def emulated():
    """Degree-3 emulators of series with a known structure over the Windkessel space.

    P1 depends on k1 (u0) linearly and on CT2 (u8) through ((u8 + 1) / 2)^3; Q2 on Rp1
    (u3); Q3 on Rd1 and Rd2 (u5, u6) through their sum only; nothing on the others.
    """
    space = parameter_space("windkessel")
    x = space.sample(600, seed=2)
    u = space.to_unit(x)
    t = np.linspace(0, 1, 32)
    series = {
        "P1": 20 + 5 * u[:, :1] * np.sin(3 * t) + 400 * ((u[:, 8:9] + 1) / 2) ** 3 * t,
        "Q2": 40 + 10 * u[:, 3:4] * np.cos(2 * t),
        "Q3": 40 + 8 * (u[:, 5:6] + u[:, 6:7]) * np.cos(2 * t),
        "A2": 3 + 0.1 * u[:, 3:4] * t,
        "A3": 4 + 0.1 * u[:, 5:6] * t,
    }
    ems = {q: PCAPCE(space, 5, 3).fit(x, y) for q, y in series.items()}
    return space, EmulatorSet(space, ems)


def test_design_model_matches_emulators(emulated):
    space, ems = emulated
    design = EmulatedDesign(ems, ("P1", "Q2", "Q3"))
    x = space.sample(3, seed=5)
    expected, jacobians = ems.jacobian(x)
    np.testing.assert_allclose(design.values_many(space.to_theta(x)),
                               np.hstack([expected[q] for q in design.outputs]), rtol=1e-12)
    for n, row in enumerate(x):
        values, jac = design.evaluate(space.to_theta(row))
        np.testing.assert_allclose(design.values(space.to_theta(row)), values, rtol=1e-12)
        np.testing.assert_allclose(values, np.concatenate([expected[q][n] for q in design.outputs]),
                                   rtol=1e-12)
        np.testing.assert_allclose(jac, np.concatenate([jacobians[q][n] for q in design.outputs]),
                                   rtol=1e-10, atol=1e-12)
    assert not design.outside_training(space.to_theta(x)).any()  # no filter was applied


def test_held_values_equal_the_batch_values_and_reuse_their_points(emulated):
    """The series with parameter 4 held at a value, from parts kept per point, equal
    values_many at every value; points met before are not evaluated again."""
    space, ems = emulated
    design = EmulatedDesign(ems, ("P1", "Q2", "Q3"))
    held = design.held(4)
    rows = space.to_theta(space.sample(30, seed=6))
    lo, hi = space.theta_bounds[4]
    for value in np.linspace(lo, hi, 5):
        rows[:, 4] = value
        np.testing.assert_allclose(held.values(rows), design.values_many(rows), rtol=1e-12,
                                   atol=1e-12)
    assert len(held._parts) == 30  # the 30 points' parts, computed once
    mixed = rows.copy()
    mixed[0, 4] = lo
    with pytest.raises(HemolibError, match="share the held parameter"):
        held.values(mixed)


def test_problem_residuals_by_the_compiled_kernel_match_the_model(emulated):
    """Problem.residuals and .jacobian (compiled kernels) equal W (y - M) and -W dM/dtheta'
    computed from the model's own evaluate, for a dense whitening and some fixed parameters."""
    space, ems = emulated
    design = EmulatedDesign(ems, ("P1", "Q2", "Q3"))
    rng = np.random.default_rng(4)
    theta = space.to_theta(space.sample(1, seed=9)[0])
    data = design.values(theta) + rng.normal(size=96)
    whitening = np.tril(rng.normal(size=(96, 96))) * 0.1 + np.eye(96)
    problem = make_problem(design, data, design.block_sizes, fixed=[1, 4], theta_fixed=theta,
                           whitening=whitening)
    x = theta[problem.free] + 0.01
    values, jac = design.evaluate(problem.full(x))
    np.testing.assert_allclose(problem.residuals(x), whitening @ (data - values), rtol=1e-10,
                               atol=1e-10)
    np.testing.assert_allclose(problem.jacobian(x), -whitening @ jac[:, problem.free], rtol=1e-10,
                               atol=1e-10)


def test_compiled_fit_matches_scipy(emulated):
    """The compiled Levenberg-Marquardt of emulated designs and scipy's least_squares reach
    the same optimum from the same nearby start."""
    space, ems = emulated
    design = EmulatedDesign(ems, ("P1", "Q2", "Q3"))
    truth = space.to_theta(space.sample(1, seed=8)[0])
    data = design.values(truth) + 0.05 * np.random.default_rng(3).normal(size=96)
    problem = make_problem(design, data, design.block_sizes)
    start = truth + 0.02 * (design.upper - design.lower)
    result = local_fit(problem, start)
    x = result.theta[problem.free]
    x_ref, nll_ref = least_squares_fit(problem, start)
    assert result.status.converged and result.status.reason == "converged"
    assert result.nll == pytest.approx(nll_ref, abs=1e-7)  # -LL matters in absolute terms (thresholds)
    identified = [0, 3, 8]  # k1, Rp1, CT2 (the others are flat or only summed)
    np.testing.assert_allclose(x[identified], x_ref[identified], atol=1e-4)


def test_mle_recovers_truth_for_d3_subset_c(emulated):
    """Emulator-generated data, Windkessel subset (c): the free k3, Rp2, Rd2, CT2 fit to 1e-6."""
    space, ems = emulated
    truth = space.to_theta(space.sample(1, seed=8)[0])
    design = EmulatedDesign(ems, ("P1", "Q2", "Q3"))
    fixed = [space.index(n) for n in ("k1", "k2", "Rp1", "Rd1", "CT1")]
    problem = make_problem(design, design.values(truth), design.block_sizes, fixed=fixed,
                           theta_fixed=truth)
    fit = fit_mle(problem, n_starts=5, seed=1)
    for name in ("Rd2", "CT2"):  # the free parameters the series depend on
        i = space.index(name)
        assert fit.theta[i] == pytest.approx(truth[i], rel=1e-6)
    assert fit.nll < 1e-12


@pytest.fixture(scope="module")
def known_study(emulated):
    space, ems = emulated
    u = space.to_unit(space.sample(1, seed=3))[0]
    u[5], u[6], u[8] = 0.4, -0.4, -0.8  # Rd1 + Rd2 compensable over both bounds; CT2 in the flat part
    truth = space.unit_to_theta(u)
    data = {q: v[0] for q, v in ems.predict(space.from_theta(truth)[None]).items()}
    results = run_study(ems, data, designs=("D3",), subsets={"a": (), "c": ("k1", "k2", "Rp1", "Rd1", "CT1")},
                        truth=truth, start_at_truth=True, options=ProfileOptions(n_points=15, check_every=5),
                        n_starts=3, progress=False)
    return space, ems, truth, results


def test_study_with_a_known_answer(known_study):
    space, ems, truth, results = known_study
    full = next(r for r in results if r.subset == "a")
    classes = {space.names[i]: p.interval.classification for i, p in full.profiles.items()}
    assert classes == {"k1": "identifiable", "k2": "non-identifiable", "k3": "non-identifiable",
                       "Rp1": "identifiable", "Rp2": "non-identifiable", "Rd1": "non-identifiable",
                       "Rd2": "non-identifiable", "CT1": "non-identifiable",
                       "CT2": "practically non-identifiable"}
    assert full.fit.rank == 4  # k1, Rp1, Rd1 + Rd2, CT2
    for i, prof in full.profiles.items():
        assert prof.interval.contains(truth[i])  # noise-free data from the model itself
        assert prof.check < 0.01 and prof.jumps().size == 0
    reduced = next(r for r in results if r.subset == "c")
    assert {space.names[i] for i in reduced.profiles} == {"k3", "Rp2", "Rd2", "CT2"}
    assert reduced.profiles[space.index("Rd2")].interval.classification == "identifiable"


def test_a_problem_with_independent_rounds_has_the_same_profiles_in_any_process(emulated):
    """Rounds whose paths see only the earlier rounds' solutions: the one problem's paths run
    on a process pool or in this process with the same result, bit for bit, and the known
    answer's classes."""
    import concurrent.futures as cf

    space, ems = emulated
    u = space.to_unit(space.sample(1, seed=3))[0]
    u[5], u[6], u[8] = 0.4, -0.4, -0.8
    truth = space.unit_to_theta(u)
    data = {q: v[0] for q, v in ems.predict(space.from_theta(truth)[None]).items()}
    options = ProfileOptions(n_points=15, max_rounds=3, share_within_round=False)

    def study(executor):
        (result,) = run_study(ems, data, designs=("D3",), subsets={"a": ()}, truth=truth,
                              start_at_truth=True, options=options, n_starts=3,
                              executor=executor, progress=False)
        return result

    here = study(None)
    with cf.ProcessPoolExecutor(2) as pool:
        pooled = study(pool)
    for i, prof in here.profiles.items():
        np.testing.assert_array_equal(prof.grid, pooled.profiles[i].grid)
        np.testing.assert_array_equal(prof.nll, pooled.profiles[i].nll)
        assert prof.interval == pooled.profiles[i].interval
    classes = {space.names[i]: p.interval.classification for i, p in here.profiles.items()}
    assert classes["k1"] == classes["Rp1"] == "identifiable"
    assert classes["Rd1"] == classes["Rd2"] == "non-identifiable"  # only their sum counts
    for i, prof in here.profiles.items():
        assert prof.interval.contains(truth[i])


def test_study_profiles_stay_in_bounds_and_summarise(known_study):
    space, _, _, results = known_study
    lo, hi = space.theta_bounds.T
    for result in results:
        for prof in result.profiles.values():
            finite = np.isfinite(prof.theta).all(axis=1)
            assert np.all(prof.theta[finite] >= lo - 1e-12) and np.all(prof.theta[finite] <= hi + 1e-12)
            assert prof.grid[0] == pytest.approx(lo[prof.index]) and prof.grid[-1] == pytest.approx(hi[prof.index])
            assert np.all(np.diff(prof.grid) > 0)
    rows = summary_rows(results, space, dataset=7)
    assert len(rows) == 9 + 4
    row = rows[0]
    assert row["dataset"] == 7 and row["design"] == "D3" and row["param"] == "k1"
    assert row["range"] == pytest.approx([1e6, 1e8]) and row["profile_range"] == "bounds"
    assert row["fixed_at"] == "none"  # subset (a) fixes nothing
    assert rows[-1]["subset"] == "c" and rows[-1]["fixed_at"] == "full fit"
    assert set(row["quality"]) == {"points", "failed", "repaired", "at_bound", "outside_training",
                                   "jumps", "check", "mle_replaced"}
    assert {r["class"] for r in rows} <= set(CLASSES)


def test_save_and_load_round_trip_every_field(known_study, tmp_path):
    space, ems, _, results = known_study
    path = tmp_path / "profiles.npz"
    save_studies(path, {4: results}, space, config={"note": "test"})
    loaded = load_studies(path, ems)[4]
    assert len(loaded) == len(results)
    for a, b in zip(results, loaded):
        for name in ("design", "subset", "fixed", "max_rank", "fixed_at", "replaced"):
            assert getattr(a, name) == getattr(b, name)
        for name in ("theta", "starts"):
            np.testing.assert_array_equal(getattr(a.fit, name), getattr(b.fit, name))
        for name in ("nll", "success", "status", "rank"):
            assert getattr(a.fit, name) == getattr(b.fit, name)
        for name in ("data", "whitening", "free", "theta_fixed"):
            np.testing.assert_array_equal(getattr(a.problem, name), getattr(b.problem, name))
        assert a.profiles.keys() == b.profiles.keys()
        for i, p in a.profiles.items():
            q = b.profiles[i]
            for field in dataclasses.fields(p):
                x, y = getattr(p, field.name), getattr(q, field.name)
                if isinstance(x, np.ndarray):
                    np.testing.assert_array_equal(x, y)
                elif isinstance(x, float) and np.isnan(x):
                    assert np.isnan(y)
                else:
                    assert x == y, field.name
        # the rebuilt problem evaluates like the original
        theta = a.fit.theta[a.problem.free]
        assert b.problem.nll(theta) == pytest.approx(a.problem.nll(theta), rel=1e-12)


CACHED_FIT = """
from pathlib import Path
import numpy as np
from hemolib.datasets import load_dataset
from hemolib.emulator import fit_emulators
from hemolib.identifiability import EmulatedDesign, make_problem
from hemolib.identifiability.models import _expansion_fit
from hemolib.identifiability.optimize import compiled_lm

train = load_dataset(Path({data!r}) / "train.npz")
design = EmulatedDesign(fit_emulators(train, ("P1",), degree=2), ("P1",))
theta = design.space.theta_bounds.mean(axis=1)
problem = make_problem(design, design.values(theta), (32,), whitening=np.eye(32))
compiled_lm(problem, theta[problem.free] + 0.01)
print(sum(_expansion_fit.stats.cache_hits.values()), sum(_expansion_fit.stats.cache_misses.values()))
"""


def test_a_new_process_loads_the_compiled_fit_from_numba_cache():
    """The compiled optimiser of an emulated model is one cached function (its kernels called
    directly, not passed as arguments, which numba cannot cache): once one process has
    compiled it, the next loads it from the disk cache instead of compiling it again."""
    import subprocess
    import sys
    from pathlib import Path

    data = Path(__file__).resolve().parents[1] / "data" / "example"
    script = CACHED_FIT.format(data=str(data))
    runs = [subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                           check=True).stdout.split() for _ in range(2)]
    hits, misses = map(int, runs[1])
    assert hits >= 1 and misses == 0, runs
