"""``hemolib.identify``: the noise of resampled measurements, the held values, intervals at
other levels, the fit check and the command line."""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import re
import shutil

import numpy as np
import pytest

from hemolib.cli import main
from hemolib.datasets import Dataset, load_dataset
from hemolib.errors import (BoundsError, DatasetError, MeasurementError, ParameterError,
                            StabilityError)
from hemolib import simulate
from hemolib.identifiability import (THRESHOLD, EmulatorCovariance, ErrorModel, MeasurementNoise,
                                     ProfileOptions, fit_mle, interval_at, make_problem,
                                     profile_problem)
from hemolib.workflow.identify import FULL_FIT, held_values, identify, level_delta, resolve_setup
from hemolib.measurements import analysis_instants, read_measurements
from hemolib.observation import Column, Observation
from hemolib.parameters import parameter_space
from hemolib.pipeline import DATA
from hemolib.simulator import SimulationResult
from test_identifiability import linear

PERIOD = 0.8


def test_noise_of_the_samples_is_calibrated_at_the_instants():
    """Independent noise of sd 0.5 at 100 samples of a beat: the compressed likelihood's
    residual at the true series has a squared norm of chi2 with 32 degrees of freedom (mean
    per degree 1 over 400 replicates: sd 0.0125)."""
    observation = Observation(PERIOD, INSTANTS, {"P1": Column(
        "P1", np.arange(100) * PERIOD / 100, np.zeros(100))})
    rng = np.random.default_rng(4)
    norms = []
    for noise in rng.normal(0.0, 0.5, (400, 100)):
        noisy = dataclasses.replace(observation, columns={"P1": Column(
            "P1", observation.columns["P1"].times, noise)})
        data, whitening = noisy.weighted(np.full(100, 0.25), ("P1",))
        norms.append(np.sum((whitening @ data) ** 2) / whitening.shape[0])
    assert whitening.shape == (32, 32) and np.mean(norms) == pytest.approx(1.0, abs=0.05)
    # an emulator error as large as that measurement noise has a share of 1 (mean eigenvalue of
    # the emulator covariance whitened by the measurement's variances)
    emulator = EmulatorCovariance(("P1",), (32,), 0.25 * np.eye(32))
    errors = ErrorModel(MeasurementNoise("absolute", {"P1": 0.5}), (emulator,))
    assert errors.emulator_share(["P1"], [np.ones(32)]) == pytest.approx(1.0)


def test_the_midpoint_series_of_a_simulation_at_any_instants():
    result = simulate("windkessel", {"k1": 1e7, "k2": -20, "k3": 1e5, "Rp1": 2, "Rp2": 2,
                                     "Rd1": 8, "Rd2": 8, "CT1": 0.3, "CT2": 0.3})
    np.testing.assert_array_equal(result.midpoint("Q3"), result.flow[2, 1])
    period = result.settings.period
    np.testing.assert_allclose(result.midpoint("P1", result.t[[3, 100]] + 2 * period),
                               result.pressure[0, 1, [3, 100]], rtol=1e-12)
    halfway = 0.5 * (result.t[10] + result.t[11])  # linear between output instants
    assert result.midpoint("A2", [halfway])[0] == pytest.approx(result.area[1, 1, 10:12].mean())


def _write(path, text):
    path.write_text(text)
    return path


@pytest.fixture
def patient(tmp_path):
    t = np.arange(40) * PERIOD / 40
    rows = [f"{s:.4f}, {12 + 3 * np.sin(2 * np.pi * s / PERIOD):.4f}, "
            f"{40 + 30 * np.cos(2 * np.pi * s / PERIOD):.4f}" for s in t]
    return _write(tmp_path / "patient.csv", "t [s], P1 [mmHg], Q2 [L/min]\n" + "\n".join(rows))


def test_noise_levels_are_absolute_per_sample(patient):
    data = read_measurements(patient, PERIOD, noise=["P1=0.5mmHg", "Q2=10%"])
    # 10 % of the largest |Q2| sample, 70 L/min = 1166.7 mL/s
    assert {q: data.sd(q) for q in data.outputs} == pytest.approx(
        {"P1": 0.5, "Q2": 0.1 * 70 * 1000 / 60}, rel=1e-3)
    assert read_measurements(patient, PERIOD, noise="P1=0.5mmHg").sd("Q2") is None


def test_held_values_hold_the_non_identifiable_parameters_as_asked():
    space = parameter_space("windkessel")
    theta = space.to_theta(np.array([1e7, -20, 1e5, 2, 2, 8, 8, 0.3, 0.3]))
    non = ["k1", "CT1"]
    assert held_values(None, non, theta, space) == ({}, None, ("k1", "CT1"))
    assert held_values(None, [], theta, space) == ({}, None, ())
    assert held_values(None, space.names, theta, space) == ({}, None, ())  # nothing to calibrate
    assert held_values({"k1": 2e7}, space.names, theta, space) == ({}, None, ())
    held, source, needs = held_values(FULL_FIT, non, theta, space)
    assert source == "full fit" and needs == ()
    assert held == pytest.approx({"k1": 1e7, "CT1": 0.3})
    given = {"k1": 2e7, "CT1": 0.5, "Rp1": 3.0}  # Rp1 identifiable: not held
    assert held_values(given, non, theta, space) == ({"k1": 2e7, "CT1": 0.5}, "given", ())
    assert held_values({"k1": 2e7}, non, theta, space) == ({}, None, ("CT1",))
    with pytest.raises(ParameterError, match="no parameter 'kk'|unknown: kk"):
        held_values({"kk": 1.0}, non, theta, space)
    with pytest.raises(BoundsError, match="CT1"):
        held_values({"k1": 2e7, "CT1": 5.0}, non, theta, space)
    with pytest.raises(ParameterError, match="fixed must be"):
        held_values("truth", non, theta, space)


