"""``hemolib.identify``: the noise of resampled measurements, the held values, intervals at
other levels, the fit check and the command line."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from hemolib.cli import main
from hemolib.datasets import load_dataset
from hemolib.errors import BoundsError, DatasetError, MeasurementError, ParameterError
from hemolib import simulate
from hemolib.identifiability import (THRESHOLD, EmulatorCovariance, ErrorModel, MeasurementNoise,
                                     ProfileOptions, fit_mle, interval_at, make_problem,
                                     profile_problem)
from hemolib.identification import (FULL_FIT, held_values, identify, level_delta, measurement_noise,
                              resolve_setup)
from hemolib.measurements import analysis_instants, periodic_smoother, read_measurements
from hemolib.parameters import parameter_space
from hemolib.pipeline import DATA
from test_identifiability import linear

PERIOD = 0.8


def test_resampled_noise_has_the_covariance_of_its_smoother():
    """Independent noise of sd 0.5 at 100 instants, resampled to the 32 analysis instants:
    under sd^2 S S^T the squared Mahalanobis norm per instant averages 1 (chi2_32 / 32 over
    400 replicates: sd 0.0125); taken as independent instants of variance sd^2 it is about
    (2K + 1)/n = 0.65, intervals too wide by 1/sqrt(0.65)."""
    t = np.arange(100) * PERIOD / 100
    smoother = periodic_smoother(t, PERIOD, analysis_instants(PERIOD))
    rng = np.random.default_rng(4)
    resampled = (smoother @ rng.normal(0.0, 0.5, (100, 400))).T
    blocks = [np.ones(32)]
    for shape, expected in ((smoother @ smoother.T, 1.0), (None, 65 / 100)):
        covariance = MeasurementNoise("absolute", {"P1": 0.5}, shape=shape).covariance(["P1"],
                                                                                        blocks)
        norms = np.sum(resampled * np.linalg.solve(covariance, resampled.T).T, axis=1) / 32
        assert np.mean(norms) == pytest.approx(expected, abs=0.05)
    # an emulator error as large as that measurement noise has a share of 1 (mean eigenvalue of
    # the emulator covariance whitened by the measurement's variances, 0.65 sd^2 here)
    shape = smoother @ smoother.T
    emulator = EmulatorCovariance(("P1",), (32,), 0.25 * shape)
    errors = ErrorModel(MeasurementNoise("absolute", {"P1": 0.5}, shape=shape), (emulator,))
    assert errors.emulator_share(["P1"], blocks) == pytest.approx(1.0)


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


def test_measurement_noise_is_absolute_with_the_resampling_shape_or_the_study(patient):
    data = read_measurements(patient, PERIOD, noise=["P1=0.5mmHg", "Q2=10%"])
    noise = measurement_noise(data)
    assert noise.kind == "absolute"
    # 10 % of the largest |Q2| sample, 70 L/min = 1166.7 mL/s
    assert noise.sd == pytest.approx({"P1": 0.5, "Q2": 0.1 * 70 * 1000 / 60}, rel=1e-3)
    np.testing.assert_allclose(noise.shape, data.smoother @ data.smoother.T)
    assert measurement_noise(read_measurements(patient, PERIOD)).kind == "study"
    with pytest.raises(MeasurementError, match="not for Q2"):
        measurement_noise(read_measurements(patient, PERIOD, noise="P1=0.5mmHg"))


def test_held_values_hold_the_non_identifiable_parameters_as_asked():
    space = parameter_space("windkessel")
    theta = space.to_theta(np.array([1e7, -20, 1e5, 2, 2, 8, 8, 0.3, 0.3]))
    non = ["k1", "CT1"]
    assert held_values(None, non, theta, space) == ({}, None, ("k1", "CT1"))
    assert held_values(None, [], theta, space) == ({}, None, ())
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
                                           r"in .*train.npz.*inflow \(sha256"):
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
    inside every identifiable parameter's 99.9 % interval."""
    truth = json.loads((EXAMPLE / "truth.json").read_text())["truth"]
    fixes = [item for name in ("k1", "k2") for item in ("--fix", f"{name}={truth[name]}")]
    out = tmp_path / "report"
    assert main(["identify", "--model", "windkessel", "--data", str(EXAMPLE / "patient.csv"),
                 "--inflow", str(EXAMPLE / "inflow.csv"), "--noise", "P1=3%", "--noise",
                 "Q2=3%", "--noise", "Q3=3%", *fixes, "--ensembles", str(EXAMPLE),
                 "--points", "7", "--starts", "2", "--rounds", "1", "--out", str(out),
                 "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "calibrated with k1 = 2e+07, k2 = -22 held (given)" in printed
    assert {p.name for p in out.iterdir()} == {"summary.json", "parameters.csv", "report.md",
                                               "fit.png", "profiles.png", "profiles_reduced.png"}
    record = json.loads((out / "summary.json").read_text())
    assert record["design"] == "P1+Q2+Q3" and record["held"] == {"k1": 2e7, "k2": -22.0}
    assert record["errors"]["measurement"]["kind"] == "absolute"
    assert record["setup"]["period"] == pytest.approx(0.8)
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
    with (out / "parameters.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["parameter"] for r in rows] == list(truth)
    assert rows[0]["95 % lower (all free)"] == "open" and rows[0]["held at"] == "20000000.0"


def test_the_report_asks_for_values_and_names_the_study_weights():
    from hemolib.identification_report import report_markdown

    row = {"name": "k1", "unit": "g cm^-1 s^-2", "bounds": [1e6, 1e8], "class": "non-identifiable",
           "mle": 5e6, "ci": {"0.95": [None, None], "0.999": [None, None]}, "held_at": None}
    record = {"model": "windkessel", "design": "P1", "levels": [0.95, 0.999], "class_level": 0.95,
              "parameters": [row], "identifiable": [], "held": {}, "held_source": None,
              "given": [],
              "needs_values": ["k1"], "fit_quality": {"P1": {"rms": 1.0, "sd": None, "ratio": None}},
              "emulator_check": {"mahalanobis_per_dof": 40.0, "instants": 32, "p_value": 0.0,
                                 "consistent": False},
              "errors": {"measurement": {"kind": "study", "sd": None}}}
    page = report_markdown(record, ["fit.png"], ["SYNTHETIC"])
    assert "> SYNTHETIC" in page and "from P1" in page
    assert "every parameter free** (95 % profile-likelihood intervals over the whole bounds): none" in page
    assert "**Not calibrated**: give values for k1" in page
    assert "| k1 | g cm^-1 s^-2 | [1e+06, 1e+08] | non-identifiable | 5e+06 | [open, open] |" in page
    assert "the study's (sigma^2 = each series' mean)" in page and "![fit](fit.png)" in page
    assert "Warning: the emulators are biased at the estimate" in page
    assert "are not used" not in page
    given = report_markdown(record | {"identifiable": ["Rp1"], "given": ["Rp1", "k2"]}, [], [])
    assert "Values given for Rp1 are not used: the data identify it." in given
    assert "**Structured tree**" not in page
    consistent = {"mahalanobis_per_dof": 1.0, "instants": 32, "p_value": 0.5, "consistent": True}
    tree = report_markdown(record | {"model": "structured-tree", "emulator_check": consistent},
                           [], [])
    assert "**Structured tree**" in tree and "notebook 05" in tree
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
                      n_points=5, n_starts=2, max_rounds=1, progress=False)
    assert result.held and result.held_source == "full fit" and result.reduced is not None
    full_fit = result.space.from_theta(result.full.fit.theta)
    for name, value in result.held.items():
        assert result.classes()[name] != "identifiable"
        assert value == pytest.approx(full_fit[result.space.index(name)], rel=1e-12)
        assert result.estimate[name] == pytest.approx(value, rel=1e-12)
    assert set(result.classes("reduced")) == set(result.space.names) - set(result.held)


def test_emulator_check_accepts_errors_of_its_model_and_flags_larger_ones():
    from hemolib.identification import emulator_check

    rng = np.random.default_rng(2)
    factor = rng.normal(size=(64, 64)) / 8
    covariance = factor @ factor.T + 0.1 * np.eye(64)
    draws = rng.multivariate_normal(np.zeros(64), covariance, 200)
    checks = [emulator_check(r, covariance) for r in draws]
    assert np.mean([c["mahalanobis_per_dof"] for c in checks]) == pytest.approx(1.0, abs=0.05)
    assert np.mean([c["consistent"] for c in checks]) > 0.99  # 1e-3 false alarms expected
    biased = emulator_check(draws[0] + 3 * np.sqrt(np.diag(covariance)), covariance)
    assert not biased["consistent"] and biased["p_value"] < 1e-3 and biased["instants"] == 64
