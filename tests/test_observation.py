"""The observation model: the model's series at its 32 instants mapped to samples at their own
times, its exact compressed likelihood, the interpolation error, and unbiased fits on sparse
sampling."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from hemolib.errors import MeasurementError
from hemolib.identifiability import ErrorModel, MeasurementNoise, fit_mle, make_problem
from hemolib.measurements import analysis_instants
from hemolib.observation import Column, Observation, interpolation_errors, periodic_interpolation

T = 0.9
INSTANTS = analysis_instants(T)  # (1 + 16 k) T/512: 32 evenly spaced instants from T/512


def waveform(t, harmonics=12, seed=0):
    """A waveform of ``harmonics`` harmonics of random amplitudes and phases at times t [s]."""
    rng = np.random.default_rng(seed)
    amplitude, phase = rng.uniform(0.2, 1.0, harmonics), rng.uniform(0, 2 * np.pi, harmonics)
    k = np.arange(1, harmonics + 1)
    return 10 + np.cos(2 * np.pi * np.outer(t, k) / T + phase) @ amplitude


def test_interpolation_is_exact_below_16_harmonics_at_any_time():
    t = np.sort(np.random.default_rng(1).uniform(-T, 3 * T, 60))
    np.testing.assert_allclose(periodic_interpolation(T, INSTANTS, t) @ waveform(INSTANTS, 15),
                               waveform(t, 15), atol=1e-12)
    np.testing.assert_allclose(periodic_interpolation(T, INSTANTS, INSTANTS), np.eye(32),
                               atol=1e-14)
    # 17 harmonics are not resolved: the interpolant differs between the instants
    assert np.max(np.abs(periodic_interpolation(T, INSTANTS, t) @ waveform(INSTANTS, 17)
                         - waveform(t, 17))) > 1e-2


def test_a_frame_window_averages_the_interpolant_over_the_frame():
    t, w = np.linspace(0, T, 21)[:-1], 0.045
    offsets = np.linspace(-w / 2, w / 2, 4001)
    values = waveform((t[:, None] + offsets[None, :]).ravel()).reshape(t.size, offsets.size)
    averages = np.trapezoid(values, offsets, axis=1) / w
    np.testing.assert_allclose(periodic_interpolation(T, INSTANTS, t, w) @ waveform(INSTANTS),
                               averages, atol=1e-6)


def test_bad_grids_and_windows_are_refused():
    with pytest.raises(MeasurementError, match="not evenly spaced"):
        periodic_interpolation(T, INSTANTS[[0, 1, 3]], [0.1])
    with pytest.raises(MeasurementError, match="frame window"):
        periodic_interpolation(T, INSTANTS, [0.1], window=-0.01)


def observation(times: dict, errors=0, seed=0) -> Observation:
    """An observation of {qoi: times} of the 12-harmonic waveform, with ``errors`` random
    interpolation-error rows."""
    rng = np.random.default_rng(seed)
    columns = {q: Column(q, np.asarray(t), waveform(t, seed=i)) for i, (q, t) in
               enumerate(times.items())}
    out = Observation(T, INSTANTS, columns)
    return out.with_errors({q: 0.01 * rng.standard_normal((errors, np.size(t)))
                            for q, t in times.items()}) if errors else out


@pytest.mark.parametrize("samples", [8, 100])
def test_the_compressed_likelihood_is_the_samples_likelihood_up_to_a_constant(samples):
    """|R (y* - m)|^2 and (y - H m)^T Cov^-1 (y - H m) differ by the same constant for any
    model series m, with the emulators' covariance and interpolation errors included; 8
    samples per cycle give 8 whitened residuals (the covariance of the samples is full rank
    however few they are)."""
    rng = np.random.default_rng(3)
    times = {"P1": np.sort(rng.uniform(0, 2 * T, samples)), "Q2": np.arange(samples) * T / samples}
    obs = observation(times, errors=5)
    variances = np.concatenate([np.full(samples, 0.04), np.full(samples, 0.09)])
    factor = rng.standard_normal((64, 10))
    emulator = 0.01 * factor @ factor.T
    data, whitening = obs.weighted(variances, ("P1", "Q2"), emulator)
    assert whitening.shape == (min(2 * samples, 64), 64) and data.shape == (64,)
    covariance = obs.covariance(variances, ("P1", "Q2"), emulator)
    operator = np.zeros((2 * samples, 64))
    operator[:samples, :32], operator[samples:, 32:] = obs.operator("P1"), obs.operator("Q2")
    y = np.concatenate(obs.samples(("P1", "Q2")))
    gaps = []
    for m in 10 + rng.standard_normal((4, 64)):
        full = (y - operator @ m) @ np.linalg.solve(covariance, y - operator @ m)
        gaps.append(full - np.sum((whitening @ (data - m)) ** 2))
    np.testing.assert_allclose(gaps, gaps[0], atol=1e-8 * abs(full))


def test_error_model_weights_samples_by_their_own_noise():
    """ErrorModel.weighted: the series at the instants as before, or the observation's
    compressed likelihood with the measurement variances of the raw samples."""
    obs = observation({"P1": np.arange(40) * T / 40})
    noise = MeasurementNoise("absolute", {"P1": 0.2})
    series = {"P1": waveform(INSTANTS)}
    data, whitening = ErrorModel(noise).weighted(("P1",), series)
    np.testing.assert_array_equal(data, series["P1"])
    np.testing.assert_allclose(whitening, np.eye(32) / 0.2)
    data, whitening = ErrorModel(noise).weighted(("P1",), obs)
    expected = obs.weighted(np.full(40, 0.04), ("P1",))
    np.testing.assert_allclose(data, expected[0])
    np.testing.assert_allclose(whitening, expected[1])
    np.testing.assert_allclose(data, waveform(INSTANTS), atol=1e-10)  # noise-free, 12 harmonics


def test_interpolation_errors_are_what_32_instants_miss():
    """A "simulation" at 512 outputs of a 40-harmonic waveform: the error at the samples is
    the waveform minus the interpolant of its 32 instants (exact at the instants, where the
    samples fall on them)."""
    fine = np.arange(1, 513) * T / 512
    simulation = SimpleNamespace(t=fine, midpoint=lambda qoi: waveform(fine, 40))
    t = np.concatenate([INSTANTS[:3], np.linspace(0.05, 0.85, 17)])
    obs = observation({"Q3": t})
    (errors,) = interpolation_errors(obs, [simulation]).values()
    expected = waveform(t, 40) - periodic_interpolation(T, INSTANTS, t) @ waveform(INSTANTS, 40)
    np.testing.assert_allclose(errors[0], expected, atol=1e-10)
    np.testing.assert_allclose(errors[0, :3], 0.0, atol=1e-10)
    covariance = obs.with_errors({"Q3": errors}).interpolation_covariance(("Q3",))
    np.testing.assert_allclose(covariance, np.outer(expected, expected), atol=1e-10)


class Pulse:
    """The emulated model of a design, exact: a 12-harmonic pulse m + a sum_k e^(-d k)
    cos(2 pi k t/T + k phi) at the 32 instants, theta' = (m, a, d, phi)."""

    dim, lower, upper = 4, np.array([5.0, 0.1, 0.05, -1.0]), np.array([15.0, 3.0, 0.5, 1.0])
    outputs, block_sizes, n_components = ("P1",), (32,), 4

    @staticmethod
    def at(theta, t):
        m, a, d, phi = theta
        k = np.arange(1, 13)
        angle = 2 * np.pi * np.outer(t, k) / T + k * phi
        decay = np.exp(-d * k)
        values = m + a * np.cos(angle) @ decay
        jac = np.column_stack([np.ones_like(t), np.cos(angle) @ decay,
                               -a * np.cos(angle) @ (k * decay), -a * np.sin(angle) @ (k * decay)])
        return values, jac

    def evaluate(self, theta):
        return self.at(theta, INSTANTS)


