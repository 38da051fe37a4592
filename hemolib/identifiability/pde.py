"""Profile likelihoods with the simulator itself, and how an interval end is decided with it.

The model of a design is the simulator (:class:`~hemolib.identifiability.simulated.SimulatedDesign`);
every profile point is a conditional fit of the PDE through the fit engine
(:class:`~hemolib.identifiability.fits.Conditional`: Levenberg-Marquardt on
forward-difference Jacobians kept current by Broyden updates), warm-started from the
emulator profile's path and from the neighbouring PDE solutions, repaired by sweeps
until no neighbour's solution improves a point.

An interval end is *decided* (:func:`decide_end`) by solving the crossing between a
point below the level and one above it
(:func:`~hemolib.identifiability.intervals.solve_end`), then verifying the deciding
point beyond the end: refits from its neighbour, from the emulator profile's solutions
there and from the best of :data:`VERIFY_STARTS` Latin-hypercube starts (screened by one
simulation each, with the hints). The lowest (among those within :data:`VERIFY_TOLERANCE`
of it a converged one) decides: below the level, the end lies beyond it; lower by more
than :data:`VERIFY_TOLERANCE` and moving the end by more than the bracket's tolerance, the
crossing is solved again; otherwise the end is interpolated with it, and closed only if
its fit converged. The end's status says what decided it (:data:`END_STATUSES`): an end
is never closed by a fit that failed, did not converge or stepped across the level.

The likelihood has the measurement covariance only: the simulator has no emulator error.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy.stats import qmc

from ..errors import IdentifiabilityError
from .fits import Conditional, local_fit
from .intervals import (THRESHOLD, Interval, Point, bracket_end, classify, interval_on_points,
                        solve_end)
from .likelihood import Problem

PROFILE_FIT = {"max_iterations": 10, "tol": 1e-4}
"""Settings of a PDE conditional fit along a profile or a bracket (-LL tolerance)."""

DECIDING_FIT = {"max_iterations": 40, "tol": 1e-4}
"""Settings of the fits verifying the point that decides an end: run to convergence."""

MLE_STARTS = 2
"""PDE fits of the MLE: from this many of the best-screened candidates."""

MLE_FIT = {"max_iterations": 100, "tol": 1e-4}
"""Settings of the PDE fits of the MLE, which start farther from their optimum."""

VERIFY_STARTS = 3
"""Latin-hypercube starts screened (one simulation each) when verifying a deciding point."""

VERIFY_TOLERANCE = 0.01
"""A verifying fit lower than the deciding point by more than this [-LL] replaces it."""

END_STATUSES = ("closed", "open at bound", "not converged", "discontinuity", "failed fits")
"""How an end was decided: a verified, converged crossing; the profile stays below the
level to the bound; the deciding fit did not converge; the -LL jumps across the level
between the bracketing points; every fit there failed. Only ``"closed"`` closes it."""

OPEN_REASON = {"open at bound": "range end", "not converged": "not converged",
               "discontinuity": "discontinuity", "failed fits": "failed fits"}
"""The :class:`~hemolib.identifiability.intervals.Interval` reason of an end not closed."""


@dataclass(frozen=True)
class End:
    """One decided interval end.

    Attributes
    ----------
    value : float or None
        The crossing (theta'); the bracket's middle at a discontinuity; None when open at
        the bound or failed.
    status : str
        One of :data:`END_STATUSES`.
    inside, outside : Point or None
        The deciding points: the last below the level and the first above it (verified).
    at_bounds : tuple of int
        Re-optimised parameters at a bound at the deciding point.
    """

    value: float | None
    status: str
    inside: Point | None = None
    outside: Point | None = None
    at_bounds: tuple[int, ...] = ()

    @property
    def closed(self) -> bool:
        return self.status == "closed"

    def describe(self, natural: Callable, names: Sequence[str]) -> dict:
        """Plain data: value (natural units, None where open), status, the deciding points'
        values and -LL, the parameters at a bound."""
        point = (lambda p: None if p is None else {"value": natural(p.value), "nll": p.nll})
        return {"value": None if self.value is None else natural(self.value),
                "status": self.status, "inside": point(self.inside),
                "outside": point(self.outside), "at_bounds": [names[i] for i in self.at_bounds]}


class PDEFits:
    """Conditional fits of a simulated problem with one parameter held, and the verification
    of deciding points.

    Parameters
    ----------
    problem : Problem
        The simulated problem (its model a
        :class:`~hemolib.identifiability.simulated.SimulatedDesign`).
    index : int
        The held parameter.
    hints : callable, optional
        ``hints(value) -> list of theta'``: solutions known near ``value`` (e.g. the
        emulator profile's points), starts of every fit there.
    seed : int
        Seed of the verifying Latin-hypercube starts.
    """

    def __init__(self, problem: Problem, index: int, hints: Callable | None = None,
                 seed: int = 0) -> None:
        self.problem = problem
        self.index = index
        self.along = Conditional(problem, index, **PROFILE_FIT)
        self.deciding = Conditional(problem, index, **DECIDING_FIT)
        self.hints = hints or (lambda value: [])
        self.rng = np.random.default_rng([seed, index])
        self.lowest: Point | None = None

    def _point(self, value: float, result) -> Point | None:
        if result is None:
            return None
        point = Point(value, result.theta, result.nll, result.status)
        if self.lowest is None or point.nll < self.lowest.nll:
            self.lowest = point
        return point

    def at(self, value: float, starts: Sequence[np.ndarray], hints: bool = True) -> Point | None:
        """The conditional optimum at ``value``: the starts (and the hints) screened by one
        simulation each, one fit from the lowest; None when every simulation failed."""
        starts = list(starts) + (self.hints(value) if hints else [])
        return self._point(value, self.along.best(value, starts, 1))

    def between(self, value: float, starts: Sequence[np.ndarray]) -> Point | None:
        """:meth:`at` from the bracket's solutions alone (the fits of an end's root-finding,
        where they are the nearest starts)."""
        return self.at(value, starts, hints=False)

    def lhs_starts(self, value: float, n: int) -> list[np.ndarray]:
        """``n`` Latin-hypercube starts over the re-optimised parameters' bounds."""
        others = self.along.others
        if not others.size or n <= 0:
            return []
        model = self.problem.model
        rows = qmc.LatinHypercube(d=others.size, seed=self.rng).random(n)
        starts = []
        for row in model.lower[others] + (model.upper[others] - model.lower[others]) * rows:
            theta = self.problem.theta_fixed.copy()
            theta[others] = row
            theta[self.index] = value
            starts.append(theta)
        return starts

    def verify(self, point: Point, neighbours: Sequence[np.ndarray], thorough: bool = True
               ) -> Point:
        """A point re-fitted to convergence: from itself and from each of ``neighbours``
        (``thorough``), and from the best of the hints and :data:`VERIFY_STARTS`
        Latin-hypercube starts, each screened by one simulation. Returns the lowest, or
        among the fits within :data:`VERIFY_TOLERANCE` of it a converged one (``point``
        itself where all fail)."""
        value = point.value
        usable = [s for s in neighbours if s is not None and np.all(np.isfinite(s))]
        own = [point.theta] + usable if thorough else []
        fits = [self.deciding.fit(value, start) for start in own]
        others = (self.hints(value) + self.lhs_starts(value, VERIFY_STARTS)
                  + ([] if thorough else usable))
        fits.append(self.deciding.best(value, others, 1))
        found = [self._point(value, f) for f in fits if f is not None and f.ok]
        if not found:
            return point
        lowest = min(p.nll for p in found + [point])
        return min((p for p in found if p.nll <= lowest + VERIFY_TOLERANCE),
                   key=lambda p: (not p.status.converged, p.nll), default=point)


