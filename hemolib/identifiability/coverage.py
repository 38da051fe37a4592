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
and :mod:`~hemolib.identifiability.coverage_stats` summarises them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
from scipy.stats import qmc

from ..errors import IdentifiabilityError
from .fits import Conditional, local_fit
from .intervals import THRESHOLD, Interval, Point, classify, solve_end
from .likelihood import Problem
from .noise import MeasurementNoise
from .profiles import ProblemProfiles

FIT_TOLERANCE = 1e-7
"""Relative -LL tolerance of a replicate's fits (:func:`~hemolib.identifiability.fits.local_fit`):
looser than the robust profiles', still far below what moves an interval end by
:data:`~hemolib.identifiability.intervals.END_TOLERANCE`."""


def generating_noise(noise: MeasurementNoise, series: Mapping[str, np.ndarray]) -> MeasurementNoise:
    """The absolute noise ``noise`` adds to noise-free ``series``: a standard deviation per
    quantity in its own units (``"relative"``: sd x the maximum abs(y) of the noise-free series).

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


class _ReplicateFits:
    """Conditional fits of a replicate's problem with one parameter held, drawing on the
    solutions met so far.

    ``library`` is a list of full theta' rows (the reference's points, the replicate's
    solutions); fits may be started from the rows that fit best with the parameter at
    the value (screened in one batch), and every best fit joins it."""

    def __init__(self, problem: Problem, index: int, library: list, held=None):
        self.index = index
        self.conditional = Conditional(problem, index, held, tol=FIT_TOLERANCE)
        self.library = library

    def __call__(self, value: float, starts: Sequence[np.ndarray], n_fits: int = 1,
                 screen: bool = False) -> Point:
        """The best of the fits at ``value`` from the ``n_fits`` of the ``starts`` (full
        theta'; with ``screen`` also the library's rows) that fit best there.

        Raises
        ------
        IdentifiabilityError
            If every fit failed.
        """
        best = self.conditional.best(value, list(starts) + (self.library if screen else []),
                                     n_fits)
        if best is None:
            raise IdentifiabilityError(f"the fit with parameter {self.index} at {value:g} "
                                       "is not finite")
        self.library.append(best.theta)
        return Point(value, best.theta, best.nll)


def _reference_point(reference, grid_value: float) -> np.ndarray | None:
    """The noise-free profile's point nearest ``grid_value`` (None where it failed)."""
    k = int(np.argmin(np.abs(reference.grid - grid_value)))
    return reference.theta[k] if np.isfinite(reference.nll[k]) else None


def _end(fits: _ReplicateFits, reference, mle: Point, level: float, side: int, march: int
         ) -> tuple[float | None, Point]:
    """One end of the interval: from the MLE, try the reference interval's end on that side,
    then march over at most ``march`` points of the reference grid beyond it (the range end
    included) until the profile exceeds ``level``, and solve for the crossing
    (:func:`_solve_end`). Returns (end or None when the profile stays below ``level`` to
    the range end, the lowest point met)."""
    known = reference.interval.upper if side > 0 else reference.interval.lower
    centre = mle.value
    start = centre if known is None else known
    beyond = reference.grid[(reference.grid > max(start, centre)) if side > 0
                            else (reference.grid < min(start, centre))]
    beyond = beyond if side > 0 else beyond[::-1]
    if beyond.size > march:  # evenly thinned, the range end kept
        beyond = beyond[np.unique(np.linspace(0, beyond.size - 1, march).round().astype(int))]
    trials = ([known] if known is not None and side * (known - centre) > 0 else []) + list(beyond)
    inside, lowest = mle, mle
    for value in trials:
        starts = [inside.theta] + [t for t in (_reference_point(reference, value),) if t is not None]
        point = fits(value, starts)
        if point.nll > level:  # a stuck fit would close the interval too early: fits from the best met
            point = min(point, fits(value, [point.theta], n_fits=3, screen=True),
                        key=lambda found: found.nll)
        lowest = min(lowest, point, key=lambda found: found.nll)
        if point.nll > level:
            return _solve_end(fits, inside, point, mle, level), lowest
        inside = point
    return None, lowest


def _solve_end(fits: _ReplicateFits, inside: Point, outside: Point, mle: Point, level: float,
               max_checks: int = 4) -> float:
    """The crossing of ``level`` between an ``inside`` and an ``outside`` point
    (:func:`~hemolib.identifiability.intervals.solve_end`), confirmed by fits from the
    best points met (a stuck fit would place it too close); where they find it below the
    level, it is solved again beyond."""
    for _ in range(max_checks):
        end = solve_end(fits, inside, outside, mle.nll, level, mle.value)
        check = fits(end.value, [end.inside.theta, end.outside.theta], n_fits=3, screen=True)
        if check.nll >= level - 1e-6 * (1.0 + abs(level)):
            return end.value
        inside = check
    return end.value


