"""Inflow waveforms and the reference's index mapping."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hemolib.simulator.inflow import inflow_samples, load_inflow, pulse
from hemolib.simulator.run import inflow_schedule
from hemolib.simulator.settings import preset


def test_pulse_shape():
    t = np.linspace(0, 0.9, 9001)
    q = pulse(t)
    assert q.max() == pytest.approx(350.0)
    assert t[np.argmax(q)] == pytest.approx(0.15)
    assert np.all(q[t > 0.5] == 0)
    # 87.5 mL per beat: 175 (0.15 + 0.35) mL
    assert np.trapezoid(q, t) == pytest.approx(87.5, rel=1e-6)


def test_builtin_pulse_matches_reference_file(reference_inflow):
    """Qin.dat is the pulse at t_j = j T/8192, printed to about 5 significant digits."""
    settings = preset("windkessel")
    np.testing.assert_allclose(inflow_samples(None, settings), load_inflow(reference_inflow),
                               atol=0.005, rtol=0)


def test_arrays_of_other_lengths_are_resampled():
    settings = preset("windkessel")
    n = 512
    coarse = pulse(np.arange(1, n + 1) * 0.9 / n)
    fine = inflow_samples(coarse, settings)
    assert fine.shape == (8192,)
    np.testing.assert_allclose(fine[15::16], coarse, rtol=1e-12)  # the coarse instants are kept
    assert fine.mean() == pytest.approx(coarse.mean(), rel=1e-4)
    assert np.max(np.abs(fine - inflow_samples(None, settings))) < 0.5  # linear interpolation error


def test_reference_index_mapping():
    settings = preset("windkessel")
    samples = np.arange(1.0, 8193.0)
    schedule = inflow_schedule(samples, settings, wrap=-1.0)
    assert schedule[0] == 1.0 and schedule[1] == 2.0 and schedule[8191] == 8192.0
    assert schedule[8192] == -1.0  # applied at t = m T
    aligned = inflow_schedule(samples, dataclasses.replace(settings, inflow_lead_one_sample=False),
                              wrap=-1.0)
    assert aligned[1] == 1.0 and aligned[8192] == 8192.0 and aligned[0] == 8192.0


def write_inflow_csv(path, period: float, n: int = 40, unit: str = "mL/s", scale: float = 1.0):
    """One period of the built-in pulse, stretched to ``period``, at t_j = j T/n (j = 1..n)."""
    t = np.arange(1, n + 1) * period / n
    q = pulse(t * 0.9 / period) * scale
    path.write_text("t [s], Q1 [" + unit + "]\n" + "".join(f"{a:.6f}, {b:.6f}\n" for a, b in zip(t, q)))
    return q / scale


def test_a_csv_inflow_sets_the_period_of_the_simulation(tmp_path):
    """The file's period (0.8 s, not the preset's 0.9 s) reaches the settings, the output
    instants and the result; mean outflow = mean inflow over the periodic cycle."""
    from helpers import coarse_windkessel

    from hemolib import simulate
    from hemolib.simulator.inflow import resolve_inflow

    path = tmp_path / "qin.csv"
    write_inflow_csv(path, 0.8, unit="L/min", scale=60 / 1000)  # in L/min: mL/s x 60/1000
    settings, samples = resolve_inflow(path, coarse_windkessel())
    assert settings.period == pytest.approx(0.8) and samples.size == settings.steps_per_period
    params = {"k1": 1e7, "k2": -20, "k3": 1e5, "Rp1": 2, "Rp2": 2, "Rd1": 8, "Rd2": 8,
              "CT1": 0.3, "CT2": 0.3}
    result = simulate("windkessel", params, inflow=path, settings=coarse_windkessel())
    assert result.settings.period == pytest.approx(0.8)
    assert result.t[-1] == pytest.approx(0.8)
    inflow_mean = samples.mean()  # the pulse's mean over the stretched period [mL/s]
    assert inflow_mean == pytest.approx(pulse(np.linspace(0, 0.9, 100001)).mean(), rel=2e-3)
    assert result.flow[0, 1].mean() == pytest.approx(inflow_mean, rel=1e-3)
    unchanged, _ = resolve_inflow(None, coarse_windkessel())
    assert unchanged.period == pytest.approx(0.9)


def test_an_ensemble_records_the_inflow_period_and_refuses_another_inflow(tmp_path):
    from helpers import coarse_windkessel

    from hemolib import DatasetError, parameter_space, run_ensemble

    first, second = tmp_path / "a.csv", tmp_path / "b.csv"
    write_inflow_csv(first, 0.8)
    write_inflow_csv(second, 0.85)
    params = parameter_space("windkessel").sample(2, seed=3)
    done = run_ensemble("windkessel", params, store=tmp_path / "store", inflow=first,
                        settings=coarse_windkessel(), workers=1, progress=False)
    assert done.ok.all() and done.t[-1] == pytest.approx(0.8 - 0.8 / 32 + 0.8 / 512)
    with pytest.raises(DatasetError, match="holds a different ensemble"):
        run_ensemble("windkessel", params, store=tmp_path / "store", inflow=second,
                     settings=coarse_windkessel(), workers=1, progress=False)
