"""Confidence intervals of profile likelihoods: the threshold, :class:`Interval`, and the one
way their ends are found.

The interval of parameter i at confidence ``level`` is the hull of {v : PL(v) <= min PL +
delta} with delta = chi2_1^-1(level)/2 (:func:`level_delta`; 1.92 for 95 %). A parameter is
*identifiable* when both ends lie inside the profiled range, *practically
non-identifiable* with one, *non-identifiable* with none.

Every end, of an emulator profile, a replicate or a PDE fit, is solved by
:func:`solve_end` between a point inside the interval and one beyond it: the Illinois
variant of regula falsi on sqrt(PL - min) - sqrt(delta), nearly linear in the parameter
near a quadratic minimum, falling back to bisection when a step does not halve the
bracket. The bracket is narrowed until it is no longer than :data:`END_TOLERANCE` times
the end's distance from the minimum, or a fit lies within :data:`LEVEL_TOLERANCE` of the
level; the end is then interpolated in the final bracket (:func:`interpolate_crossing`,
exact for a quadratic profile). A bracket that has shrunk that far but whose -LL
still differs by more than :data:`~hemolib.identifiability.quality.JUMP_CHANGE` lies
across a *discontinuity* of the profile, which the end's status says.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.stats import chi2
from scipy.stats import f as f_distribution

from ..errors import IdentifiabilityError
from .quality import JUMP_CHANGE

CLASSES = ("identifiable", "practically non-identifiable", "non-identifiable")
"""Identifiability classes: both interval ends closed, one, or none."""


def level_delta(level: float, dof: float | None = None) -> float:
    """The profile threshold above its minimum [-LL units] of a confidence level:
    chi2_1^-1(level)/2 (1.92 for 0.95, 5.41 for 0.999), or with ``dof`` nu, the degrees
    of freedom of noise variances estimated from the data (plug-in),
    F_{1,nu}^-1(level)/2 (exact for a linear model: the t interval; 2.08 for 0.95 at
    nu = 30).

    Raises
    ------
    IdentifiabilityError
        For a level outside (0, 1) or a non-positive ``dof``.
    """
    if not 0 < level < 1:
        raise IdentifiabilityError(f"a confidence level must lie in (0, 1), got {level!r}")
    if dof is None:
        return float(chi2.ppf(level, 1) / 2)
    if not dof > 0:
        raise IdentifiabilityError(f"degrees of freedom must be positive, got {dof!r}")
    return float(f_distribution.ppf(level, 1, dof) / 2)


THRESHOLD = level_delta(0.95)
"""Profile threshold of the 95 % intervals in -LL units: chi2_1^-1(0.95)/2 = 1.92."""

END_TOLERANCE = 1e-4
"""An interval end is solved until its bracket is no longer than this fraction of the end's
distance from the profile's minimum (theta'), or a fit there lies within
:data:`LEVEL_TOLERANCE` of the level."""

LEVEL_TOLERANCE = 1e-3
"""A fit whose -LL lies this close to the level ends the search: the end is interpolated
between it and the bracket's other side, exactly for a quadratic profile."""

OPEN_REASONS = ("range end", "failed fits", "not converged", "discontinuity")
"""Why an interval end is open: the profile stays below the level to the end of the range;
fits failed next to the crossing; the fit deciding it did not converge; the profile jumps
across the level there (never closed silently)."""


def classify(n_closed: int) -> str:
    """The class of an interval with ``n_closed`` closed ends (0, 1 or 2)."""
    return CLASSES[2 - n_closed]


@dataclass(frozen=True)
class Interval:
    """Confidence interval and identifiability class of one profile.

    Attributes
    ----------
    lower, upper : float or None
        Ends of the interval (theta'), or None where it is open (see
        ``open_lower``/``open_upper``).
    classification : str
        One of :data:`CLASSES`: both ends closed, one, or none.
    threshold : float
        The -LL level defining the interval (the profile's minimum + delta).
    open_lower, open_upper : str or None
        Why an end is open, one of :data:`OPEN_REASONS`.
    disjoint : bool
        The set below the level has gaps; the interval is its hull.
    """

    lower: float | None
    upper: float | None
    classification: str
    threshold: float
    open_lower: str | None = None
    open_upper: str | None = None
    disjoint: bool = False

    def contains(self, value: float) -> bool:
        """Whether ``value`` (theta') lies in the interval (an open end contains everything
        beyond it)."""
        return ((self.lower is None or self.lower <= value)
                and (self.upper is None or value <= self.upper))


