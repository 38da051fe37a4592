"""Robust profile likelihoods and their confidence intervals.

The profile of parameter i is PL(v) = min -LL(theta) over the other free
parameters with theta_i = v. A profile is only as good as the fits behind it:
a fit that stops in a poorer local minimum makes a flat profile look curved
and a parameter look identifiable. :func:`profile_problem` (and
:func:`profile` for one parameter)

1. walks outward from the MLE over a grid spanning the parameter's bounds
   (or the study's window), each fit warm-started from a linear extrapolation
   of the two previous solutions;
2. repairs the paths in rounds (:mod:`~hemolib.identifiability.paths`):
   re-fits from the best solutions met anywhere in the problem and from
   fresh Latin-hypercube starts, sweeps that propagate improvements in both
   directions, grid refinement near the threshold and at jumps, perturbed
   restarts at jumps, until a round improves no point by more than ``tol``;
3. replaces the MLE when a profile point lies below it (it was not global)
   and profiles again from the new one;
4. takes each interval from the profile's own minimum, solving
   PL(v) = min PL + delta between the bracketing points with fresh fits.

:func:`~hemolib.identifiability.check_profile` checks the result independently.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import minimize_scalar

from ..errors import IdentifiabilityError
from .intervals import THRESHOLD, Interval, interval_on_points
from .likelihood import Problem
from .optimize import Fit, jacobian_rank, least_squares_fit
from .paths import Library, ProfilePath, crossing, resolve_jumps, robust_paths, sweep
from .quality import check_profile, find_jumps

RANGES = ("bounds", "study")
"""Profiled ranges: the parameter's whole bounds, or the study's [0.5, 1.5] x MLE window."""


@dataclass(frozen=True)
class ProfileOptions:
    """Settings of :func:`profile_problem`.

    Attributes
    ----------
    range : {"bounds", "study"}
        ``"bounds"``: the parameter's whole bounds (default); ``"study"``:
        [0.5, 1.5] x the MLE in theta' clipped to the bounds, as in the
        published analysis (see :func:`profile_range`).
    n_points : int
        Points of the initial equally spaced grid (the MLE value is added;
        refinement and root-finding add more).
    delta : float
        Threshold above the profile's minimum [-LL units] (default
        chi2_1(0.95)/2).
    tol : float
        A re-fit replaces a point when it lowers -LL by more than this.
    probe_every : int
        Every ``probe_every``-th point is re-fitted from ``n_probes`` fresh
        Latin-hypercube starts in every repair round (0: never).
    n_probes : int
        Latin-hypercube starts per probed point and round.
    reflective_every : int
        In the first repair round every ``reflective_every``-th point is also
        fitted from one Latin-hypercube start with scipy's trust-region
        reflective method (slower than the compiled fit, but its interior path
        reaches basins next to the bounds that projected steps miss; 0: never).
    n_screen : int
        Re-fits per point and round from the best solutions met so far
        (ranked by their -LL with the profiled parameter moved to the point).
    n_seeds : int
        Local fits of the whole problem from Latin-hypercube starts that seed
        the solutions met.
    max_rounds : int
        At most this many repair rounds; they stop when a round improves
        nothing.
    restarts : int
        Latin-hypercube restarts (besides perturbed neighbour solutions) per
        end point of a remaining jump, per round.
    check_every : int
        After profiling, :func:`~hemolib.identifiability.check_profile`
        re-fits every ``check_every``-th point and records the largest
        improvement (0: no check).
    seed : int
        Seed of every random start.
    share_within_round : bool
        Each path's repairs draw on the solutions the paths before it found in the same
        round (True, the default), or only on those of earlier rounds and its own (False):
        then a round's paths are independent, each with a random stream of its own, and
        run in parallel on the executor given to :func:`profile_problem` (one problem's
        profiles on several cores; the same result wherever they run).
    """

    range: str = "bounds"
    n_points: int = 31
    delta: float = THRESHOLD
    tol: float = 1e-3
    probe_every: int = 1
    n_probes: int = 3
    reflective_every: int = 2
    n_screen: int = 2
    n_seeds: int = 50
    max_rounds: int = 6
    restarts: int = 3
    check_every: int = 0
    seed: int = 0
    share_within_round: bool = True

    def __post_init__(self) -> None:
        if self.range not in RANGES:
            raise IdentifiabilityError(f"unknown profile range {self.range!r}; use one of {RANGES}")
        if self.n_points < 3:
            raise IdentifiabilityError(f"n_points = {self.n_points} must be at least 3")
        if not self.delta > 0 or not self.tol > 0:
            raise IdentifiabilityError(f"delta = {self.delta} and tol = {self.tol} must be positive")


@dataclass(frozen=True)
class Profile:
    """The profile likelihood of one parameter, with its interval and quality record.

    Attributes
    ----------
    index : int
        Parameter index (in theta').
    grid : numpy.ndarray
        (G,) profiled values in theta', increasing.
    nll : numpy.ndarray
        (G,) minimal -LL with the parameter fixed at each grid value (NaN if the fit failed).
    theta : numpy.ndarray
        (G, P) theta' of every profile point.
    status : numpy.ndarray
        (G,) status of each fit: 1 converged, 0 iteration limit, -99 failed.
    mle : float
        The parameter's value at the problem's MLE (theta').
    nll_mle : float
        -LL of that MLE.
    theta_mle : numpy.ndarray
        (P,) theta' of that MLE.
    range : str
        The profiled range, one of :data:`RANGES`.
    repaired : numpy.ndarray
        (G,) whether a re-fit improved the point by more than tol after its first fit.
    at_bound : numpy.ndarray
        (G, P) whether each re-optimised parameter sits at a bound at each point.
    outside : numpy.ndarray
        (G,) whether the point lies where the emulators were not trained (outside the
        structured tree's training filter).
    interval : Interval or None
        The confidence interval.
    check : float
        Largest improvement of -LL found by
        :func:`~hemolib.identifiability.check_profile` (NaN: not checked).
    mle_replaced : bool
        The MLE first supplied was not global and was replaced.
    """

    index: int
    grid: np.ndarray
    nll: np.ndarray
    theta: np.ndarray
    status: np.ndarray
    mle: float
    nll_mle: float
    theta_mle: np.ndarray
    range: str = "bounds"
    repaired: np.ndarray | None = None
    at_bound: np.ndarray | None = None
    outside: np.ndarray | None = None
    interval: Interval | None = None
    check: float = float("nan")
    mle_replaced: bool = False

    def __post_init__(self) -> None:
        for name, shape in (("repaired", self.grid.shape), ("at_bound", self.theta.shape),
                            ("outside", self.grid.shape)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.zeros(shape, bool))

    @property
    def nll_min(self) -> float:
        """The smaller of the MLE's -LL and the profile's minimum (NaNs ignored)."""
        return float(np.nanmin(np.append(self.nll, self.nll_mle)))

    @property
    def failed(self) -> int:
        """Number of points whose fit failed."""
        return int(np.count_nonzero(~np.isfinite(self.nll)))

    def jumps(self) -> np.ndarray:
        """Steps that are jumps (see :func:`~hemolib.identifiability.find_jumps`)."""
        return find_jumps(self.grid, self.nll)

    def quality(self, names: Sequence[str] | None = None) -> dict:
        """The quality record as plain data.

        Parameters
        ----------
        names : sequence of str, optional
            Parameter names (default: indices).

        Returns
        -------
        dict
            ``points``, ``failed``, ``repaired`` (points improved by re-fits),
            ``at_bound`` ({re-optimised parameter: points where it sits at a
            bound}), ``outside_training`` (points outside the training
            region), ``jumps``, ``check`` (largest improvement found by the
            independent check, None if not checked) and ``mle_replaced``.
        """
        names = list(names) if names is not None else [str(i) for i in range(self.theta.shape[1])]
        counts = self.at_bound.sum(axis=0)
        return {"points": int(self.grid.size), "failed": self.failed,
                "repaired": int(self.repaired.sum()),
                "at_bound": {names[j]: int(c) for j, c in enumerate(counts) if c},
                "outside_training": int(self.outside.sum()), "jumps": int(self.jumps().size),
                "check": None if np.isnan(self.check) else float(self.check),
                "mle_replaced": bool(self.mle_replaced)}


def profile_range(mle: float, lower: float, upper: float, range: str = "bounds"
                  ) -> tuple[float, float]:
    """Profiled range of a parameter with MLE ``mle`` and bounds [lower, upper] (theta').

    ``"bounds"``: [lower, upper]. ``"study"``: [min(0.5 t, 1.5 t), max(0.5 t,
    1.5 t)] clipped to the bounds (the published window); unlike the
    reference scripts, the ordering handles negative values (k2), so the range
    never leaves the bounds.
    """
    if range not in RANGES:
        raise IdentifiabilityError(f"unknown profile range {range!r}; use one of {RANGES}")
    if range == "bounds":
        return lower, upper
    a, b = sorted((0.5 * mle, 1.5 * mle))
    lo, hi = max(a, lower), min(b, upper)
    if not lo < hi:
        return lower, upper
    return lo, hi


def _grid(problem: Problem, fit: Fit, index: int, options: ProfileOptions) -> np.ndarray:
    lo, hi = profile_range(fit.theta[index], problem.model.lower[index],
                           problem.model.upper[index], options.range)
    grid = np.linspace(lo, hi, options.n_points)
    if lo < fit.theta[index] < hi:
        grid = np.union1d(grid, [fit.theta[index]])
    return grid


def _polish_minimum(path: ProfilePath, tol: float) -> None:
    """Add the minimum of the profile between the neighbours of its lowest point (bounded
    Brent on fresh fits), so that the level min + delta does not depend on the grid; skipped
    where the neighbours are within ``tol`` of the lowest point."""
    finite = np.flatnonzero(np.isfinite(path.nll))
    lowest = int(np.argmin(path.nll[finite])) if finite.size else 0
    if not 0 < lowest < finite.size - 1:
        return
    left, k, right = finite[lowest - 1:lowest + 2]
    if min(path.nll[left], path.nll[right]) - path.nll[k] < tol:
        return
    a, b = path.grid[left], path.grid[right]
    starts = [path.theta[left], path.theta[k], path.theta[right]]

    def value(v: float) -> float:
        result = path.best_fit(v, starts)
        path.insert(v, result)
        return np.inf if result is None else result.nll

    minimize_scalar(value, bounds=(a, b), method="bounded",
                    options={"xatol": 1e-7 * (b - a), "maxiter": 30})


def _interval(path: ProfilePath, delta: float, n_screen: int) -> Interval:
    """The hull of {v : PL(v) <= min PL + delta} on a path, its ends solved by root-finding
    (:func:`~hemolib.identifiability.paths.crossing`)."""
    if not np.isfinite(path.nll).any():
        raise IdentifiabilityError(f"every fit of the profile of parameter {path.index} failed; "
                                   "check the data and the bounds")
    return interval_on_points(path.grid.copy(), path.nll.copy(), delta,
                              lambda inside, outside, level: crossing(
                                  path, inside, outside, level, delta, n_screen),
                              path.theta.copy())


def _finish(path: ProfilePath, fit: Fit, options: ProfileOptions) -> Profile:
    """The Profile of a repaired path: interval, bound and training-region flags, check."""
    problem = path.problem
    _polish_minimum(path, options.tol)
    interval = _interval(path, options.delta, options.n_screen)
    lo, hi = problem.model.lower, problem.model.upper
    margin = 1e-9 * (hi - lo)
    at_bound = (path.theta <= lo + margin) | (path.theta >= hi - margin)
    at_bound[:, np.setdiff1d(np.arange(lo.size), path.others)] = False
    outside = None
    if hasattr(problem.model, "outside_training"):
        outside = problem.model.outside_training(np.nan_to_num(path.theta)) & np.isfinite(path.nll)
    prof = Profile(path.index, path.grid, path.nll, path.theta, path.status,
                   float(fit.theta[path.index]), float(fit.nll), np.asarray(fit.theta, dtype=float),
                   options.range, path.repaired, at_bound, outside, interval)
    if options.check_every:
        check = check_profile(problem, prof, options.check_every, seed=options.seed)
        prof = dataclasses.replace(prof, check=check.largest)
    return prof


@dataclass(frozen=True)
class ProblemProfiles:
    """The profiles of one problem after :func:`profile_problem`.

    Attributes
    ----------
    fit : Fit
        The MLE, replaced when a profile found a lower point.
    profiles : dict
        {parameter index: Profile}.
    replaced : int
        How often the MLE was replaced.
    """

    fit: Fit
    profiles: dict
    replaced: int


def lowest_point(profiles) -> tuple[float, np.ndarray | None]:
    """The lowest -LL over the points of several profiles (or paths) and its theta'."""
    best, theta = np.inf, None
    for prof in profiles:
        if np.isfinite(prof.nll).any():
            k = int(np.nanargmin(prof.nll))
            if prof.nll[k] < best:
                best, theta = float(prof.nll[k]), prof.theta[k]
    return best, theta


def replace_fit(problem: Problem, fit: Fit, theta: np.ndarray) -> Fit:
    """The MLE re-fitted from ``theta`` (a profile point below ``fit``) with every free
    parameter released; its start table gains the new optimum."""
    x, nll = least_squares_fit(problem, theta[problem.free])
    if not nll <= problem.nll(theta[problem.free]):
        x, nll = theta[problem.free], problem.nll(theta[problem.free])
    starts = np.vstack([fit.starts, np.append(problem.full(x), nll)])
    return Fit(problem.full(x), float(nll), True, 1, starts, jacobian_rank(problem, x))


def profile_problem(problem: Problem, fit: Fit, indices: Sequence[int] | None = None,
                    options: ProfileOptions = ProfileOptions(), max_replacements: int = 3,
                    executor=None) -> ProblemProfiles:
    """Robust profiles of several free parameters of one problem, replacing a non-global MLE.

    The profiles share what they find: every solution met by one is a
    candidate start for the points of the others (see the module docstring).
    When a profile point falls below the MLE's -LL by more than
    ``options.tol``, the MLE was not global: it is re-fitted from that point
    and the profiles are recomputed from the new MLE (at most
    ``max_replacements`` times; with 0 the MLE is kept and each interval is
    taken from its profile's own minimum).

    Parameters
    ----------
    problem : Problem
        The least-squares problem.
    fit : Fit
        Its MLE (e.g. from :func:`~hemolib.identifiability.fit_mle`).
    indices : sequence of int, optional
        Parameters to profile (default: every free one).
    options : ProfileOptions
        Range, grid, repair and check settings.
    max_replacements : int
        How often the MLE may be replaced.
    executor : concurrent.futures.Executor, optional
        Where the paths of a repair round run when ``options.share_within_round`` is False
        (default: in this process).

    Raises
    ------
    IdentifiabilityError
        If an index is not free, or every fit of a profile failed.
    """
    indices = [int(i) for i in (problem.free if indices is None else indices)]
    missing = [i for i in indices if i not in problem.free]
    if missing:
        raise IdentifiabilityError(f"parameters {missing} are not free in this problem")
    library = Library(problem)
    replaced = 0
    while True:
        grids = {i: _grid(problem, fit, i, options) for i in indices}
        paths = robust_paths(problem, fit, grids, options, library, executor)
        low, theta = lowest_point(paths.values())
        if not low < fit.nll - options.tol or replaced >= max_replacements:
            break
        fit = replace_fit(problem, fit, theta)
        replaced += 1
    profiles = {i: dataclasses.replace(_finish(path, fit, options), mle_replaced=replaced > 0)
                for i, path in paths.items()}
    return ProblemProfiles(fit, profiles, replaced)


def profile(problem: Problem, fit: Fit, index: int, options: ProfileOptions = ProfileOptions()
            ) -> Profile:
    """Robust profile likelihood and confidence interval of one parameter.

    :func:`profile_problem` for one parameter, keeping the supplied MLE: if
    the profile falls below its -LL, the profile is still right and its
    interval is taken from its own minimum.

    Parameters
    ----------
    problem : Problem
        The least-squares problem; ``index`` must be one of its free parameters.
    fit : Fit
        The MLE of ``problem`` the walk starts from.
    index : int
        Parameter index (theta').
    options : ProfileOptions
        Range, grid, repair and check settings.

    Returns
    -------
    Profile
        Every point a conditional optimum as far as re-fits from its
        neighbours, the MLE, other solutions met, probes and restarts can tell;
        the interval ends solved by root-finding.
    """
    return profile_problem(problem, fit, [index], options, max_replacements=0).profiles[index]


def restrict_profile(problem: Problem, prof: Profile, lower: float, upper: float,
                     options: ProfileOptions = ProfileOptions(range="study")) -> Profile:
    """A profile over the sub-range [lower, upper] (theta') of an existing one.

    The conditional optima do not depend on the profiled range, so the points
    of ``prof`` inside it stay; the range ends are fitted from the nearest
    points, and the interval is solved anew inside the range (an end is open
    where the profile stays below the level up to the range's end). Used for
    the study's window of a profile computed over the whole bounds.

    Parameters
    ----------
    problem : Problem
        The problem ``prof`` belongs to.
    prof : Profile
        The profile to restrict.
    lower, upper : float
        The sub-range, inside ``prof``'s grid range.
    options : ProfileOptions
        ``range`` names the result's range; ``delta``, ``tol`` and
        ``n_screen`` are used.
    """
    if not prof.grid[0] <= lower < upper <= prof.grid[-1]:
        raise IdentifiabilityError(f"[{lower:g}, {upper:g}] is not inside the profiled range "
                                   f"[{prof.grid[0]:g}, {prof.grid[-1]:g}]")
    path = _path_of(problem, prof, (prof.grid >= lower) & (prof.grid <= upper), options.tol)
    library = path.library
    rng = np.random.default_rng([options.seed, prof.index])
    for end in (lower, upper):
        if end not in path.grid:
            nearest = np.argsort(np.abs(prof.grid - end))[:2]
            starts = [prof.theta[k] for k in nearest if np.isfinite(prof.nll[k])]
            starts += library.candidates(prof.index, end, options.n_screen)
            path.insert(end, path.best_fit(end, starts + path.lhs_starts(options.n_probes, rng)))
    path.fresh[:] = True
    sweep(path)  # the new ends against their neighbours
    resolve_jumps(path, options.n_screen)
    fit = Fit(prof.theta_mle, prof.nll_mle, True, 1, np.empty((0, prof.theta_mle.size + 1)), 0)
    restricted = _finish(path, fit, dataclasses.replace(options, check_every=0))
    return dataclasses.replace(restricted, check=prof.check, mle_replaced=prof.mle_replaced)


def _path_of(problem: Problem, prof: Profile, keep: np.ndarray, tol: float) -> ProfilePath:
    """A path holding the points ``keep`` (boolean mask) of a finished profile, its library
    seeded with all of them."""
    library = Library(problem)
    library.add(prof.theta)
    path = ProfilePath(problem, prof.index, tol, library)
    for name in ("grid", "theta", "nll", "status", "repaired"):
        setattr(path, name, getattr(prof, name)[keep].copy())
    path.fresh, path.touched = np.zeros(path.size, bool), np.zeros(path.size, bool)
    path.quiet = np.zeros(path.size, np.int64)
    return path


def interval_at(problem: Problem, prof: Profile, delta: float,
                options: ProfileOptions = ProfileOptions()) -> Interval:
    """The interval of a finished profile at another level, its minimum + ``delta``.

    E.g. the 99.9 % interval (delta = chi2_1(0.999)/2 = 5.41) beside the
    95 % one: the ends are solved by root-finding on fresh fits between the
    profile's points, as :func:`profile_problem` solves its own (``prof`` is
    not changed; ``options`` gives ``tol`` and ``n_screen``).
    """
    path = _path_of(problem, prof, np.ones(prof.grid.size, bool), options.tol)
    return _interval(path, delta, options.n_screen)
