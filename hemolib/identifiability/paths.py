"""The fitting machinery of robust profiles: paths of conditional fits and their repair.

A path holds the points of one profile (profiled value, theta', -LL, status),
kept sorted. The likelihoods of these models are multimodal in the
re-optimised parameters, and a fit warm-started from its neighbour follows one
basin even where another is lower. The repair therefore combines

* a *library* of every distinct solution met for the problem (the multistart
  fit, a multistart of the whole problem, every profile point and every
  re-fit): at each point the candidates with the lowest -LL once the profiled
  parameter is moved to the point's value (one batch evaluation) are re-fitted;
* fresh Latin-hypercube starts at every point, every round (three times as
  many at the range's two ends, where basins with nuisance parameters at their
  bounds cross the profile most often), and in the first round at every other
  point one start of scipy's trust-region reflective method and one from the
  MLE (at the ends as many as the other probes), whose interior path reaches
  basins next to the bounds that the projected steps of the compiled fit tend
  to miss (the compiled fit then converges from where it stopped);
* sweeps that propagate any improvement to the neighbours in both directions;
* grid refinement where the profile changes fast near the threshold or jumps,
  and perturbed restarts at the ends of a remaining jump;

in rounds, until a whole round improves no point by more than ``tol``. Within a
round the paths take turns, each drawing on what the ones before it found; with
``share_within_round`` off (:class:`~hemolib.identifiability.ProfileOptions`) they
draw on the earlier rounds' solutions only and run side by side
(:func:`_independent_round`).
"""

from __future__ import annotations

import copy
import time
from typing import Sequence

import numpy as np
from scipy.stats import qmc

from .fits import Conditional, FitResult, local_fit
from .intervals import Point, solve_end
from .likelihood import Problem
from .optimize import Fit
from .quality import find_jumps

FAILED = -99
"""Status of a profile point whose fit failed."""


