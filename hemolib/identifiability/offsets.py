"""Time offsets between recordings, estimated as nuisance parameters.

Measurements of one patient often come from devices recorded at different
times, e.g. catheter pressure over a few beats and MRI flows of one averaged
beat, each aligned by its own trigger. The first measurements file shares the
inflow's clock; each further file's clock may run behind it by an unknown
offset tau_f [s]: the sample it stamps t was taken at the model's time t + tau_f.

The model of that file's quantities is the shifted series S(tau) m(theta'),
S(tau) the periodic interpolation from the analysis instants to the instants
moved by tau (:func:`hemolib.observation.periodic_interpolation`), exact for
series of fewer than T/2 harmonics (the Nyquist harmonic stays a cosine); the
observation's weights (the emulators' error and the interpolation error) are
those of zero offset.

The offsets are **concentrated out**: every evaluation of the model at
theta' takes the offsets that minimise the weighted cost there (a grid over
the allowed range, then Newton from its lowest minima, in the harmonics'
coefficients: :class:`ConcentratedOffsets`), so that every fit, every profile point
and every interval end re-optimises them with the parameters: the profile
likelihood with the offsets as nuisance parameters, never a plug-in value
(which would credit the parameters with the timing information the offsets
absorb). The Jacobian is the variable-projection one (Kaufman): the
parameters' directions with their component along the offsets' removed.

A design with offsets (:class:`OffsetDesign`) is bound to its data and
whitening by :class:`~hemolib.identifiability.likelihood.Problem`
(:meth:`OffsetDesign.bind`); the bound model (:class:`ConcentratedOffsets`)
has the design's dimension and bounds, so that profiles, confirmation and
intervals run unchanged. :func:`offset_intervals` profiles an offset itself.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Mapping, Sequence

import numpy as np
from numba import njit

from ..errors import HemolibError
from ..observation import periodic_interpolation
from .lm import Kernel, levenberg_marquardt
from .models import EmulatedDesign, _expansion_model, _expansion_residuals

GRID = 32
"""Offsets tried over the allowed range before the Newton refinement."""

NEWTON_STARTS = 3
"""Newton runs from the lowest local minima of the grid's costs (the best one kept)."""

NEWTON_STEPS = 30
"""Largest number of Newton steps of the offsets at one theta'."""

TOLERANCE = 1e-10
"""The offsets have converged when a step is below this fraction of the period."""


