"""Measurements and inflow from CSV files: units, the inflow's periodic resampling, period
rules, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hemolib import MeasurementError
from hemolib.datasets import load_dataset
from hemolib.measurements import (analysis_instants, check_period, parse_noise, periodic_fit,
                                  read_inflow, read_measurement_files, read_measurements)
from hemolib.simulator.inflow import inflow_samples
from hemolib.simulator.settings import preset

DATA = Path(__file__).resolve().parents[1] / "data"
T = 0.9
MMHG_PA = 133.322387415  # 1 mmHg in Pa, by definition of the conventional millimetre of mercury


def angle(t):
    """2 pi t/T: the phase angle [rad] at times t [s]."""
    return 2 * np.pi * np.asarray(t) / T


def signal(t):
    """A smooth periodic test signal, range about 8 around 10."""
    return 10 + 3 * np.sin(angle(t)) + np.cos(2 * angle(t) + 0.3)


def write(path, header, t, *columns):
    """A CSV file of a header and one row per time; returns the path."""
    rows = [header] + [", ".join(f"{v:.12g}" for v in row) for row in zip(t, *columns)]
    path.write_text("\n".join(rows) + "\n")
    return path


def signal_range():
    y = signal(np.linspace(0, T, 10001))
    return y.max() - y.min()


def test_analysis_instants_are_the_data_sets_instants():
    np.testing.assert_allclose(analysis_instants(T), load_dataset(DATA / "windkessel/test.npz").t,
                               rtol=1e-12)
    np.testing.assert_allclose(analysis_instants(T, 1024),
                               load_dataset(DATA / "structured-tree/test.npz").t, rtol=1e-12)


def test_units_convert_by_their_definitions(tmp_path):
    t = np.arange(20) * T / 20
    y = signal(t)  # in mmHg, mL/s and cm^2
    factors = {  # one unit in hemolib's unit, from the definitions
        "P1 [kPa]": 1000 / MMHG_PA, "P2 [Pa]": 1 / MMHG_PA, "P3 [dyn/cm^2]": 0.1 / MMHG_PA,
        "Q2 [L/min]": 1000 / 60, "Q3 [mL/min]": 1 / 60, "A1 [mm^2]": 0.01, "A2 [m^2]": 1e4,
        "A3 [cm²]": 1.0}
    path = write(tmp_path / "m.csv", "t [ms], " + ", ".join(factors), t * 1000,
                 *(y / f for f in factors.values()))
    m = read_measurements(path, T)
    assert m.outputs == ("P1", "P2", "P3", "Q2", "Q3", "A1", "A2", "A3")
    assert m.units == {h[:2]: h[4:-1] for h in factors}
    for qoi, samples in m.samples.items():
        np.testing.assert_allclose(m.times[qoi], t, rtol=1e-12)
        np.testing.assert_allclose(samples, y, rtol=1e-9, err_msg=qoi)


@pytest.mark.parametrize("column, factor", [
    ("A1 [cm2]", 1.0), ("A1 [cm^2]", 1.0), ("A1 [ CM ^ 2 ]", 1.0), ("A1 [cm²]", 1.0),
    ("A1 [MM2]", 0.01), ("P2 [mm Hg]", 1.0), ("P2 [MMHG]", 1.0), ("P2 [kpa]", 1000 / MMHG_PA),
    ("P2 [dyn/cm2]", 0.1 / MMHG_PA), ("Q3 [l/MIN]", 1000 / 60), ("Q3 [cm3/s]", 1.0),
    ("  q3   [mL/s]  ", 1.0)])
def test_unit_spellings(tmp_path, column, factor):
    t = np.arange(16) * T / 16
    path = write(tmp_path / "m.csv", f"time [s],{column}", t, signal(t))
    (series,) = read_measurements(path, T).samples.values()
    np.testing.assert_allclose(series, signal(t) * factor, rtol=1e-9)


@pytest.mark.parametrize("times", ["uniform", "uneven", "three cycles, offset"])
def test_periodic_resampling_at_20_samples_per_cycle(times):
    rng = np.random.default_rng(4)
    t = {"uniform": np.arange(20) * T / 20,
         "uneven": (np.arange(20) + rng.uniform(-0.3, 0.3, 20)) * T / 20 + 0.01,
         "three cycles, offset": 0.37 * T + np.arange(60) * T / 20}[times]
    s = analysis_instants(T)
    assert np.max(np.abs(periodic_fit(t, signal(t), T, s) - signal(s))) <= 1e-3 * signal_range()


def test_cycles_are_averaged():
    rng = np.random.default_rng(7)
    t = np.arange(60) * T / 20
    y = signal(t) + rng.normal(0, 0.5, t.size)
    s = analysis_instants(T)
    rms = [np.sqrt(np.mean((periodic_fit(t[:n], y[:n], T, s) - signal(s)) ** 2)) for n in (20, 60)]
    assert rms[1] < 0.75 * rms[0]


def test_harmonics_the_sampling_resolves_are_kept_up_to_the_cap():
    t = np.arange(20) * T / 20  # resolves 9 harmonics
    s = np.linspace(0, T, 101)
    np.testing.assert_allclose(periodic_fit(t, np.cos(9 * angle(t)), T, s), np.cos(9 * angle(s)),
                               atol=1e-9)
    t = np.arange(100) * T / 100  # would resolve 49; the fit keeps 32 (33 is orthogonal to them)
    fitted = periodic_fit(t, 10 + np.cos(32 * angle(t)) + np.cos(33 * angle(t)), T, s)
    np.testing.assert_allclose(fitted, 10 + np.cos(32 * angle(s)), atol=1e-9)


def test_a_gap_limits_the_harmonics_so_that_noise_stays_small():
    t = np.linspace(0.1 * T, T, 50, endpoint=False)  # 55 samples per cycle, a gap of 0.118 T
    y = signal(t) + np.random.default_rng(1).normal(0, 0.01, t.size)
    s = analysis_instants(T)
    assert np.max(np.abs(periodic_fit(t, y, T, s) - signal(s))) < 0.05


def test_noise_is_kept_with_the_series(tmp_path):
    t = np.arange(32) * T / 32
    path = write(tmp_path / "m.csv", "t [s], P1 [mmHg], Q2 [mL/s]", t, signal(t), signal(t))
    m = read_measurements(path, T, noise="P1=2mmHg, Q2=5%")
    assert m.noise == {"P1": ("absolute", 2.0), "Q2": ("relative", 0.05)}
    summary = m.describe()
    assert summary["period"] == T and summary["series"]["P1"]["samples"] == 32
    assert summary["series"]["Q2"]["file unit"] == "mL/s"
    assert summary["noise"]["Q2"] == {"kind": "relative", "sd": 0.05}
    with pytest.raises(MeasurementError, match="noise is given for A3, which .*m.csv.* does not"):
        read_measurements(path, T, noise=["A3=0.1cm^2"])


@pytest.mark.parametrize("spec, expected", [
    ("P1=2mmHg", {"P1": ("absolute", 2.0)}),
    ("Q2=5%", {"Q2": ("relative", 0.05)}),
    ("A2=0.05cm^2", {"A2": ("absolute", 0.05)}),
    (" p3 = 0.2 kPa , A1=5 mm2", {"P3": ("absolute", 200 / MMHG_PA), "A1": ("absolute", 0.05)}),
    (["Q3=6L/min", "P2=1e-1%"], {"Q3": ("absolute", 100.0), "P2": ("relative", 0.001)}),
])
def test_noise_specifications(spec, expected):
    levels = parse_noise(spec)
    assert levels.keys() == expected.keys()
    for qoi, (kind, value) in expected.items():
        assert levels[qoi][0] == kind and levels[qoi][1] == pytest.approx(value, rel=1e-12)


@pytest.mark.parametrize("spec, pattern", [
    ("P1=0mmHg", "must be positive, got 0"), ("Q2=-5%", "must be positive, got -5"),
    ("P1=2", "no unit; append one of mmHg, kPa"), ("P1=2bar", "unknown pressure unit 'bar'"),
    ("Q1=5%", "Q1 is not a measured quantity"), ("P1=2mmHg, P1=3mmHg", "given twice"),
    ("P1 two mmHg", "not of the form QOI=VALUE UNIT")])
def test_bad_noise_specifications(spec, pattern):
    with pytest.raises(MeasurementError, match=pattern):
        parse_noise(spec)


def table(header, n=20, edits=(), column=signal):
    """CSV text: ``header``, n rows (t, column(t)) over one cycle; (i, row) edits replace rows."""
    t = np.arange(n) * T / n
    rows = [f"{ti:.6f}, {column(ti):.6f}" for ti in t]
    for i, row in edits:
        rows[i] = row
    return "\n".join([header, *rows])


SWAPPED = [(3, f"{4 * T / 20:.6f}, 1"), (4, f"{3 * T / 20:.6f}, 1")]
MALFORMED = {  # case: (file text, fragments the message must contain)
    "missing time column": (table("P1 [mmHg], Q2 [mL/s]"),
                            ["needs a time column", "'t [s], P1 [mmHg]"]),
    "unknown column": (table("t [s], P4 [mmHg]"),
                       ["unknown or repeated column 'P4'", "P1, A1, P2"]),
    "unknown unit": (table("t [s], P1 [bar]"),
                     ["column 'P1'", "unknown pressure unit 'bar'", "mmHg, kPa, Pa, dyn/cm^2"]),
    "column without a unit": (table("t [s], Q2"), ["column 'Q2' has no unit", "'Q2 [mL/s]'"]),
    "NaN cell": (table("t [s], P1 [mmHg]", edits=[(4, "0.18, nan")]),
                 ["line 6, column P1", "'nan' is not a finite number", "fill in the value"]),
    "non-numeric cell": (table("t [s], P1 [mmHg]", edits=[(7, "0.315, 1O.2")]),
                         ["line 9, column P1", "'1O.2' is not a finite number"]),
    "missing cell": (table("t [s], P1 [mmHg]", edits=[(2, "0.09")]),
                     ["line 4", "1 values for 2 columns"]),
    "time not increasing": (table("t [s], P1 [mmHg]", edits=SWAPPED),
                            ["line 6", "time 0.135 s does not follow 0.18 s", "sort the rows"]),
    "one sample": ("t [s], P1 [mmHg]\n0.1, 12\n", ["1 sample; at least 2"]),
    "negative area": (table("t [s], A2 [mm^2]", edits=[(9, "0.405, -3")]),
                      ["line 11, column A2", "area -0.03 cm^2 is negative", "'mm^2'"]),
    "zero pressure": (table("t [s], P1 [mmHg]", edits=[(4, "0.180, 0")]),
                      ["line 6, column P1", "pressure 0 mmHg is zero (a missing value?)"]),
    "negative pressure": (table("t [s], P3 [kPa]", column=lambda t: -1.0),
                          ["line 2, column P3", "pressure -7.50", "is negative"]),
    "Q1 as a measurement": (table("t [s], P1 [mmHg], Q1 [mL/s]"),
                            ["column 'Q1' is the inflow", "not a measurement", "read_inflow"]),
    "empty file": ("", ["is empty", "header such as 't [s], P1 [mmHg]"]),
    "header only": ("# exported\nt [s], P1 [mmHg]\n\n", ["has no data rows"]),
    "no measured column": ("t [s]\n0\n1\n", ["at least one of P1, A1, P2"]),
}


@pytest.mark.parametrize("case", MALFORMED)
def test_malformed_measurements(tmp_path, case):
    text, fragments = MALFORMED[case]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(MeasurementError) as raised:
        read_measurements(path, T)
    message = str(raised.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message
    assert list(tmp_path.iterdir()) == [path]  # nothing written


def inflow(t):
    """A smooth inflow [mL/s]."""
    return 150 + 100 * np.sin(angle(t)) + 40 * np.cos(2 * angle(t) + 0.3)


def assert_inflow(path, n=512, **kwargs):
    period, flow = read_inflow(path, n=n, **kwargs)
    assert period == pytest.approx(T, rel=1e-12)
    np.testing.assert_allclose(flow, inflow(np.arange(1, n + 1) * T / n), rtol=1e-9)


def test_inflow_open_even_rows_from_zero_in_litres_per_minute(tmp_path):
    t = np.arange(40) * T / 40
    assert_inflow(write(tmp_path / "q.csv", "t [s], Q1 [L/min]", t, inflow(t) * 60 / 1000))


def test_inflow_open_even_rows_in_the_simulators_layout(tmp_path):
    t = np.arange(1, 41) * T / 40
    assert_inflow(write(tmp_path / "q.csv", "t [ms], Q1 [mL/min]", t * 1000, inflow(t) * 60))


def test_inflow_closed_uneven_rows_drop_the_closing_row(tmp_path):
    t = np.concatenate(([0.0], np.sort(np.random.default_rng(3).uniform(0.01, T - 0.01, 38)), [T]))
    q = inflow(t)
    q[-1] += 0.1  # closes the cycle within 1e-3 of the peak; kept, it would bias the fit
    assert_inflow(write(tmp_path / "q.csv", "t [s], Q1 [mL/s]", t, q))


def test_inflow_samples_feed_the_solver(tmp_path):
    settings = preset("windkessel")
    t = np.arange(64) * T / 64
    _, flow = read_inflow(write(tmp_path / "q.csv", "t [s], Q1 [mL/s]", t, inflow(t)))
    np.testing.assert_array_equal(inflow_samples(flow, settings), flow)
    assert flow.size == settings.steps_per_period


def test_ambiguous_inflow_needs_the_period(tmp_path):
    t = np.arange(41) * T / 40  # evenly spaced and closed: T = 0.9 s or 0.9225 s
    path = write(tmp_path / "q.csv", "t [s], Q1 [mL/s]", t, inflow(t))
    with pytest.raises(MeasurementError, match=r"ambiguous.*0\.9 s \(closed cycle\) or 0\.9225 s "
                                               r"\(open samples\); pass period="):
        read_inflow(path)
    assert_inflow(path, period=T)  # an explicit period wins


def test_inflow_of_unknown_period(tmp_path):
    t = np.sort(np.random.default_rng(5).uniform(0, T, 40))
    path = write(tmp_path / "q.csv", "t [s], Q1 [mL/s]", t, inflow(t))
    with pytest.raises(MeasurementError, match="cannot tell the period of .*q.csv.*pass period="):
        read_inflow(path)
    assert_inflow(path, period=T)


@pytest.mark.parametrize("text, pattern", [
    ("t [s], P1 [mmHg]\n0, 1\n", "unknown or repeated column 'P1'; use 't' once and any of Q1"),
    ("t [s]\n0\n", "needs a time column and at least one of Q1"),
    (table("t [s], Q1 [mL/s]", n=10), "10 samples; at least 16"),
    ("t [s], Q1 [mL/hr]\n0, 1\n", "unknown flow unit 'mL/hr'")])
def test_malformed_inflow(tmp_path, text, pattern):
    path = tmp_path / "q.csv"
    path.write_text(text)
    with pytest.raises(MeasurementError, match=pattern):
        read_inflow(path)


def test_periods_must_agree():
    check_period(0.9004, 0.9)
    with pytest.raises(MeasurementError, match="period 0.95 s differs from the inflow's 0.9 s"):
        check_period(0.95, 0.9)


def test_samples_of_another_period_than_the_inflows_are_refused(tmp_path):
    """One beat of 0.95 s sampled 40 times, read with the inflow's 0.9 s: 1.06 periods."""
    t = np.arange(40) * 0.95 / 40
    path = write(tmp_path / "m.csv", "t [s], P1 [mmHg]", t, signal(t))
    with pytest.raises(MeasurementError, match=r"span 0.95 s, 1.06 periods of 0.9 s \(the "
                                               r"inflow's\).*whole cycles"):
        read_measurements(path, 0.9)
    assert read_measurements(path, 0.95).period == 0.95