class Library:
    """Distinct solutions met for one problem (full theta' rows): candidate starts.

    Parameters
    ----------
    problem : Problem
        The problem whose solutions are collected.
    """

    MAX_SCREENED = 60
    """Candidates ranked per point: those nearest in the profiled parameter."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        model = problem.model
        self._scale = 1.0 / (model.upper - model.lower)
        self._fixed = np.setdiff1d(np.arange(model.dim), problem.free)
        self._rows: list[np.ndarray] = []
        self._keys: set = set()
        self._stacked = np.empty((0, model.dim))

    def __len__(self) -> int:
        return len(self._rows)

    def copy(self) -> "Library":
        """A library holding the same solutions, growing on its own."""
        twin = copy.copy(self)
        twin._rows, twin._keys = list(self._rows), set(self._keys)
        return twin

    @property
    def theta(self) -> np.ndarray:
        """(n, P) the solutions."""
        if len(self._stacked) != len(self._rows):
            self._stacked = np.array(self._rows)
        return self._stacked

    def add(self, thetas: np.ndarray) -> None:
        """Add finite rows not already held (to 1e-5 of each parameter's range), their fixed
        parameters set to the problem's values."""
        for row in np.atleast_2d(thetas):
            if not np.all(np.isfinite(row)):
                continue
            row = np.array(row, dtype=float)
            row[self._fixed] = self.problem.theta_fixed[self._fixed]
            key = tuple(np.round(row * self._scale, 5))
            if key not in self._keys:
                self._keys.add(key)
                self._rows.append(row)

    def candidates(self, index: int, value: float, n: int,
                   current: np.ndarray | None = None) -> list[np.ndarray]:
        """The ``n`` solutions with the lowest -LL once theta_index = value (other than
        ``current``), with theta_index set to value."""
        if n <= 0 or not self._rows:
            return []
        theta = self.theta
        near = np.argsort(np.abs(theta[:, index] - value), kind="stable")[:self.MAX_SCREENED]
        rows = theta[near].copy()
        rows[:, index] = value
        if current is not None:
            rows = rows[~np.all(np.abs(rows - current) * self._scale < 1e-6, axis=1)]
        if not len(rows):
            return []
        return list(rows[np.argsort(self.problem.nll_many(rows), kind="stable")[:n]])


class ProfilePath:
    """The points of one profile, sorted by the profiled value, and their conditional fits.

    Parameters
    ----------
    problem : Problem
        The problem; ``index`` is one of its free parameters.
    index : int
        The profiled parameter.
    tol : float
        A re-fit replaces a point when it is lower by more than this.
    library : Library
        Where every solution found goes.
    """

    def __init__(self, problem: Problem, index: int, tol: float, library: Library) -> None:
        self.problem = problem
        self.index = index
        self.conditional = Conditional(problem, index)
        self.others = self.conditional.others
        self.tol = tol
        self.library = library
        self.grid = np.empty(0)
        self.theta = np.empty((0, problem.model.dim))
        self.nll = np.empty(0)
        self.status = np.empty(0, np.int64)
        self.repaired = np.empty(0, bool)  # improved by a re-fit
        self.fresh = np.empty(0, bool)     # changed since the last sweep
        self.touched = np.empty(0, bool)   # changed in the current repair round
        self.quiet = np.empty(0, np.int64)  # rounds since the point or a neighbour changed

    @property
    def size(self) -> int:
        return self.grid.size

    def fit(self, value: float, start: np.ndarray, reflective: bool = False) -> FitResult | None:
        """Conditional fit at ``value`` from the re-optimised parameters of ``start`` (P,)
        (:class:`~hemolib.identifiability.fits.Conditional`), None where it failed."""
        result = self.conditional.fit(value, start, reflective)
        return result if result.ok else None

    def best_fit(self, value: float, starts: Sequence[np.ndarray], reflective: bool = False
                 ) -> FitResult | None:
        """The best of :meth:`fit` from several starts (None if all fail); every solution
        joins the library."""
        results = [r for r in (self.fit(value, s, reflective) for s in starts) if r is not None]
        if not results:
            return None
        self.library.add(np.array([r.theta for r in results]))
        return min(results, key=lambda r: r.nll)

    def insert(self, value: float, result) -> int:
        """Add a point (a failed one when ``result`` is None); return its position. At a value
        already held, the better of the two is kept."""
        k = int(np.searchsorted(self.grid, value))
        if k < self.size and self.grid[k] == value:
            self.offer(k, result, repair=False)
            return k
        theta, nll, status = ((result.theta, result.nll, result.status.code) if result is not None
                              else (np.full(self.theta.shape[1], np.nan), np.nan, FAILED))
        self.grid = np.insert(self.grid, k, value)
        self.theta = np.insert(self.theta, k, theta, axis=0)
        self.nll = np.insert(self.nll, k, nll)
        self.status = np.insert(self.status, k, status)
        self.repaired = np.insert(self.repaired, k, False)
        self.fresh = np.insert(self.fresh, k, True)
        self.touched = np.insert(self.touched, k, True)
        self.quiet = np.insert(self.quiet, k, 0)
        return k

    def offer(self, k: int, result, repair: bool = True) -> bool:
        """Replace point k by ``result`` if lower by more than tol (or k failed)."""
        if result is None:
            return False
        if np.isfinite(self.nll[k]) and not result.nll < self.nll[k] - self.tol:
            return False
        self.repaired[k] |= repair and np.isfinite(self.nll[k])
        self.theta[k], self.nll[k], self.status[k] = result.theta, result.nll, result.status.code
        self.fresh[k] = self.touched[k] = True
        return True

    def neighbours(self, k: int) -> list[np.ndarray]:
        """Solutions of the finite points next to k."""
        return [self.theta[j] for j in (k - 1, k + 1) if 0 <= j < self.size and np.isfinite(self.nll[j])]

    def lhs_starts(self, n: int, rng: np.random.Generator) -> list[np.ndarray]:
        """``n`` Latin-hypercube starts over the bounds of the re-optimised parameters."""
        if n <= 0 or self.others.size == 0:
            return []
        model = self.problem.model
        lo, hi = model.lower[self.others], model.upper[self.others]
        starts = []
        for row in lo + (hi - lo) * qmc.LatinHypercube(d=self.others.size, seed=rng).random(n):
            theta = self.problem.theta_fixed.copy()
            theta[self.others] = row
            starts.append(theta)
        return starts

    def perturbed(self, theta: np.ndarray, rng: np.random.Generator, scale: float) -> np.ndarray:
        """``theta`` with Gaussian noise of ``scale`` x each re-optimised parameter's range."""
        lo, hi = self.problem.model.lower, self.problem.model.upper
        out = theta.copy()
        out[self.others] += scale * (hi - lo)[self.others] * rng.standard_normal(self.others.size)
        return np.clip(out, lo, hi)


def walk(path: ProfilePath, grid: np.ndarray, fit: Fit) -> None:
    """Fit every grid value, outward from the MLE, each fit started from a linear
    extrapolation of the two previous solutions (inside the bounds)."""
    centre = int(np.argmin(np.abs(grid - fit.theta[path.index])))
    model = path.problem.model
    solved = {}
    for direction in (1, -1):
        previous = [fit.theta]
        stop = grid.size if direction > 0 else -1
        for g in range(centre if direction > 0 else centre - 1, stop, direction):
            start = previous[-1]
            if len(previous) == 2:
                a, b = previous
                step = b[path.index] - a[path.index]
                if step != 0:
                    start = np.clip(b + (b - a) * (grid[g] - b[path.index]) / step,
                                    model.lower, model.upper)
            result = path.fit(grid[g], start)
            if result is None and start is not previous[-1]:
                result = path.fit(grid[g], previous[-1])
            solved[g] = result
            if result is not None:
                previous = (previous + [result.theta])[-2:]
    for g in range(grid.size):
        path.insert(grid[g], solved[g])
    path.library.add(path.theta)


def sweep(path: ProfilePath, max_passes: int = 50) -> bool:
    """Propagate changed solutions: re-fit the neighbours of every point that changed since
    the last sweep from its solution, in both directions, until no point improves by more
    than tol. Whether any point changed."""
    changed_any = False
    from_left = path.fresh & np.isfinite(path.nll)  # k's right neighbour has not tried k's solution
    from_right = from_left.copy()                   # k's left neighbour has not tried k's solution
    path.fresh[:] = False
    for _ in range(max_passes):
        changed = False
        for order, step, pending in ((range(1, path.size), -1, from_left),
                                     (range(path.size - 2, -1, -1), 1, from_right)):
            for k in order:
                j = k + step
                if not pending[j]:
                    continue
                pending[j] = False
                if path.offer(k, path.fit(path.grid[k], path.theta[j])):
                    from_left[k] = from_right[k] = True
                    changed = changed_any = True
        if not changed:
            break
    path.fresh[:] = False
    return changed_any


def grid_insertions(path: ProfilePath, delta: float, min_width: float) -> list[float]:
    """Midpoints to add: steps near or below the level (min + delta) whose -LL changes by more
    than delta/2, jump steps, and steps between a failed and a finite point."""
    finite = np.isfinite(path.nll)
    level = np.min(path.nll[finite], initial=np.inf) + delta
    jumps = set(find_jumps(path.grid, path.nll).tolist())
    new = []
    for k in range(path.size - 1):
        if path.grid[k + 1] - path.grid[k] < 2 * min_width:
            continue
        a, b = path.nll[k], path.nll[k + 1]
        near = finite[k] and finite[k + 1] and min(a, b) <= level + 2 * delta
        if k in jumps or (near and abs(b - a) > 0.5 * delta) or finite[k] != finite[k + 1]:
            new.append(0.5 * (path.grid[k] + path.grid[k + 1]))
    return new


def resolve_jumps(path: ProfilePath, n_screen: int, rounds: int = 4) -> bool:
    """Refine the grid at jumps (a kink between coarse points is resolved, a stuck point
    is re-fitted from its new neighbours) and sweep, until none remains. Whether the path
    changed."""
    min_width = 1e-4 * (path.grid[-1] - path.grid[0])
    changed = False
    for _ in range(rounds):
        jumps = [j for j in find_jumps(path.grid, path.nll)
                 if path.grid[j + 1] - path.grid[j] >= 2 * min_width]
        if not jumps:
            break
        for value in [0.5 * (path.grid[j] + path.grid[j + 1]) for j in jumps]:
            k = path.insert(value, None)
            starts = path.neighbours(k) + path.library.candidates(path.index, value, n_screen)
            path.offer(k, path.best_fit(value, starts), repair=False)
        sweep(path)
        changed = True
    return changed


def repair_round(path: ProfilePath, options, rng: np.random.Generator, first: bool = False,
                 extra=()) -> bool:
    """One repair round (see the module docstring); the ``first`` adds reflective probes.
    Whether anything changed."""
    changed = False
    # later rounds confirm and propagate: one screened candidate fewer, and none where two
    # rounds changed nothing at the point or its neighbours
    n_screen = options.n_screen if first else max(options.n_screen - 1, 1)
    path.touched[:] = False
    for k in range(path.size):
        if path.quiet[k] >= 2:
            continue
        current = path.theta[k] if np.isfinite(path.nll[k]) else None
        starts = path.library.candidates(path.index, path.grid[k], n_screen, current)
        changed |= path.offer(k, path.best_fit(path.grid[k], starts + list(extra)))
        if options.probe_every and k % options.probe_every == 0:
            probes = path.lhs_starts(options.n_probes, rng)
            changed |= path.offer(k, path.best_fit(path.grid[k], probes))
        if first and options.reflective_every and k % options.reflective_every == 0:
            probe = path.lhs_starts(1, rng) + list(extra)
            changed |= path.offer(k, path.best_fit(path.grid[k], probe, reflective=True))
        if k in (0, path.size - 1):
            # the range's ends, where basins with nuisance parameters at their bounds cross
            # the profile most often: more fresh starts, and in the first round reflective ones
            probes = path.lhs_starts(3 * options.n_probes, rng)
            changed |= path.offer(k, path.best_fit(path.grid[k], probes))
            if first and options.reflective_every:
                probes = path.lhs_starts(options.n_probes, rng)
                changed |= path.offer(k, path.best_fit(path.grid[k], probes, reflective=True))
    changed |= sweep(path)
    new = grid_insertions(path, options.delta, 1e-4 * (path.grid[-1] - path.grid[0]))
    for value in new:
        k = path.insert(value, None)
        starts = path.neighbours(k) + path.library.candidates(path.index, value, options.n_screen)
        path.offer(k, path.best_fit(value, starts), repair=False)
    for j in find_jumps(path.grid, path.nll):
        for k in (j, j + 1):  # whichever side is stuck
            near = path.neighbours(k) + [path.theta[k]]
            starts = [path.perturbed(s, rng, scale) for s in near for scale in (0.05, 0.2)]
            changed |= path.offer(k, path.best_fit(path.grid[k],
                                                   starts + path.lhs_starts(options.restarts, rng)))
    if new:
        sweep(path)
    path.library.add(path.theta)
    near = path.touched | np.append(path.touched[1:], False) | np.insert(path.touched[:-1], 0, False)
    path.quiet = np.where(near, 0, path.quiet + 1)
    return changed or bool(new)


def multistart(problem: Problem, n: int, rng: np.random.Generator) -> np.ndarray:
    """Local optima (full theta' rows) of ``problem`` from ``n`` Latin-hypercube starts."""
    if n <= 0 or not problem.free.size:
        return np.empty((0, problem.model.dim))
    lo, hi = problem.bounds
    fits = [local_fit(problem, x0) for x0 in lo + (hi - lo) * qmc.LatinHypercube(
        d=lo.size, seed=rng).random(n)]
    return np.array([f.theta for f in fits if f.ok]).reshape(-1, problem.model.dim)


def _repair_task(args) -> tuple[ProfilePath, bool, np.ndarray, float]:
    """One path's repair round on its own copy of the library (single-threaded BLAS: the same
    result in any process): (the path, whether it changed, the solutions it added, seconds)."""
    from threadpoolctl import threadpool_limits

    path, options, seed, first, extra = args
    start = time.perf_counter()
    path.library = path.library.copy()
    known = len(path.library)
    with threadpool_limits(1, "blas"):
        changed = repair_round(path, options, np.random.default_rng(seed), first, extra)
    return path, changed, path.library.theta[known:], time.perf_counter() - start


def _independent_round(paths: dict, library: Library, options, round_: int, extra,
                       executor, seconds: dict) -> list[bool]:
    """A repair round whose paths see the library as the last round left it (their own
    solutions of this round besides), each with a random stream of its own, so that they
    run in parallel on ``executor``, the slowest of the last round first (``seconds``
    {index: s}, updated); their solutions join the library afterwards, path by path in
    order: the same result wherever and in whatever order they run."""
    tasks = {i: (path, options, [options.seed, *paths, i, round_], round_ == 0, extra)
             for i, path in paths.items()}
    if executor is None:
        found = {i: _repair_task(task) for i, task in tasks.items()}
    else:
        order = sorted(tasks, key=lambda i: -seconds.get(i, 0.0))
        futures = {i: executor.submit(_repair_task, tasks[i]) for i in order}
        found = {i: futures[i].result() for i in tasks}
    changed = []
    for i, path in paths.items():
        repaired, flag, added, seconds[i] = found[i]
        library.add(added)
        repaired.problem, repaired.library = path.problem, library
        repaired.conditional.problem = path.problem
        paths[i] = repaired
        changed.append(flag)
    return changed


def robust_paths(problem: Problem, fit: Fit, grids: dict, options, library: Library,
                 executor=None) -> dict[int, ProfilePath]:
    """Repaired paths of several parameters of one problem, sharing ``library``.

    Parameters
    ----------
    grids : dict
        {parameter index: initial grid (theta')}.
    options : ProfileOptions
        Repair settings; with ``share_within_round`` False the paths of a round are
        independent (:func:`_independent_round`) and run on ``executor``.
    executor : concurrent.futures.Executor, optional
        Where the independent paths of a round run (default: in this process).
    """
    rng = np.random.default_rng([options.seed, *grids])
    library.add(fit.theta)
    library.add(fit.starts[:, :-1])
    library.add(multistart(problem, options.n_seeds, rng))
    paths, seconds = {}, {}  # seconds: each path's latest work, to start the slowest first
    for i, grid in grids.items():
        start = time.perf_counter()
        paths[i] = ProfilePath(problem, i, options.tol, library)
        walk(paths[i], grid, fit)
        seconds[i] = time.perf_counter() - start
    for round_ in range(options.max_rounds):
        extra = (fit.theta,) if round_ == 0 else ()
        if options.share_within_round:
            changed = [repair_round(path, options, rng, round_ == 0, extra)
                       for path in paths.values()]
        else:
            changed = _independent_round(paths, library, options, round_, extra, executor,
                                         seconds)
        if not any(changed):
            break
    return paths


def crossing(path: ProfilePath, inside: Point, outside: Point, level: float, delta: float,
             n_screen: int) -> float:
    """Where the profile crosses ``level`` between a point ``inside`` (below) and ``outside``
    (above) (:func:`~hemolib.identifiability.intervals.solve_end`), on fresh fits started
    from the bracket's solutions and the best library candidates; every fit becomes a
    point of the path."""
    def fit_at(value: float, starts) -> Point | None:
        result = path.best_fit(value, list(starts) + path.library.candidates(path.index, value,
                                                                            n_screen))
        path.insert(value, result)
        return None if result is None else Point(value, result.theta, result.nll)

    centre = path.grid[int(np.nanargmin(path.nll))]
    return solve_end(fit_at, inside, outside, level - delta, level, centre).value
