"""Coverage of profile intervals over repeated noisy experiments.

A 95 % interval is worth its name when it contains the true value in about 95 %
of repeated experiments. This module

* generates synthetic measurements: noise-free (simulated) series plus
  Gaussian noise of a :class:`~hemolib.identifiability.MeasurementNoise`,
  reproducible from a seed (:func:`noisy_data`);
* analyses one replicate cheaply (:func:`replicate_intervals`): its MLE and
  the profile interval of every free parameter, warm-started from a robust
  analysis of the noise-free data of the same problem (its MLE and profile
  paths), the interval ends solved by root-finding;
* summarises the replicates of one parameter (:func:`coverage_summary`):
  coverage with a Clopper-Pearson band, the identifiable fraction, the median
  width of closed intervals and the bias of the MLE; a replicate whose fit
  failed is counted, not dropped.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from scipy.stats import beta

from ..errors import IdentifiabilityError
from .likelihood import Problem
from .noise import MeasurementNoise
from .optimize import refine
from .profiles import CLASSES, THRESHOLD, Interval, ProblemProfiles

FIT_TOLERANCE = 1e-7
"""Relative -LL tolerance of a replicate's fits (:func:`~hemolib.identifiability.refine`):
looser than the robust profiles', still far below what moves an interval end by 1e-4 of
its range."""


def generating_noise(noise: MeasurementNoise, series: Mapping[str, np.ndarray]) -> MeasurementNoise:
    """The absolute noise ``noise`` adds to noise-free ``series``: a standard deviation per
    quantity in its own units (``"relative"``: sd x the maximum |y| of the noise-free series).

    Raises
    ------
    IdentifiabilityError
        For the study's weights, which weight data but generate none.
    """
    if noise.kind == "study":
        raise IdentifiabilityError("the study's weights (sigma^2 = block mean) are a weighting, "
                                   "not a noise model; give a standard deviation, absolute or "
                                   "relative")
    sd = {}
    for qoi, y in series.items():
        scale = 1.0 if noise.kind == "absolute" else float(np.max(np.abs(y)))
        sd[qoi] = noise.sd_of(qoi) * scale
    return MeasurementNoise("absolute", sd)


def noisy_data(series: Mapping[str, np.ndarray], noise: MeasurementNoise, seed) -> dict:
    """Noise-free ``series`` {qoi: (T,)} plus independent Gaussian noise.

    Parameters
    ----------
    series : mapping
        {qoi: (T,) noise-free series} (mmHg, mL/s, cm^2).
    noise : MeasurementNoise
        ``"absolute"`` (sd in each quantity's units) or ``"relative"`` (sd x
        max |y| of the noise-free series).
    seed : int or sequence of int
        Seed of :func:`numpy.random.default_rng`; a sequence such as
        ``(seed, replicate)`` gives each replicate its own stream, whatever
        order or process it runs in.

    Returns
    -------
    dict
        {qoi: (T,) noisy series}, in the order of ``series``.
    """
    absolute = generating_noise(noise, series)
    rng = np.random.default_rng(seed)
    return {q: np.asarray(y, dtype=float) + rng.normal(0.0, absolute.sd_of(q), np.shape(y))
            for q, y in series.items()}


@dataclass(frozen=True)
class Replicate:
    """The analysis of one replicate.

    Attributes
    ----------
    theta : numpy.ndarray
        (P,) theta' of the MLE (fixed entries as held); NaN where the fit failed.
    nll : float
        Its -LL (the lowest found, profiles included).
    intervals : dict
        {parameter index: Interval} of the free parameters.
    failed : str or None
        Why the replicate could not be analysed (None: it was).
    """

    theta: np.ndarray
    nll: float
    intervals: dict = field(default_factory=dict)
    failed: str | None = None


class _Conditional:
    """-LL of a problem minimised over its other free parameters with one held at a value.

    ``library`` is a list of full theta' rows met so far (the reference's
    points, the replicate's solutions); fits may be started from the rows that
    fit best with the parameter at the value (screened in one batch)."""

    def __init__(self, problem: Problem, index: int, library: list):
        self.index = index
        self.others = problem.free[problem.free != index]
        self.problem = problem
        self.library = library

    def fit(self, value: float, starts: Sequence[np.ndarray], n_fits: int = 1,
            screen: bool = False) -> tuple[float, np.ndarray]:
        """(-LL, theta') of the best of the fits from the ``n_fits`` of the ``starts`` (full
        theta'; with ``screen`` also the library's rows) that fit best at ``value``."""
        theta = self.problem.theta_fixed.copy()
        theta[self.index] = value
        held = self.problem.with_free(self.others, theta)
        candidates = np.array(list(starts) + (self.library if screen else []), dtype=float)
        candidates[:, self.index] = value
        if len(candidates) > n_fits:  # a few by the compiled residuals, many in one batch
            nll = held.nll_many(candidates) if screen else [held.nll(c[self.others])
                                                            for c in candidates]
            candidates = candidates[np.argsort(nll, kind="stable")[:n_fits]]
        best = None
        for candidate in candidates:
            x, found, _ = refine(held, candidate[self.others], tol=FIT_TOLERANCE)
            if best is None or found < best[0]:
                best = (found, held.full(x))
        if not np.isfinite(best[0]):
            raise IdentifiabilityError(f"the fit with parameter {self.index} at {value:g} "
                                       "is not finite")
        self.library.append(best[1])
        return float(best[0]), best[1]


def _reference_point(reference, grid_value: float) -> np.ndarray | None:
    """The noise-free profile's point nearest ``grid_value`` (None where it failed)."""
    k = int(np.argmin(np.abs(reference.grid - grid_value)))
    return reference.theta[k] if np.isfinite(reference.nll[k]) else None