SPARSE = {  # samples per cycle: times over one beat, uneven, with one gap
    n: np.sort(np.delete((np.arange(n + 1) + np.random.default_rng(n).uniform(-0.2, 0.2, n + 1))
                         * T / (n + 1), n // 2) % T)
    for n in (8, 12, 16, 20, 24, 32, 100)}


@pytest.mark.parametrize("samples", SPARSE)
def test_noise_free_sparse_samples_give_the_truth_with_an_exact_emulator(samples):
    """Noise-free samples of the 12-harmonic pulse at 8-100 uneven samples per cycle with a
    gap, sd 2 % of the maximum given: the MLE lies within 0.1 of its standard error of the
    truth for every parameter (today's resampling needed 33 samples to whiten)."""
    truth = np.array([10.0, 1.5, 0.2, 0.3])
    t = SPARSE[samples]
    obs = Observation(T, INSTANTS, {"P1": Column("P1", t, Pulse.at(truth, t)[0])})
    noise = MeasurementNoise("relative", {"P1": 0.02})
    data, whitening = ErrorModel(noise).weighted(("P1",), obs)
    assert whitening.shape[0] == min(samples, 32)
    problem = make_problem(Pulse(), data, (32,), whitening=whitening)
    fit = fit_mle(problem, n_starts=4, seed=0, extra_starts=(truth + 0.01,))
    jac = problem.jacobian(fit.theta)
    standard_error = np.sqrt(np.diag(np.linalg.inv(jac.T @ jac)))
    assert np.all(np.abs(fit.theta - truth) < 0.1 * standard_error)


@pytest.fixture(scope="module")
def band_limited_pde():
    """The Windkessel PDE driven by the built-in pulse cut to 12 harmonics: (settings, inflow
    samples, space, the run at the nominal parameters, 4 runs at other parameters)."""
    from hemolib import parameter_space, simulate
    from hemolib.parameters import NOMINAL
    from hemolib.simulator import preset
    from hemolib.simulator.inflow import resolve_inflow

    settings, inflow = resolve_inflow(None, preset("windkessel"))
    spectrum = np.fft.rfft(inflow)
    spectrum[13:] = 0.0
    inflow = np.fft.irfft(spectrum, inflow.size)
    space = parameter_space("windkessel")
    runs = [simulate("windkessel", space.as_dict(p), inflow=inflow, settings=settings)
            for p in [[NOMINAL["windkessel"][n] for n in space.names], *space.sample(4, seed=5)]]
    return settings, inflow, space, runs[0], runs[1:]


@pytest.mark.parametrize("samples", SPARSE)
def test_noise_free_sparse_samples_give_the_truth_with_the_pde(band_limited_pde, samples):
    """The PDE's likelihood (measurement noise, sd 2 % of each column's maximum, plus the
    interpolation error of 4 other runs) on noise-free D3 samples of the nominal run at 8-100
    uneven samples per cycle with a gap: the MLE of subset (c)'s free parameters (identifiable
    under D3) lies within 0.1 of its standard error of the truth."""
    from hemolib.identifiability import SUBSETS
    from hemolib.identifiability.fits import local_fit
    from hemolib.identifiability.simulated import SimulatedDesign

    settings, inflow, space, clean, others = band_limited_pde
    outputs, t = ("P1", "Q2", "Q3"), SPARSE[samples] * (settings.period / T)
    fine = periodic_interpolation(settings.period, clean.t, t)
    obs = Observation(settings.period, analysis_instants(settings.period),
                      {q: Column(q, t, fine @ clean.midpoint(q)) for q in outputs})
    obs = obs.with_errors(interpolation_errors(obs, others))
    data, whitening = ErrorModel(MeasurementNoise("relative", 0.02)).weighted(outputs, obs)
    assert whitening.shape[0] == 3 * min(samples, 32)
    truth = space.to_theta(np.array([clean.params[n] for n in space.names]))
    free = np.array([i for i, n in enumerate(space.names) if n not in SUBSETS["windkessel"]["c"]])
    design = SimulatedDesign("windkessel", outputs, settings=settings, inflow=inflow)
    problem = make_problem(design, data, (32,) * 3, whitening=whitening).with_free(free, truth)
    span = np.diff(space.theta_bounds[free], axis=1)[:, 0]
    fit = local_fit(problem, truth[free] + 0.02 * span)
    assert fit.ok
    jac = problem.jacobian(fit.theta[free])
    standard_error = np.sqrt(np.diag(np.linalg.inv(jac.T @ jac)))
    assert np.all(np.abs(fit.theta[free] - truth[free]) < 0.1 * standard_error)
