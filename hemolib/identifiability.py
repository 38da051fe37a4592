"""Profile-likelihood identifiability of the model parameters for measurement designs.

A design is a set of measured series (e.g. D3 = MPA pressure and LPA and RPA
flow). With data y (the blocks of 32 samples of each series) the weighted
residuals are r = (y - M(theta')) / sqrt(sigma2), sigma2 the mean of each data
block, the cost J = sum r^2 and the negative log-likelihood -LL = J/2, all in
the PCE coordinates theta' (ln k1, k2, ln k3, ...).

* :func:`fit_mle`: bounded least squares (scipy ``least_squares``, analytic
  Jacobian) from Latin-hypercube starts, optionally plus a given start.
* :func:`profile`: for one parameter, a grid over a range around its MLE value;
  at every grid point the other free parameters are re-optimised, walking
  outward from the grid point nearest the MLE with warm starts.
* :func:`confidence_interval`: {theta_i : PL(theta_i) - (-LL_min) <= chi2_1(0.95)/2},
  and the classification identifiable / practically non-identifiable /
  non-identifiable.

Models are objects with ``dim``, ``lower``/``upper`` (theta' bounds) and
``evaluate(theta) -> (values, jacobian)``; :class:`EmulatedDesign` is the
emulator of a design, fast enough for thousands of fits.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from numba import njit
from scipy.optimize import least_squares
from scipy.stats import chi2, qmc

from .datasets import atomic_savez
from .emulator import DEFAULT_OUTPUTS, EmulatorSet, training_mask
from .errors import HemolibError

DESIGNS = {"D1": ("P1",), "D2": ("P1", "A2", "A3"), "D3": ("P1", "Q2", "Q3")}
"""The study's measurement designs: D1 MPA pressure; D2 plus LPA and RPA area; D3 plus flow."""

THRESHOLD = chi2.ppf(0.95, 1) / 2
"""Profile threshold in -LL units: chi2_1^-1(0.95)/2 = 1.92."""

SUBSETS = {
    "windkessel": {"a": (), "b": ("k1", "k2"), "c": ("k1", "k2", "Rp1", "Rd1", "CT1")},
    "structured-tree": {"a": (), "b": ("k1", "k2"), "c": ("k1", "k2", "rmin"),
                        "d": ("k1", "k2", "rmin", "beta")},
}
"""Fixed parameters of the study's subsets, per model."""

CLASSES = ("identifiable", "practically non-identifiable", "non-identifiable")


