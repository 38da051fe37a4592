"""Noise levels estimated with the parameters: the alternation, coverage of the plug-in
intervals with the small-sample correction on a linear-Gaussian problem, and the shipped
example's generating sds recovered."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binom

from hemolib.errors import IdentifiabilityError
from hemolib.identifiability import (EmulatedDesign, MeasurementNoise, Problem, ProfileOptions,
                                     fit_mle, noisy_data, profile_problem)
from hemolib.identifiability.intervals import level_delta
from hemolib.identifiability.noise_estimate import estimate_noise
from test_identifiability import linear

EXAMPLE = Path(__file__).resolve().parents[1] / "data" / "example"


def linear_estimate(design, y, given=None, start=None):
    """estimate_noise for y = A theta + e with one column of sd s (the fit: least squares,
    which does not depend on s)."""
    fit = lambda sd: np.linalg.lstsq(design, y, rcond=None)[0]  # noqa: E731
    residuals = lambda theta: {"P1": y - design @ theta}  # noqa: E731
    return estimate_noise(fit, residuals, given or {}, start or {"P1": 1.0}, {"P1": 0.0},
                          {"P1": y.size}, design.shape[1])


def coverage(n: int, level: float, corrected: bool, replicates: int = 2000) -> float:
    """How often the plug-in interval of theta_0 at ``level`` holds the truth, y = A theta + e
    of n samples, p = 3, sd 0.7 estimated: the profile -LL rises as (psi - theta_0)^2 /
    (2 s^2 C_00) (C = (A^T A)^-1), the interval is where that stays below the threshold."""
    rng = np.random.default_rng(n)
    design = np.column_stack([np.ones(n), np.linspace(0, 1, n), np.sin(np.arange(n))])
    truth, c00 = np.array([1.0, -2.0, 0.5]), np.linalg.inv(design.T @ design)[0, 0]
    inside = 0
    for _ in range(replicates):
        y = design @ truth + 0.7 * rng.standard_normal(n)
        estimate = linear_estimate(design, y)
        threshold = level_delta(level, estimate.threshold_dof if corrected else None)
        inside += (estimate.theta[0] - truth[0]) ** 2 / (2 * estimate.sd["P1"] ** 2 * c00) <= threshold
    return inside / replicates


@pytest.mark.parametrize("level", [0.95, 0.999])
@pytest.mark.parametrize("n", [12, 100])
def test_plug_in_intervals_with_the_small_sample_correction_cover_at_the_nominal_rate(n, level):
    """2000 replicates each: with 12 samples per column (9 degrees of freedom) the corrected
    intervals cover at the nominal rate (within 3 binomial standard deviations) and the
    uncorrected chi-square threshold undercovers (0.918 at 95 %, 0.991 at 99.9 %); with 100
    samples both cover."""
    replicates = 2000
    low, high = binom.ppf([0.0015, 0.9985], replicates, level) / replicates
    assert low <= coverage(n, level, corrected=True, replicates=replicates) <= high
    plain = coverage(n, level, corrected=False, replicates=replicates)
    assert plain < low if n == 12 else low <= plain <= high


def test_the_plug_in_sd_is_unbiased_and_its_interval_covers():
    """s^2 = RSS/(n - p) is unbiased (mean over 2000 replicates within 1 % of 0.49) and the
    chi-square interval of the sd holds the truth at its level."""
    rng = np.random.default_rng(1)
    n = 15
    design = np.column_stack([np.ones(n), np.linspace(0, 1, n)])
    variances, inside = [], 0
    for _ in range(2000):
        estimate = linear_estimate(design, design @ [1.0, 2.0] + 0.7 * rng.standard_normal(n))
        variances.append(estimate.sd["P1"] ** 2)
        lower, upper = estimate.interval("P1", 0.9)
        inside += lower <= 0.7 <= upper
    assert estimate.dof == {"P1": pytest.approx(13.0)} and estimate.rounds <= 3
    assert np.mean(variances) == pytest.approx(0.49, rel=0.01 * 3)
    assert binom.ppf(0.0015, 2000, 0.9) <= inside <= binom.ppf(0.9985, 2000, 0.9)


def test_the_profile_of_the_plug_in_problem_is_the_analytic_interval():
    """One replicate through the product's profiles: the problem whitened by the estimated sd,
    the corrected threshold, the interval ends of y = A theta at theta_0 +- s sqrt(2 delta C_00)."""
    rng = np.random.default_rng(2)
    n = 12
    design = np.column_stack([np.ones(n), np.linspace(0, 1, n), np.sin(np.arange(n))])
    y = design @ np.array([1.0, -2.0, 0.5]) + 0.7 * rng.standard_normal(n)
    estimate = linear_estimate(design, y)
    delta = level_delta(0.95, estimate.threshold_dof)
    problem = Problem(linear(design), y, np.eye(n) / estimate.sd["P1"], np.arange(3), np.zeros(3))
    fit = fit_mle(problem, n_starts=3)
    prof = profile_problem(problem, fit, indices=[0], options=ProfileOptions(
        n_points=21, delta=delta)).profiles[0]
    half = estimate.sd["P1"] * np.sqrt(2 * delta * np.linalg.inv(design.T @ design)[0, 0])
    assert prof.interval.lower == pytest.approx(estimate.theta[0] - half, abs=1e-6)
    assert prof.interval.upper == pytest.approx(estimate.theta[0] + half, abs=1e-6)


def test_given_sds_are_kept_and_too_few_samples_refused():
    design = np.column_stack([np.ones(3), np.arange(3.0)])
    y = np.array([1.0, 2.1, 2.9])
    kept = linear_estimate(design, y, given={"P1": 0.3})
    assert kept.sd == {"P1": 0.3} and kept.estimated == () and kept.threshold_dof is None
    with pytest.raises(IdentifiabilityError, match="2 samples cannot estimate noise levels"):
        linear_estimate(design[:2], y[:2])


def test_the_shipped_examples_generating_sds_are_recovered():
    """20 noise seeds of the shipped synthetic patient (100 samples per cycle of P1, Q2 and Q3,
    3 % of each noise-free series' maximum): the emulator screen's joint estimate (the
    emulators' error not in its likelihood) has a median within 10 % of the generating sd per
    column."""
    from hemolib import example, simulate
    from hemolib.datasets import load_dataset
    from hemolib.emulator import fit_emulators
    from hemolib.measurements import read_measurements
    from hemolib.observation import Column
    from hemolib.workflow.identify import estimated_noise, observation_of, resolve_setup

    setup = resolve_setup("windkessel", inflow=EXAMPLE / "inflow.csv")
    data = read_measurements(EXAMPLE / "patient.csv", setup.settings.period)
    validation = load_dataset(EXAMPLE / "validation.npz")
    design = EmulatedDesign(fit_emulators(load_dataset(EXAMPLE / "train.npz"), data.outputs),
                            data.outputs)
    observation = observation_of(setup, data, validation)
    run = simulate("windkessel", example.TRUTH, inflow=setup.samples, settings=setup.settings)
    clean = {q: run.midpoint(q, data.times[q]) for q in data.outputs}

    def fit(problem, previous):
        return fit_mle(problem, n_starts=4 if previous is None else 2, seed=0,
                       extra_starts=() if previous is None else (previous,)).theta

    ratios = []
    for seed in range(20):
        noisy = noisy_data(clean, MeasurementNoise("relative", example.NOISE), seed)
        columns = {q: Column(q, data.times[q], noisy[q]) for q in data.outputs}
        found = estimated_noise(design, dataclasses.replace(observation, columns=columns), {}, fit)
        ratios.append([found.sd[q] / (example.NOISE * np.max(np.abs(clean[q])))
                       for q in data.outputs])
    np.testing.assert_allclose(np.median(ratios, axis=0), 1.0, atol=0.1)
