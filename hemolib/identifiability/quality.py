"""Quality checks of profile likelihoods: jumps and an independent re-fit check."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from .likelihood import Problem
from .optimize import least_squares_fit

JUMP_CHANGE = 0.05
"""A jump changes -LL by more than this in one step."""

JUMP_RATIO = 5.0
"""... and its slope exceeds this many times the slopes of both neighbouring steps."""


def find_jumps(grid: np.ndarray, nll: np.ndarray, min_change: float = JUMP_CHANGE,
               ratio: float = JUMP_RATIO) -> np.ndarray:
    """Steps of a profile that are jumps, not descents.

    A step (between consecutive finite points) is a jump when its -LL change
    exceeds ``min_change`` and its slope is more than ``ratio`` times the
    slopes of both neighbouring steps (of the one neighbour at the ends). A
    continuous profile has none once its grid resolves it, so the definition
    holds on refined grids; a fit stuck in a poorer local minimum makes one.

    Parameters
    ----------
    grid : numpy.ndarray
        (G,) increasing profiled values.
    nll : numpy.ndarray
        (G,) profile -LL (NaN for failed points, which are skipped).

    Returns
    -------
    numpy.ndarray
        Indices into ``grid`` of the left points of the jump steps.
    """
    finite = np.flatnonzero(np.isfinite(nll))
    if finite.size < 3:
        return np.empty(0, np.int64)
    change = np.diff(nll[finite])
    slope = np.abs(change / np.diff(grid[finite]))
    left = np.append(0.0, slope[:-1])
    right = np.append(slope[1:], 0.0)
    jump = (np.abs(change) > min_change) & (slope > ratio * np.maximum(left, right))
    return finite[:-1][jump]


@dataclass(frozen=True)
class ProfileCheck:
    """Result of :func:`check_profile`.

    Attributes
    ----------
    points : numpy.ndarray
        Indices of the checked profile points.
    improvement : numpy.ndarray
        (n,) -LL of the profile point minus the best re-fit (positive: the
        profile point was not the conditional optimum).
    theta : numpy.ndarray
        (n, P) theta' of the best re-fit of each checked point (the point
        itself where nothing was better).
    """

    points: np.ndarray
    improvement: np.ndarray
    theta: np.ndarray

    @property
    def largest(self) -> float:
        """The largest improvement found (0 when none)."""
        return float(max(0.0, np.max(self.improvement, initial=0.0)))


def check_profile(problem: Problem, prof, every: int = 5, n_lhs: int = 3,
                  seed: int = 0) -> ProfileCheck:
    """Re-fit profile points independently and report how much lower they can go.

    Every ``every``-th point (and the last) is re-fitted with scipy's
    ``least_squares`` (trust-region reflective, analytic Jacobian) from the
    solutions of both its neighbours, from the MLE and from ``n_lhs``
    Latin-hypercube starts over the re-optimised parameters' bounds.

    Parameters
    ----------
    problem : Problem
        The problem the profile belongs to.
    prof : Profile
        The profile to check.
    every : int
        Stride of the checked points.
    n_lhs : int
        Latin-hypercube starts per checked point.
    seed : int
        Seed of the Latin-hypercube starts.
    """
    index = prof.index
    others = problem.free[problem.free != index]
    points = np.unique(np.append(np.arange(0, prof.grid.size, every), prof.grid.size - 1))
    points = points[np.isfinite(prof.nll[points])]
    rng = np.random.default_rng([seed, index, 7919])
    lo, hi = problem.model.lower[others], problem.model.upper[others]
    improvement, best_theta = [], []
    for k in points:
        starts = [prof.theta[j] for j in (k - 1, k + 1)
                  if 0 <= j < prof.grid.size and np.isfinite(prof.nll[j])] + [prof.theta_mle]
        if others.size and n_lhs:
            for row in lo + (hi - lo) * qmc.LatinHypercube(d=others.size, seed=rng).random(n_lhs):
                theta = prof.theta[k].copy()
                theta[others] = row
                starts.append(theta)
        best, best_nll = prof.theta[k], prof.nll[k]
        for start in starts:
            theta = np.array(start, dtype=float)
            theta[index] = prof.grid[k]
            sub = problem.with_free(others, theta)
            if others.size:
                x, nll = least_squares_fit(sub, theta[others])
                theta = sub.full(x)
            else:
                nll = sub.nll(np.empty(0))
            if nll < best_nll:
                best, best_nll = theta, nll
        improvement.append(prof.nll[k] - best_nll)
        best_theta.append(best)
    return ProfileCheck(points, np.array(improvement),
                        np.array(best_theta).reshape(len(points), prof.theta.shape[1]))