class EmulatedDesign:
    """The emulated series of a design as one vector function of theta'.

    Parameters
    ----------
    emulators : EmulatorSet
        Fitted emulators including every output of the design.
    outputs : sequence of str
        The design's quantities of interest, e.g. ``("P1", "Q2", "Q3")``.

    Attributes
    ----------
    dim : int
        Number of parameters P.
    lower, upper : numpy.ndarray
        Bounds of theta'.
    """

    def __init__(self, emulators: EmulatorSet, outputs: Sequence[str]) -> None:
        missing = [q for q in outputs if q not in emulators]
        if missing:
            raise HemolibError(f"no emulator for {missing}; fit_emulators(..., outputs=...) must "
                               "include every output of the design")
        self.outputs = tuple(outputs)
        self.space = emulators.space
        self.dim = self.space.dim
        self.lower, self.upper = self.space.theta_bounds.T
        basis = emulators[outputs[0]]._basis()
        self.degree = basis.degree
        self._tree = basis._tree
        self._first_leaf = basis._first_leaf
        ems = [emulators[q] for q in outputs]
        # scores of all outputs: (m, K) coefficients in tree order; series = mean + E scores
        self._coef = np.ascontiguousarray(np.concatenate([e.coefficients_ for e in ems])[:, basis._term])
        blocks = [e.components_.T for e in ems]  # (T, q) each
        self._components = np.zeros((sum(b.shape[0] for b in blocks), sum(b.shape[1] for b in blocks)))
        r = c = 0
        for b in blocks:
            self._components[r:r + b.shape[0], c:c + b.shape[1]] = b
            r, c = r + b.shape[0], c + b.shape[1]
        self._mean = np.concatenate([e.mean_ for e in ems])
        self._scale = 2.0 / (self.upper - self.lower)  # du/dtheta'
        self.block_sizes = tuple(b.shape[0] for b in blocks)
        self.n_components = ems[0].n_components

    def _unit(self, theta: np.ndarray) -> np.ndarray:
        return (np.asarray(theta, dtype=float) - self.lower) * self._scale - 1.0

    def evaluate(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Series (n,) and Jacobian (n, P) with respect to theta' at one point."""
        parent, var, deg, _ = self._tree
        g = _tree_gradient(self._unit(theta), self.degree, parent, var, deg)
        out = self._coef @ g[self._first_leaf:]  # scores and their gradients in u
        return (self._mean + self._components @ out[:, 0],
                self._components @ (out[:, 1:] * self._scale))

    def values(self, theta: np.ndarray) -> np.ndarray:
        """Series (n,) at one point, without the Jacobian (several times cheaper)."""
        parent, var, deg, _ = self._tree
        g = _tree_products(self._unit(theta), self.degree, parent, var, deg)
        return self._mean + self._components @ (self._coef @ g[self._first_leaf:])


@njit(cache=True, error_model="numpy")
def _legendre_point(u, degree):
    """Orthonormal Legendre values and derivatives (P, degree+1) at one point u (P,)."""
    dim = u.size
    p = np.zeros((dim, degree + 1))
    dp = np.zeros((dim, degree + 1))
    for v in range(dim):
        p[v, 0] = 1.0
        if degree >= 1:
            p[v, 1] = u[v]
            dp[v, 1] = 1.0
        for n in range(1, degree):
            p[v, n + 1] = ((2 * n + 1) * u[v] * p[v, n] - n * p[v, n - 1]) / (n + 1)
            dp[v, n + 1] = dp[v, n - 1] + (2 * n + 1) * p[v, n]
        for n in range(degree + 1):
            norm = np.sqrt(2.0 * n + 1.0)
            p[v, n] *= norm
            dp[v, n] *= norm
    return p, dp


@njit(cache=True, error_model="numpy")
def _tree_gradient(u, degree, parent, var, deg):
    """Partial products of every tree node and their gradients at one point u (P,).

    Row j of the result holds node j's product and its derivatives with
    respect to u_0..u_{P-1}; rows are contiguous, so that the recursion
    vectorises. The last level of the tree (the basis functions) is the
    trailing block of rows.
    """
    values, derivatives = _legendre_point(u, degree)
    dim = u.size
    n_nodes = parent.size
    g = np.zeros((n_nodes, dim + 1))
    g[0, 0] = 1.0
    for j in range(1, n_nodes):
        p, v, e = parent[j], var[j], deg[j]
        if p < 0 or v < 0 or e < 0:  # never: lets the compiler drop index wraparound
            continue
        factor = values[v, e]
        for w in range(v + 1):  # the product and its derivatives in u_0..u_{v-1}
            g[j, w] = g[p, w] * factor
        g[j, v + 1] = g[p, 0] * derivatives[v, e]
    return g


@njit(cache=True, error_model="numpy")
def _tree_products(u, degree, parent, var, deg):
    """Partial products of every tree node at one point u (P,) (column 0 of
    :func:`_tree_gradient`)."""
    values, _ = _legendre_point(u, degree)
    g = np.empty(parent.size)
    g[0] = 1.0
    for j in range(1, parent.size):
        p, v, e = parent[j], var[j], deg[j]
        if p < 0 or v < 0 or e < 0:  # never: lets the compiler drop index wraparound
            continue
        g[j] = g[p] * values[v, e]
    return g


@dataclass(frozen=True)
class Problem:
    """A weighted least-squares problem: model, data, free and fixed parameters.

    Attributes
    ----------
    model : object
        ``dim``, ``lower``, ``upper`` and ``evaluate(theta) -> (values, jacobian)``;
        optionally ``values(theta)``, used where the Jacobian is not needed.
    data : numpy.ndarray
        (n,) measurements, the design's blocks one after the other.
    weights : numpy.ndarray
        (n,) 1/sqrt(sigma2) per measurement.
    free : numpy.ndarray
        Indices of the free parameters.
    theta_fixed : numpy.ndarray
        (P,) theta' whose non-free entries are held fixed.
    """

    model: object
    data: np.ndarray
    weights: np.ndarray
    free: np.ndarray
    theta_fixed: np.ndarray
    _last: dict = field(default_factory=dict, repr=False, compare=False)

    def full(self, x: np.ndarray) -> np.ndarray:
        """theta' (P,) from the free values ``x``."""
        theta = self.theta_fixed.copy()
        theta[self.free] = x
        return theta

    def _evaluate(self, x: np.ndarray, with_jacobian: bool):
        """Model values and (if asked for) Jacobian at ``x``, reusing the last evaluation
        (optimisers ask for the residuals and the Jacobian at the same point)."""
        x = np.asarray(x, dtype=float)
        last = self._last
        if last.get("x") is None or not np.array_equal(last["x"], x):
            last.clear()
            last["x"] = x.copy()
        if with_jacobian or not hasattr(self.model, "values"):
            if "jac" not in last:
                last["values"], last["jac"] = self.model.evaluate(self.full(x))
        elif "values" not in last:
            last["values"] = self.model.values(self.full(x))
        return last["values"], last.get("jac")

    def residuals(self, x: np.ndarray) -> np.ndarray:
        values, _ = self._evaluate(x, with_jacobian=False)
        return (self.data - values) * self.weights

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        _, jac = self._evaluate(x, with_jacobian=True)
        return -jac[:, self.free] * self.weights[:, None]

    def nll(self, x: np.ndarray) -> float:
        """-LL = J/2 at the free values ``x``."""
        return 0.5 * float(np.sum(self.residuals(x) ** 2))

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.model.lower[self.free], self.model.upper[self.free]

    def with_free(self, free: np.ndarray, theta_fixed: np.ndarray) -> "Problem":
        return dataclasses.replace(self, free=np.asarray(free, dtype=np.int64),
                                   theta_fixed=np.asarray(theta_fixed, dtype=float), _last={})


def block_weights(data: np.ndarray, block_sizes: Sequence[int]) -> np.ndarray:
    """1/sqrt(sigma2) with sigma2 the mean of each data block (the study's weighting)."""
    weights, start = [], 0
    for size in block_sizes:
        mean = float(np.mean(data[start:start + size]))
        if not mean > 0:
            raise HemolibError(f"a data block has mean {mean:g} <= 0; the weights sigma2 = block "
                               "mean need positive data")
        weights.append(np.full(size, 1.0 / np.sqrt(mean)))
        start += size
    return np.concatenate(weights)


def make_problem(model, data: np.ndarray, block_sizes: Sequence[int], fixed: Sequence[int] = (),
                 theta_fixed: np.ndarray | None = None, noise: float = 0.0, seed: int = 0) -> Problem:
    """A :class:`Problem` with the study's weights, optionally with relative Gaussian noise.

    Parameters
    ----------
    model : object
        See :class:`Problem`.
    data : numpy.ndarray
        (n,) noise-free measurements.
    block_sizes : sequence of int
        Lengths of the data blocks (one per measured series).
    fixed : sequence of int
        Indices of the parameters held fixed.
    theta_fixed : numpy.ndarray, optional
        theta' with the fixed values (others ignored); required when ``fixed``.
    noise : float
        Standard deviation of additive Gaussian noise relative to each block's
        largest absolute value (0: none, as in the study).
    seed : int
        Seed of the noise.
    """
    data = np.asarray(data, dtype=float)
    if noise > 0:
        rng = np.random.default_rng(seed)
        scale = np.concatenate([np.full(s, np.max(np.abs(b))) for s, b in
                                zip(block_sizes, np.split(data, np.cumsum(block_sizes)[:-1]))])
        data = data + noise * scale * rng.standard_normal(data.size)
    free = np.setdiff1d(np.arange(model.dim), np.asarray(fixed, dtype=np.int64))
    if len(fixed) and theta_fixed is None:
        raise HemolibError("theta_fixed must give the values of the fixed parameters")
    theta = np.zeros(model.dim) if theta_fixed is None else np.asarray(theta_fixed, dtype=float)
    return Problem(model, data, block_weights(data, block_sizes), free, theta)


@dataclass(frozen=True)
class Fit:
    """A maximum-likelihood fit.

    Attributes
    ----------
    theta : numpy.ndarray
        (P,) theta' at the optimum (fixed entries as given).
    nll : float
        -LL at the optimum.
    success : bool
        The optimiser's success flag of the best start.
    status : int
        scipy's status code of the best start.
    starts : numpy.ndarray
        (n_starts, P + 1): theta' and -LL reached from every start.
    rank : int
        Numerical rank of the weighted Jacobian of the free parameters at the optimum.
    """

    theta: np.ndarray
    nll: float
    success: bool
    status: int
    starts: np.ndarray
    rank: int


def _least_squares(problem: Problem, x0: np.ndarray, max_nfev: int):
    lo, hi = problem.bounds
    x0 = np.clip(x0, lo, hi)
    return least_squares(problem.residuals, x0, jac=problem.jacobian, bounds=(lo, hi),
                         method="trf", x_scale="jac", max_nfev=max_nfev, xtol=1e-10, ftol=1e-10,
                         gtol=1e-10)


LM_CONVERGED = 1
LM_MAX_ITERATIONS = 0


@njit(cache=True, error_model="numpy")
def _damped_step(normal, grad, damping, keep):
    """Levenberg-Marquardt step -(N + diag(damping))^-1 g over the ``keep`` variables
    (zero for the others), by Gaussian elimination with partial pivoting."""
    n = grad.size
    index = np.flatnonzero(keep)
    k = index.size
    a = np.empty((k, k))
    b = np.empty(k)
    for i in range(k):
        for j in range(k):
            a[i, j] = normal[index[i], index[j]]
        a[i, i] += damping[index[i]]
        b[i] = -grad[index[i]]
    for col in range(k):
        piv = col
        for r in range(col + 1, k):
            if abs(a[r, col]) > abs(a[piv, col]):
                piv = r
        if piv != col:
            for c in range(k):
                a[col, c], a[piv, c] = a[piv, c], a[col, c]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, k):
            fac = a[r, col] / a[col, col]
            for c in range(col, k):
                a[r, c] -= fac * a[col, c]
            b[r] -= fac * b[col]
    step = np.zeros(n)
    for r in range(k - 1, -1, -1):
        acc = b[r]
        for c in range(r + 1, k):
            acc -= a[r, c] * b[c]
        b[r] = acc / a[r, r]
        step[index[r]] = b[r]
    return step