def decide_end(fits: PDEFits, inside: Point, outside: Point, base: float, level: float,
               centre: float, max_rounds: int = 3) -> End | Point:
    """Decide the end of the interval at ``level`` between ``inside`` (below) and ``outside``
    (above) with PDE fits (see the module docstring).

    Parameters
    ----------
    fits : PDEFits
        Of the profiled parameter.
    inside, outside : Point
        The bracket.
    base, level : float
        The profile's minimum -LL (the PDE MLE's) and the level.
    centre : float
        The profiled parameter at the minimum (theta').
    max_rounds : int
        Verifications that may each replace the deciding point.

    Returns
    -------
    End or Point
        The end; or, where verification found the deciding point below the level (its
        fit had stopped in a poorer basin), that lower point: the end lies beyond it.

    Notes
    -----
    A verified deciding point lower than its fit by more than :data:`VERIFY_TOLERANCE`
    takes its place in the bracket; the crossing is solved again from that bracket only
    where the end it gives moves by more than the bracket's tolerance (a root stopped at
    a point inside the interval within
    :data:`~hemolib.identifiability.intervals.LEVEL_TOLERANCE` of the level is not moved
    by a lower -LL far beyond it).
    """
    for _ in range(max_rounds):
        solution = solve_end(fits.between, inside, outside, base, level, centre)
        deciding = fits.verify(solution.outside, [solution.inside.theta])
        if deciding.nll <= level:
            return deciding
        verified = bracket_end(solution.inside, deciding, base, level, solution.tolerance,
                               solution.fits)
        if (deciding.nll < solution.outside.nll - VERIFY_TOLERANCE
                and abs(verified.value - solution.value) > solution.tolerance):
            inside, outside = solution.inside, deciding
            continue
        status = ("discontinuity" if verified.discontinuity else
                  "closed" if deciding.status is not None and deciding.status.converged
                  else "not converged")
        at_bounds = deciding.status.at_bounds if deciding.status is not None else ()
        return End(verified.value if status != "not converged" else None, status,
                   verified.inside, deciding, at_bounds)
    return End(None, "not converged", inside, outside)


