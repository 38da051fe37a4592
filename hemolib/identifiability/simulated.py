"""Profile likelihoods with the simulator itself: the PDE's own answer.

The emulator-based profiles are only as good as the emulators. Here the
model of a design is the simulator (:class:`SimulatedDesign`): every profile
point is a conditional fit of the PDE (Levenberg-Marquardt on forward-difference
Jacobians kept current by Broyden updates), warm-started from the emulator profile's path
and from the neighbouring PDE solutions, repaired by sweeps until no
neighbour's solution improves a point, and the interval ends are solved by
root-finding on fresh fits. The periodic steady state is computed to a tight
cycle tolerance so that -LL changes smoothly with the parameters (the
default tolerance lets a small step change the number of cycles, and with it
-LL by about 1e-3, which spoils finite differences).

The likelihood has the measurement covariance only: the simulator has no
emulator error.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.optimize import brentq

from ..datasets import parse_qoi
from ..errors import HemolibError, IdentifiabilityError
from ..parameters import parameter_space
from ..simulator import preset, simulate
from .profiles import THRESHOLD, Interval, interval_on_points
from .study import keyed

PDE_CYCLE_TOLERANCE = 1e-9
"""Periodicity tolerance of the PDE profiles' simulations (the fast preset's is 1e-5)."""


class SimulatedDesign:
    """The simulated series of a design as a function of theta', with a cache.

    Parameters
    ----------
    model : {"windkessel", "structured-tree"}
        The outlet model.
    outputs : sequence of str
        The design's quantities, e.g. ``("P1", "Q2", "Q3")``.
    settings : SolverSettings, optional
        Default: the model's fast preset with cycle tolerance
        :data:`PDE_CYCLE_TOLERANCE`.
    inflow : optional
        MPA inflow, as for :func:`hemolib.simulate` (default the built-in pulse).
    step : float
        Forward-difference step, as a fraction of each parameter's theta' range.
    """

    def __init__(self, model: str, outputs: Sequence[str], settings=None, inflow=None,
                 step: float = 1e-3) -> None:
        self.model = model
        self.space = parameter_space(model)
        self.dim = self.space.dim
        self.lower, self.upper = self.space.theta_bounds.T
        self.outputs = tuple(outputs)
        self.settings = settings or dataclasses.replace(preset(model),
                                                        cycle_tolerance=PDE_CYCLE_TOLERANCE)
        self.inflow = inflow
        self.step = float(step)
        self.simulations = 0
        self._cache: dict[bytes, np.ndarray] = {}

    def values(self, theta: np.ndarray) -> np.ndarray:
        """Concatenated midpoint series (n,) of the design's outputs at theta' (one simulation,
        cached).

        Raises
        ------
        HemolibError
            When the simulation fails (e.g. no periodic state).
        """
        theta = np.clip(np.asarray(theta, dtype=float), self.lower, self.upper)
        key = theta.tobytes()
        if key not in self._cache:
            params = self.space.as_dict(self.space.from_theta(theta))
            result = simulate(self.model, params, inflow=self.inflow,
                              settings=self.settings).condensed()
            self.simulations += 1
            series = []
            for q in self.outputs:
                quantity, vessel = parse_qoi(q)
                series.append(getattr(result, quantity)[vessel])
            self._cache[key] = np.concatenate(series)
        return self._cache[key]

    def jacobian(self, theta: np.ndarray, columns: Sequence[int]) -> np.ndarray:
        """(n, len(columns)) forward differences of :meth:`values` in the theta' of ``columns``
        (stepping inwards at an upper bound)."""
        theta = np.asarray(theta, dtype=float)
        base = self.values(theta)
        out = np.empty((base.size, len(columns)))
        for k, i in enumerate(columns):
            h = self.step * (self.upper[i] - self.lower[i])
            if theta[i] + h > self.upper[i]:
                h = -h
            shifted = theta.copy()
            shifted[i] += h
            out[:, k] = (self.values(shifted) - base) / h
        return out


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
        Crossings of the minimum + :data:`THRESHOLD`, solved with fresh fits.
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
    repaired: int
    simulations: int

    @property
    def nll_min(self) -> float:
        """The profile's lowest -LL."""
        return float(np.nanmin(self.nll))