def refine(problem: Problem, x0: np.ndarray, max_iterations: int = 100, tol: float = 1e-9
           ) -> tuple[np.ndarray, float, int]:
    """Bounded Levenberg-Marquardt from a nearby start (the profiles' warm-started fits).

    Steps are projected onto the bounds; a step is accepted when it lowers the
    cost; it stops when the linearised model predicts a decrease of -LL below
    ``tol`` x (1 + -LL) (profile values matter to about 0.01). Much leaner than
    scipy's ``least_squares`` for the many small, well-started fits of a
    profile (a few iterations each).

    Returns
    -------
    x : numpy.ndarray
        The free parameters at the optimum.
    nll : float
        -LL there.
    status : int
        :data:`LM_CONVERGED` or :data:`LM_MAX_ITERATIONS`.
    """
    lo, hi = problem.bounds
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    r = problem.residuals(x)
    cost = 0.5 * float(r @ r)
    damping = 1e-6
    for _ in range(max_iterations):
        jac = problem.jacobian(x)
        grad = jac.T @ r
        normal = jac.T @ jac
        # variables at a bound whose gradient pushes outward stay there
        keep = ~(((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0)))
        scale = np.maximum(normal.diagonal(), 1e-30)
        while True:
            trial = np.clip(x + _damped_step(normal, grad, damping * scale, keep), lo, hi)
            if abs(float(grad @ (trial - x))) <= tol * (1.0 + cost):
                return x, cost, LM_CONVERGED  # the model predicts no further decrease
            r_trial = problem.residuals(trial)
            cost_trial = 0.5 * float(r_trial @ r_trial)
            if cost_trial <= cost:
                break
            damping *= 10.0
            if damping > 1e12:
                return x, cost, LM_CONVERGED
        moved = np.max(np.abs(trial - x) / (1.0 + np.abs(x))) if x.size else 0.0
        decrease = cost - cost_trial
        x, r, cost = trial, r_trial, cost_trial
        damping = max(damping / 10.0, 1e-12)
        if decrease <= tol * (1.0 + cost) or moved <= 1e-12:
            return x, cost, LM_CONVERGED
    return x, cost, LM_MAX_ITERATIONS