@dataclass(frozen=True)
class Point:
    """A point of a profile: the profiled value (theta'), the conditional optimum (P,), its
    -LL and the status of the fit that found it
    (:class:`~hemolib.identifiability.fits.FitStatus`, None where not recorded)."""

    value: float
    theta: np.ndarray
    nll: float
    status: object = None


@dataclass(frozen=True)
class EndSolution:
    """What :func:`solve_end` found.

    Attributes
    ----------
    value : float
        The crossing (theta'), interpolated in the final bracket
        (:func:`interpolate_crossing`); the bracket's midpoint at a discontinuity.
    inside, outside : Point
        The final bracket: below and above the level.
    discontinuity : bool
        The bracket has shrunk to the tolerance and its -LL still jumps by more than
        :data:`~hemolib.identifiability.quality.JUMP_CHANGE`.
    fits : int
        Fits made.
    tolerance : float
        The bracket's tolerance (theta'): :data:`END_TOLERANCE` x the end's distance from
        the minimum.
    """

    value: float
    inside: Point
    outside: Point
    discontinuity: bool
    fits: int
    tolerance: float


def solve_end(fit_at: Callable, inside: Point, outside: Point, base: float, level: float,
              centre: float, max_fits: int = 60) -> EndSolution:
    """The crossing of ``level`` between a point ``inside`` (-LL <= level) and one
    ``outside`` (-LL > level) of a profile whose minimum is ``base`` at ``centre``.

    Parameters
    ----------
    fit_at : callable
        ``fit_at(value, starts) -> Point or None``: the conditional optimum at ``value``
        from the solutions ``starts`` (full theta'); None when the fit failed (counted
        as above the level).
    inside, outside : Point
        The bracket.
    base, level : float
        The profile's minimum -LL and the level (base + delta).
    centre : float
        Where the minimum lies (theta'): the tolerance is :data:`END_TOLERANCE` x the
        end's distance from it.
    max_fits : int
        At most this many fits.

    Returns
    -------
    EndSolution
    """
    def excess(point: Point) -> float:
        return _excess(point, base, level)

    xtol = END_TOLERANCE * max(abs(outside.value - centre), abs(inside.value - centre)) + 1e-14
    a, b = inside, outside
    fa, fb = excess(a), excess(b)
    kept, fits, widths = 0, 0, [abs(b.value - a.value)] * 2
    while abs(b.value - a.value) > xtol and fits < max_fits:
        c = 0.5 * (a.value + b.value)
        if abs(b.value - a.value) <= 0.5 * widths[-2] and np.isfinite(fb) and fb != fa:
            secant = b.value - fb * (b.value - a.value) / (fb - fa)  # else: two slow steps, bisect
            c = secant if min(a.value, b.value) < secant < max(a.value, b.value) else c
        found = fit_at(c, [a.theta, b.theta])
        fits += 1
        point = found if found is not None else Point(c, b.theta, np.inf)
        fc = excess(point)
        widths.append(abs(b.value - a.value))
        if fc > 0:
            b, fb = point, fc
            fa = fa / 2 if kept == -1 else fa  # Illinois: a retained twice
            kept = -1
        else:
            a, fa = point, fc
            fb = fb / 2 if kept == 1 else fb
            kept = 1
        if abs(point.nll - level) <= LEVEL_TOLERANCE:
            break
    return bracket_end(a, b, base, level, xtol, fits)


def bracket_end(inside: Point, outside: Point, base: float, level: float, tolerance: float,
                fits: int = 0) -> EndSolution:
    """The end a final bracket gives: interpolated between its points
    (:func:`interpolate_crossing`), or its midpoint where the bracket is no longer than
    ``tolerance`` (theta') and its -LL still jumps by more than
    :data:`~hemolib.identifiability.quality.JUMP_CHANGE` (a discontinuity)."""
    jump = bool(np.isfinite(outside.nll) and outside.nll - inside.nll > JUMP_CHANGE
                and abs(outside.value - inside.value) <= tolerance)
    value = (0.5 * (inside.value + outside.value) if jump
             else interpolate_crossing(inside, outside, base, level))
    return EndSolution(value, inside, outside, jump, fits, tolerance)


