"""The simulator decides: the PDE confirmation of emulator profiles, the fit engine's status
and the decided ends, on analytic models with the simulator's interface."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq, least_squares

from hemolib.errors import HemolibError
from hemolib.identifiability import (END_TOLERANCE, Problem, ProfileOptions, StudyResult, fit_mle,
                                     level_delta, local_fit, profile_problem)
from hemolib.identifiability import pde
from hemolib.identifiability.confirm import confirm, march_values
from hemolib.identifiability.fits import FitStatus
from hemolib.identifiability.intervals import Point
from hemolib.identifiability.pde import pde_profile

T = np.linspace(0.0, 2.0, 24)
LOWER, UPPER = np.array([0.5, 0.2, -1.0]), np.array([3.0, 3.0, 1.0])
TRUTH = np.array([2.0, 1.1, 0.3])
SD = 0.05


def decay(theta):
    """y = a exp(-b t) + c t and its Jacobian."""
    a, b, c = theta
    values = a * np.exp(-b * T) + c * T
    return values, np.column_stack([np.exp(-b * T), -a * T * np.exp(-b * T), T])


class Simulator:
    """:func:`decay` with the interface of a simulated design (values, forward-difference-free
    Jacobian, a simulation count); with ``step``: the series jump by ``step`` x sin(5 t) where
    b exceeds ``b_step`` (a change of regime the other parameters cannot absorb); with ``fail_above``:
    no result where b exceeds it."""

    dim, lower, upper = 3, LOWER, UPPER

    def __init__(self, step: float = 0.0, b_step: float = np.inf, fail_above: float = np.inf):
        self.step, self.b_step, self.fail_above = step, b_step, fail_above
        self.simulations = 0

    def values(self, theta):
        theta = np.clip(theta, LOWER, UPPER)
        if theta[1] > self.fail_above:
            raise HemolibError("no periodic state")
        self.simulations += 1
        return decay(theta)[0] + (self.step * np.sin(5 * T) if theta[1] > self.b_step else 0.0)

    def jacobian(self, theta, columns):
        return decay(np.clip(theta, LOWER, UPPER))[1][:, list(columns)]


class Emulator:
    """The smooth model evaluated at theta + ``offset``: an emulator whose profiles are the
    true ones moved by -offset."""

    dim, lower, upper = 3, LOWER, UPPER

    def __init__(self, offset):
        self.offset = np.asarray(offset, dtype=float)

    def evaluate(self, theta):
        return decay(np.asarray(theta) + self.offset)


@pytest.fixture(scope="module")
def data():
    return decay(TRUTH)[0] + SD * np.random.default_rng(1).normal(size=T.size)


def emulator_profiles(data, offset):
    problem = Problem(Emulator(offset), data, np.eye(T.size) / SD, np.arange(3), np.zeros(3))
    fit = fit_mle(problem, n_starts=4)
    found = profile_problem(problem, fit, options=ProfileOptions(n_points=15))
    return StudyResult("D", "a", (), found.fit, found.profiles, problem=problem)


def exact_profile(data, index, value, n_starts=8):
    """The conditional minimum of the true model by scipy from many starts."""
    others = [i for i in range(3) if i != index]
    rng = np.random.default_rng(0)

    def residuals(x):
        theta = np.empty(3)
        theta[index], theta[others] = value, x
        return (data - decay(theta)[0]) / SD

    return min(least_squares(residuals, rng.uniform(LOWER[others], UPPER[others]),
                             bounds=(LOWER[others], UPPER[others])).cost
               for _ in range(n_starts))


def exact_interval(data, index, level, minimum):
    """The true model's interval ends at -LL ``minimum + level_delta(level)``: sign changes
    on a fine grid, solved by Brent's method on the multistart profile."""
    threshold = minimum + level_delta(level)
    grid = np.linspace(LOWER[index], UPPER[index], 61)
    excess = np.array([exact_profile(data, index, v) - threshold for v in grid])
    below = np.flatnonzero(excess <= 0)
    ends = []
    for edge, side in ((below[0], -1), (below[-1], 1)):
        j = edge + side
        ends.append(None if not 0 <= j < grid.size else brentq(
            lambda v: exact_profile(data, index, v) - threshold, grid[min(edge, j)],
            grid[max(edge, j)], xtol=1e-9))
    return ends