def jacobian_rank(problem: Problem, x: np.ndarray, rtol: float = 1e-8) -> int:
    """Numerical rank of the weighted Jacobian (singular values above rtol x the largest)."""
    s = np.linalg.svd(problem.jacobian(x), compute_uv=False)
    return int(np.sum(s > rtol * s[0])) if s.size and s[0] > 0 else 0


def fit_mle(problem: Problem, n_starts: int = 10, seed: int = 0, extra_starts: Sequence = (),
            max_nfev: int = 200) -> Fit:
    """Multistart maximum-likelihood fit of the free parameters.

    Parameters
    ----------
    problem : Problem
        The least-squares problem.
    n_starts : int
        Latin-hypercube starting points within the bounds of the free parameters.
    seed : int
        Seed of the starting design.
    extra_starts : sequence of arrays
        Further starting points as full theta' (e.g. the true parameters).
    max_nfev : int
        Function evaluations per start.
    """
    lo, hi = problem.bounds
    design = qmc.LatinHypercube(d=len(lo), seed=np.random.default_rng(seed)).random(n_starts)
    starts = list(lo + (hi - lo) * design)
    starts += [np.asarray(s, dtype=float)[problem.free] for s in extra_starts]
    if not starts:
        raise HemolibError("fit_mle needs n_starts > 0 or extra_starts")
    results = [_least_squares(problem, x0, max_nfev) for x0 in starts]
    table = np.array([np.concatenate([problem.full(r.x), [r.cost]]) for r in results])
    best = results[int(np.argmin([r.cost for r in results]))]
    return Fit(problem.full(best.x), float(best.cost), bool(best.success), int(best.status), table,
               jacobian_rank(problem, best.x))


