"""Coverage of replicate intervals: synthetic noise, the analytic linear-Gaussian case, and
replicates whose fits fail."""

from __future__ import annotations

import concurrent.futures as cf

import numpy as np
import pytest

from hemolib.errors import IdentifiabilityError
from hemolib.identifiability import MeasurementNoise, ProfileOptions, THRESHOLD, fit_mle, make_problem
from hemolib.identifiability import profile_problem
from hemolib.identifiability.coverage import (Replicate, generating_noise, noisy_data,
                                              replicate_intervals, with_data)
from hemolib.identifiability.coverage_stats import clopper_pearson, coverage_summary
from test_identifiability import Model, emulated, linear  # noqa: F401 (a fixture)

T = np.linspace(0.0, 1.0, 32)


def test_noise_is_reproducible_from_its_seed_and_scaled_as_asked():
    series = {"P1": 10.0 + T, "Q2": -50.0 * np.cos(2 * np.pi * T)}
    relative = MeasurementNoise("relative", 0.05)
    a, b = noisy_data(series, relative, (3, 7)), noisy_data(series, relative, (3, 7))
    for q in series:
        np.testing.assert_array_equal(a[q], b[q])
    assert not np.array_equal(noisy_data(series, relative, (3, 8))["P1"], a["P1"])
    # relative: a fraction of max |y| of the noise-free series (11 and 50)
    assert generating_noise(relative, series).sd == pytest.approx({"P1": 0.55, "Q2": 2.5})
    long = {"Q2": np.full(200_000, -4.0)}
    noise = noisy_data(long, MeasurementNoise("absolute", {"Q2": 0.3}), 1)["Q2"] + 4.0
    assert np.std(noise) == pytest.approx(0.3, rel=0.01)
    assert abs(np.mean(noise)) < 0.01 * 0.3 * 5
    with pytest.raises(IdentifiabilityError, match="not a noise model"):
        noisy_data(series, MeasurementNoise("study"), 0)


def test_replicate_intervals_of_a_linear_gaussian_problem_are_analytic_and_cover():
    """y = A theta + e, e ~ N(0, s^2 I): every interval is the least-squares estimate
    +- sqrt(2 x 1.92) s_i exactly, so 95 % of replicates contain the truth."""
    a = np.column_stack([np.ones(32), T])
    truth = np.array([1.0, -2.0])
    noise = MeasurementNoise("absolute", {"Y": 0.2})
    clean = {"Y": a @ truth}
    whitening = np.eye(32) / 0.2
    base = make_problem(linear(a), clean["Y"], [32], whitening=whitening)
    reference = profile_problem(base, fit_mle(base, n_starts=2),
                                options=ProfileOptions(n_points=21, max_rounds=1))
    v = np.linalg.inv(a.T @ a) * 0.04
    replicates = []
    for r in range(200):
        data = noisy_data(clean, noise, (11, r))["Y"]
        replicate = replicate_intervals(with_data(base, data), reference)
        if r < 5:
            estimate = np.linalg.lstsq(a, data, rcond=None)[0]
            np.testing.assert_allclose(replicate.theta, estimate, atol=1e-6)
            for i, interval in replicate.intervals.items():
                half = np.sqrt(2 * THRESHOLD * v[i, i])
                assert interval.lower == pytest.approx(estimate[i] - half, abs=1e-5)
                assert interval.upper == pytest.approx(estimate[i] + half, abs=1e-5)
        replicates.append(replicate)
    for i in range(2):
        summary = coverage_summary(replicates, i, truth[i], confidence=0.999)
        assert summary["n"] == 200 and summary["failed"] == 0
        assert summary["band"][0] <= 0.95 <= summary["band"][1], summary
        assert summary["identifiable_fraction"] == 1.0
        assert summary["median_width"] == pytest.approx(2 * np.sqrt(2 * THRESHOLD * v[i, i]))
        assert abs(summary["bias"]) < 4 * np.sqrt(v[i, i] / 200)


def test_an_open_end_contains_the_truth_beyond_it():
    """A parameter the data do not see: both ends open, every replicate contains the truth."""
    a = np.column_stack([np.ones(32), np.zeros(32)])
    base = make_problem(linear(a, bound=3.0), np.ones(32), [32], whitening=np.eye(32) / 0.2)
    reference = profile_problem(base, fit_mle(base, n_starts=2),
                                options=ProfileOptions(n_points=11, max_rounds=1))
    replicates = [replicate_intervals(with_data(base, noisy_data(
        {"Y": np.ones(32)}, MeasurementNoise("absolute", 0.2), r)["Y"]), reference)
        for r in range(5)]
    summary = coverage_summary(replicates, 1, 2.9, confidence=0.99)
    assert summary["coverage"] == 1.0 and summary["identifiable_fraction"] == 0.0
    assert summary["median_width"] is None
    assert all(r.intervals[1].open_lower == r.intervals[1].open_upper == "range end"
               for r in replicates)