def test_interval_at_another_level_is_the_analytic_one():
    """y = A theta + e with known s: the 99.9 % interval of a profile computed at 95 % is the
    least-squares estimate +- sqrt(2 x 5.41) s_i."""
    t = np.linspace(0.0, 1.0, 32)
    a = np.column_stack([np.ones(32), t])
    data = a @ np.array([1.0, -2.0]) + np.random.default_rng(0).normal(0, 0.2, 32)
    problem = make_problem(linear(a), data, [32], whitening=np.eye(32) / 0.2)
    profiles = profile_problem(problem, fit_mle(problem, n_starts=2),
                               options=ProfileOptions(n_points=21, max_rounds=1))
    estimate = np.linalg.lstsq(a, data, rcond=None)[0]
    v = np.linalg.inv(a.T @ a) * 0.04
    assert level_delta(0.95) == pytest.approx(THRESHOLD)
    for i, prof in profiles.profiles.items():
        interval = interval_at(problem, prof, level_delta(0.999))
        half = np.sqrt(2 * 5.4138 * v[i, i])
        assert interval.classification == "identifiable"
        assert interval.lower == pytest.approx(estimate[i] - half, abs=1e-4)
        assert interval.upper == pytest.approx(estimate[i] + half, abs=1e-4)
    with pytest.raises(Exception, match="level"):
        level_delta(1.5)


def test_identify_command_line_reports_bad_input_in_one_line(tmp_path, patient, capsys):
    bad = _write(tmp_path / "bad.csv", "t [s], P1 [mmHg], Q1 [mL/s]\n0, 1, 2\n0.1, 1, 2\n")
    assert main(["identify", "--model", "windkessel", "--data", str(bad),
                 "--out", str(tmp_path / "r")]) == 2
    assert "the inflow, the model's input" in capsys.readouterr().err
    assert main(["identify", "--model", "windkessel", "--data", str(patient), "--fix", "k1",
                 "--out", str(tmp_path / "r")]) == 2
    assert "--fix expects NAME=VALUE" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


EXAMPLE = DATA / "example"


def test_ensembles_of_another_setup_are_refused_and_the_studys_are_found(tmp_path):
    example = resolve_setup("windkessel", inflow=EXAMPLE / "inflow.csv")
    assert example.settings.period == pytest.approx(0.8)
    with pytest.raises(DatasetError, match=r"period \[s\] 0.8 in the measurements' setup but 0.9 "
                                           r"in .*train.npz.*inflow \(digest"):
        example.ensembles(DATA / "windkessel", tmp_path)
    train, validation = example.ensembles(EXAMPLE, tmp_path)
    assert train.manifest["sha256"] == load_dataset(EXAMPLE / "train.npz").manifest["sha256"]
    study = resolve_setup("windkessel")
    train, validation = study.ensembles(None, tmp_path / "cache")
    assert train.manifest["sha256"] == load_dataset(DATA / "windkessel/train.npz").manifest["sha256"]
    assert not (tmp_path / "cache").exists()  # nothing simulated


def test_measurements_of_another_period_than_the_inflows_are_refused():
    with pytest.raises(MeasurementError, match=r"periods of 0.9 s \(the inflow's\)"):
        identify("windkessel", EXAMPLE / "patient.csv", noise="P1=3%, Q2=3%, Q3=3%")