def test_a_beat_of_another_heart_rate_is_normalised_to_the_period_by_name(tmp_path):
    """Two beats of 0.95 s at 40 samples each, read against 0.9 s with normalise: times
    scaled by 0.9/0.95, the factor recorded; a file to normalise that is not read is an
    error."""
    t = np.arange(80) * 0.95 / 40
    path = write(tmp_path / "m.csv", "t [s], P1 [mmHg]", t, signal(t * 0.9 / 0.95))
    m = read_measurements(path, 0.9, normalise=True)
    np.testing.assert_allclose(m.times["P1"], t * 0.9 / 0.95, rtol=1e-12)
    assert m.time_scales == {"P1": pytest.approx(0.9 / 0.95)}
    assert m.describe()["series"]["P1"]["time scale"] == pytest.approx(0.9 / 0.95)
    both = read_measurement_files([path], 0.9, normalise=[path])
    np.testing.assert_array_equal(both.times["P1"], m.times["P1"])
    with pytest.raises(MeasurementError, match="other.csv is to be normalised to the period "
                                               "but not among the measurements files"):
        read_measurement_files([path], 0.9, normalise=[tmp_path / "other.csv"])


def test_sparse_uneven_frames_with_a_gap_are_read_as_they_are(tmp_path):
    """8 uneven frames of one beat with a gap: kept at their own times (the observation model
    maps the model to them)."""
    t = np.array([0.0, 0.1, 0.18, 0.3, 0.41, 0.5, 0.72, 0.8])
    path = write(tmp_path / "m.csv", "t [s], Q2 [mL/s]", t, signal(t))
    m = read_measurements(path, T)
    np.testing.assert_allclose(m.times["Q2"], t)
    np.testing.assert_allclose(m.samples["Q2"], signal(t), rtol=1e-11)