def _crossing(fit_at, a: tuple, b: tuple, xtol: float, max_iterations: int = 40) -> float:
    """The root between brackets ``a`` = (v, theta', f <= 0) and ``b`` = (v, theta', f > 0)
    of ``fit_at(v, starts) -> (f, theta')``, by the Illinois variant of regula falsi to
    ``xtol``; every fit starts from the solutions at the current bracket ends, which close
    in on the root (a continuation along the profile)."""
    (va, ta, fa), (vb, tb, fb) = a, b
    side, previous, c = 0, None, vb
    for _ in range(max_iterations):
        c = vb - fb * (vb - va) / (fb - fa)
        if abs(vb - va) <= xtol or (previous is not None and abs(c - previous) <= xtol / 2):
            return float(c)
        previous = c
        fc, tc = fit_at(c, [ta, tb])
        if fc == 0:
            return float(c)
        if fc > 0:
            vb, tb, fb = c, tc, fc
            if side == 1:
                fa /= 2
            side = 1
        else:
            va, ta, fa = c, tc, fc
            if side == -1:
                fb /= 2
            side = -1
    return float(c)


def _end(conditional: _Conditional, reference, mle: np.ndarray, base: float, level: float,
         side: int, march: int) -> tuple[float | None, float, np.ndarray]:
    """One end of the interval: from the MLE (-LL ``base``), try the reference interval's end
    on that side, then march over at most ``march`` points of the reference grid beyond it
    (the range end included) until the profile exceeds ``level``, and solve for the
    crossing (:func:`_solve_end`). Returns (end or None when the profile stays below
    ``level`` to the range end, the lowest -LL met, its theta')."""
    i = conditional.index
    known = reference.interval.upper if side > 0 else reference.interval.lower
    start = mle[i] if known is None else known
    beyond = reference.grid[(reference.grid > max(start, mle[i])) if side > 0
                            else (reference.grid < min(start, mle[i]))]
    beyond = beyond if side > 0 else beyond[::-1]
    if beyond.size > march:  # evenly thinned, the range end kept
        beyond = beyond[np.unique(np.linspace(0, beyond.size - 1, march).round().astype(int))]
    trials = ([known] if known is not None and side * (known - mle[i]) > 0 else []) + list(beyond)
    inside, lowest, lowest_theta = (mle[i], mle, base), np.inf, mle
    for value in trials:
        starts = [inside[1]] + [t for t in (_reference_point(reference, value),) if t is not None]
        nll, theta = conditional.fit(value, starts)
        if nll > level:  # a stuck fit would close the interval too early: fits from the best met
            nll, theta = min((nll, theta), conditional.fit(value, [theta], n_fits=3, screen=True),
                             key=lambda found: found[0])
        if nll < lowest:
            lowest, lowest_theta = nll, theta
        if nll > level:
            end = _solve_end(conditional, inside, (value, theta, nll), base, level,
                             1e-4 * (reference.grid[-1] - reference.grid[0]))
            return end, lowest, lowest_theta
        inside = (value, theta, nll)
    return None, lowest, lowest_theta