def test_a_replicate_whose_fit_fails_is_recorded_and_counted():
    a = np.column_stack([np.ones(32), T])
    good, broken = linear(a), {"now": False}

    def evaluate(theta):
        if broken["now"]:
            raise IdentifiabilityError("the model failed")
        return good.evaluate(theta)

    model = Model(evaluate, good.lower, good.upper)
    base = make_problem(model, a @ [1.0, 1.0], [32], whitening=np.eye(32) / 0.2)
    reference = profile_problem(base, fit_mle(base, n_starts=2),
                                options=ProfileOptions(n_points=11, max_rounds=1))
    ok = replicate_intervals(with_data(base, a @ [1.0, 1.0] + 0.01), reference)
    broken["now"] = True
    failed = replicate_intervals(with_data(base, a @ [1.0, 1.0] - 0.01), reference)
    assert ok.failed is None and failed.failed.startswith("IdentifiabilityError")
    summary = coverage_summary([ok, failed], 0, 1.0, confidence=0.95)
    assert summary["n"] == 1 and summary["failed"] == 1


def test_clopper_pearson_band_matches_its_definition():
    from scipy.stats import binom

    lo, hi = clopper_pearson(90, 100, 0.95)
    assert binom.sf(89, 100, lo) == pytest.approx(0.025)  # P(X >= 90 | lo)
    assert binom.cdf(90, 100, hi) == pytest.approx(0.025)  # P(X <= 90 | hi)
    assert clopper_pearson(100, 100, 0.95)[1] == 1.0 and clopper_pearson(0, 100, 0.95)[0] == 0.0
    assert Replicate(np.zeros(2), 0.0).failed is None


def test_replicate_intervals_follow_the_conditional_optimum_of_a_two_valley_problem():
    """For fixed a the nuisance b has two valleys (b near +1 and -1); the lower end of a's
    interval lies where the -1 valley is the lower one, beyond what a walk staying in the
    +1 valley would give. On perturbed data the replicate's intervals equal the robust
    profiles' of the same data."""
    from test_identifiability import two_branch, unit_problem

    base = unit_problem(two_branch(eps=1.0, delta=1.0), 3)
    reference = profile_problem(base, fit_mle(base, n_starts=4),
                                options=ProfileOptions(n_points=21, max_rounds=2))
    assert reference.profiles[0].interval.lower < -0.8  # in the -1 valley's range
    rng = np.random.default_rng(2)
    for _ in range(3):
        problem = with_data(base, 0.2 * rng.normal(size=3))
        replicate = replicate_intervals(problem, reference)
        robust = profile_problem(problem, fit_mle(problem, n_starts=4),
                                 options=ProfileOptions(n_points=41, max_rounds=2))
        assert replicate.nll == pytest.approx(robust.fit.nll, abs=1e-6)
        for i, prof in robust.profiles.items():
            found, expected = replicate.intervals[i], prof.interval
            assert found.classification == expected.classification
            for a, b in ((found.lower, expected.lower), (found.upper, expected.upper)):
                assert (a is None) == (b is None) and (a is None or a == pytest.approx(b, abs=1e-3))


def test_a_replicate_the_study_weights_cannot_weight_is_recorded_as_failed():
    """sigma^2 = block mean needs positive means: noisy data near zero make some replicates
    unweightable; they are recorded with the reason, the others analysed."""
    from hemolib.identifiability.coverage_study import _replicates_task

    a = np.column_stack([np.ones(32), T])
    clean = {"Y": np.full(32, 0.05)}
    base = make_problem(linear(a), clean["Y"], [32])
    reference = profile_problem(base, fit_mle(base, n_starts=2),
                                options=ProfileOptions(n_points=11, max_rounds=1))
    found = _replicates_task((base, reference, clean, MeasurementNoise("absolute", {"Y": 0.5}),
                              [(0, r) for r in range(8)], True))
    means = [noisy_data(clean, MeasurementNoise("absolute", {"Y": 0.5}), (0, r))["Y"].mean()
             for r in range(8)]
    assert [r.failed is not None for r in found] == [not m > 0 for m in means]
    assert any(m > 0 for m in means) and any(not m > 0 for m in means)
    assert all("block" in r.failed for r in found if r.failed)