def test_several_files_are_one_set_of_columns_each_at_its_own_times(tmp_path):
    """A catheter pressure over 2 beats at 200 Hz in kPa and MRI flows at 20 frames in L/min:
    every column keeps its file, unit and times; noise applies across files; a quantity in
    two files and noise of an unmeasured one are refused."""
    t_p, t_q = np.arange(360) / 200, np.arange(20) * T / 20
    pressure = write(tmp_path / "catheter.csv", "t [s], P1 [kPa]", t_p, signal(t_p) / 7.5)
    flows = write(tmp_path / "mri.csv", "t [ms], Q2 [L/min], Q3 [L/min]", 1000 * t_q,
                  signal(t_q), signal(t_q))
    m = read_measurement_files([pressure, flows], T, noise="P1=2%, Q3=0.1L/min")
    assert m.outputs == ("P1", "Q2", "Q3") and m.files == (pressure, flows)
    assert m.sources == {"P1": pressure, "Q2": flows, "Q3": flows}
    np.testing.assert_allclose(m.times["P1"], t_p)
    np.testing.assert_allclose(m.times["Q3"], t_q, rtol=1e-12)
    assert m.noise == {"P1": ("relative", 0.02), "Q3": ("absolute", pytest.approx(100 / 60))}
    summary = m.describe()
    assert summary["files"] == [str(pressure), str(flows)]
    assert summary["series"]["P1"] | {"range": None} == {
        "file": str(pressure), "file unit": "kPa", "samples": 360, "range": None,
        "time scale": 1.0, "frame window": 0.0}
    observation = m.observation(analysis_instants(T))
    np.testing.assert_allclose(observation.columns["Q2"].times, t_q, rtol=1e-12)
    with pytest.raises(MeasurementError, match="Q2 is measured in both .*mri.csv.* and "
                                               ".*again.csv.*give each quantity in one file"):
        read_measurement_files([flows, write(tmp_path / "again.csv", "t [s], Q2 [mL/s]", t_q,
                                             signal(t_q))], T)
    with pytest.raises(MeasurementError, match="noise is given for A2, which .*catheter.csv.*, "
                                               ".*mri.csv.* do not measure"):
        read_measurement_files([pressure, flows], T, noise="A2=1%")