def test_identify_on_the_example_from_the_command_line(tmp_path, capsys):
    """The shipped synthetic patient with coarse profiles: a report a person opens, the truth
    inside every identifiable parameter's 99.9 % interval. The emulator screen alone
    (``--no-confirm``): the PDE-confirmed answer on this patient is notebook 07's, checked by
    test_pipeline_results.py."""
    truth = json.loads((EXAMPLE / "truth.json").read_text())["truth"]
    fixes = [item for name in ("k1", "k2") for item in ("--fix", f"{name}={truth[name]}")]
    out = tmp_path / "report"
    assert main(["identify", "--model", "windkessel", "--data", str(EXAMPLE / "patient.csv"),
                 "--inflow", str(EXAMPLE / "inflow.csv"), "--noise", "P1=3%", *fixes,
                 "--ensembles", str(EXAMPLE),
                 "--points", "7", "--starts", "2", "--rounds", "1", "--no-confirm", "--cache",
                 str(tmp_path / "cache"), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "calibrated with k1 = 2e+07, k2 = -22 held (given)" in printed
    assert {p.name for p in out.iterdir()} == {"summary.json", "parameters.csv", "report.md",
                                               "fit.png", "profiles.png", "profiles_reduced.png"}
    record = json.loads((out / "summary.json").read_text())
    assert record["design"] == "P1+Q2+Q3" and record["held"] == {"k1": 2e7, "k2": -22.0}
    assert record["confirmation"]["confirmed"] == []
    # no PDE runs without confirmation; the emulators are saved for the next call
    assert [p.name for p in (tmp_path / "cache").iterdir()] == ["emulators"]
    assert record["errors"]["measurement"]["kind"] == "absolute" and record["warnings"] == []
    assert record["setup"]["period"] == pytest.approx(0.8)
    # P1's sd given, Q2's and Q3's estimated by the screen near the generating 3 % of the
    # noise-free series' maximum (about 2.8 and 3.6 mL/s), with intervals holding it
    noise = record["noise"]
    assert noise["by"] == "screen" and noise["columns"]["P1"]["source"] == "given"
    clean = simulate("windkessel", truth, inflow=EXAMPLE / "inflow.csv")
    for qoi in ("Q2", "Q3"):
        entry, generating = noise["columns"][qoi], 0.03 * np.abs(clean.midpoint(qoi)).max()
        assert entry["source"] == "estimated" and entry["samples"] == 100
        assert entry["sd"] == pytest.approx(generating, rel=0.2)
        low, high = entry["interval"]["0.999"]
        assert low <= generating <= high
    assert noise["threshold_dof"] == pytest.approx(100 * (300 - 9) / 300)
    for row in record["parameters"]:
        for entry in [row] + ([row["calibrated"]] if "calibrated" in row else []):
            if entry["class"] == "identifiable":
                low, high = entry["ci"]["0.999"]
                assert low <= truth[row["name"]] <= high, row["name"]
    assert all(0.8 <= q["ratio"] <= 1.25 for q in record["fit_quality"].values())
    assert set(record["emulator_check"]) == {"mahalanobis_per_dof", "instants", "p_value",
                                             "consistent"}
    page = (out / "report.md").read_text()
    assert "SYNTHETIC patient" in page and "conditional on these held values" in page
    assert "## Noise" in page and "the emulator screen's joint MLE" in page
    with (out / "parameters.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["parameter"] for r in rows] == list(truth)
    assert rows[0]["95 % lower (all free)"] == "open" and rows[0]["held at"] == "20000000.0"


def test_the_report_asks_for_values_and_names_the_study_weights():
    from hemolib.workflow.report import report_markdown

    row = {"name": "k1", "unit": "g cm^-1 s^-2", "bounds": [1e6, 1e8], "class": "non-identifiable",
           "mle": 5e6, "ci": {"0.95": [None, None], "0.999": [None, None]}, "held_at": None}
    record = {"model": "windkessel", "design": "P1", "outcome": "values needed",
              "levels": [0.95, 0.999], "class_level": 0.95,
              "parameters": [row], "identifiable": ["k2"], "held": {}, "held_source": None,
              "given": [], "advice": [],
              "needs_values": ["k1"], "fit_quality": {"P1": {"rms": 1.0, "sd": None, "ratio": None}},
              "emulator_check": {"mahalanobis_per_dof": 40.0, "instants": 32, "p_value": 0.0,
                                 "consistent": False},
              "simulation": {"cycles": 3, "converged": True, "error": None},
              "errors": {"measurement": {"kind": "study", "sd": None}}, "noise": {"kind": "study"},
              "confirmation": {"confirmed": [], "screen_identifiable": ["k2"],
                               "simulations": 0}}
    page = report_markdown(record, ["fit.png"], ["SYNTHETIC"])
    assert "> SYNTHETIC" in page and "from P1" in page
    assert "every parameter free** (95 % profile-likelihood intervals over the whole bounds): k2." in page
    assert "**Not calibrated**: give values for k1" in page
    assert "| k1 | g cm^-1 s^-2 | [1e+06, 1e+08] | non-identifiable | 5e+06 | [open, open] |" in page
    assert "the study's (sigma^2 = each column's mean)" in page and "![fit](fit.png)" in page
    assert "Warning: the emulators are biased at the estimate" in page
    assert "are not used" not in page
    given = report_markdown(record | {"identifiable": ["Rp1"], "given": ["Rp1", "k1"]}, [], [])
    assert "Values given for Rp1 are not used: the data identify it." in given
    assert "**Structured tree**" not in page
    consistent = {"mahalanobis_per_dof": 1.0, "instants": 32, "p_value": 0.5, "consistent": True}
    tree = report_markdown(record | {"model": "structured-tree", "emulator_check": consistent},
                           [], [])
    assert "**Structured tree**" in tree and "notebook 06" in tree and "confirm them" in tree
    assert "not whether it lies in the directions the data constrain" in tree


def test_a_setup_without_shipped_ensembles_simulates_them_into_the_cache(tmp_path, monkeypatch):
    """A new inflow: the study's ensembles do not fit, so cached_ensembles is asked for this
    setup's (its own tests show the cache and its reuse)."""
    import hemolib.ensemble_cache

    calls = []
    monkeypatch.setattr(hemolib.ensemble_cache, "cached_ensembles",
                        lambda *args, **kwargs: calls.append((args, kwargs)) or ("t", "v"))
    study = resolve_setup("windkessel")
    setup = resolve_setup("windkessel", inflow=1.1 * study.samples)
    assert setup.ensembles(None, tmp_path / "cache", workers=2) == ("t", "v")
    (args, kwargs), = calls
    assert args == ("windkessel", tmp_path / "cache")
    np.testing.assert_array_equal(kwargs["inflow"], 1.1 * study.samples)
    assert kwargs["bounds"] is setup.space and kwargs["network"] is setup.network
    assert kwargs["settings"] is setup.settings and kwargs["workers"] == 2


def test_full_fit_holds_the_full_fits_values_and_the_estimate_keeps_them(tmp_path):
    """Structured tree, the study's shipped ensembles, noise-free test row 0 measured at the
    analysis instants: ``fixed="full-fit"`` holds every non-identifiable parameter at the
    MLE with every parameter free, and the calibrated estimate carries those values."""
    test = load_dataset(DATA / "structured-tree/test.npz")
    rows = [f"{t:.8f}, {p:.8f}, {q:.8f}" for t, p, q in
            zip(test.t, test.series("P1")[0], test.series("Q3")[0])]
    path = _write(tmp_path / "st.csv", "t [s], P1 [mmHg], Q3 [mL/s]\n" + "\n".join(rows))
    result = identify("structured-tree", path, noise={"P1": "2%", "Q3": "2%"}, fixed=FULL_FIT,
                      n_points=5, n_starts=2, max_rounds=1, confirm=False,
                      cache=tmp_path / "cache", progress=False)
    assert result.held and result.held_source == "full fit" and result.reduced is not None
    full_fit = result.space.from_theta(result.full.fit.theta)
    for name, value in result.held.items():
        assert result.classes()[name] != "identifiable"
        assert value == pytest.approx(full_fit[result.space.index(name)], rel=1e-12)
        assert result.estimate[name] == pytest.approx(value, rel=1e-12)
    assert set(result.classes("reduced")) == set(result.space.names) - set(result.held)


def test_emulator_check_accepts_errors_of_its_model_and_flags_larger_ones():
    from hemolib.workflow.identify import emulator_check

    rng = np.random.default_rng(2)
    factor = rng.normal(size=(64, 64)) / 8
    covariance = factor @ factor.T + 0.1 * np.eye(64)
    draws = rng.multivariate_normal(np.zeros(64), covariance, 200)
    checks = [emulator_check(r, covariance) for r in draws]
    assert np.mean([c["mahalanobis_per_dof"] for c in checks]) == pytest.approx(1.0, abs=0.05)
    assert np.mean([c["consistent"] for c in checks]) > 0.99  # 1e-3 false alarms expected
    biased = emulator_check(draws[0] + 3 * np.sqrt(np.diag(covariance)), covariance)
    assert not biased["consistent"] and biased["p_value"] < 1e-3 and biased["instants"] == 64


def test_advice_names_what_the_data_lack_and_a_lower_noise():
    from hemolib.workflow.report import advice

    flows = advice(["Q2", "Q3"], {})
    assert flows[0] == ("Measure P1 (MPA pressure): every design of the study has it, these "
                        "data do not.")
    assert ("P1 (MPA pressure) for D1 (P1) and D3 (P1+Q2+Q3); P1, A2, A3 (MPA pressure, LPA "
            "area, RPA area) for D2 (P1+A2+A3)") in flows[1]
    assert "`--noise`" in flows[2]
    pressure = advice(["P1"], {"P1": {"kind": "absolute", "sd": 2.0}})
    assert "every design" not in pressure[0]
    assert "A2, A3 (LPA area, RPA area) for D2" in pressure[0] and "Q2, Q3" in pressure[0]
    assert pressure[1].startswith("A lower noise level than the one given (P1 2 mmHg)")
    everything = advice(["P1", "A2", "A3", "Q2", "Q3"], {"P1": {"kind": "relative", "sd": 0.05}})
    assert everything == ["A lower noise level than the one given (P1 5 % of its maximum): the "
                          "profiles' curvature grows as 1/sd^2."]


# Every outcome of identify on a small synthetic problem: each quantity is a waveform
# mean + pulse sin(2 pi t/T) plus sum_i w_i u_i g_i(t), u the parameters' coordinates in the
# Legendre box [-1, 1]^9 and g_i the nine shapes 1, sin and cos of harmonics 1-4. MPA pressure
# depends on every parameter, LPA area on k1, k2, k3 only, the flows on none (to 0.01 mL/s).
# Its ensembles, linear emulators and "PDE" stand for the real ones: each run takes seconds.

SYNTHETIC = {"P1": (40.0, 8.0, np.full(9, 5.0)),
             "A2": (3.0, 0.3, np.where(np.arange(9) < 3, 0.2, 0.0)),
             "Q2": (50.0, 30.0, np.full(9, 0.01)),
             "Q3": (40.0, 25.0, np.full(9, 0.01))}
"""{qoi: (mean, pulse [mmHg, mL/s, cm^2], (9,) weights w of the parameters' shapes)}."""

INSTANTS = analysis_instants(PERIOD)
SPACE = parameter_space("windkessel")
TRUTH = SPACE.as_dict(SPACE.from_theta(SPACE.unit_to_theta(np.full(9, 0.2))))
FIX_ALL = [item for name, value in TRUTH.items() for item in ("--fix", f"{name}={value!r}")]
COARSE = dict(n_points=5, n_starts=2, max_rounds=0)
QUANTITIES = {"P": ("pressure", "mmHg"), "Q": ("flow", "mL/s"), "A": ("area", "cm^2")}


def synthetic_series(params, t) -> dict:
    """{qoi: (n, len(t)) series} of the synthetic problem at (n, 9) natural parameters."""
    u = SPACE.to_unit(np.atleast_2d(params))
    phase = 2 * np.pi * np.asarray(t) / PERIOD
    shapes = np.stack([np.ones_like(phase)] + [f(k * phase) for k in range(1, 5)
                                               for f in (np.sin, np.cos)])
    return {q: mean + pulse * np.sin(phase) + (u * weights) @ shapes
            for q, (mean, pulse, weights) in SYNTHETIC.items()}


def _fields(series: dict, shape: tuple, where) -> dict:
    """{"pressure", "flow", "area"}: arrays of ones of ``shape`` holding each series at
    ``where(vessel index)``."""
    arrays = {name: np.ones(shape) for name, _ in QUANTITIES.values()}
    for qoi, values in series.items():
        arrays[QUANTITIES[qoi[0]][0]][where(int(qoi[1]) - 1)] = values
    return arrays


def synthetic_ensemble(n: int, seed: int) -> Dataset:
    """``n`` runs at a Latin hypercube, scattered by 1e-4 of their values (the emulators'
    error)."""
    params = SPACE.sample(n, seed=seed)
    rng = np.random.default_rng(seed)
    series = {q: v * (1 + 1e-4 * rng.standard_normal(v.shape))
              for q, v in synthetic_series(params, INSTANTS).items()}
    return Dataset("windkessel", params, SPACE.names, t=INSTANTS, ok=np.ones(n, bool),
                   error=np.full(n, ""), cycles=np.full(n, 3), seconds=np.zeros(n),
                   manifest={"sha256": f"synthetic {seed}"},
                   **_fields(series, (n, 3, INSTANTS.size), lambda v: (slice(None), v)))


def synthetic_simulate(model, params, inflow, settings, network, bounds,
                       warm_start=None) -> SimulationResult:
    """The synthetic problem's "PDE": its series at the analysis instants (no periodic state:
    every run is a cold start)."""
    series = {q: v[0] for q, v in synthetic_series(bounds.validate(params), INSTANTS).items()}
    return SimulationResult(INSTANTS, x=np.zeros((3, 3)), cycles=3, converged=True, sse=(),
                            periodicity=0.0, model=model, params=dict(params), settings=settings,
                            **_fields(series, (3, 3, INSTANTS.size), lambda v: (v, 1)))


def synthetic_measurements(folder, columns, frames: int = 20, name: str = "frames",
                           offset: float = 0.0) -> object:
    """A measurements file of ``columns``: ``frames`` samples of one 0.8 s beat at TRUTH,
    noise-free; the sample stamped t taken at t + ``offset`` [s]."""
    times = np.arange(frames) * PERIOD / frames
    values = synthetic_series(np.array(list(TRUTH.values())), times + offset)
    header = ", ".join(["t [s]"] + [f"{q} [{QUANTITIES[q[0]][1]}]" for q in columns])
    rows = [", ".join([f"{t:.5f}"] + [f"{values[q][0, j]:.8g}" for q in columns])
            for j, t in enumerate(times)]
    return _write(folder / f"{name}.csv", "\n".join([header, *rows]) + "\n")


@pytest.fixture
def synthetic(tmp_path, monkeypatch):
    """identify on the synthetic problem: its ensembles (60 training runs, 30 held out),
    emulators of degree 1 with 9 components, and its "PDE" (also the confirmation's). Returns
    run(columns, *options):
    the command line on its measurements with the example's 0.8 s inflow, coarse profiles,
    -> (exit code, report folder)."""
    import hemolib.emulator
    import hemolib.identifiability.simulated
    import hemolib.workflow.identify

    monkeypatch.setattr(hemolib.workflow.identify.Setup, "ensembles", lambda self, *args, **kwargs: (
        synthetic_ensemble(60, 1), synthetic_ensemble(30, 2)))
    monkeypatch.setattr(hemolib.emulator, "fit_emulators", functools.partial(
        hemolib.emulator.fit_emulators, degree=1, n_components=9))
    monkeypatch.setattr(hemolib.workflow.identify, "simulate", synthetic_simulate)
    monkeypatch.setattr(hemolib.identifiability.simulated, "simulate", synthetic_simulate)

    def run(columns, *options, files=None):
        out = tmp_path / "report"
        files = files or [str(synthetic_measurements(tmp_path, columns))]
        code = main(["identify", "--model", "windkessel",
                     *[item for f in files for item in ("--data", f)],
                     "--inflow", str(EXAMPLE / "inflow.csv"), *options, "--points", "5",
                     "--starts", "2", "--rounds", "0", "--workers", "1",
                     "--cache", str(tmp_path / "cache"), "--out", str(out), "--quiet"])
        return code, out

    return run


SUMMARY_KEYS = {"model", "design", "outcome", "levels", "class_level", "measurements", "setup",
                "errors", "noise", "warnings", "identifiable", "held", "held_source", "given",
                "needs_values", "conditional", "advice", "parameters", "confirmation",
                "offsets", "fit_quality", "emulator_check", "simulation"}


def _report(out, figures):
    """(summary.json, report.md) of a report folder holding exactly these figures, a complete
    summary and a parameter row per parameter."""
    assert {p.name for p in out.iterdir()} == {"summary.json", "parameters.csv", "report.md",
                                               *figures}
    record = json.loads((out / "summary.json").read_text())
    assert set(record) == SUMMARY_KEYS
    with (out / "parameters.csv").open() as handle:
        assert [r["parameter"] for r in csv.DictReader(handle)] == list(TRUTH)
    return record, (out / "report.md").read_text()


def test_flows_only_no_noise_every_parameter_fixed_reports_that_nothing_is_identifiable(
        synthetic, capsys):
    """The flows-only case: 20 frames of Q2 and Q3, the study's weights, --fix for every
    parameter. The reduced step profiles nothing: the report says so, shows the flat profiles
    and names what would help."""
    code, out = synthetic(["Q2", "Q3"], "--noise", "study", *FIX_ALL)
    printed = capsys.readouterr()
    assert code == 0 and printed.err == ""
    assert "identifiable from Q2+Q3 (every parameter free, confirmed with the PDE): none" in printed.out
    assert "nothing to calibrate" in printed.out
    record, page = _report(out, {"fit.png", "profiles.png"})
    assert record["outcome"] == "none identifiable" and record["identifiable"] == []
    assert record["needs_values"] == [] and record["held"] == pytest.approx(TRUTH)
    assert all(row["ci"]["0.95"] == [None, None] for row in record["parameters"])  # flat
    assert record["advice"][0].startswith("Measure P1 (MPA pressure)")
    assert "**Nothing is identifiable** from Q2+Q3" in page
    assert "- Measure P1 (MPA pressure): every design of the study has it" in page
    assert f"The PDE is checked at the values given: k1 = {TRUTH['k1']:.4g}" in page
    assert "profiles_reduced.png is not drawn: every parameter is held" in page
    assert "![profiles](profiles.png)" in page and "**Calibrated**" not in page


def test_data_that_identify_every_parameter_need_no_held_values(synthetic, capsys):
    code, out = synthetic(["P1", "Q2"], "--fix", "k1=2e7")
    assert code == 0 and capsys.readouterr().err == ""
    record, page = _report(out, {"fit.png", "profiles.png"})
    assert record["outcome"] == "all identifiable" and record["identifiable"] == list(TRUTH)
    assert record["held"] == {} and record["advice"] == []
    for row in record["parameters"]:  # noise-free data: the truth inside every interval
        low, high = row["ci"]["0.95"]
        assert low <= TRUTH[row["name"]] <= high, row["name"]
        assert "calibrated" not in row
    assert "**Every parameter is identifiable** from P1+Q2: none needs holding" in page
    assert "Values given for k1 are not used: the data identify it." in page


def test_one_measured_column_calibrates_what_it_identifies(synthetic, capsys):
    code, out = synthetic(["A2"], "--noise", "A2=0.01cm^2", *FIX_ALL)
    printed = capsys.readouterr().out
    assert code == 0 and f"calibrated with Rp1 = {TRUTH['Rp1']:.4g}" in printed
    record, page = _report(out, {"fit.png", "profiles.png", "profiles_reduced.png"})
    assert record["outcome"] == "calibrated" and record["design"] == "A2"
    assert record["identifiable"] == ["k1", "k2", "k3"]
    assert set(record["held"]) == set(TRUTH) - {"k1", "k2", "k3"}
    assert list(record["fit_quality"]) == ["A2"] and record["emulator_check"]["consistent"]
    assert f"**Calibrated** with Rp1 = {TRUTH['Rp1']:.4g}" in page and "![fit](fit.png)" in page


def test_the_pde_decides_where_the_emulators_are_wrong(synthetic, monkeypatch, capsys):
    """The confirmation's simulator ignores CT1 and CT2 (their shapes left out of P1), the
    emulators were trained on series that have them: the screen calls all nine parameters
    identifiable, the PDE seven. The answer is the PDE's; the report flags the two and shows
    the PDE's -LL at their deciding points, and holds them at the values given."""
    import hemolib.identifiability.simulated

    def without_compliance(model, params, **options):
        result = synthetic_simulate(model, params, **options)
        u = SPACE.to_unit(options["bounds"].validate(params)[None])[0]
        phase = 2 * np.pi * INSTANTS / PERIOD
        pressure = result.pressure.copy()
        pressure[0, 1] -= 5.0 * (u[7] * np.sin(4 * phase) + u[8] * np.cos(4 * phase))
        return dataclasses.replace(result, pressure=pressure)

    monkeypatch.setattr(hemolib.identifiability.simulated, "simulate", without_compliance)
    fixes = ["--fix", f"CT1={TRUTH['CT1']!r}", "--fix", f"CT2={TRUTH['CT2']!r}"]
    code, out = synthetic(["P1", "Q2"], "--noise", "study", *fixes)
    printed = capsys.readouterr().out
    assert code == 0
    seven = [n for n in TRUTH if n not in ("CT1", "CT2")]
    assert f"confirmed with the PDE): {', '.join(seven)}" in printed
    assert f"the emulator screen called identifiable: {', '.join(TRUTH)}" in printed
    record, page = _report(out, {"fit.png", "profiles.png", "profiles_reduced.png"})
    assert record["identifiable"] == seven and record["outcome"] == "calibrated"
    assert record["confirmation"]["screen_identifiable"] == list(TRUTH)
    assert record["confirmation"]["confirmed"] == ["full", "reduced"]
    rows = {r["name"]: r for r in record["parameters"]}
    for name in ("CT1", "CT2"):
        assert rows[name]["differs"] and rows[name]["screen"]["class"] == "identifiable"
        assert rows[name]["class"] == "non-identifiable" and rows[name]["ci"]["0.95"] == [None, None]
        assert [end["status"] for end in rows[name]["pde_ends"]["0.95"]] == ["open at bound"] * 2
        assert f"- {name}: the screen says identifiable, the PDE non-identifiable" in page
    for name in seven:
        assert not rows[name]["differs"] and rows[name]["calibrated"]["confirmed"]
        low, high = rows[name]["calibrated"]["ci"]["0.999"]
        assert (low is None or low <= TRUTH[name]) and (high is None or TRUTH[name] <= high), name
    assert set(record["held"]) == {"CT1", "CT2"}
    assert "## The simulator's verdict" in page and "emulator screen" in page


def test_noise_on_sparse_frames_is_confirmed_with_the_pde(synthetic, capsys):
    """20 frames of one beat, fewer than the model's 32 instants: the samples' covariance is
    full rank however few they are, so the PDE's likelihood whitens and confirms the answer
    (it could not while the frames were resampled to the instants)."""
    code, out = synthetic(["P1"], "--noise", "P1=2%")
    printed = capsys.readouterr().out
    assert code == 0 and "(every parameter free, confirmed with the PDE)" in printed
    record, page = _report(out, {"fit.png", "profiles.png"})
    assert record["confirmation"]["confirmed"] == ["full"]
    assert all(row["confirmed"] for row in record["parameters"])
    assert "**Not confirmed with the PDE**" not in page


def test_a_pde_failing_at_the_estimate_is_reported_not_raised(synthetic, monkeypatch, capsys):
    import hemolib.workflow.identify

    def unstable(*args, **kwargs):
        raise StabilityError("non-finite pressure at step 12")

    monkeypatch.setattr(hemolib.workflow.identify, "simulate", unstable)
    code, out = synthetic(["A2"], "--noise", "A2=0.01cm^2", *FIX_ALL)
    printed = capsys.readouterr()
    assert code == 0 and printed.err == ""
    assert ("warning: the PDE failed at the estimate (StabilityError: non-finite pressure at step "
            "12)") in printed.out
    record, page = _report(out, {"profiles.png", "profiles_reduced.png"})
    assert record["outcome"] == "calibrated"
    assert record["simulation"] == {"cycles": None, "converged": False, "error": {
        "type": "StabilityError", "message": "non-finite pressure at step 12"}}
    assert record["fit_quality"] is None and record["emulator_check"] is None
    assert ("**The PDE failed at the estimate**: StabilityError: non-finite pressure at step "
            "12") in page
    assert "fit.png is not drawn: the PDE failed at the estimate" in page
    assert "![fit]" not in page


def test_a_figure_that_fails_is_named_in_the_report_and_loses_nothing(synthetic, tmp_path,
                                                                      monkeypatch):
    import hemolib.plotting
    from hemolib.workflow.report import LOG, write_report

    result = identify("windkessel", synthetic_measurements(tmp_path, ["P1"]),
                      inflow=EXAMPLE / "inflow.csv", cache=tmp_path / "cache",
                      progress=False, **COARSE)
    out = tmp_path / "report"
    out.mkdir()
    (out / "profiles_reduced.png").write_bytes(b"of an earlier report")

    def failing(*args, **kwargs):
        raise ZeroDivisionError("integer division or modulo by zero")

    real = hemolib.plotting.plot_profiles
    monkeypatch.setattr(hemolib.plotting, "plot_profiles", failing)
    page = write_report(result, out)
    record, text = _report(out, {"fit.png", LOG})
    assert record["outcome"] == "all identifiable"
    assert ("*profiles.png is not drawn: ZeroDivisionError: integer division or modulo by zero "
            f"(the traceback is in {LOG}).*") in text and page == out / "report.md"
    log = (out / LOG).read_text()
    assert log.startswith("profiles.png:\nTraceback") and "in failing" in log
    monkeypatch.setattr(hemolib.plotting, "plot_profiles", real)
    write_report(result, out)  # drawn now: the log of the failure goes
    assert "not drawn" not in _report(out, {"fit.png", "profiles.png"})[1]


def test_an_unexpected_failure_is_one_line_naming_it_and_a_log(tmp_path, patient, monkeypatch,
                                                               capsys):
    import hemolib.workflow.identify

    def failing(*args, **kwargs):
        raise ZeroDivisionError("integer division or modulo by zero")

    monkeypatch.setattr(hemolib.workflow.identify, "identify", failing)
    out = tmp_path / "r"
    assert main(["identify", "--model", "windkessel", "--data", str(patient),
                 "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("error: identify failed: ZeroDivisionError: integer division or modulo "
                          "by zero (hemolib/cli.py:")
    assert err.endswith(f"in cmd_identify); the traceback is in {out / 'identify.log'}\n")
    log = (out / "identify.log").read_text()
    assert log.startswith(f"python -m hemolib identify --model windkessel --data {patient}")
    assert "Traceback (most recent call last)" in log and "in failing" in log


def test_identify_on_a_dask_cluster_gives_the_local_summary(synthetic, tmp_path):
    """The profiles and the PDE confirmation on a 2-worker Dask cluster reached over TCP on
    loopback give the summary.json of the run in this process, but for the count of
    simulations (workers may simulate a point twice before either has cached it). The
    workers are threads of this process, so that they see the synthetic problem's
    stand-ins; notebook 05's check runs worker processes."""
    distributed = pytest.importorskip("distributed")
    options = ["P1", "Q2"], "--fix", f"CT1={TRUTH['CT1']!r}", "--fix", f"CT2={TRUTH['CT2']!r}"
    code, out = synthetic(*options)
    assert code == 0
    local = json.loads((out / "summary.json").read_text())
    (out / "summary.json").unlink()
    shutil.rmtree(tmp_path / "cache" / "pde_runs")  # the cluster simulates them again
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        code, out = synthetic(*options, "--scheduler", cluster.scheduler_address)
    assert code == 0
    remote = json.loads((out / "summary.json").read_text())
    assert local["confirmation"]["confirmed"]  # the PDE confirmed the answer
    for record in (local, remote):
        record["confirmation"].pop("simulations")
    assert remote == local


def test_the_findings_of_an_identification_are_written_from_its_summary():
    from hemolib.workflow.report import format_findings

    row = lambda name, cls, **more: {"name": name, "class": cls, **more}  # noqa: E731
    record = {"design": "P1+Q2+Q3", "outcome": "some identifiable", "confirmation": {"confirmed": ["full"]},
              "parameters": [row("k1", "non-identifiable"), row("k3", "identifiable", differs=True),
                             row("Rd1", "identifiable",
                                 calibrated={"class": "identifiable"})],
              "held": {"k1": 2e7}, "held_source": "given",
              "fit_quality": {"P1": {"ratio": 1.02}, "Q2": {"ratio": None}}}
    check = {"contains_truth": {"full/k3": True, "reduced/Rd1": False},
             "rms_over_generating_sd": {"P1": 0.97}}
    assert format_findings(record, check).splitlines() == [
        "* **P1+Q2+Q3**, every parameter free (confirmed with the PDE): identifiable k3, Rd1 "
        "of 3; outcome: some identifiable.",
        "* The PDE changed the emulator screen's class of k3.",
        "* Calibrated with k1 = 2e+07 held (given): identifiable Rd1 of 1; these intervals are "
        "conditional on the held values.",
        "* The PDE at the estimate: RMS / noise sd P1 1.02.",
        "* Against the truth (synthetic data): 1 of 2 identifiable intervals contain the true "
        "value; **missed: reduced/Rd1**; RMS / generating sd P1 0.97."]
    record["confirmation"]["confirmed"] = []
    assert "(the emulator screen's, not confirmed)" in format_findings(record)


@pytest.mark.parametrize("fixed, error, message", [
    ({"K1": 2e7}, ParameterError, "unknown: K1"),
    ({"k1": 2e9}, BoundsError, "k1 = .* is outside the sampling bounds"),
    ({"k2": "soft"}, ParameterError, "k2 = 'soft' is not a number"),
])
def test_values_to_hold_are_checked_before_anything_is_fitted(fixed, error, message, monkeypatch,
                                                               tmp_path):
    import hemolib.identifiability as identifiability

    def no_study(*args, **kwargs):
        raise AssertionError("profiled before the values to hold were checked")

    monkeypatch.setattr(identifiability, "run_study", no_study)
    with pytest.raises(error, match=message):
        identify("windkessel", EXAMPLE / "patient.csv", inflow=EXAMPLE / "inflow.csv",
                 noise={"P1": "3%", "Q2": "3%", "Q3": "3%"}, fixed=fixed, ensembles=EXAMPLE,
                 cache=tmp_path, progress=False)
    assert not any(tmp_path.iterdir())  # nothing simulated, fitted or saved


def test_a_sign_flipped_inflow_is_refused_before_it_is_simulated(tmp_path):
    from hemolib.errors import InflowError

    rows = (EXAMPLE / "inflow.csv").read_text().splitlines()
    flipped = rows[:2] + [f"{t}, {-float(q)}" for t, q in (r.split(",") for r in rows[2:])]
    path = tmp_path / "flipped.csv"
    path.write_text("\n".join(flipped) + "\n")
    with pytest.raises(InflowError, match="has a mean flow of -.* not positive: is the probe's "
                                          "sign flipped"):
        simulate("windkessel", parameter_space("windkessel").as_dict(
            parameter_space("windkessel").from_theta(np.zeros(9))), inflow=path)
    assert main(["identify", "--model", "windkessel", "--data", str(EXAMPLE / "patient.csv"),
                 "--inflow", str(path), "--ensembles", str(EXAMPLE), "--cache",
                 str(tmp_path / "cache"), "--out", str(tmp_path / "out"), "--quiet"]) != 0


def test_the_studys_weights_and_several_files_are_warned_of():
    from types import SimpleNamespace

    from hemolib.workflow.report import STUDY_WEIGHTS_WARNING, warnings_of

    one, two = (SimpleNamespace(files=("a.csv", "b.csv")[:n]) for n in (1, 2))
    assert warnings_of(SimpleNamespace(errors={"measurement": {"kind": "study"}},
                                       measurements=one)) == [STUDY_WEIGHTS_WARNING]
    assert warnings_of(SimpleNamespace(errors={"measurement": {"kind": "absolute"}},
                                       measurements=one)) == []
    assert "depend on the units" in STUDY_WEIGHTS_WARNING and "--noise" in STUDY_WEIGHTS_WARNING
    (several,) = warnings_of(SimpleNamespace(errors={"measurement": {"kind": "absolute"}},
                                             measurements=two, offsets={}))
    assert several.startswith("2 measurement files are taken as synchronised")
    assert warnings_of(SimpleNamespace(errors={"measurement": {"kind": "absolute"}},
                                       measurements=two, offsets={"b.csv": {}})) == []


TRUE_OFFSET = 0.043
"""The time [s] by which the MRI file of the two-file tests runs behind the catheter's clock."""


def _two_files(folder):
    """A catheter file of MPA pressure over 2 beats at 100 samples per beat and an MRI file of
    LPA flow at 16 frames whose clock runs :data:`TRUE_OFFSET` behind, both noise-free."""
    times = np.arange(200) * PERIOD / 100
    values = synthetic_series(np.array(list(TRUTH.values())), times)["P1"][0]
    catheter = _write(folder / "catheter.csv", "t [s], P1 [mmHg]\n" + "\n".join(
        f"{t:.5f}, {v:.8g}" for t, v in zip(times, values)) + "\n")
    return catheter, synthetic_measurements(folder, ["Q2"], frames=16, name="mri",
                                            offset=TRUE_OFFSET)


def test_two_files_of_other_samplings_and_clocks_are_analysed_together(synthetic, tmp_path,
                                                                     capsys):
    """The two files with sds given: one analysis of both columns at their own times, the MRI
    file's offset estimated as a nuisance and inside its intervals, the truth inside every
    parameter interval, the files named, and no warning of synchronisation."""
    catheter, flow = _two_files(tmp_path)
    code, out = synthetic(None, "--noise", "P1=0.5mmHg", "--noise", "Q2=0.5mL/s",
                          files=[str(catheter), str(flow)])
    printed = capsys.readouterr().out
    assert code == 0 and "synchronised" not in printed
    assert re.search(r"time offset of .*mri.csv: 43.0 ms behind the inflow's clock \(95 % "
                     r"interval \[4\d.\d+, 4\d.\d+\] ms\)", printed), printed
    record, page = _report(out, {"fit.png", "profiles.png"})
    (offset,) = record["offsets"].values()
    assert offset["quantities"] == ["Q2"] and offset["by"] == "pde"
    assert abs(offset["estimate"] - TRUE_OFFSET) < 1e-3 * PERIOD
    for level in ("0.95", "0.999"):
        low, high = offset["intervals"][level]
        assert low < TRUE_OFFSET < high and high - low < 0.05 * PERIOD, level
    assert "## Time offsets" in page and "mri.csv" in page
    assert record["measurements"]["files"] == [str(catheter), str(flow)]
    assert record["measurements"]["series"]["P1"]["samples"] == 200
    assert record["measurements"]["series"]["Q2"]["samples"] == 16
    for row in record["parameters"]:
        if row["class"] == "identifiable":
            low, high = row["ci"]["0.999"]
            assert low <= TRUTH[row["name"]] <= high, row["name"]
    assert set(record["fit_quality"]) == {"P1", "Q2"}
    assert record["fit_quality"]["Q2"]["ratio"] < 0.2  # the samples compared on the inflow's clock


def test_files_taken_as_synchronised_are_warned_of_and_misfit_an_offset(synthetic, tmp_path,
                                                                        capsys):
    """--synchronised: no offset estimated, the warning printed and in summary.json, and the
    MRI flow's 43 ms offset left in its residuals (RMS several sds)."""
    catheter, flow = _two_files(tmp_path)
    code, out = synthetic(None, "--noise", "P1=0.5mmHg", "--noise", "Q2=0.5mL/s",
                          "--synchronised", "--no-confirm", files=[str(catheter), str(flow)])
    assert code == 0 and "warning: 2 measurement files are taken as synchronised" in (
        capsys.readouterr().out)
    record, _ = _report(out, {"fit.png", "profiles.png"})
    assert record["offsets"] == {} and any("synchronised" in w for w in record["warnings"])
    assert record["fit_quality"]["Q2"]["ratio"] > 3

@pytest.mark.parametrize("window, message", [
    ("mri.csv", "--frame-window 'mri.csv': give FILE.csv=SECONDS"),
    ("mri.csv=fast", "--frame-window 'mri.csv=fast': give FILE.csv=SECONDS"),
    (f"{EXAMPLE / 'patient.csv'}=0.04", "is given a frame window but not among the "
                                        "measurements files"),
])
def test_bad_frame_windows_are_refused_before_anything_is_simulated(window, message, tmp_path,
                                                                    capsys):
    code = main(["identify", "--model", "windkessel", "--data", str(EXAMPLE / "mri.csv"),
                 "--data", str(EXAMPLE / "catheter.csv"), "--frame-window", window,
                 "--inflow", str(EXAMPLE / "inflow.csv"), "--ensembles", str(EXAMPLE),
                 "--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "out"), "--quiet"])
    assert code != 0 and re.search(message, capsys.readouterr().err.replace("\n", " "))
    assert not (tmp_path / "cache").exists()
