"""Local refinement: the blended model, its regions, and refinement of a biased global fit."""

from pathlib import Path

import numpy as np
import pytest

from hemolib.datasets import load_dataset
from hemolib.emulator import fit_emulator_set
from hemolib.errors import HemolibError, IdentifiabilityError
from hemolib.identifiability import (ErrorModel, MeasurementNoise, ProfileOptions, load_studies,
                                     run_studies, save_studies, summary_rows)
from hemolib.identifiability.local import fit_local
from hemolib.identifiability.models import BlendedDesign, EmulatedDesign, Region
from hemolib.identifiability.noise import residual_covariance
from hemolib.identifiability.refinement import ensemble_runs, refine_studies, region_around
from hemolib.parameters import ParameterSpace

SPACE = ParameterSpace("analytic", ("a", "b"), ("1", "1"), (0.0, 0.0), (1.0, 1.0), (False, False),
                       ("first", "second"))
T = np.linspace(0.0, 1.0, 16, endpoint=False)
OUTPUTS = ("P1", "Q2")
TRUTH = np.array([0.6, 0.4])
OPTIONS = ProfileOptions(n_points=21)


def series(params):
    """A smooth two-output model, quadratic in a and b (a local degree-2 expansion is exact)."""
    a, b = np.atleast_2d(params).T[:, :, None]
    return {"P1": 1 + a + 0.5 * b * np.sin(2 * np.pi * T) + 0.3 * a**2 * np.cos(2 * np.pi * T),
            "Q2": 2 + b - 0.3 * a * T + 0.2 * a * b * T**2}


def simulate(params, outputs):
    values = series(params)
    return np.ones(len(params), bool), {q: values[q] for q in outputs}


@pytest.fixture(scope="module")
def biased():
    """Global emulators fitted to the model shifted by 0.05 in a, with their honest held-out
    error covariance: the global fit is biased."""
    train = SPACE.sample(200, 1)
    emulators = fit_emulator_set(SPACE, train, series(np.clip(train + [0.05, 0.0], 0, 1)), 5, 3)
    held_out = SPACE.sample(100, 2)
    predicted, simulated = emulators.predict(held_out, OUTPUTS), series(held_out)
    covariance = residual_covariance(np.hstack([simulated[q] - predicted[q] for q in OUTPUTS]),
                                     OUTPUTS, (T.size, T.size))
    errors = ErrorModel(MeasurementNoise("absolute", 0.02), (covariance,))
    data = {q: v[0] for q, v in series(TRUTH).items()}
    studies = run_studies(emulators, {0: data}, ("P1+Q2",), {"a": ()}, errors=errors,
                          options=OPTIONS, progress=False)
    return emulators, errors, data, studies


@pytest.fixture(scope="module")
def refined(biased):
    emulators, errors, data, studies = biased
    return refine_studies(emulators, {0: data}, studies, errors, ("P1+Q2",), runs=40, rounds=3,
                          simulate=simulate, subsets={"a": ()}, options=OPTIONS, progress=False)


def _blended(box_lower, box_upper, ramp=0.1):
    bounds = SPACE.theta_bounds
    region = Region(np.array(box_lower), np.array(box_upper), bounds, ramp)
    train = SPACE.sample(100, 3)
    global_set = fit_emulator_set(SPACE, train, series(train), 5, 2)
    local_train = region.space(SPACE).sample(60, 4)
    shifted = {q: v + 0.1 * np.sin(3 * local_train[:, :1]) for q, v in series(local_train).items()}
    local_set = fit_emulator_set(region.space(SPACE), local_train, shifted, 5, 2)
    return BlendedDesign(EmulatedDesign(global_set, OUTPUTS), EmulatedDesign(local_set, OUTPUTS),
                         region)


def test_region_weight_is_one_inside_zero_outside_and_smooth():
    region = Region(np.array([0.2, 0.0]), np.array([0.7, 0.5]), SPACE.theta_bounds, ramp=0.1)
    assert region.weight([[0.45, 0.2]])[0] == 1.0
    assert region.weight([[0.1, 0.2]])[0] == 0.0 and region.weight([[0.45, 0.8]])[0] == 0.0
    # a side on the parameter bound (b = 0) has no ramp
    assert region.weight([[0.45, 0.0]])[0] == 1.0
    # the ramp: 0 at the box's edge, 1 one ramp width inside, monotone, with a vanishing slope
    edge = np.linspace(0.2, 0.3, 51)
    w = region.weight(np.column_stack([edge, np.full_like(edge, 0.2)]))
    assert w[0] == 0.0 and w[-1] == 1.0 and np.all(np.diff(w) >= 0)
    assert w[1] < 0.01 and w[-2] > 0.99