def test_a_files_frame_window_reaches_its_columns_and_bad_windows_are_refused(tmp_path):
    """--frame-window: the MRI file's columns average over T/20 in the observation (the other
    file's stay instantaneous); a window of a file not read, or not in [0, T), is refused."""
    t_p, t_q = np.arange(360) / 200, np.arange(20) * T / 20
    pressure = write(tmp_path / "catheter.csv", "t [s], P1 [mmHg]", t_p, signal(t_p))
    flows = write(tmp_path / "mri.csv", "t [s], Q2 [mL/s]", t_q, signal(t_q))
    m = read_measurement_files([pressure, flows], T, windows={str(flows): T / 20})
    assert m.windows == {"Q2": pytest.approx(T / 20)}
    assert m.describe()["series"]["Q2"]["frame window"] == pytest.approx(T / 20)
    observation = m.observation(analysis_instants(T))
    assert observation.columns["Q2"].window == pytest.approx(T / 20)
    assert observation.columns["P1"].window == 0.0
    with pytest.raises(MeasurementError, match="other.csv is given a frame window but not "
                                               "among the measurements files"):
        read_measurement_files([pressure], T, windows={tmp_path / "other.csv": 0.04})
    with pytest.raises(MeasurementError, match="frame window of .*mri.csv is 0.9 s; it must "
                                               "lie in"):
        read_measurement_files([pressure, flows], T, windows={flows: 0.9})