@dataclass(frozen=True)
class Offsets:
    """Which quantities share an unknown time offset, and the offsets allowed.

    Attributes
    ----------
    period : float
        Cardiac period T [s].
    instants : numpy.ndarray
        (T,) the model's analysis instants [s], evenly spaced over the cycle.
    groups : tuple of tuple of str
        The quantities of each offset (one per file after the first), e.g.
        ``(("P1",),)``.
    names : tuple of str
        A name of each offset (its file).
    limit : float or None
        Offsets lie in [-limit, limit] [s]; None: anywhere in [-T/2, T/2).
    """

    period: float
    instants: np.ndarray
    groups: tuple[tuple[str, ...], ...]
    names: tuple[str, ...]
    limit: float | None = None

    def __post_init__(self) -> None:
        if len(self.names) != len(self.groups) or not all(self.groups):
            raise HemolibError("every offset needs a name and at least one quantity")
        if self.limit is not None and not 0 < self.limit <= self.period / 2:
            raise HemolibError(f"an offset limit of {self.limit:g} s must lie in "
                               f"(0, {self.period / 2:g}] s (half the period)")

    @property
    def count(self) -> int:
        """Number of offsets."""
        return len(self.groups)

    @property
    def span(self) -> tuple[float, float]:
        """The allowed range [s]."""
        half = self.period / 2 if self.limit is None else self.limit
        return -half, half

    def shift(self, tau: float, derivative: bool = False) -> np.ndarray:
        """(T, T) S(tau): a series at the instants to the series at the instants + tau
        (its derivative in tau [1/s] with ``derivative``)."""
        return periodic_interpolation(self.period, self.instants, self.instants + tau,
                                      derivative=derivative)

    def basis(self) -> np.ndarray:
        """(T, T) E: the real Fourier basis at the instants, columns 1, cos(j w t), sin(j w t)
        for j = 1..T/2 - 1 (interleaved) and the Nyquist cos(T/2 w t), w = 2 pi / period."""
        size = self.instants.size
        if size % 2:
            raise HemolibError(f"offsets need an even number of instants, not {size}")
        phase = 2 * np.pi * np.outer(self.instants, np.arange(1, size // 2 + 1)) / self.period
        columns = [np.ones(size)]
        for j in range(size // 2 - 1):
            columns += [np.cos(phase[:, j]), np.sin(phase[:, j])]
        return np.column_stack(columns + [np.cos(phase[:, -1])])

    @property
    def rate(self) -> np.ndarray:
        """(T,) each coefficient's angular frequency [rad/s] in :meth:`basis`' order."""
        size = self.instants.size
        harmonics = np.concatenate([[0], np.repeat(np.arange(1, size // 2), 2), [size // 2]])
        return 2 * np.pi * harmonics / self.period

    def grid(self) -> np.ndarray:
        """(:data:`GRID`,) the offsets tried first [s]."""
        low, high = self.span
        return np.linspace(low, high, GRID, endpoint=self.limit is not None)


class OffsetDesign:
    """A design some of whose quantities are measured with an unknown time offset.

    Parameters
    ----------
    base : object
        The model of the design's series (emulated or simulated), with
        ``outputs`` and ``block_sizes`` of :data:`Offsets.instants`' length.
    offsets : Offsets
        The offsets and the quantities each shifts.

    Attributes
    ----------
    nuisance : int
        Number of offsets: nuisance parameters besides theta' (for degrees of freedom).
    """

    _DELEGATED = ("dim", "lower", "upper", "outputs", "space", "block_sizes", "n_components",
                  "outside_training", "chain", "simulations", "describe", "prefetch", "counts",
                  "counts_since", "add_counts")

    def __init__(self, base, offsets: Offsets) -> None:
        unknown = [q for group in offsets.groups for q in group if q not in base.outputs]
        if unknown:
            raise HemolibError(f"offsets of {', '.join(unknown)}, which the design "
                               f"({', '.join(base.outputs)}) does not hold")
        if any(size != offsets.instants.size for size in base.block_sizes):
            raise HemolibError(f"the design's series hold {base.block_sizes} values, the "
                               f"offsets' instants {offsets.instants.size}")
        self.base, self.offsets = base, offsets
        self.nuisance = offsets.count

    def __getattr__(self, name: str):
        if name in OffsetDesign._DELEGATED and "base" in self.__dict__:
            return getattr(self.base, name)
        raise AttributeError(name)

    def bind(self, data: np.ndarray, whitening: np.ndarray,
             fixed: Mapping[int, float] | None = None) -> "ConcentratedOffsets":
        """The model of a problem: theta' -> the series with the offsets that fit ``data``
        (n,) best under ``whitening`` (r, n) there; ``fixed`` {offset index: value [s]}
        holds offsets instead."""
        return ConcentratedOffsets(self, data, whitening, fixed or {})


class ConcentratedOffsets:
    """The series of an :class:`OffsetDesign` at the offsets that fit the data best.

    Has the design's ``dim``, bounds and outputs; ``values``, ``evaluate``,
    ``values_many``, for an emulated design the compiled ``kernel`` and, for a
    simulated design, ``jacobian(theta, columns)`` give the shifted series
    (:func:`hemolib.identifiability.likelihood.Problem` fits it as any model).
    :meth:`offsets` gives the offsets at theta'.

    A shifted series is computed from its harmonics: S(tau) = E R(tau) E^-1
    with E the real Fourier basis at the instants (:meth:`Offsets.basis`) and
    R(tau) the rotation of each harmonic's cosine and sine coefficients by its
    phase, so that the cost at an offset is one product with the whitened basis.
    """

    def __init__(self, design: OffsetDesign, data: np.ndarray, whitening: np.ndarray,
                 fixed: Mapping[int, float]) -> None:
        self.design, self.fixed = design, dict(fixed)
        self._whitening = np.ascontiguousarray(whitening, dtype=float)
        self._wdata = self._whitening @ np.asarray(data, dtype=float)
        self._basis = design.offsets.basis()
        self._setup = self._compiled_setup(self._whitening)

    def _compiled_setup(self, whitening: np.ndarray) -> tuple:
        """The arrays of the compiled offsets (:func:`_best_offsets`) under ``whitening``."""
        offsets, design = self.design.offsets, self.design
        size = offsets.instants.size
        position = {q: k * size for k, q in enumerate(design.base.outputs)}
        starts = np.array([position[q] for group in offsets.groups for q in group], np.int64)
        group = np.array([k for k, g in enumerate(offsets.groups) for _ in g], np.int64)
        shifted = np.concatenate([np.arange(start, start + size) for start in starts])
        others = np.setdiff1d(np.arange(len(position) * size), shifted).astype(np.int64)
        whitened = np.ascontiguousarray([whitening[:, start:start + size] @ self._basis
                                         for start in starts])  # (blocks, r, T)
        tau0 = np.zeros(offsets.count)
        for k, value in self.fixed.items():
            tau0[k] = value
        free = np.array([k for k in range(offsets.count) if k not in self.fixed], np.int64)
        low, high = offsets.span
        return (whitening, others, starts, group, np.linalg.inv(self._basis), whitened,
                offsets.grid(), offsets.rate, free, tau0, low, high, offsets.limit is None,
                offsets.period, TOLERANCE, NEWTON_STEPS,
                np.ascontiguousarray(whitening[:, others]), NEWTON_STARTS,
                np.einsum("arj,brk->abjk", whitened, whitened))  # M_a^T M_b

    def __getattr__(self, name: str):
        if "design" not in self.__dict__:
            raise AttributeError(name)
        base = self.design.base
        if name == "jacobian" and hasattr(base, "jacobian"):
            return self._jacobian
        if name == "kernel" and type(base) is EmulatedDesign:
            return self._kernel
        if name in OffsetDesign._DELEGATED:
            return getattr(base, name)
        raise AttributeError(name)

    def _kernel(self, whitening: np.ndarray) -> Kernel:
        """The compiled functions and arguments of the compiled optimiser."""
        base = self.design.base
        identity = np.eye(sum(base.block_sizes))
        memo = np.full(1 + base.dim + self.design.offsets.count, np.nan)  # theta' and its offsets
        return Kernel(_offset_residuals, _offset_jacobian, _offset_fit, (
            base.kernel_args(identity), self._compiled_setup(np.ascontiguousarray(whitening)),
            self._basis, memo))

    def _solve(self, series: np.ndarray) -> np.ndarray:
        """(K,) the offsets [s] that minimise |W y - W S(tau) m|^2 for the series m (n,):
        each free offset over the grid (the others where they are), then Newton."""
        return _best_offsets(np.ascontiguousarray(series, dtype=float), self._wdata,
                             self._setup)

    def _shifted(self, series: np.ndarray, tau: np.ndarray):
        """The series (n,) or columns (n, c) with each group shifted by its offset, and the
        (n, K) derivatives of the series in the offsets."""
        columns = np.array(series, dtype=float).reshape(series.shape[0], -1)
        out, slopes = _shift_columns(columns, tau, self._setup, self._basis)
        return out.reshape(series.shape), slopes

    def offsets(self, theta: np.ndarray) -> np.ndarray:
        """(K,) the offsets [s] that fit the data best at theta'."""
        return self._solve(self.design.base.values(theta))

    def values(self, theta: np.ndarray) -> np.ndarray:
        """(n,) the series at theta' with the best offsets."""
        series = self.design.base.values(theta)
        return self._shifted(series, self._solve(series))[0]

    def values_many(self, thetas: np.ndarray) -> np.ndarray:
        """(N, n) the series at theta' rows (N, P), each with its best offsets."""
        if hasattr(self.design.base, "values_many"):
            many = self.design.base.values_many(np.atleast_2d(thetas))
        else:
            many = [self.design.base.values(t) for t in np.atleast_2d(thetas)]
        return np.array([self._shifted(s, self._solve(s))[0] if np.all(np.isfinite(s)) else s
                         for s in many])

    def _projected(self, series: np.ndarray, columns: np.ndarray):
        """The shifted series and the variable-projection Jacobian of the columns (n, c)."""
        tau = self._solve(series)
        shifted, slopes = self._shifted(series, tau)
        moved, _ = self._shifted(columns, tau)
        return shifted, _projected(self._whitening, moved, slopes, self._setup[8])

    def evaluate(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Series (n,) and Jacobian (n, P) in theta' at the best offsets (variable projection:
        the offsets' part of each direction removed in the whitened norm)."""
        series, jac = self.design.base.evaluate(theta)
        return self._projected(series, jac)

    def _jacobian(self, theta: np.ndarray, columns: Sequence[int]) -> np.ndarray:
        """(n, len(columns)) the simulated design's Jacobian, projected as :meth:`evaluate`."""
        jac = self.design.base.jacobian(theta, columns)
        return self._projected(self.design.base.values(theta), jac)[1]


def with_offsets(design, offsets: Offsets | None):
    """``design`` with the offsets of the quantities it holds (:class:`OffsetDesign`), or
    ``design`` itself when it holds none of them (or ``offsets`` is None)."""
    if offsets is None:
        return design
    kept = [(name, group) for name, group in zip(offsets.names, offsets.groups)
            if all(q in design.outputs for q in group)]
    if not kept:
        return design
    names, groups = zip(*kept)
    return OffsetDesign(design, replace(offsets, names=names, groups=groups))


def offset_intervals(problem, theta: np.ndarray, levels: Sequence[float],
                     deltas: Sequence[float], fit, step: float | None = None) -> dict:
    """Each offset's estimate and profile-likelihood intervals.

    The offset is stepped away from its estimate both ways; at every step the
    free parameters are fitted again with the offset held (``fit(problem,
    start) -> theta'``, from the last step's), until -LL rises by the level's
    threshold ``delta`` (or the range ends: the interval is open there).

    Parameters
    ----------
    problem : Problem
        A problem whose model is bound offsets (:class:`ConcentratedOffsets`).
    theta : numpy.ndarray
        The MLE theta'.
    levels, deltas : sequences of float
        Confidence levels and their -LL thresholds, in increasing order.
    fit : callable
        ``fit(problem, start)``: a fit of ``problem`` from theta' ``start``.
    step : float, optional
        Step of the offset [s]; default 1/256 of the period.

    Returns
    -------
    dict
        {name: {"estimate": s, "intervals": {level: [lower, upper] s or None where open}}}.
    """
    import dataclasses

    import scipy.optimize

    bound = problem.model
    design = bound.design
    period = design.offsets.period
    step = step or period / 256
    low, high = design.offsets.span
    estimate = bound.offsets(theta)
    base = problem.nll(theta[problem.free])
    out = {}
    for k, name in enumerate(design.offsets.names):
        def profile(tau, start):
            held = dataclasses.replace(problem, model=design.bind(
                problem.data, problem.whitening, {k: tau}), _last={}, _shared={})
            found = fit(held, start)
            return held.nll(found[held.free]) - base, found

        ends = []
        for direction in (-1, 1):
            tau, start, previous = estimate[k], theta, 0.0
            crossing = []
            while len(crossing) < len(deltas):
                nxt = tau + direction * step
                if not low <= nxt <= high:
                    crossing += [None] * (len(deltas) - len(crossing))
                    break
                rise, start = profile(nxt, start)
                for delta in deltas[len(crossing):]:
                    if rise < delta:
                        break
                    held_start = start
                    crossing.append(scipy.optimize.brentq(
                        lambda t, d=delta: profile(t, held_start)[0] - d, tau, nxt,
                        xtol=1e-9 * period) if previous < delta else tau)
                tau, previous = nxt, rise
            ends.append(crossing)
        out[name] = {"estimate": float(estimate[k]),
                     "intervals": {level: [ends[0][i], ends[1][i]]
                                   for i, level in enumerate(levels)}}
    return out


# the compiled kernels of an emulated design with offsets -----------------------------------
@njit(cache=True)
def _rotated(coefficients, tau, rate, order):
    """:meth:`Offsets.rotate` of one block's coefficients (T,) for order 0 (the moved
    coefficients), 1 (their derivative in tau) or 2 (the second derivative)."""
    size = coefficients.size
    out = np.empty(size)
    out[0] = coefficients[0] if order == 0 else 0.0
    c1, s1 = np.cos(rate[1] * tau), np.sin(rate[1] * tau)
    c, s = 1.0, 0.0
    for i in range(1, size - 1, 2):
        c, s = c * c1 - s * s1, s * c1 + c * s1  # cos and sin of harmonic (i + 1)/2, by recurrence
        a, b = coefficients[i], coefficients[i + 1]
        moved_a, moved_b = a * c + b * s, -a * s + b * c
        if order == 0:
            out[i], out[i + 1] = moved_a, moved_b
        elif order == 1:
            out[i], out[i + 1] = rate[i] * moved_b, -rate[i] * moved_a
        else:
            out[i], out[i + 1] = -rate[i] ** 2 * moved_a, -rate[i] ** 2 * moved_b
    nyquist = coefficients[size - 1]
    c, s = np.cos(rate[size - 1] * tau), np.sin(rate[size - 1] * tau)
    factor = (c, -rate[size - 1] * s, -rate[size - 1] ** 2 * c)[order]
    out[size - 1] = nyquist * factor
    return out


@njit(cache=True)
def _wrap(value, low, high, periodic, period):
    if periodic:
        return (value - low) % period + low
    return min(max(value, low), high)


@njit(cache=True)
def _grid_minima(costs, count, periodic):
    """Indices of the ``count`` lowest local minima of grid costs (the ends wrap when periodic)."""
    n = costs.size
    found = np.empty(n, np.int64)
    m = 0
    for g in range(n):
        before = costs[g - 1] if g > 0 else (costs[n - 1] if periodic else np.inf)
        after = costs[g + 1] if g < n - 1 else (costs[0] if periodic else np.inf)
        if costs[g] <= before and costs[g] <= after:
            found[m] = g
            m += 1
    order = np.argsort(costs[found[:m]])
    return found[:m][order[:count]]


@njit(cache=True)
def _cost(projected, grams, harmonics, group, tau, rate, count):
    """The weighted cost |r|^2 - |rest|^2 = -2 P . V + V^T G V of the moved coefficients V
    (V_b = R(tau_g(b)) c_b over the shifted blocks), with its gradient (K,) and Hessian
    (K, K) in the offsets and the Gauss-Newton part of the Hessian (K, K): all in the
    blocks' coefficient space (P_b = M_b^T rest, G_bc = M_b^T M_c)."""
    blocks, size = harmonics.shape
    moved, first, second = np.empty((blocks, size)), np.empty((blocks, size)), np.empty(
        (blocks, size))
    for b in range(blocks):
        moved[b] = _rotated(harmonics[b], tau[group[b]], rate, 0)
        first[b] = _rotated(harmonics[b], tau[group[b]], rate, 1)
        second[b] = -rate ** 2 * moved[b]
    weighted = np.zeros((blocks, size))  # G V
    for b in range(blocks):
        for c in range(blocks):
            weighted[b] += grams[b, c] @ moved[c]
    cost = 0.0
    gradient, curvature, gauss = np.zeros(count), np.zeros(count), np.zeros((count, count))
    for b in range(blocks):
        k = group[b]
        cost += moved[b] @ (weighted[b] - 2.0 * projected[b])
        gradient[k] += 2.0 * first[b] @ (weighted[b] - projected[b])
        curvature[k] += 2.0 * second[b] @ (weighted[b] - projected[b])
        for c in range(blocks):
            gauss[k, group[c]] += 2.0 * first[b] @ (grams[b, c] @ first[c])
    hessian = gauss.copy()
    for k in range(count):
        hessian[k, k] += curvature[k]
    return cost, gradient, hessian, gauss


@njit(cache=True)
def _newton(projected, grams, harmonics, group, tau, rate, free, low, high, periodic, period,
            tolerance, steps, resolution):
    """Newton's method on the cost in the free offsets from ``tau``, each step halved until
    the cost does not rise by more than ``resolution`` (what its rounding cannot tell
    apart; Gauss-Newton where the Hessian is not positive): (tau, cost)."""
    count = tau.size
    cost, gradient, hessian, gauss = _cost(projected, grams, harmonics, group, tau, rate, count)
    for _ in range(steps):
        g = gradient[free]
        h = np.ascontiguousarray(hessian[free][:, free])
        if not np.all(np.linalg.eigvalsh(h) > 0):
            h = np.ascontiguousarray(gauss[free][:, free]) + 1e-12 * np.eye(free.size)
        step = -np.linalg.solve(h, g)
        accepted = False
        for _ in range(20):
            trial = tau.copy()
            for i in range(free.size):
                trial[free[i]] = _wrap(tau[free[i]] + step[i], low, high, periodic, period)
            moved = _cost(projected, grams, harmonics, group, trial, rate, count)
            if moved[0] <= cost + resolution:
                accepted = True
                break
            step = step / 2
        if not accepted:
            break
        tau = trial
        cost, gradient, hessian, gauss = moved
        if np.max(np.abs(step)) < tolerance * period:
            break
    return tau, cost


@njit(cache=True)
def _best_offsets(series, wdata, setup):
    """(K,) the offsets of :meth:`ConcentratedOffsets._solve`, compiled: each free offset over
    the grid (the others at their best grid value so far), then Newton from the best grid
    point and from each offset's next :data:`NEWTON_STARTS` - 1 lowest grid minima."""
    (whitening, others_index, starts, group, coefficients, whitened, grid, rate, free, tau0,
     low, high, periodic, period, tolerance, steps, others, n_starts, grams) = setup
    blocks, size = starts.size, rate.size
    tau = tau0.copy()
    if free.size == 0:
        return tau
    rest = wdata - others @ series[others_index] if others_index.size else wdata.copy()
    harmonics = np.empty((blocks, size))
    projected = np.empty((blocks, size))
    for b in range(blocks):
        harmonics[b] = coefficients @ series[starts[b]:starts[b] + size]
        projected[b] = whitened[b].T @ rest
    resolution = 1e-13 * (rest @ rest)  # the cost is |r|^2 - |rest|^2, rounded on this scale
    candidates = np.empty((free.size, n_starts))
    counts = np.zeros(free.size, np.int64)
    moved = np.empty((blocks, size))
    for f in range(free.size):  # offset k over the grid: -2 q . v + v^T G_kk v
        k = free[f]
        for b in range(blocks):
            moved[b] = _rotated(harmonics[b], tau[group[b]], rate, 0)
        mine = np.where(group == k)[0]
        linear = np.empty((mine.size, size))
        for i in range(mine.size):
            linear[i] = projected[mine[i]]
            for c in range(blocks):
                if group[c] != k:
                    linear[i] -= grams[mine[i], c] @ moved[c]
        costs = np.empty(grid.size)
        trial = np.empty((mine.size, size))
        for g in range(grid.size):
            for i in range(mine.size):
                trial[i] = _rotated(harmonics[mine[i]], grid[g], rate, 0)
            cost = 0.0
            for i in range(mine.size):
                quadratic = np.zeros(size)
                for j in range(mine.size):
                    quadratic += grams[mine[i], mine[j]] @ trial[j]
                cost += trial[i] @ (quadratic - 2.0 * linear[i])
            costs[g] = cost
        minima = _grid_minima(costs, n_starts, periodic)
        counts[f] = minima.size
        candidates[f, :minima.size] = grid[minima]
        tau[k] = grid[minima[0]]
    best, best_cost = _newton(projected, grams, harmonics, group, tau.copy(), rate, free, low,
                              high, periodic, period, tolerance, steps,
                              resolution)
    for f in range(free.size):
        for c in range(1, counts[f]):
            start = tau.copy()
            start[free[f]] = candidates[f, c]
            found, cost = _newton(projected, grams, harmonics, group, start, rate, free, low,
                                  high, periodic, period, tolerance, steps,
                              resolution)
            if cost < best_cost:
                best, best_cost = found, cost
    return best


@njit(cache=True)
def _shift_columns(columns, tau, setup, basis):
    """The columns (n, c) with their shifted blocks moved by their offsets, E R(tau) E^-1
    block by block, and the derivatives (n, K) of the first column in the offsets."""
    starts, group, coefficients, rate = setup[2], setup[3], setup[4], setup[7]
    out = columns.copy()
    slopes = np.zeros((columns.shape[0], tau.size))
    size = rate.size
    for b in range(starts.size):
        k = group[b]
        for j in range(columns.shape[1]):
            harmonics = coefficients @ np.ascontiguousarray(columns[starts[b]:starts[b] + size, j])
            out[starts[b]:starts[b] + size, j] = basis @ _rotated(harmonics, tau[k], rate, 0)
            if j == 0:
                slopes[starts[b]:starts[b] + size, k] = basis @ _rotated(harmonics, tau[k], rate,
                                                                         1)
    return out, slopes


@njit(cache=True)
def _remembered(theta, series, wdata, setup, memo):
    """:func:`_best_offsets` at theta', remembered for the next call at the same theta' (the
    optimiser asks for the Jacobian where it has just evaluated the residuals)."""
    p = theta.size
    if memo[0] == 1.0 and np.all(memo[1:p + 1] == theta):
        return memo[p + 1:].copy()
    tau = _best_offsets(series, wdata, setup)
    memo[0] = 1.0
    memo[1:p + 1] = theta
    memo[p + 1:] = tau
    return tau


@njit(cache=True)
def _projected(whitening, columns, slopes, active):
    """The columns (n, c) less their whitened least-squares fit by the free offsets'
    directions ``slopes[:, active]`` (n, k): the variable-projection Jacobian's columns."""
    if active.size == 0:
        return columns
    directions = np.ascontiguousarray(slopes[:, active])
    whitened = whitening @ directions
    return columns - directions @ np.linalg.solve(whitened.T @ whitened,
                                                  whitened.T @ (whitening @ columns))


@njit(cache=True, error_model="numpy")
def _offset_residuals(theta, wdata, args):
    """r = W y - W S(tau*) m(theta') at the best offsets tau* (compiled)."""
    base_args, setup, basis, memo = args
    series = -_expansion_residuals(theta, np.zeros(base_args[2].size), base_args)
    tau = _remembered(theta, series, wdata, setup, memo)
    shifted, _ = _shift_columns(series.reshape(-1, 1), tau, setup, basis)
    return wdata - setup[0] @ np.ascontiguousarray(shifted[:, 0])


@njit(cache=True, error_model="numpy")
def _offset_jacobian(theta, free, wdata, args):
    """Residuals and their variable-projection Jacobian (r, free) at the best offsets."""
    base_args, setup, basis, memo = args
    whitening, active = setup[0], setup[8]
    series, jac = _expansion_model(theta, free, base_args)
    tau = _remembered(theta, series, wdata, setup, memo)
    columns = np.empty((series.size, free.size + 1))
    columns[:, 0] = series
    columns[:, 1:] = jac
    moved, slopes = _shift_columns(columns, tau, setup, basis)
    wjac = whitening @ _projected(whitening, np.ascontiguousarray(moved[:, 1:]), slopes, active)
    return wdata - whitening @ np.ascontiguousarray(moved[:, 0]), -wjac


@njit(cache=True, error_model="numpy")
def _offset_fit(x, free, theta, lo, hi, max_iterations, tol, wdata, args):
    """The compiled optimiser with the offsets concentrated out."""
    return levenberg_marquardt(x, free, theta, lo, hi, max_iterations, tol, _offset_residuals,
                               _offset_jacobian, wdata, args)