def end_interval(ends: Sequence[End], level: float) -> Interval:
    """The :class:`~hemolib.identifiability.intervals.Interval` of a decided (lower, upper)
    pair at ``level``: closed ends where their status is ``"closed"``."""
    lower, upper = ends
    return Interval(lower.value if lower.closed else None, upper.value if upper.closed else None,
                    classify(lower.closed + upper.closed), level,
                    None if lower.closed else OPEN_REASON[lower.status],
                    None if upper.closed else OPEN_REASON[upper.status])


@dataclass
class PDEProfile:
    """A profile likelihood computed with the simulator.

    Attributes
    ----------
    index : int
        The profiled parameter.
    grid : numpy.ndarray
        (G,) its values (theta'), including the interval ends' root-finding points.
    nll : numpy.ndarray
        (G,) conditional minima of -LL (NaN where every fit failed).
    theta : numpy.ndarray
        (G, P) the conditional optima.
    interval : Interval
        Crossings of the minimum + delta, decided by :func:`decide_end`.
    ends : tuple of End
        The decided lower and upper ends (open ones at the range's end: ``"open at bound"``).
    repaired : int
        Points lowered by the repair sweeps (by more than ``tol``).
    simulations : int
        Simulations run for this profile (cache hits excluded).
    """

    index: int
    grid: np.ndarray
    nll: np.ndarray
    theta: np.ndarray
    interval: Interval
    ends: tuple
    repaired: int
    simulations: int

    @property
    def nll_min(self) -> float:
        """The profile's lowest -LL."""
        return float(np.nanmin(self.nll))