def _solve_end(conditional: _Conditional, inside: tuple, outside: tuple, base: float,
               level: float, xtol: float, max_checks: int = 4) -> float:
    """The crossing of ``level`` between an ``inside`` and an ``outside`` (value, theta',
    -LL) point: sqrt(PL - base) = sqrt(level - base), nearly linear in the parameter near
    a quadratic minimum, by regula falsi (:func:`_crossing`); the solution is confirmed by
    fits from the best points met (a stuck fit would place it too close) and, where they
    find it below the level, solved again beyond it."""
    def excess(nll: float) -> float:
        return np.sqrt(max(nll - base, 0.0)) - np.sqrt(level - base)

    def fit_at(v: float, starts) -> tuple[float, np.ndarray]:
        nll, theta = conditional.fit(v, starts)
        return excess(nll), theta

    for _ in range(max_checks):
        end = _crossing(fit_at, (inside[0], inside[1], excess(inside[2])),
                        (outside[0], outside[1], excess(outside[2])), xtol)
        nll, theta = conditional.fit(end, [inside[1], outside[1]], n_fits=3, screen=True)
        if nll >= level - 1e-6 * (1.0 + abs(level)):
            return end
        inside = (end, theta, nll)
    return end


def _fit_from_reference(problem: Problem, reference: ProblemProfiles, n_starts: int = 2
                        ) -> tuple[np.ndarray, float]:
    """(theta', -LL) of the replicate's MLE: fits from the reference MLE and from the
    ``n_starts`` reference profile points that fit the replicate's data best (along a flat
    direction the noise moves the minimum far)."""
    points = np.vstack([reference.fit.theta[None]] + [p.theta[np.isfinite(p.nll)]
                                                      for p in reference.profiles.values()])
    nll = problem.nll_many(points)
    starts = [reference.fit.theta] + [points[k] for k in np.argsort(nll)[:n_starts]]
    best = min((refine(problem, start[problem.free]) for start in starts), key=lambda r: r[1])
    return problem.full(best[0]), float(best[1])