@dataclass(frozen=True)
class Profile:
    """The profile likelihood of one parameter.

    Attributes
    ----------
    index : int
        Parameter index (in theta').
    grid : numpy.ndarray
        (G,) profiled values in theta'.
    nll : numpy.ndarray
        (G,) minimal -LL with the parameter fixed at each grid value (NaN if the fit failed).
    theta : numpy.ndarray
        (G, P) theta' of every profile point.
    status : numpy.ndarray
        (G,) status of each fit: 1 converged, 0 iteration limit, -99 failed.
    mle : float
        The parameter's MLE value (theta').
    nll_mle : float
        -LL of the MLE.
    """

    index: int
    grid: np.ndarray
    nll: np.ndarray
    theta: np.ndarray
    status: np.ndarray
    mle: float
    nll_mle: float

    @property
    def nll_min(self) -> float:
        """The smaller of the MLE's -LL and the profile's minimum (NaNs ignored)."""
        return float(np.nanmin(np.append(self.nll, self.nll_mle)))


def profile_range(mle: float, lower: float, upper: float, full: bool = False) -> tuple[float, float]:
    """Profiled range: [min(0.5 t, 1.5 t), max(0.5 t, 1.5 t)] clipped to the bounds, or the bounds.

    Unlike the reference scripts, the ordering handles negative values (k2), so
    the range never leaves the bounds.
    """
    if full:
        return lower, upper
    a, b = sorted((0.5 * mle, 1.5 * mle))
    lo, hi = max(a, lower), min(b, upper)
    if not lo < hi:
        return lower, upper
    return lo, hi


