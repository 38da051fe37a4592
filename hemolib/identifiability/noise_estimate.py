"""Noise levels estimated with the parameters: plug-in standard deviations at the joint MLE.

A measured column without a given standard deviation has its sd s_q estimated
jointly with theta' at the maximum of the likelihood, alternating the MLE of
theta' at the current sds and, at that MLE, each estimated column's moment
estimate

    s_q^2 = N/(N - p) mean_i r_qi^2 - v_q,

r_q the raw residuals y_q - H_q m_q(theta') of its n_q samples, v_q the mean
variance the model's own error (the emulators' and the interpolation's) adds
to one of its samples, N the samples of all columns and p the parameters
fitted (the factor makes s_q^2 unbiased for a linear model), until no sd
changes by more than :data:`TOLERANCE` of itself. The profiles then hold the
sds at these values (plug-in), and the interval thresholds take the
small-sample correction: with nu = min_q n_q (N - p)/N degrees of freedom of
the estimated variances, F_{1,nu}^-1(level)/2 instead of chi2_1^-1(level)/2
(:func:`~hemolib.identifiability.intervals.level_delta`), exact for a linear
model with one estimated sd (the t interval) and the chi-square threshold for
many samples. Each estimated sd has the chi-square interval of its nu_q
degrees of freedom.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.stats import chi2

from ..errors import IdentifiabilityError

TOLERANCE = 1e-3
"""Relative change of every estimated sd below which the alternation stops."""

MAX_ROUNDS = 50
"""Most alternations of fit and sd estimate."""

FLOOR = 1e-6
"""Smallest estimated sd, a fraction of its start."""


@dataclass(frozen=True)
class NoiseEstimate:
    """The noise standard deviations of a fit: given and estimated.

    Attributes
    ----------
    sd : dict
        {qoi: sd} of every column [hemolib units].
    estimated : tuple of str
        The columns whose sd was estimated.
    samples : dict
        {qoi: number of samples}.
    dof : dict
        {qoi: nu_q = n_q (N - p)/N} of the estimated columns.
    rounds : int
        Alternations of fit and estimate.
    theta : numpy.ndarray or None
        theta' of the last fit (the joint MLE); None when every sd was given.
    """

    sd: dict[str, float]
    estimated: tuple[str, ...]
    samples: dict[str, int]
    dof: dict[str, float]
    rounds: int
    theta: np.ndarray | None

    @property
    def threshold_dof(self) -> float | None:
        """Degrees of freedom of the small-sample threshold (the least of the estimated
        columns'), None when every sd was given."""
        return min(self.dof.values()) if self.dof else None

    def interval(self, qoi: str, level: float) -> tuple[float, float]:
        """The ``level`` chi-square interval [sd units] of an estimated column's sd."""
        nu, variance = self.dof[qoi], self.sd[qoi] ** 2
        return (float(np.sqrt(nu * variance / chi2.ppf((1 + level) / 2, nu))),
                float(np.sqrt(nu * variance / chi2.ppf((1 - level) / 2, nu))))

    def describe(self, levels: Sequence[float]) -> dict:
        """Plain data: {qoi: {"sd", "source", "samples", and for estimated columns "dof" and
        {level: interval}}}, the rounds and the threshold's degrees of freedom."""
        columns = {}
        for qoi, sd in self.sd.items():
            entry = {"sd": sd, "source": "estimated" if qoi in self.estimated else "given",
                     "samples": self.samples[qoi]}
            if qoi in self.estimated:
                entry.update(dof=self.dof[qoi], interval={
                    str(level): list(self.interval(qoi, level)) for level in levels})
            columns[qoi] = entry
        return {"columns": columns, "rounds": self.rounds, "threshold_dof": self.threshold_dof}


def estimate_noise(fit: Callable[[Mapping[str, float]], np.ndarray],
                   residuals: Callable[[np.ndarray], Mapping[str, np.ndarray]],
                   given: Mapping[str, float], start: Mapping[str, float],
                   model_variance: Mapping[str, float], samples: Mapping[str, int],
                   n_params: int, max_rounds: int = MAX_ROUNDS) -> NoiseEstimate:
    """The joint MLE of theta' and the sds of the columns not ``given`` (module docstring).

    Parameters
    ----------
    fit : callable
        {qoi: sd} -> theta' of the MLE with those sds.
    residuals : callable
        theta' -> {qoi: (n_q,) raw residuals y_q - H_q m_q(theta')} of every column.
    given : mapping
        {qoi: sd} of the columns whose sd is known.
    start : mapping
        {qoi: sd} to start the estimated columns from (e.g. 5 % of their maximum).
    model_variance : mapping
        {qoi: v_q} the mean variance the model's own error adds to a sample.
    samples : mapping
        {qoi: n_q} of every column.
    n_params : int
        p, the parameters fitted.
    max_rounds : int
        Most alternations.

    Raises
    ------
    IdentifiabilityError
        If there are no more samples than parameters, or the alternation does not converge.
    """
    estimated = tuple(q for q in samples if q not in given)
    sd = {q: float(given[q]) if q in given else float(start[q]) for q in samples}
    samples = {q: int(n) for q, n in samples.items()}
    if not estimated:
        return NoiseEstimate(sd, (), samples, {}, 0, None)
    total = sum(samples.values())
    if total <= n_params:
        raise IdentifiabilityError(f"{total} samples cannot estimate noise levels with "
                                   f"{n_params} parameters: give the noise sd (--noise)")
    factor = total / (total - n_params)
    theta = fit(sd)
    for rounds in range(1, max_rounds + 1):
        r = residuals(theta)
        new = {q: float(np.sqrt(max(factor * np.mean(r[q] ** 2) - model_variance[q],
                                    (FLOOR * start[q]) ** 2))) for q in estimated}
        changed = max((abs(new[q] - sd[q]) / sd[q] for q in estimated), default=0.0)
        sd.update(new)
        if changed <= TOLERANCE:
            break
        theta = fit(sd)
    else:
        raise IdentifiabilityError(f"the noise levels of {', '.join(estimated)} did not settle "
                                   f"in {max_rounds} alternations with the fit; give them "
                                   "(--noise)")
    dof = {q: samples[q] / factor for q in estimated}
    return NoiseEstimate(sd, estimated, samples, dof, rounds, np.asarray(theta, dtype=float))