MLE_SCREEN = 64
"""Latin-hypercube points over the free parameters' bounds screened (one batch of -LL
evaluations) for a replicate's multistart MLE (:func:`replicate_intervals`)."""


def _fit_from_reference(problem: Problem, reference: ProblemProfiles, n_starts: int = 2
                        ) -> tuple[np.ndarray, float]:
    """(theta', -LL) of the replicate's MLE, a multistart: fits from the reference MLE, from
    the ``n_starts`` reference profile points that fit the replicate's data best (along a
    flat direction the noise moves the minimum far) and from the ``n_starts`` best of
    :data:`MLE_SCREEN` Latin-hypercube points over the bounds (a basin none of the
    reference points lies in); the same design for every replicate (seed 0)."""
    lo, hi = problem.bounds
    design = lo + (hi - lo) * qmc.LatinHypercube(d=lo.size, seed=np.random.default_rng(0)
                                                 ).random(MLE_SCREEN)
    spread = np.repeat(reference.fit.theta[None], MLE_SCREEN, axis=0)
    spread[:, problem.free] = design
    points = np.vstack([reference.fit.theta[None]] + [p.theta[np.isfinite(p.nll)]
                                                      for p in reference.profiles.values()])
    starts = [reference.fit.theta]
    for candidates in (points, spread):
        nll = problem.nll_many(candidates)
        starts += [candidates[k] for k in np.argsort(nll)[:n_starts] if np.isfinite(nll[k])]
    best = min((local_fit(problem, start[problem.free]) for start in starts),
               key=lambda r: r.nll if r.ok else np.inf)
    if not best.ok:
        raise IdentifiabilityError(f"every fit of the replicate's MLE failed ({best.status.reason})")
    return best.theta, best.nll


def replicate_intervals(problem: Problem, reference: ProblemProfiles, delta: float = THRESHOLD,
                        march: int = 4, tol: float = 1e-3, held: dict | None = None
                        ) -> Replicate:
    """The MLE and profile intervals of one replicate, warm-started from a reference.

    The MLE is a multistart: fits from the reference's MLE, from the reference
    profile points that fit the replicate best and from the best of
    :data:`MLE_SCREEN` Latin-hypercube points; each free parameter's profile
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
    profiles of :func:`~hemolib.identifiability.profile_problem` (over 100x,
    ``benchmarks/coverage_speed.py``) and equal to them where the replicate's
    conditional optima lie near the points met. Both errors of a local search
    remain possible, neither is excluded: where the noise opens a basin of the
    conditional fits none of the points reaches, an end can lie too close
    (coverage too low); where every start of the MLE misses its basin, the level
    lies too high and the intervals too wide (coverage too high), unless a
    profile point below it is met, which re-solves them from there. A second
    minimum beyond the crossing is not searched for. The benchmark counts the
    ends that differ from robust profiles of the same replicates, and on which
    side. On the Windkessel's D3 at 2 % noise they are not rare: most of its
    replicates have ends too close, where the robust profile lies below the
    level in a basin none of the points met lies in (one end even closed where
    the robust profile is open). The coverage study's coverage is that of these
    intervals: where their ends lie too close, a lower bound of the robust
    profiles' coverage, with identifiable fractions that are too high.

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
    held : dict, optional
        {parameter index: the model's
        :class:`~hemolib.identifiability.models.HeldValues`} screening the starts, filled
        where missing (models with ``held``); pass one dict to the replicates of one model
        so that they share the work of screening the reference's points. None: each screen
        evaluates its starts afresh (``nll_many``).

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
            intervals, lowest = {}, Point(np.nan, mle, level)
            for i, prof in reference.profiles.items():
                if held is not None and i not in held and hasattr(problem.model, "held"):
                    held[i] = problem.model.held(i)
                fits = _ReplicateFits(problem, i, library, None if held is None else held.get(i))
                ends = []
                for side in (-1, 1):
                    end, low = _end(fits, prof, Point(mle[i], mle, level), level + delta, side,
                                    march)
                    ends.append(end)
                    lowest = min(lowest, low, key=lambda found: found.nll)
                reasons = ["range end" if e is None else None for e in ends]
                intervals[i] = Interval(ends[0], ends[1], classify(sum(e is not None for e in ends)),
                                        level + delta, *reasons)
            if not lowest.nll < level - tol:
                return Replicate(mle, level, intervals)
            refit = local_fit(problem, lowest.theta[problem.free])
            mle, level = ((refit.theta, refit.nll) if refit.ok and refit.nll < lowest.nll
                          else (lowest.theta, lowest.nll))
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