def test_a_biased_emulator_is_corrected_by_the_simulator(data):
    """The emulator is the true model moved by 0.08 in b: its intervals of b miss the true
    ones by 0.08, the confirmed ones equal the true model's to 1e-3 at 95 % and 99.9 %."""
    result = emulator_profiles(data, [0.0, 0.08, 0.0])
    confirmed = confirm(result, Simulator(), data, np.eye(T.size) / SD, levels=(0.95, 0.999),
                        progress=False)
    minimum = least_squares(lambda x: (data - decay(x)[0]) / SD, TRUTH, bounds=(LOWER, UPPER)).cost
    assert confirmed.nll == pytest.approx(minimum, abs=1e-4)
    emulated_b = result.profiles[1].interval
    assert list(confirmed.profiles) == list(result.profiles)  # the screen's order, whatever ran first
    for index in range(3):
        prof = confirmed.profiles[index]
        for level in (0.95, 0.999):
            exact = exact_interval(data, index, level, minimum)
            interval = prof.intervals[level]
            assert interval.classification == "identifiable"
            assert [e.status for e in prof.ends[level]] == ["closed", "closed"]
            assert interval.lower == pytest.approx(exact[0], abs=1e-3)
            assert interval.upper == pytest.approx(exact[1], abs=1e-3)
    exact_b = exact_interval(data, 1, 0.95, minimum)
    assert emulated_b.lower == pytest.approx(exact_b[0] - 0.08, abs=2e-3)  # the bias, as built
    assert confirmed.simulations > 0


def test_an_end_at_a_step_is_reported_as_a_discontinuity_not_closed(data):
    """The simulator's series jump where b exceeds a value inside the smooth interval, pushing
    -LL far above the level: the upper end is decided at the step, reported as a
    discontinuity and left open, by the confirmation and by the PDE profile alike."""
    result = emulator_profiles(data, [0.0, 0.0, 0.0])
    smooth = result.profiles[1].interval
    b_step = smooth.upper - 0.3 * (smooth.upper - result.fit.theta[1])
    simulator = Simulator(step=0.5, b_step=b_step)
    confirmed = confirm(result, simulator, data, np.eye(T.size) / SD, progress=False)
    lower, upper = confirmed.profiles[1].ends[0.95]
    assert lower.status == "closed" and upper.status == "discontinuity"
    assert upper.value == pytest.approx(b_step, abs=1e-3)
    assert upper.outside.nll - upper.inside.nll > 1.0  # the -LL at the deciding points jumps
    interval = confirmed.profiles[1].interval
    assert interval.upper is None and interval.open_upper == "discontinuity"
    assert interval.classification == "practically non-identifiable"
    grid = np.linspace(0.6, 1.8, 13)
    path = np.tile(result.fit.theta, (grid.size, 1))
    path[:, 1] = grid
    prof = pde_profile(simulator, data, np.eye(T.size) / SD, [0, 1, 2], 1, grid, path)
    assert prof.ends[1].status == "discontinuity" and prof.interval.open_upper == "discontinuity"
    assert prof.interval.classification == "practically non-identifiable"


def test_an_end_decided_by_fits_that_do_not_converge_is_not_closed(data, monkeypatch):
    """With one iteration per PDE fit no deciding fit of the profiles of a and c converges
    (their nuisance b enters nonlinearly): no end is closed, each says why."""
    result = emulator_profiles(data, [0.0, 0.05, 0.0])
    monkeypatch.setattr(pde, "PROFILE_FIT", {"max_iterations": 1, "tol": 1e-4})
    monkeypatch.setattr(pde, "DECIDING_FIT", {"max_iterations": 1, "tol": 1e-4})
    confirmed = confirm(result, Simulator(), data, np.eye(T.size) / SD, progress=False)
    nonlinear = [confirmed.profiles[i] for i in (0, 2)]
    statuses = {end.status for prof in nonlinear for end in prof.ends[0.95]}
    assert "closed" not in statuses and "not converged" in statuses
    for prof in nonlinear:
        assert prof.classification != "identifiable" and not prof.agrees
        for end, reason in zip(prof.ends[0.95], (prof.interval.open_lower,
                                                 prof.interval.open_upper)):
            assert reason == {"not converged": "not converged", "open at bound": "range end",
                              "discontinuity": "discontinuity",
                              "failed fits": "failed fits"}[end.status]


class StoppingShortFits:
    """The fits of :func:`~hemolib.identifiability.pde.decide_end` on the profile PL = v^2:
    those along the bracket stop above the profile beyond the 95 % end, by ``bias`` x the
    distance from it (as PDE fits of a few iterations do where the nuisances move fast),
    verification finds the profile itself."""

    end = np.sqrt(level_delta(0.95))

    def __init__(self, bias: float):
        self.bias = bias

    @staticmethod
    def point(value: float, nll: float) -> Point:
        return Point(value, np.array([value]), nll, FitStatus(True, 5, "converged"))

    def between(self, value, starts):
        return self.point(value, value ** 2 + self.bias * max(value - self.end, 0.0))

    def verify(self, point, neighbours, thorough=True):
        return self.point(point.value, point.value ** 2)