class _Runs:
    """A stand-in data set of the analytic model of test_refinement: its parameters and series."""

    model = "analytic"
    manifest: dict = {}

    def __init__(self, params):
        from test_refinement import series

        self.params = np.asarray(params, dtype=float)
        self.ok = np.ones(len(self.params), bool)
        self._series = series(self.params)

    def __len__(self):
        return len(self.params)

    def series(self, qoi):
        return self._series[qoi]


def _biased_analytic():
    """Emulators of the analytic model of test_refinement learned at a + 0.05 (biased by 0.05
    in a), its validation runs, the truth as a one-row test set, and the model itself as the
    simulator, counting the runs asked of it: (emulators, validation, test, simulate, calls)."""
    from hemolib.emulator import fit_emulator_set
    from test_refinement import SPACE, TRUTH, simulate, series

    train = SPACE.sample(200, 1)
    emulators = fit_emulator_set(SPACE, train, series(np.clip(train + [0.05, 0.0], 0, 1)), 5, 3)
    calls = []

    def counted(params, outputs):
        calls.append(len(params))
        return simulate(params, outputs)

    return emulators, _Runs(SPACE.sample(100, 2)), _Runs(TRUTH[None]), counted, calls


def test_a_refined_coverage_study_uses_the_local_emulators_in_its_error_aware_arm(tmp_path):
    """Global emulators biased by 0.05 in a (the noise-free error-aware interval of a misses the
    truth); one refinement around the noise-free fit, with a simulator that is the model
    itself: the error-aware references and replicates use the blended local model and its
    covariance, and cover the truth; the study's weights keep the global emulators."""
    from hemolib.identifiability.coverage_study import coverage_study
    from test_refinement import TRUTH

    emulators, validation, test, counted, calls = _biased_analytic()

    with cf.ThreadPoolExecutor(1) as here:  # no process pool to start: a fast test
        common = dict(designs=("P1+Q2",), noise_levels=(0.005, 0.01), subsets={"a": ()},
                      replicates=8, options=ProfileOptions(n_points=11, max_rounds=1),
                      n_starts=2, chunk=4, executor=here, progress=False)
        plain = coverage_study(emulators, validation, test, [0], store=tmp_path / "global",
                               weightings=("error-aware",), **common)
        refined = coverage_study(emulators, validation, test, [0], store=tmp_path / "refined",
                                 refine_runs=40, simulate=counted, **common)
    assert calls == [40]  # one refinement of the one truth and design, every level and subset
    assert set(refined.local) == {("P1+Q2", 0)} and refined.local["P1+Q2", 0].kind == "local"
    assert plain.local == {} and all(c.emulators == "global" for c in plain.cells)
    (entry,) = refined.refinement
    assert entry["simulated"] == entry["runs"] == 40 and entry["region_noise"] == 0.01 and entry["kind"] == "local"
    for level, share in entry["emulator_share"].items():
        assert share < 0.1 * entry["global_emulator_share"][level]
    used = refined.emulators_used()
    assert used == {"error-aware": {"P1+Q2": {"0": "refined"}}, "study": {"P1+Q2": {"0": "global"}}}
    aware = [c for c in refined.cells if c.weighting == "error-aware"]
    # the global emulators' noise-free interval of a misses the truth; the refined one holds it
    assert not plain.cells[0].reference.profiles[0].interval.contains(TRUTH[0])
    assert plain.references_missing_truth() and refined.references_missing_truth() == []
    assert abs(aware[0].reference.fit.theta[0] - TRUTH[0]) < 0.01
    # the replicates: unbiased with the refined model, covering; biased with the global one
    summary, before = refined.summary(0.99), plain.summary(0.99)
    for level in ("0.005", "0.01"):
        stats = summary["error-aware"]["P1+Q2"]["a"][level]["0"]["a"]
        assert stats["n"] == 8 and stats["coverage"] >= 0.75, stats
        assert abs(stats["bias"]) < 0.01
        assert abs(before["error-aware"]["P1+Q2"]["a"][level]["0"]["a"]["bias"]) > 0.03
        assert set(summary["study"]["P1+Q2"]["a"][level]["0"]) == {"a", "b"}