def profile(problem: Problem, fit: Fit, index: int, n_points: int = 201,
            full_range: bool = False) -> Profile:
    """Profile likelihood of parameter ``index`` (a free parameter of ``problem``).

    The other free parameters are re-optimised at every grid point (by
    :func:`refine`), starting from the grid point nearest the MLE and walking
    outward in both directions, each fit warm-started from its neighbour.
    """
    if index not in problem.free:
        raise HemolibError(f"parameter {index} is not free in this problem")
    lo, hi = profile_range(fit.theta[index], problem.model.lower[index],
                           problem.model.upper[index], full_range)
    grid = np.linspace(lo, hi, n_points)
    others = problem.free[problem.free != index]
    nll = np.full(n_points, np.nan)
    thetas = np.full((n_points, problem.model.dim), np.nan)
    status = np.full(n_points, -99)
    centre = int(np.argmin(np.abs(grid - fit.theta[index])))
    for direction in (range(centre, n_points), range(centre - 1, -1, -1)):
        start = fit.theta.copy()
        if direction.start < centre:  # the left walk restarts from the centre's solution
            start = thetas[centre] if np.isfinite(nll[centre]) else fit.theta.copy()
        for g in direction:
            theta = start.copy()
            theta[index] = grid[g]
            sub = problem.with_free(others, theta)
            try:
                if others.size:
                    x, nll[g], status[g] = refine(sub, theta[others])
                    theta = sub.full(x)
                else:
                    nll[g], status[g] = sub.nll(np.empty(0)), LM_CONVERGED
            except (ValueError, np.linalg.LinAlgError):
                continue
            thetas[g] = theta
            start = theta
    return Profile(index, grid, nll, thetas, status, float(fit.theta[index]), fit.nll)


@dataclass(frozen=True)
class Interval:
    """Confidence interval and identifiability class of one profile.

    Attributes
    ----------
    lower, upper : float or None
        Crossings of the threshold nearest the MLE on each side (theta'), or
        None when the profile stays below the threshold to the end of the range.
    classification : str
        One of :data:`CLASSES`.
    threshold : float
        The -LL level defining the interval.
    """

    lower: float | None
    upper: float | None
    classification: str
    threshold: float


def confidence_interval(prof: Profile, delta: float = THRESHOLD) -> Interval:
    """{theta_i : PL(theta_i) - (-LL_min) <= delta}, from the crossings nearest the MLE."""
    level = prof.nll_min + delta
    valid = np.isfinite(prof.nll)
    grid, nll = prof.grid[valid], prof.nll[valid]
    centre = int(np.argmin(np.abs(grid - prof.mle)))
    ends = []
    for step in (-1, 1):
        crossing = None
        i = centre
        while 0 <= i + step < grid.size:
            j = i + step
            if nll[i] <= level < nll[j]:
                w = (level - nll[i]) / (nll[j] - nll[i])
                crossing = float(grid[i] + w * (grid[j] - grid[i]))
                break
            i = j
        ends.append(crossing)
    bounded = sum(e is not None for e in ends)
    return Interval(ends[0], ends[1], CLASSES[2 - bounded], level)


@dataclass
class StudyResult:
    """Profiles of every free parameter of one data set, subset and design.

    Attributes
    ----------
    design, subset : str
        Names of the design and the parameter subset.
    fixed : tuple of int
        Fixed parameter indices.
    fit : Fit
        The multistart MLE of the free parameters (with the fixed ones at the
        full fit's values).
    profiles : dict
        {parameter index: Profile}.
    intervals : dict
        {parameter index: Interval}.
    max_rank : int
        The largest rank the design's emulated outputs allow (components x blocks).
    """

    design: str
    subset: str
    fixed: tuple[int, ...]
    fit: Fit
    profiles: dict = field(default_factory=dict)
    intervals: dict = field(default_factory=dict)
    max_rank: int = 0


def rank_warning(n_free: int, max_rank: int, design: str) -> str | None:
    """A message when a design cannot constrain all free parameters, else None."""
    if n_free > max_rank:
        return (f"design {design} spans at most {max_rank} output directions but {n_free} "
                "parameters are free: some profiles are flat by construction")
    return None


