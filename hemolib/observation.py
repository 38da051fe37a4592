"""The observation model: the model's series mapped to the measured samples' own times.

The model's series of a quantity are T values at its analysis instants, evenly
spaced over the cycle (32 per cycle, :func:`hemolib.measurements.analysis_instants`).
A measured column holds n samples y at its own times t (any spacing, gaps, several
beats, 8 or 400 samples per cycle). The likelihood compares them as they are:

    y = H m(theta') + e,   Cov(e) = D + H Sigma_em H^T + Sigma_int,

with H (n, T) the periodic (trigonometric) interpolation from the instants to
the samples' phases t mod T, optionally averaged over a frame window w (an MRI
frame integrates the flow over its acquisition window: every harmonic j is
damped by sinc(pi j w / T)); D the samples' noise variances (independent
samples), Sigma_em the emulators' error covariance at the instants (none for
the simulator's own likelihood) and Sigma_int the interpolation's own error:
the part of the waveform that 32 instants do not resolve, estimated once from
full-resolution simulations (:func:`interpolation_errors`), so that it is
neither hidden nor a bias of the fit. Columns of one design are stacked in
the design's order; H is block diagonal.

The weighted least-squares cost |W (y - H m)|^2 of the n samples (W^T W =
Cov(e)^-1) equals |R (y* - m)|^2 plus a constant independent of theta', with
the information F = H^T Cov(e)^-1 H = R^T R and y* = F^+ H^T Cov(e)^-1 y the
generalised least-squares series at the instants (:meth:`Observation.weighted`).
The fits therefore see one residual per resolved instant (at most T per
quantity) however many samples were measured, and sparse sampling (fewer
samples than instants) gives a rank-deficient R of as many rows as samples:
the likelihood is exact in both cases and whitens for any number of samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import numpy as np
import scipy.linalg

from .errors import MeasurementError

RANK_TOLERANCE = 1e-10
"""Eigenvalues of the information below this fraction of its largest are not resolved."""


def periodic_interpolation(period: float, instants: np.ndarray, times: np.ndarray,
                           window: float = 0.0, derivative: bool = False) -> np.ndarray:
    """(n, m) matrix of the trigonometric interpolation from m evenly spaced ``instants`` [s]
    of one cycle of ``period`` [s] to ``times`` [s] (any, taken modulo the period).

    The interpolant through the m values holds the harmonics 0..m/2 (for even m
    the Nyquist harmonic as a cosine), so it reproduces any waveform of fewer
    than m/2 harmonics exactly. With ``window`` w > 0 [s] each row is the
    interpolant's mean over [t - w/2, t + w/2] (harmonic j times
    sinc(pi j w/T)), the value a frame acquired over w records. With
    ``derivative`` the rows give the interpolant's time derivative [1/s] instead.

    Raises
    ------
    MeasurementError
        If the instants are not evenly spaced over one cycle or the window is
        negative or longer than the period.
    """
    instants, times = np.asarray(instants, dtype=float), np.asarray(times, dtype=float)
    m = instants.size
    spacing = period / m
    if m < 2 or np.max(np.abs(np.diff(instants) - spacing)) > 1e-9 * period:
        raise MeasurementError(f"the model's {m} instants are not evenly spaced over one cycle of "
                               f"{period:g} s; the observation model interpolates from such a grid")
    if not 0.0 <= window < period:
        raise MeasurementError(f"a frame window of {window:g} s must lie in [0, {period:g}) s")
    harmonics = np.arange(m // 2 + 1)
    weights = np.full(harmonics.size, 2.0)
    weights[0] = 1.0
    if m % 2 == 0:
        weights[-1] = 1.0  # the Nyquist harmonic, a cosine sampled at the instants
    weights *= np.sinc(harmonics * window / period)  # numpy's sinc(x) = sin(pi x)/(pi x)
    at_times = np.exp(2j * np.pi * np.outer(times, harmonics) / period) * weights
    if derivative:
        at_times *= 2j * np.pi * harmonics / period
    at_instants = np.exp(-2j * np.pi * np.outer(instants, harmonics) / period)
    return (at_times @ at_instants.T).real / m


@dataclass(frozen=True)
class Column:
    """One measured quantity: its samples at its own times.

    Attributes
    ----------
    qoi : str
        The quantity, e.g. ``"Q2"``.
    times : numpy.ndarray
        (n,) sample times [s] (taken modulo the period).
    samples : numpy.ndarray
        (n,) values in hemolib's unit (mmHg, mL/s or cm^2).
    window : float
        Frame window [s] over which each sample averages the waveform (0: instantaneous).
    """

    qoi: str
    times: np.ndarray
    samples: np.ndarray
    window: float = 0.0


@dataclass(frozen=True)
class Observation:
    """Measured columns and the map from the model's series to them.

    Attributes
    ----------
    period : float
        Cardiac period T [s].
    instants : numpy.ndarray
        (T,) the model's analysis instants [s], evenly spaced over the cycle.
    columns : dict
        {qoi: Column}.
    errors : dict
        {qoi: (R, n) interpolation errors of R full-resolution simulations at the
        column's samples} (:func:`interpolation_errors`); empty: not estimated
        (taken as zero).
    """

    period: float
    instants: np.ndarray
    columns: dict[str, Column]
    errors: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def outputs(self) -> tuple[str, ...]:
        """The measured quantities, in the columns' order."""
        return tuple(self.columns)

    def _check(self, outputs: Sequence[str]) -> tuple[str, ...]:
        missing = [q for q in outputs if q not in self.columns]
        if missing:
            raise MeasurementError(f"the observation measures {', '.join(self.columns)}, not "
                                   f"{', '.join(missing)}")
        return tuple(outputs)

    def operator(self, qoi: str) -> np.ndarray:
        """(n, T) H of one column: the model's series at the instants to its samples."""
        column = self.columns[qoi]
        return periodic_interpolation(self.period, self.instants, column.times, column.window)

    def stacked_operator(self, outputs: Sequence[str]) -> np.ndarray:
        """Block-diagonal H of the concatenated samples of ``outputs``."""
        return scipy.linalg.block_diag(*(self.operator(q) for q in self._check(outputs)))

    def samples(self, outputs: Sequence[str]) -> list[np.ndarray]:
        """The raw samples of ``outputs``, one array per quantity."""
        return [self.columns[q].samples for q in self._check(outputs)]

    def interpolation_covariance(self, outputs: Sequence[str]) -> np.ndarray | None:
        """(n, n) second moment of the interpolation errors over the concatenated samples of
        ``outputs`` (None when not estimated)."""
        outputs = self._check(outputs)
        if not all(q in self.errors for q in outputs):
            return None
        errors = np.hstack([self.errors[q] for q in outputs])
        return errors.T @ errors / errors.shape[0]

    def covariance(self, variances: np.ndarray, outputs: Sequence[str],
                   emulator: np.ndarray | None = None) -> np.ndarray:
        """(n, n) Cov(e) of the concatenated samples of ``outputs``: the samples' noise
        ``variances`` (n,), plus H ``emulator`` H^T ((T q, T q) at the instants, or None)
        plus the interpolation errors' second moment."""
        return self._covariance(variances, outputs, emulator, self.stacked_operator(outputs))

    def _covariance(self, variances, outputs, emulator, operator) -> np.ndarray:
        """:meth:`covariance` with the stacked operator already built."""
        sigma = np.diag(np.asarray(variances, dtype=float))
        if emulator is not None:
            sigma += operator @ emulator @ operator.T
        interpolation = self.interpolation_covariance(outputs)
        return sigma if interpolation is None else sigma + interpolation

    def weighted(self, variances: np.ndarray, outputs: Sequence[str],
                 emulator: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(y*, R): the data at the instants and the whitening of the exact compressed likelihood.

        |R (y* - m)|^2 = |W (y - H m)|^2 - c for every model series m
        (concatenated over ``outputs`` at the instants), W^T W =
        :meth:`covariance`^-1 and c independent of m. R has one row per
        resolved direction (rank of H^T Cov^-1 H: min(samples, instants) per
        quantity when the phases are distinct).
        """
        samples = np.concatenate(self.samples(outputs))
        operator = self.stacked_operator(outputs)
        factor = scipy.linalg.cho_factor(self._covariance(variances, outputs, emulator, operator),
                                         lower=True)
        information = operator.T @ scipy.linalg.cho_solve(factor, operator)
        projected = operator.T @ scipy.linalg.cho_solve(factor, samples)
        values, vectors = np.linalg.eigh(0.5 * (information + information.T))
        keep = values > RANK_TOLERANCE * values.max()
        values, vectors = values[keep], vectors[:, keep]
        data = vectors @ ((vectors.T @ projected) / values)
        return data, np.sqrt(values)[:, None] * vectors.T

    def with_errors(self, errors: Mapping[str, np.ndarray]) -> "Observation":
        """The observation with interpolation errors {qoi: (R, n)}."""
        return replace(self, errors={q: np.asarray(e, dtype=float) for q, e in errors.items()})


def interpolation_errors(observation: Observation, simulations: Sequence) -> dict[str, np.ndarray]:
    """{qoi: (R, n)} the interpolation's error at each column's samples for R simulations.

    For every simulation (a :class:`~hemolib.simulator.SimulationResult` of the
    observation's period, at full output resolution) the waveform at the samples'
    times (its own trigonometric interpolant through all its outputs, over the
    column's frame window) minus the observation's H applied to its series at
    the analysis instants: what the model's T instants cannot resolve.
    """
    from .simulator.result import condensed_slice

    out = {}
    for qoi, column in observation.columns.items():
        operator, fine_operators, rows = observation.operator(qoi), {}, []
        for simulation in simulations:
            n = simulation.t.size
            if n not in fine_operators:
                fine_operators[n] = periodic_interpolation(observation.period, simulation.t,
                                                           column.times, column.window)
            fine = simulation.midpoint(qoi)
            rows.append(fine_operators[n] @ fine - operator @ fine[condensed_slice(n)])
        out[qoi] = np.array(rows)
    return out