def replicate_intervals(problem: Problem, reference: ProblemProfiles, delta: float = THRESHOLD,
                        march: int = 4, tol: float = 1e-3) -> Replicate:
    """The MLE and profile intervals of one replicate, warm-started from a reference.

    The MLE is fitted from the reference's MLE and from the reference profile
    points that fit the replicate best; each free parameter's profile
    is then evaluated at the reference interval's ends and, where it is still
    below the level there, followed outward over the reference profile's grid
    (at most ``march`` points per side, the range end included; fits from the
    previous point and from the reference profile's point there) until it
    exceeds the level, and the crossing is solved by regula falsi; the point
    above the level and the crossing are confirmed by fits from the points met
    so far (the reference's profiles and the replicate's own solutions) that
    fit best there, and a crossing they find below the level is solved again
    beyond it. A profile below the level to the end of the range leaves that
    end open. A profile point below the MLE lowers the level and the intervals
    are solved again from it (at most twice). Far cheaper than the robust
    profiles of :func:`~hemolib.identifiability.profile_problem` (about 180x,
    ``benchmarks/coverage_speed.py``) and equal to them where the replicate's
    conditional optima lie near the points met; where the noise opens a basin
    none of them reaches, an end can lie too close (measured: 2 of 90 ends of
    5 Windkessel D3 replicates), so the intervals err toward too narrow, and
    the coverage toward too low, never the other way. A second minimum beyond
    the crossing is not searched for.

    Parameters
    ----------
    problem : Problem
        The replicate's problem (its noisy data, the reference's model,
        whitening, free parameters and fixed values).
    reference : ProblemProfiles
        Robust profiles of the same problem on noise-free data.
    delta : float
        -LL above the minimum defining the interval (95 %: 1.92).
    march : int
        Reference grid points tried per side beyond the reference interval's end.
    tol : float
        -LL decrease counted as a lower minimum.

    Returns
    -------
    Replicate
        With ``failed`` set (and no intervals) where a fit failed.
    """
    try:
        mle, level = _fit_from_reference(problem, reference)
        library = [reference.fit.theta, mle] + [t for p in reference.profiles.values()
                                                for t in p.theta[np.isfinite(p.nll)]]
        for _ in range(3):
            intervals, lowest, lowest_theta = {}, level, mle
            for i, prof in reference.profiles.items():
                conditional = _Conditional(problem, i, library)
                ends = []
                for side in (-1, 1):
                    end, low, theta = _end(conditional, prof, mle, level, level + delta, side,
                                           march)
                    ends.append(end)
                    if low < lowest:
                        lowest, lowest_theta = low, theta
                bounded = sum(e is not None for e in ends)
                reasons = ["range end" if e is None else None for e in ends]
                intervals[i] = Interval(ends[0], ends[1], CLASSES[2 - bounded], level + delta,
                                        *reasons)
            if not lowest < level - tol:
                return Replicate(mle, level, intervals)
            x, nll, _ = refine(problem, lowest_theta[problem.free])
            mle, level = (problem.full(x), float(nll)) if nll < lowest else (lowest_theta, lowest)
        return Replicate(mle, level, intervals)
    except (IdentifiabilityError, ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return Replicate(np.full(problem.theta_fixed.size, np.nan), np.nan,
                         failed=f"{type(exc).__name__}: {exc}")


def with_data(problem: Problem, data: np.ndarray, whitening: np.ndarray | None = None) -> Problem:
    """``problem`` with other data (the same model and parameters; the same whitening unless
    another is given)."""
    whitening = problem.whitening if whitening is None else np.asarray(whitening, dtype=float)
    return dataclasses.replace(problem, data=np.asarray(data, dtype=float), whitening=whitening,
                               _last={}, _shared={})


def clopper_pearson(successes: int, n: int, confidence: float) -> tuple[float, float]:
    """The exact (Clopper-Pearson) two-sided ``confidence`` band of a binomial proportion."""
    if n == 0:
        return 0.0, 1.0
    alpha = 1.0 - confidence
    lower = 0.0 if successes == 0 else float(beta.ppf(alpha / 2, successes, n - successes + 1))
    upper = 1.0 if successes == n else float(beta.ppf(1 - alpha / 2, successes + 1, n - successes))
    return lower, upper


def coverage_summary(replicates: Sequence[Replicate], index: int, truth: float, confidence: float,
                     natural=lambda value: value) -> dict:
    """Coverage statistics of parameter ``index`` over the replicates of one setting.

    Parameters
    ----------
    replicates : sequence of Replicate
        The replicates (failed ones included: counted in ``failed``).
    index : int
        The parameter (theta').
    truth : float
        Its true value (theta').
    confidence : float
        Confidence of the Clopper-Pearson band (e.g. 1 - 0.05 / m, Bonferroni
        over the m settings a criterion covers).
    natural : callable
        theta' -> natural units, for the width and the bias.

    Returns
    -------
    dict
        ``coverage`` (fraction of analysed replicates whose interval contains the
        truth; an open end contains everything beyond it), its ``band``,
        ``identifiable_fraction``, ``coverage_identifiable`` (coverage among the
        replicates classed identifiable; None without any) and the counts behind it
        (``n_identifiable``, ``covered_identifiable``), ``median_width`` of
        the closed intervals and ``bias`` of the MLE (mean MLE - truth), both in
        natural units (None without any), ``n`` analysed and ``failed``.
    """
    done = [r for r in replicates if r.failed is None]
    intervals = [r.intervals[index] for r in done]
    contains = np.array([iv.contains(truth) for iv in intervals], dtype=bool)
    identifiable = np.array([iv.classification == CLASSES[0] for iv in intervals], dtype=bool)
    widths = [natural(iv.upper) - natural(iv.lower) for iv, ok in zip(intervals, identifiable) if ok]
    n = len(done)
    return {"coverage": float(contains.mean()) if n else None,
            "band": list(clopper_pearson(int(contains.sum()), n, confidence)),
            "identifiable_fraction": float(identifiable.mean()) if n else None,
            "coverage_identifiable": float(contains[identifiable].mean()) if identifiable.any()
            else None,
            "n_identifiable": int(identifiable.sum()),
            "covered_identifiable": int(np.count_nonzero(contains & identifiable)),
            "median_width": float(np.median(widths)) if widths else None,
            "bias": float(np.mean([natural(r.theta[index]) for r in done]) - natural(truth))
            if n else None,
            "n": n, "failed": len(replicates) - n}