class _Conditional:
    """Conditional fits of the PDE with the profiled parameter held at a value.

    Levenberg-Marquardt on forward-difference Jacobians, which cost one
    simulation per free parameter: the Jacobian of the previous fit is reused
    and kept current by Broyden updates, and computed afresh only where a step
    built on it fails.
    """

    def __init__(self, design, data: np.ndarray, whitening: np.ndarray, free: np.ndarray,
                 index: int, max_iterations: int, tol: float) -> None:
        self.design, self.data, self.whitening = design, data, whitening
        self.index = index
        self.others = np.array([i for i in free if i != index], dtype=np.int64)
        self.lo, self.hi = design.lower[self.others], design.upper[self.others]
        self.max_iterations, self.tol = max_iterations, tol
        self.jac: np.ndarray | None = None

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        return self.whitening @ (self.data - self.design.values(theta))

    def nll(self, theta: np.ndarray) -> float:
        r = self.residuals(theta)
        return 0.5 * float(r @ r)

    def fit(self, value: float, start: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The conditional optimum from ``start`` (full theta'), or None if a simulation failed."""
        theta = np.asarray(start, dtype=float).copy()
        theta[self.index] = value
        theta[self.others] = np.clip(theta[self.others], self.lo, self.hi)
        try:
            return self._fit(theta)
        except HemolibError:
            return None

    def _fit(self, theta: np.ndarray) -> tuple[np.ndarray, float]:
        r = self.residuals(theta)
        cost = 0.5 * float(r @ r)
        if self.others.size == 0:
            return theta, cost
        fresh = self.jac is None
        if fresh:
            self.jac = -(self.whitening @ self.design.jacobian(theta, self.others))
        damping = 1e-3
        for _ in range(self.max_iterations):
            jac = self.jac
            grad, normal = jac.T @ r, jac.T @ jac
            scale = np.maximum(np.diag(normal), 1e-12)
            step = np.linalg.solve(normal + damping * np.diag(scale), -grad)
            x = theta[self.others]
            trial_x = np.clip(x + step, self.lo, self.hi)
            step = trial_x - x
            predicted = -(grad @ step + 0.5 * step @ normal @ step)
            if predicted < self.tol:
                if fresh:
                    break
                # converged on a reused Jacobian: make sure with a fresh one
                self.jac, fresh = -(self.whitening @ self.design.jacobian(theta, self.others)), True
                continue
            trial = theta.copy()
            trial[self.others] = trial_x
            r_trial = self.residuals(trial)
            cost_trial = 0.5 * float(r_trial @ r_trial)
            if step @ step > 0:  # Broyden's rank-one update along the step
                self.jac = jac + np.outer(r_trial - r - jac @ step, step) / (step @ step)
                fresh = False
            if cost_trial < cost:
                theta, r, cost = trial, r_trial, cost_trial
                damping = max(damping / 3.0, 1e-7)
            elif not fresh:
                self.jac, fresh = -(self.whitening @ self.design.jacobian(theta, self.others)), True
            else:
                damping *= 4.0
        return theta, cost

    def best(self, value: float, starts: Sequence[np.ndarray]) -> tuple[np.ndarray, float] | None:
        """The best fit over several starts: each start's -LL is evaluated first (one
        simulation) and the fit runs from the lowest."""
        candidates = []
        for start in starts:
            if start is None or not np.all(np.isfinite(start)):
                continue
            theta = np.asarray(start, dtype=float).copy()
            theta[self.index] = value
            theta[self.others] = np.clip(theta[self.others], self.lo, self.hi)
            if any(np.array_equal(theta, c) for _, c in candidates):
                continue
            try:
                candidates.append((self.nll(theta), theta))
            except HemolibError:
                continue
        if not candidates:
            return None
        return self.fit(value, min(candidates, key=lambda c: c[0])[1])


def pde_profile(design: SimulatedDesign, data: np.ndarray, whitening: np.ndarray,
                free: Sequence[int], index: int, grid: np.ndarray, path: np.ndarray,
                tol: float = 0.01, max_sweeps: int = 2, max_iterations: int = 10,
                fit_tol: float = 1e-4, delta: float = THRESHOLD) -> PDEProfile:
    """The profile of parameter ``index`` with the simulator as the model.

    Parameters
    ----------
    design : SimulatedDesign
        The simulated design.
    data : numpy.ndarray
        (n,) measurements.
    whitening : numpy.ndarray
        (n, n) whitening matrix of the measurement covariance.
    free : sequence of int
        The free parameters (``index`` among them); the others stay at ``path``'s values.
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
    max_iterations : int
        Levenberg-Marquardt iterations of one conditional fit at most.
    fit_tol : float
        A fit stops when its linearised model predicts a decrease of -LL below this.
    delta : float
        The interval's level above the profile's minimum.

    Raises
    ------
    IdentifiabilityError
        If every fit of the profile failed.
    """
    free = np.asarray(free, dtype=np.int64)
    grid = np.asarray(grid, dtype=float)
    start_sims = design.simulations
    fits = _Conditional(design, np.asarray(data, dtype=float), whitening, free, index,
                        max_iterations, fit_tol)
    theta = np.full((grid.size, design.dim), np.nan)
    nll = np.full(grid.size, np.nan)
    for k, value in enumerate(grid):  # walk from the emulator's path and the previous point
        found = fits.best(value, [path[k], theta[k - 1] if k else None])
        if found is not None:
            theta[k], nll[k] = found
    repaired = 0
    for _ in range(max_sweeps):  # a neighbour's solution that is better here is refitted
        improved = 0
        for order in (range(1, grid.size), range(grid.size - 2, -1, -1)):
            for k in order:
                neighbour = theta[k - 1] if order.step > 0 else theta[k + 1]
                if not np.all(np.isfinite(neighbour)):
                    continue
                candidate = neighbour.copy()
                candidate[index] = grid[k]
                try:
                    if not fits.nll(candidate) < nll[k] - tol and np.isfinite(nll[k]):
                        continue
                except HemolibError:
                    continue
                found = fits.fit(grid[k], candidate)
                if found is not None and not found[1] >= nll[k] - tol:
                    theta[k], nll[k] = found
                    improved += 1
        repaired += improved
        if not improved:
            break
    if not np.isfinite(nll).any():
        raise IdentifiabilityError(f"every PDE fit of the profile of parameter {index} failed")
    interval, extra = _pde_interval(fits, grid, nll, theta, delta)
    order = np.argsort(np.concatenate([grid, [g for g, _, _ in extra]]), kind="stable")
    grid_all = np.concatenate([grid, [g for g, _, _ in extra]])[order]
    nll_all = np.concatenate([nll, [v for _, v, _ in extra]])[order]
    theta_all = np.vstack([theta] + [t[None] for _, _, t in extra])[order]
    return PDEProfile(index, grid_all, nll_all, theta_all, interval, repaired,
                      design.simulations - start_sims)


def _pde_interval(fits: _Conditional, grid, nll, theta, delta):
    """The interval from the profile's own minimum, ends by Brent's method on fresh fits
    between the bracketing grid points (to 2 % of their spacing); an end next to a failed
    fit stays open. Returns the interval and the (value, -LL, theta') of the fits made."""
    extra = []

    def solve(edge, j, level):
        known = {grid[edge]: nll[edge] - level, grid[j]: nll[j] - level}

        def excess(value):
            if value not in known:
                found = fits.best(value, [theta[edge], theta[j]])
                if found is None:
                    raise IdentifiabilityError("a PDE fit failed while solving an interval end")
                extra.append((value, found[1], found[0]))
                known[value] = found[1] - level
            return known[value]

        a, b = sorted((grid[edge], grid[j]))
        try:
            return float(brentq(excess, a, b, xtol=0.02 * (b - a), maxiter=20))
        except (IdentifiabilityError, ValueError):
            return None

    return interval_on_points(grid, nll, delta, solve), extra


def _pde_task(args) -> PDEProfile:
    from threadpoolctl import threadpool_limits

    simulator, model, outputs, settings, data, whitening, free, index, grid, path = args
    with threadpool_limits(1, "blas"):
        return pde_profile(simulator(model, outputs, settings), data, whitening, free, index,
                           grid, path)


def pde_profiles(results, data: dict, measurement=None, n_points: int = 25, settings=None,
                 executor=None, progress: bool = True, simulator=SimulatedDesign) -> dict:
    """PDE profiles of every profile of some emulator-based study results, in parallel.

    Each profile spans the emulator profile's range on ``n_points`` equally
    spaced values, the fixed parameters held where the emulator problem held
    them, the warm start at each value the emulator path's nearest point.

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
    settings : SolverSettings, optional
        Simulator settings (default: see :class:`SimulatedDesign`).
    executor : concurrent.futures.Executor, optional
        Runs the profiles in parallel (default: in this process).
    progress : bool
        Show a progress bar over the profiles.
    simulator : callable
        ``simulator(model, outputs, settings)`` gives the design's model
        (default :class:`SimulatedDesign`; picklable when ``executor`` is).

    Returns
    -------
    dict
        {result key (:attr:`~hemolib.identifiability.StudyResult.key`): {parameter index:
        PDEProfile}}.
    """
    from tqdm.auto import tqdm

    from .noise import ErrorModel, MeasurementNoise

    errors = ErrorModel(measurement or MeasurementNoise())
    tasks, keys = [], []
    for key, result in keyed(results).items():
        if result.problem is None:
            raise IdentifiabilityError("PDE profiles start from the emulator problems; load the "
                                       "studies with their emulators")
        model = result.problem.model
        blocks = [np.asarray(data[q], dtype=float) for q in model.outputs]
        whitening = errors.whitening(model.outputs, blocks)
        for index, prof in result.profiles.items():
            grid = np.linspace(prof.grid[0], prof.grid[-1], n_points)
            finite = np.flatnonzero(np.all(np.isfinite(prof.theta), axis=1))
            nearest = finite[np.argmin(np.abs(prof.grid[finite][None, :] - grid[:, None]), axis=1)]
            path = prof.theta[nearest].copy()
            path[:, index] = grid
            tasks.append((simulator, model.space.model, model.outputs, settings, np.concatenate(blocks),
                          whitening, result.problem.free, index, grid, path))
            keys.append((key, index))
    mapper = map if executor is None else executor.map
    out: dict = {}
    bar = tqdm(total=len(tasks), disable=not progress, desc="PDE profiles", unit="profile")
    for (key, index), found in zip(keys, mapper(_pde_task, tasks)):
        out.setdefault(key, {})[index] = found
        bar.update()
    bar.close()
    return out