def warn_rank(n_free: int, max_rank: int, design: str) -> None:
    """Emit :func:`rank_warning` as a UserWarning if it applies."""
    message = rank_warning(n_free, max_rank, design)
    if message:
        warnings.warn(message, stacklevel=2)


def _profile_task(args):
    problem, fit, index, n_points, full_range = args
    return profile(problem, fit, index, n_points, full_range)


def run_study(emulators: EmulatorSet, data: dict, designs: Sequence[str] = ("D1", "D2", "D3"),
              subsets: dict | None = None, true_theta: np.ndarray | None = None,
              n_points: int = 201, n_starts: int = 10, full_range: bool = False,
              noise: float = 0.0, seed: int = 0, executor=None, progress: bool = True
              ) -> list[StudyResult]:
    """Profile likelihoods of one data set for several designs and parameter subsets.

    For each design the full model (all parameters free) is fitted first, by
    multistart (plus ``true_theta`` as a start when given); every subset then
    holds its fixed parameters at that fit's values and profiles its free ones.

    Parameters
    ----------
    emulators : EmulatorSet
        Emulators of every output of the designs.
    data : dict
        {qoi: (32,) measured series}.
    designs : sequence of str
        Keys of :data:`DESIGNS`, or any tuple of QoI names joined by ``+``
        (e.g. ``"P1+A3"``).
    subsets : dict, optional
        {name: fixed parameter names}; default the model's :data:`SUBSETS`.
    true_theta : numpy.ndarray, optional
        theta' of the data's parameters, used as an extra start.
    n_points : int
        Grid points per profile.
    n_starts : int
        Latin-hypercube starts of the full fit.
    full_range : bool
        Profile over the whole bounds instead of [0.5, 1.5] x the MLE.
    noise, seed : float, int
        Relative Gaussian noise added to the data (see :func:`make_problem`).
    executor : concurrent.futures.Executor, optional
        Runs the profiles in parallel (default: in this process).
    progress : bool
        Show a progress bar over the profiles.
    """
    from tqdm.auto import tqdm

    space = emulators.space
    subsets = SUBSETS[space.model] if subsets is None else subsets
    results, tasks = [], []
    for design in designs:
        outputs = DESIGNS.get(design) or tuple(design.split("+"))
        model = EmulatedDesign(emulators, outputs)
        y = np.concatenate([np.asarray(data[q], dtype=float) for q in outputs])
        base = make_problem(model, y, model.block_sizes, noise=noise, seed=seed)
        extra = () if true_theta is None else (true_theta,)
        full_fit = fit_mle(base, n_starts=n_starts, seed=seed, extra_starts=extra)
        for name, fixed_names in subsets.items():
            fixed = tuple(space.index(n) for n in fixed_names)
            free = np.setdiff1d(np.arange(space.dim), fixed)
            problem = base.with_free(free, full_fit.theta)
            sub_fit = dataclasses.replace(full_fit, rank=jacobian_rank(problem, full_fit.theta[free]))
            result = StudyResult(design, name, fixed, sub_fit,
                                 max_rank=model.n_components * len(outputs))
            warn_rank(free.size, result.max_rank, design)
            results.append(result)
            tasks += [(result, (problem, sub_fit, int(i), n_points, full_range)) for i in free]
    bar = tqdm(total=len(tasks), disable=not progress, desc="profiles", unit="profile")
    outcomes = (map if executor is None else executor.map)(_profile_task, [t for _, t in tasks])
    for (result, _), prof in zip(tasks, outcomes):
        result.profiles[prof.index] = prof
        result.intervals[prof.index] = confidence_interval(prof)
        bar.update()
    bar.close()
    return results


def summary_rows(results: Sequence[StudyResult], space, dataset: int) -> list[dict]:
    """Plain-data rows (natural units) of a study, one per profiled parameter."""
    rows = []
    for result in results:
        for index, prof in result.profiles.items():
            interval = result.intervals[index]
            log = space.log_scaled[index]

            def natural(value):
                return None if value is None else float(np.exp(value) if log else value)

            rows.append({"dataset": dataset, "subset": result.subset, "design": result.design,
                         "param": space.names[index], "mle": natural(prof.mle),
                         "ci": [natural(interval.lower), natural(interval.upper)],
                         "class": interval.classification,
                         "range": [natural(prof.grid[0]), natural(prof.grid[-1])],
                         "rank": result.fit.rank, "max_rank": result.max_rank})
    return rows