def _walk_and_sweep(fits: PDEFits, grid: np.ndarray, path: np.ndarray, tol: float,
                    max_sweeps: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Fit every grid value from the path and the previous point, then sweep: a neighbour's
    solution better at a point by more than ``tol`` is re-fitted from. Returns (theta, nll,
    points repaired)."""
    theta = np.full((grid.size, fits.problem.model.dim), np.nan)
    nll = np.full(grid.size, np.nan)
    for k, value in enumerate(grid):
        found = fits.at(value, [path[k]] + ([theta[k - 1]] if k else []))
        if found is not None:
            theta[k], nll[k] = found.theta, found.nll
    repaired = 0
    for _ in range(max_sweeps):
        improved = 0
        for order, step in ((range(1, grid.size), -1), (range(grid.size - 2, -1, -1), 1)):
            for k in order:
                neighbour = theta[k + step]
                if not np.all(np.isfinite(neighbour)):
                    continue
                screened = fits.problem.nll_many(fits.along.held(grid[k], neighbour)[None])[0]
                if np.isfinite(nll[k]) and not screened < nll[k] - tol:
                    continue
                found = fits.along.fit(grid[k], neighbour)
                if found.ok and not found.nll >= nll[k] - tol:
                    theta[k], nll[k] = found.theta, found.nll
                    improved += 1
        repaired += improved
        if not improved:
            break
    return theta, nll, repaired


def pde_mle(problem: Problem, candidates: Sequence[np.ndarray], n_fits: int = MLE_STARTS,
            executor=None) -> Point:
    """The PDE MLE from candidate theta' rows: screened by one simulation each, fitted
    (:data:`MLE_FIT`) from the ``n_fits`` lowest. Given an ``executor`` and a model that can
    prefetch (:meth:`~hemolib.identifiability.simulated.SimulatedDesign.prefetch`), the
    screen's runs and the fits run on its workers, the fits side by side (the same fits as
    in this process, their runs counted in the model's
    :meth:`~hemolib.identifiability.simulated.SimulatedDesign.counts`).

    Raises
    ------
    IdentifiabilityError
        If every simulation or fit failed.
    """
    rows = np.array([np.asarray(c, dtype=float) for c in candidates])
    remote = executor is not None and hasattr(problem.model, "prefetch")
    if remote:
        problem.model.prefetch(rows, executor)
    screened = np.nan_to_num(problem.nll_many(rows), nan=np.inf)
    starts = [rows[k][problem.free] for k in np.argsort(screened, kind="stable")[:n_fits]
              if np.isfinite(screened[k])]
    if remote and len(starts) > 1:  # the fits side by side, their runs counted here
        fits = []
        for fit, counts in executor.map(_mle_fit, [(problem, x0) for x0 in starts]):
            problem.model.add_counts(counts)
            fits.append(fit)
    else:
        fits = [local_fit(problem, x0, **MLE_FIT) for x0 in starts]
    fits = [f for f in fits if f.ok]
    if not fits:
        raise IdentifiabilityError("every PDE fit of the MLE failed; check that the simulator "
                                   "runs at the emulator's estimate")
    best = min(fits, key=lambda f: f.nll)
    return Point(np.nan, best.theta, best.nll, best.status)


def _mle_fit(args) -> tuple:
    """One PDE fit of the MLE in a worker (:func:`pde_mle`): the result (without its chain's
    end, which stays with the worker) and the counts of its runs; the same fit, bit for bit,
    as in the calling process (a run does not depend on where it runs)."""
    problem, x0 = args
    before = problem.model.counts()
    fit = local_fit(problem, x0, **MLE_FIT)
    return dataclasses.replace(fit, anchor=None), problem.model.counts_since(before)


def mle_candidates(result) -> list[np.ndarray]:
    """The emulator MLE and every finite point of its profiles (the PDE's minimum may lie
    anywhere along a direction the emulators leave flat)."""
    rows = [result.fit.theta]
    for prof in result.profiles.values():
        rows += list(prof.theta[np.isfinite(prof.nll)])
    return rows


def pde_profile(design, data: np.ndarray, whitening: np.ndarray, free: Sequence[int],
                index: int, grid: np.ndarray, path: np.ndarray, tol: float = 0.01,
                max_sweeps: int = 2, delta: float = THRESHOLD, theta_fixed=None,
                hints: Callable | None = None, minimum: Point | None = None) -> PDEProfile:
    """The profile of parameter ``index`` with the simulator as the model.

    Parameters
    ----------
    design : SimulatedDesign
        The simulated design (or a model with its interface).
    data : numpy.ndarray
        (n,) measurements.
    whitening : numpy.ndarray
        (n, n) whitening matrix of the measurement covariance.
    free : sequence of int
        The free parameters (``index`` among them); the others stay at
        ``theta_fixed`` (default the path's first row).
    index : int
        The profiled parameter.
    grid : numpy.ndarray
        (G,) increasing values of the parameter (theta').
    path : numpy.ndarray
        (G, P) warm starts at the grid values, e.g. the emulator profile's conditional optima.
    tol : float
        Improvement (-LL) below which a repair sweep counts a point as unchanged.
    max_sweeps : int
        Repair sweeps at most (each in both directions).
    delta : float
        The interval's level above the profile's minimum.
    theta_fixed : numpy.ndarray, optional
        (P,) values of the fixed parameters.
    hints : callable, optional
        ``hints(value) -> list of theta'`` used by every fit (default the path's point
        nearest the value).
    minimum : Point, optional
        The PDE MLE (:func:`pde_mle`): a point of the profile at its own value, so that
        the interval's level is measured from the minimum, not from the grid's lowest
        point.

    Raises
    ------
    IdentifiabilityError
        If every fit of the profile failed.
    """
    grid = np.asarray(grid, dtype=float)
    path = np.asarray(path, dtype=float)
    fixed = path[0] if theta_fixed is None else np.asarray(theta_fixed, dtype=float)
    problem = Problem(design, np.asarray(data, dtype=float), np.asarray(whitening, dtype=float),
                      np.asarray(free, dtype=np.int64), fixed.copy())
    hints = hints or _nearest_of(grid, path)
    fits = PDEFits(problem, index, hints)
    start_sims = design.simulations
    theta, nll, repaired = _walk_and_sweep(fits, grid, path, tol, max_sweeps)
    if not np.isfinite(nll).any():
        raise IdentifiabilityError(f"every PDE fit of the profile of parameter {index} failed")
    if minimum is not None and grid[0] <= minimum.theta[index] <= grid[-1]:
        grid, nll, theta = with_points(grid, nll, theta, [Point(
            float(minimum.theta[index]), np.asarray(minimum.theta, dtype=float), minimum.nll)])
    for _ in range(3):  # a verification that finds a deciding point below the level moves it
        ends, moved = {}, []
        interval = interval_on_points(grid, nll, delta, _end_solver(fits, grid, nll, ends, moved),
                                      theta)
        if not moved:
            break
        grid, nll, theta = with_points(grid, nll, theta, moved)
    decided = [ends.get(side) or End(None, "open at bound" if reason == "range end"
                                     else "failed fits")
               for side, reason in ((-1, interval.open_lower), (1, interval.open_upper))]
    met = [p for end in decided for p in (end.inside, end.outside) if p is not None]
    grid, nll, theta = with_points(grid, nll, theta, met)
    return PDEProfile(index, grid, nll, theta, interval, tuple(decided), repaired,
                      design.simulations - start_sims)


def _nearest_of(grid: np.ndarray, path: np.ndarray) -> Callable:
    """``hints(value)``: the row of ``path`` at the value of ``grid`` nearest ``value``."""
    return lambda value: [path[int(np.argmin(np.abs(grid - value)))]]


def _end_solver(fits: PDEFits, grid, nll, ends: dict, moved: list):
    """The ``solve`` of :func:`~hemolib.identifiability.intervals.interval_on_points` for a
    PDE profile: :func:`decide_end` on the grid's bracket; decided ends go to ``ends``
    ({-1 | 1: End}), deciding points found below the level to ``moved``."""
    base = float(np.nanmin(nll))
    centre = float(grid[int(np.nanargmin(nll))])

    def solve(inside: Point, outside: Point, level: float):
        decided = decide_end(fits, inside, outside, base, level, centre)
        if isinstance(decided, Point):
            moved.append(decided)
            return None, "not converged"
        ends[1 if outside.value > inside.value else -1] = decided
        return (decided.value, None) if decided.closed else (None, OPEN_REASON[decided.status])

    return solve


def with_points(grid, nll, theta, points):
    """Profile arrays (G,), (G,), (G, P) with further points: inserted in order, or
    replacing the point at the same value where lower."""
    grid, nll, theta = grid.copy(), nll.copy(), theta.copy()
    for point in points:
        k = int(np.searchsorted(grid, point.value))
        if k < grid.size and grid[k] == point.value:
            if not point.nll >= nll[k]:
                nll[k], theta[k] = point.nll, point.theta
            continue
        grid = np.insert(grid, k, point.value)
        nll = np.insert(nll, k, point.nll)
        theta = np.insert(theta, k, point.theta, axis=0)
    return grid, nll, theta


def profile_tasks(problem: Problem, profiles: dict, indices, n_points: int, minimum: Point
                  ) -> list[tuple]:
    """Tasks of :func:`pde_profile_task`: the PDE profile of each of ``indices`` over the
    range of its warm-start profile in ``profiles`` ({index: profile with ``grid``,
    ``theta``, ``nll``}) on ``n_points`` values, starting at its nearest points, with the
    PDE MLE ``minimum`` of ``problem`` as a point."""
    tasks = []
    for index in indices:
        prof = profiles[index]
        grid = np.linspace(prof.grid[0], prof.grid[-1], n_points)
        tasks.append((problem.model, problem.data, problem.whitening, problem.free, index, grid,
                      nearest_path(prof, grid), problem.theta_fixed, minimum))
    return tasks


def pde_profile_task(args) -> PDEProfile:
    """One task of :func:`profile_tasks` (picklable; single-threaded BLAS: the same result in
    any process)."""
    from threadpoolctl import threadpool_limits

    design, data, whitening, free, index, grid, path, theta_fixed, minimum = args
    with threadpool_limits(1, "blas"):
        return pde_profile(design, data, whitening, free, index, grid, path,
                           theta_fixed=theta_fixed, minimum=minimum)


def pde_profiles(results, data: dict, measurement=None, n_points: int = 25, design=None,
                 executor=None, progress: bool = True) -> dict:
    """PDE profiles of every profile of some emulator-based study results, in parallel.

    Each profile spans the emulator profile's range on ``n_points`` equally
    spaced values, the fixed parameters held where the emulator problem held
    them, the warm start at each value the emulator path's nearest point; the
    PDE MLE of each problem (:func:`pde_mle`, from the emulator's MLE and
    profile points, as the confirmation's) is a point of each of its profiles.

    Parameters
    ----------
    results : sequence of StudyResult
        Emulator profiles with their problems (one data set; any designs and subsets).
    data : dict
        {qoi: (32,) series} the profiles were fitted to.
    measurement : MeasurementNoise, optional
        The measurement noise (default the study's); the simulator has no
        emulator error.
    n_points : int
        Grid points per profile.
    design : callable, optional
        ``design(outputs) -> SimulatedDesign`` of a design's outputs (default the
        study's setup of the results' model, tight periodicity); picklable when
        ``executor`` is.
    executor : concurrent.futures.Executor, optional
        Runs the profiles in parallel (default: in this process).
    progress : bool
        Show a progress bar over the profiles.

    Returns
    -------
    dict
        {result key (:attr:`~hemolib.identifiability.StudyResult.key`): {parameter index:
        PDEProfile}}.
    """
    from tqdm.auto import tqdm

    from .noise import ErrorModel, MeasurementNoise
    from .simulated import SimulatedDesign
    from .study import keyed

    errors = ErrorModel(measurement or MeasurementNoise())
    tasks, keys = [], []
    for key, result in keyed(results).items():
        if result.problem is None:
            raise IdentifiabilityError("PDE profiles start from the emulator problems; load the "
                                       "studies with their emulators")
        model = result.problem.model
        blocks = [np.asarray(data[q], dtype=float) for q in model.outputs]
        whitening = errors.whitening(model.outputs, blocks)
        simulated = (design(model.outputs) if design is not None else
                     SimulatedDesign(model.space.model, model.outputs, bounds=model.space))
        problem = Problem(simulated, np.concatenate(blocks), whitening, result.problem.free,
                          result.problem.theta_fixed.copy())
        minimum = pde_mle(problem, mle_candidates(result), executor=executor)
        tasks += profile_tasks(problem, result.profiles, list(result.profiles), n_points, minimum)
        keys += [(key, index) for index in result.profiles]
    mapper = map if executor is None else executor.map
    out: dict = {}
    bar = tqdm(total=len(tasks), disable=not progress, desc="PDE profiles", unit="profile")
    for (key, index), found in zip(keys, mapper(pde_profile_task, tasks)):
        out.setdefault(key, {})[index] = found
        bar.update()
    bar.close()
    return out


def nearest_path(prof, grid: np.ndarray) -> np.ndarray:
    """(G, P) the emulator profile's finite points nearest each value of ``grid``, the
    profiled parameter set to the value: warm starts of PDE fits there."""
    finite = np.flatnonzero(np.all(np.isfinite(prof.theta), axis=1))
    nearest = finite[np.argmin(np.abs(prof.grid[finite][None, :] - np.asarray(grid)[:, None]),
                               axis=1)]
    path = prof.theta[nearest].copy()
    path[:, prof.index] = grid
    return path