def _excess(point: Point, base: float, level: float) -> float:
    """sqrt(PL - base) - sqrt(level - base) at a point: negative inside, inf where it failed."""
    if not np.isfinite(point.nll):
        return np.inf
    return float(np.sqrt(max(point.nll - base, 0.0)) - np.sqrt(max(level - base, 0.0)))


def interpolate_crossing(inside: Point, outside: Point, base: float, level: float) -> float:
    """The crossing of ``level`` between two points of a profile whose minimum is ``base``,
    interpolated linearly in sqrt(PL - base), which is linear in the parameter for a
    quadratic profile (the midpoint when ``outside`` failed)."""
    fa, fb = _excess(inside, base, level), _excess(outside, base, level)
    weight = 0.5 if not np.isfinite(fb) or fb == fa else min(max(-fa / (fb - fa), 0.0), 1.0)
    return float(inside.value + weight * (outside.value - inside.value))


def interval_on_points(grid: np.ndarray, nll: np.ndarray, delta: float, solve,
                       theta: np.ndarray | None = None) -> Interval:
    """An interval from profile points (NaN -LL for failed fits) and their own minimum.

    The interval is the hull of the points within ``delta`` of the minimum;
    each end is ``solve(inside, outside, level)`` with the bracketing
    :class:`Point` s (the last point below the level and the next finite one):
    the crossing, or (None, reason) when it cannot be closed (None alone:
    ``"failed fits"``). An end is open with ``"range end"`` where no point lies
    beyond and ``"failed fits"`` where the next point failed.

    Parameters
    ----------
    grid, nll : numpy.ndarray
        (G,) profiled values (theta', increasing) and their -LL.
    delta : float
        The level above the minimum.
    solve : callable
        See above.
    theta : numpy.ndarray, optional
        (G, P) the conditional optima, carried by the points (default empty rows).
    """
    grid, nll = np.asarray(grid, dtype=float), np.asarray(nll, dtype=float)
    finite = np.isfinite(nll)
    if not finite.any():
        raise IdentifiabilityError("every fit of the profile failed; check the data and the "
                                   "bounds")
    theta = np.empty((grid.size, 0)) if theta is None else theta
    level = float(np.min(nll[finite])) + delta
    below = np.flatnonzero(finite & (nll <= level))
    ends, reasons = [], []
    for edge, side in ((below[0], -1), (below[-1], 1)):
        j = edge + side
        if not 0 <= j < grid.size:
            end, reason = None, "range end"
        elif not finite[j]:
            end, reason = None, "failed fits"
        else:
            found = solve(Point(grid[edge], theta[edge], nll[edge]),
                          Point(grid[j], theta[j], nll[j]), level)
            end, reason = found if isinstance(found, tuple) else (found, None)
            reason = None if end is not None else reason or "failed fits"
        ends.append(end)
        reasons.append(reason)
    span = slice(below[0], below[-1] + 1)  # gaps: points above the level by more than 1e-3
    disjoint = bool(np.any(nll[span][finite[span]] > level + 1e-3))
    return Interval(ends[0], ends[1], classify(sum(e is not None for e in ends)), level,
                    reasons[0], reasons[1], disjoint)


def interval_from_path(prof, delta: float = THRESHOLD) -> Interval:
    """An interval from a profile's points alone, crossings interpolated between them
    (:func:`interpolate_crossing`, as :func:`solve_end` ends).

    For curves that cannot be re-fitted, such as a simulator evaluated along an
    emulator's path; the profiles solve for the crossings instead. Failed points are
    left out.
    """
    finite = np.isfinite(prof.nll)
    if not finite.any():
        raise IdentifiabilityError(f"the profile of parameter {prof.index} has no finite point")
    base = float(np.min(prof.nll[finite]))
    return interval_on_points(prof.grid[finite], prof.nll[finite], delta,
                              lambda inside, outside, level: interpolate_crossing(
                                  inside, outside, base, level))