def default_datasets(test, n: int = 5) -> list[int]:
    """Test rows profiled by the notebooks: the first ``n`` successful ones inside the
    training filter (the emulators are validated there)."""
    return [int(i) for i in np.flatnonzero(training_mask(test))[:n]]


def test_data(test, row: int, outputs: Sequence[str] = DEFAULT_OUTPUTS) -> dict:
    """{qoi: (32,) series} of one row of a data set."""
    return {q: test.series(q)[row] for q in outputs}


def save_studies(path, studies: dict, space) -> None:
    """Write {dataset row: [StudyResult]} to an npz file (profiles with their fits)."""
    arrays, index = {}, []
    for row, results in studies.items():
        for result in results:
            key = f"{row}/{result.design}/{result.subset}"
            arrays[f"{key}/fit"] = result.fit.theta
            for i, prof in result.profiles.items():
                name = space.names[i]
                arrays[f"{key}/{name}/grid"] = prof.grid
                arrays[f"{key}/{name}/nll"] = prof.nll
                arrays[f"{key}/{name}/theta"] = prof.theta
                arrays[f"{key}/{name}/status"] = prof.status
                arrays[f"{key}/{name}/mle"] = np.array([prof.mle, prof.nll_mle])
            index.append([str(row), result.design, result.subset, str(result.fit.nll),
                          str(result.fit.rank), str(result.max_rank),
                          ",".join(space.names[i] for i in result.fixed)])
    arrays["index"] = np.array(index, dtype=str)
    arrays["param_names"] = np.array(space.names)
    atomic_savez(path, **arrays)


def load_studies(path) -> dict:
    """Inverse of :func:`save_studies`: {dataset row: [StudyResult]}."""
    studies: dict[int, list[StudyResult]] = {}
    with np.load(path) as data:
        names = [str(n) for n in data["param_names"]]
        for row, design, subset, nll, rank, max_rank, fixed in data["index"]:
            key = f"{row}/{design}/{subset}"
            fixed_idx = tuple(names.index(n) for n in fixed.split(",") if n)
            fit = Fit(data[f"{key}/fit"], float(nll), True, 0, np.empty((0, len(names) + 1)),
                      int(rank))
            result = StudyResult(design, subset, fixed_idx, fit, max_rank=int(max_rank))
            for i, name in enumerate(names):
                if f"{key}/{name}/grid" in data:
                    mle, nll_mle = data[f"{key}/{name}/mle"]
                    prof = Profile(i, data[f"{key}/{name}/grid"], data[f"{key}/{name}/nll"],
                                   data[f"{key}/{name}/theta"], data[f"{key}/{name}/status"],
                                   float(mle), float(nll_mle))
                    result.profiles[i] = prof
                    result.intervals[i] = confidence_interval(prof)
            studies.setdefault(int(row), []).append(result)
    return studies


def profile_datasets(emulators: EmulatorSet, test, rows: Sequence[int], workers: int = 1,
                     **options) -> dict:
    """:func:`run_study` for several rows of a test data set, profiles in parallel.

    Parameters
    ----------
    emulators : EmulatorSet
        Emulators of every output of the designs.
    test : Dataset
        Test data set; its rows give the data and the true parameters (an extra start).
    rows : sequence of int
        Rows to profile.
    workers : int
        Processes running the profiles (1: in this process).
    **options
        Passed to :func:`run_study` (designs, subsets, n_points, n_starts, ...).

    Returns
    -------
    dict
        {row: [StudyResult]}.
    """
    import concurrent.futures as cf

    space = emulators.space
    pool = cf.ProcessPoolExecutor(max_workers=workers) if workers > 1 else None
    try:
        return {row: run_study(emulators, test_data(test, row), executor=pool,
                               true_theta=space.to_theta(test.params[row]), **options)
                for row in rows}
    finally:
        if pool is not None:
            pool.shutdown()