def test_region_rejects_boxes_outside_the_bounds():
    with pytest.raises(HemolibError, match="inside the parameter bounds"):
        Region(np.array([0.5, 0.0]), np.array([0.4, 0.5]), SPACE.theta_bounds)
    with pytest.raises(HemolibError, match="inside the parameter bounds"):
        Region(np.array([-0.1, 0.0]), np.array([0.4, 0.5]), SPACE.theta_bounds)


def test_blended_model_values_jacobian_and_kernels_agree():
    model = _blended([0.2, 0.1], [0.8, 0.7])
    rng = np.random.default_rng(0)
    points = np.vstack([[0.5, 0.4], [0.22, 0.4], [0.75, 0.68], [0.1, 0.9], rng.uniform(0, 1, (6, 2))])
    whitening = np.diag(rng.uniform(0.5, 2.0, 2 * T.size))
    data = model.values(TRUTH)
    residuals, residuals_and_jacobian, _, args = model.kernel(whitening)
    free = np.arange(2)
    many = model.values_many(points)
    for theta, row in zip(points, many):
        values, jac = model.evaluate(theta)
        step = 1e-6
        numeric = np.column_stack([(model.values(theta + step * e) - model.values(theta - step * e))
                                   / (2 * step) for e in np.eye(2)])
        np.testing.assert_allclose(jac, numeric, atol=1e-6 * np.abs(jac).max())
        np.testing.assert_allclose(row, values, atol=1e-12)
        r, dr = residuals_and_jacobian(theta, free, whitening @ data, args)
        np.testing.assert_allclose(residuals(theta, whitening @ data, args), whitening @ (data - values),
                                   atol=1e-11)
        np.testing.assert_allclose(r, whitening @ (data - values), atol=1e-11)
        np.testing.assert_allclose(dr, -whitening @ jac, atol=1e-11)
    # inside the region the local model alone, outside the global one alone
    np.testing.assert_allclose(model.values([0.5, 0.4]), model.local_design.values([0.5, 0.4]))
    np.testing.assert_allclose(model.values([0.1, 0.9]), model.global_design.values([0.1, 0.9]))


def test_blended_held_values_equal_the_batch_values_inside_on_the_ramp_and_outside():
    model = _blended([0.2, 0.1], [0.8, 0.7])
    rows = np.column_stack([np.zeros(4), [0.4, 0.15, 0.68, 0.9]])  # inside, ramps, outside
    held = model.held(0)
    for value in (0.1, 0.22, 0.5, 0.75):
        rows[:, 0] = value
        np.testing.assert_allclose(held.values(rows), model.values_many(rows), rtol=1e-12,
                                   atol=1e-12)


def test_region_around_pads_clips_and_only_grows(biased):
    _, _, _, studies = biased
    bounds = SPACE.theta_bounds
    first = region_around(studies[0], bounds, margin=2.0, pad=0.05)
    points = np.vstack([p.theta[p.nll <= p.interval.threshold + 2.0]
                        for p in studies[0][0].profiles.values()])
    assert np.all(first.lower <= points.min(axis=0) - 0.05 + 1e-12)
    assert np.all(first.weight(points) == 1.0)  # the ramps lie in the padding
    assert np.all(first.lower >= bounds[:, 0]) and np.all(first.upper <= bounds[:, 1])
    previous = Region(np.array([0.0, 0.3]), np.array([0.2, 0.9]), bounds)
    grown = region_around(studies[0], bounds, margin=2.0, pad=0.05, previous=previous)
    assert np.all(grown.lower <= np.minimum(first.lower, previous.lower))
    assert np.all(grown.upper >= np.maximum(first.upper, previous.upper))


