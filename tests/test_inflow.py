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