def test_a_truth_slice_puts_the_simulator_minimum_at_the_truth_and_the_biased_emulator_off_it():
    """Emulators of the analytic model shifted by 0.05 in a: along a through the truth the
    simulator's -LL is 0 at the truth and rises on both sides; the emulators' minimum lies
    0.05 below it (they learned the model at a + 0.05), one grid step of 0.005 at most off."""
    from hemolib.identifiability import truth_slice
    from hemolib.plotting import plot_truth_slices
    from test_refinement import TRUTH

    emulators, validation, test, counted, calls = _biased_analytic()

    found = truth_slice(emulators, validation, test, 0, "P1+Q2", "a", simulate=counted,
                        noise=0.01, half_width=0.1, points=41)
    assert calls == [41] and found["truth"] == TRUTH[0] and found["position"][20] == 0.0
    values, simulator, emulator = found["values"], found["simulator"], found["emulator"]
    np.testing.assert_allclose(values[20], TRUTH[0])
    assert simulator[20] < 1e-20 and np.all(simulator[:20] > 0) and np.all(simulator[21:] > 0)
    assert abs(values[np.argmin(emulator)] - (TRUTH[0] - 0.05)) <= 0.005 + 1e-12
    assert emulator[20] - emulator.min() > THRESHOLD  # the truth lies beyond the emulators' level
    figure = plot_truth_slices([found])
    assert len(figure.axes) == 1
    with pytest.raises(IdentifiabilityError, match="odd number of points"):
        truth_slice(emulators, validation, test, 0, "P1+Q2", "a", simulate=counted, points=40)
    assert calls == [41]  # refused before simulating


def test_a_replicates_mle_is_found_in_a_basin_no_reference_point_lies_in():
    """-LL = [(a^2 - 1)^2 + 0.25 (a - 0.8)^2] / 2 has its minimum near a = +1 and a local one
    near -1. From a reference that knows only the -1 basin (its MLE there, no profile points)
    a local fit stays there; the multistart's Latin-hypercube screen finds the global one
    (checked against a dense grid)."""
    from types import SimpleNamespace

    from hemolib.identifiability.coverage import _fit_from_reference
    from hemolib.identifiability.likelihood import Problem

    def function(theta):
        a = theta[0]
        return (-np.array([a * a - 1, 0.5 * (a - 0.8)]), -np.array([[2 * a], [0.5]]))

    problem = Problem(Model(function, [-2.0], [2.0]), np.zeros(2), np.eye(2), np.arange(1),
                      np.zeros(1))
    reference = SimpleNamespace(fit=SimpleNamespace(theta=np.array([-1.0])),
                                profiles={0: SimpleNamespace(theta=np.full((3, 1), np.nan),
                                                             nll=np.full(3, np.nan))})
    grid = np.linspace(-2, 2, 400_001)
    nll = ((grid ** 2 - 1) ** 2 + 0.25 * (grid - 0.8) ** 2) / 2
    theta, found = _fit_from_reference(problem, reference)
    assert theta[0] == pytest.approx(grid[np.argmin(nll)], abs=1e-4)
    assert found == pytest.approx(nll.min(), abs=1e-8)
    assert problem.nll(np.array([-1.0])) > found + 0.1  # the basin it started in is higher


def test_replicates_screening_from_shared_held_values_equal_batch_screening(emulated):
    """Two noisy replicates of an emulated problem, analysed with one dict of held values
    (the reference's points screened from parts kept between the replicates), give the
    intervals of batch screening (values_many at every screen) bit for bit."""
    from hemolib.identifiability import EmulatedDesign

    space, ems = emulated
    design = EmulatedDesign(ems, ("P1", "Q2", "Q3"))
    truth = space.to_theta(space.sample(1, seed=9))[0]
    clean = design.values(truth)
    free = [0, 3, 5, 6, 8]
    base = make_problem(design, clean, list(design.block_sizes),
                        fixed=[i for i in range(space.dim) if i not in free],
                        theta_fixed=truth, whitening=np.eye(clean.size) / (0.02 * np.abs(clean).max()))
    reference = profile_problem(base, fit_mle(base, n_starts=2),
                                options=ProfileOptions(n_points=9, max_rounds=1))
    rng = np.random.default_rng(4)
    data = [clean + 0.02 * np.abs(clean).max() * rng.normal(size=clean.size) for _ in range(2)]
    shared = {}
    held = [replicate_intervals(with_data(base, d), reference, held=shared) for d in data]
    assert set(shared) == set(free) and all(len(h._parts) > 20 for h in shared.values())
    batch = [replicate_intervals(with_data(base, d), reference) for d in data]
    for a, b in zip(held, batch):
        assert a.failed is None and b.failed is None
        np.testing.assert_array_equal(a.theta, b.theta)
        assert a.nll == b.nll
        assert {i: (v.lower, v.upper) for i, v in a.intervals.items()} == \
            {i: (v.lower, v.upper) for i, v in b.intervals.items()}