def test_fit_local_with_too_few_runs_keeps_the_global_emulators_or_refuses():
    region = Region(np.array([0.4, 0.3]), np.array([0.7, 0.6]), SPACE.theta_bounds)
    # degree 1: not exact for the quadratic model (an exact one leaves residuals of rounding
    # size, exactly zero at some instants on some processors: no covariance to estimate)
    global_set = fit_emulator_set(SPACE, SPACE.sample(50, 1), series(SPACE.sample(50, 1)), 5, 1)
    few = region.space(SPACE).sample(12, 0)  # 9-10 per fold for the 10 terms of degree 3
    kept = fit_local(global_set, region, few, series(few), TRUTH, degree=3)
    assert kept.kind == "global" and "too few runs (12)" in kept.covariance.provenance["method"]
    fewer = region.space(SPACE).sample(5, 0)
    with pytest.raises(IdentifiabilityError, match="cannot estimate an emulator covariance"):
        fit_local(global_set, region, fewer, series(fewer), TRUTH, degree=3)


def test_refinement_corrects_a_biased_global_fit(biased, refined):
    _, errors, data, studies = biased
    width = 1.0
    assert abs(studies[0][0].fit.theta[0] - TRUTH[0]) > 0.04 * width  # the global fit is biased
    last = refined.history[-1]
    assert refined.converged(0, "P1+Q2") and len(refined.history) <= 3
    assert last["mle_move"] < 0.01 and last["end_move"] < 0.05
    result = refined.results[0][0]
    np.testing.assert_allclose(result.fit.theta, TRUTH, atol=0.01 * width)
    for prof in result.profiles.values():
        assert prof.interval.classification == "identifiable"
        assert prof.interval.contains(TRUTH[prof.index])
        assert prof.jumps().size == 0
    share_global = errors.emulator_share(OUTPUTS, [data[q] for q in OUTPUTS])
    assert last["emulator_share"] < 0.01 * share_global
    rows = summary_rows(refined.results[0], SPACE, 0, TRUTH)
    assert all(r["local"]["interval_local"] for r in rows)
    # each round's runs are pooled: the last local emulators saw every run in their region
    assert last["local_runs"] == 40 * len(refined.history)


def test_refined_studies_round_trip_through_their_file(refined, biased, tmp_path):
    emulators = biased[0]
    path = tmp_path / "refined.npz"
    save_studies(path, refined.results, SPACE, local=refined.local)
    loaded = load_studies(path, emulators)[0][0]
    original = refined.results[0][0]
    assert isinstance(loaded.problem.model, BlendedDesign)
    assert loaded.errors == original.errors
    for i, prof in loaded.profiles.items():
        finite = np.isfinite(prof.nll)
        np.testing.assert_allclose(loaded.problem.nll_many(prof.theta[finite]), prof.nll[finite],
                                   rtol=1e-9, atol=1e-9)


def test_fit_local_keeps_the_global_emulators_where_a_local_fit_is_no_better():
    """Global emulators exact for the quadratic model, a local fit of degree 1: worse, so the
    global ones stay, with their (tiny) errors in the region as the covariance."""
    train = SPACE.sample(100, 5)
    global_set = fit_emulator_set(SPACE, train, series(train), 5, 2)
    region = Region(np.array([0.3, 0.2]), np.array([0.9, 0.8]), SPACE.theta_bounds)
    runs = region.space(SPACE).sample(60, 6)
    coarse = fit_local(global_set, region, runs, series(runs), TRUTH, degree=1)
    assert coarse.kind == "global" and coarse.emulators is global_set
    assert np.max(np.diag(coarse.covariance.matrix)) < 1e-20
    assert "no better" in coarse.covariance.provenance["method"]
    model = coarse.design(global_set)
    np.testing.assert_allclose(model.values(TRUTH), np.concatenate(list(series(TRUTH).values()),
                                                                    axis=1)[0], atol=1e-10)


def test_cold_ensemble_runs_are_the_cold_started_test_sets_own(tmp_path):
    """``ensemble_runs(chain=False)``, the runs of notebook 06's slices through a truth: the
    shipped test set's rows (cold starts) to the last bits, cached apart from chained runs
    of the same parameters (which end within the periodic test's tolerance of them)."""
    test = load_dataset(Path(__file__).resolve().parents[1] / "data" / "windkessel" / "test.npz")
    params = test.params[:3]
    for chain in (False, True):
        ok, found = ensemble_runs("windkessel", tmp_path, workers=1, chain=chain)(params, ["P1"])
        error = np.abs(found["P1"] - test.series("P1")[:3]).max() / np.abs(test.series("P1")).max()
        assert ok.all() and error <= (1e-12 if not chain else 1e-3), (chain, error)
    assert len(list(tmp_path.iterdir())) == 2