@pytest.mark.parametrize("bias", [0.1, 0.5, 2.0])
def test_an_end_found_inside_at_the_level_is_closed_when_verification_lowers_the_far_side(bias):
    """The root stops at a fit inside the interval within LEVEL_TOLERANCE of the level while
    the bracket's far side still lies well beyond; verification lowers that far side by more
    than VERIFY_TOLERANCE without moving the end: the end is closed there (it was solved
    again until its rounds ran out and reported not converged)."""
    fits = StoppingShortFits(bias)
    end = pde.decide_end(fits, fits.point(0.5, 0.25), fits.between(5.0, []), 0.0,
                         level_delta(0.95), 0.0)
    assert end.status == "closed"
    assert end.value == pytest.approx(fits.end, abs=END_TOLERANCE * fits.end)
    assert end.inside.nll <= level_delta(0.95) < end.outside.nll
    assert end.outside.nll == end.outside.value ** 2  # the verified point


def test_failed_simulations_at_the_bound_leave_the_end_open_as_failed(data):
    result = emulator_profiles(data, [0.0, 0.0, 0.0])
    confirmed = confirm(result, Simulator(fail_above=1.15), data, np.eye(T.size) / 0.5,
                        progress=False)  # wide: the upper end lies beyond b = 1.15
    upper = confirmed.profiles[1].ends[0.95][1]
    assert upper.status == "failed fits" and confirmed.profiles[1].interval.upper is None


def test_the_fit_engine_reports_its_status(data):
    """One iteration cannot fit a far start (iteration limit), forty do; a
    failing simulation is a failed fit with its reason; a parameter ending at its bound is
    named."""
    problem = Problem(Simulator(), data, np.eye(T.size) / SD, np.arange(3), np.zeros(3))
    start = np.array([0.7, 2.5, -0.8])
    short = local_fit(problem, start, max_iterations=1)
    assert not short.status.converged and short.status.reason == "iteration limit"
    assert short.status.iterations == 1 and short.status.code == 0
    full = local_fit(problem, start, max_iterations=40)
    assert full.status.converged and full.status.reason == "converged" and full.nll < short.nll
    assert full.theta == pytest.approx(TRUTH, abs=0.1)
    failing = Problem(Simulator(fail_above=0.0), data, np.eye(T.size), np.arange(3), np.zeros(3))
    failed = local_fit(failing, start)
    assert not failed.ok and failed.status.reason.startswith("failed: HemolibError")
    assert failed.status.code == -99
    capped = Problem(Simulator(), data, np.eye(T.size) / SD, np.array([0, 2]),
                     np.array([0.0, 1.1, 0.0]))
    capped.model.upper = np.array([3.0, 3.0, 0.2])  # c's optimum (0.3) beyond its bound
    at_bound = local_fit(capped, np.array([1.5, 0.0]))
    assert at_bound.status.at_bounds == (2,)
    generic = Problem(Emulator([0.0, 0.0, 0.0]), data, np.eye(T.size) / SD, np.arange(3),
                      np.zeros(3))
    assert local_fit(generic, start).status.converged
    assert not local_fit(generic, start, max_iterations=1).status.converged


def test_an_ends_march_starts_at_the_emulators_end_and_reaches_the_bound():
    assert march_values(1.0, 1.5, 3.0, 1) == pytest.approx([1.5, 1.75, 2.125, 2.6875, 3.0])
    assert march_values(1.0, None, 3.0, 1) == [3.0]  # an open emulator end: the range end
    assert march_values(1.0, 0.5, 3.0, 1) == [3.0]   # not on this side
    assert march_values(1.0, 0.5, 0.0, -1) == pytest.approx([0.5, 0.25, 0.0])


def test_screening_keeps_each_distinct_start_once_in_order_of_first_appearance():
    """Conditional.screen: starts equal once the held parameter is set count once, the
    first kept; the problem's fixed parameters replace the starts' own; out-of-bounds
    values are clipped; non-finite starts are dropped."""
    from hemolib.identifiability.fits import Conditional

    class Box:
        dim = 3
        lower, upper = np.zeros(3), np.ones(3)

        def values_many(self, rows):
            return rows

    problem = Problem(Box(), np.full(3, 0.5), np.eye(3), np.array([0, 1]), np.array([0, 0, 0.7]))
    cond = Conditional(problem, 0)
    starts = [np.array([0.1, 0.2, 0.0]), np.array([0.9, 0.2, 0.3]), np.array([0.5, 1.5, 0.0]),
              np.array([np.nan, 0.4, 0.0]), None, np.array([0.4, 0.2, 0.9])]
    rows = cond.screen(0.25, starts, 5)
    np.testing.assert_array_equal(np.array(rows), [[0.25, 0.2, 0.7], [0.25, 1.0, 0.7]])
    assert len(cond.screen(0.25, starts, 1)) == 1
