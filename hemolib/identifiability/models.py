"""The emulated model of a design.

A model maps theta' (the PCE coordinates) to the concatenated series of a
design. Besides ``evaluate`` (values and Jacobian) and ``values``, the
emulated models offer ``values_many`` (a batch) and ``kernel(whitening)``:
compiled residual functions and their arguments, so that the compiled
optimiser of :mod:`~hemolib.identifiability.optimize` runs without Python in
its loop. Residuals are r = W (y - M(theta)) for a whitening matrix W.
:class:`BlendedDesign` joins a local emulator, valid in a :class:`Region`,
to the global one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.linalg
from numba import njit

from ..emulator import EmulatorSet, filter_applies, in_filter_region
from ..errors import HemolibError
from ..polynomials import expansion_gradient, expansion_values, legendre
from .lm import Kernel, levenberg_marquardt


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
        Bounds of theta' for fitting.
    block_sizes : tuple of int
        Length of each output's series.
    """

    def __init__(self, emulators: EmulatorSet, outputs: Sequence[str]) -> None:
        self.outputs = tuple(emulators.select(outputs))
        self.space = emulators.space
        self.dim = self.space.dim
        box = self.space.theta_bounds
        self.lower, self.upper = box.T
        ems = [emulators[q] for q in outputs]
        # all scores side by side; series = mean + (block-diagonal components) @ scores
        self._basis = emulators.basis
        self._coef = np.concatenate([e.coefficients_ for e in ems]).T
        self._scores = self._basis.point_evaluator(self._coef)
        self._components = np.ascontiguousarray(
            scipy.linalg.block_diag(*[e.components_.T for e in ems]))
        self._mean = np.concatenate([e.mean_ for e in ems])
        self._offset = box[:, 0].copy()             # the emulators' box: u = (theta - offset) * scale - 1
        self._scale = 2.0 / (box[:, 1] - box[:, 0])  # du/dtheta'
        self.block_sizes = tuple(e.components_.shape[1] for e in ems)
        self.n_components = ems[0].n_components
        self._filtered = filter_applies(self.space.model, emulators.training_filter)
        self._mpa = emulators["P1"] if self._filtered and "P1" in emulators else None

    def _unit(self, theta: np.ndarray) -> np.ndarray:
        return (np.asarray(theta, dtype=float) - self._offset) * self._scale - 1.0

    def evaluate(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Series (n,) and Jacobian (n, P) with respect to theta' at one point."""
        scores, gradient = self._scores.gradient(self._unit(theta))
        return self._mean + self._components @ scores, self._components @ (gradient * self._scale)

    def values(self, theta: np.ndarray) -> np.ndarray:
        """Series (n,) at one point, without the Jacobian (several times cheaper)."""
        return self._mean + self._components @ self._scores.values(self._unit(theta))

    def values_many(self, thetas: np.ndarray) -> np.ndarray:
        """Series (N, n) at several points theta' (N, P), in one pass over the basis."""
        scores = self._basis.project(self._unit(np.atleast_2d(thetas)), self._coef)
        return self._mean + scores @ self._components.T

    def held(self, index: int) -> "HeldValues":
        """Series at many points that differ from points met before in parameter ``index``
        only (:class:`HeldValues`)."""
        return HeldValues(self, index)

    def kernel_args(self, whitening: np.ndarray) -> tuple:
        """The arguments of :func:`_expansion_residuals` for whitening matrix W: the box,
        W mu, W C, the score evaluator's arrays and a work array."""
        return (self._offset, self._scale, whitening @ self._mean,
                np.ascontiguousarray(whitening @ self._components), *self._scores.arrays,
                np.zeros((self._scores.arrays[1].size, self.dim + 1)))

    def kernel(self, whitening: np.ndarray) -> Kernel:
        """The compiled functions and arguments of the compiled optimiser."""
        return Kernel(_expansion_residuals, _expansion_jacobian, _expansion_fit,
                      self.kernel_args(whitening))

    def outside_training(self, thetas: np.ndarray) -> np.ndarray:
        """(n,) whether the emulators were trained without samples like theta' rows (n, P):
        the emulated MPA pressure leaves the region the training filter kept (always False
        when no filter was applied)."""
        thetas = np.atleast_2d(thetas)
        if not self._filtered:
            return np.zeros(thetas.shape[0], bool)
        if "P1" in self.outputs:
            i = self.outputs.index("P1")
            block = slice(sum(self.block_sizes[:i]), sum(self.block_sizes[:i + 1]))
            mpa = self.values_many(thetas)[:, block]
        elif self._mpa is not None:
            mpa = self._mpa.predict(self.space.from_theta(thetas))
        else:
            raise HemolibError("the training filter is defined on MPA pressure: fit a P1 emulator "
                               "to tell where the emulators were trained")
        return ~in_filter_region(mpa)


class HeldValues:
    """``values_many`` of an emulated design at points with one parameter held at a value,
    for screening the same starts at many values (a coverage replicate's interval ends).

    The expansion is a polynomial of degree d in the held parameter whose coefficients
    depend on the other parameters (:meth:`~hemolib.polynomials.PointEvaluator.held_parts`):
    they are computed once per point and kept, so that the series at another value of the
    held parameter cost a contraction over d + 1 terms instead of a pass over the basis.
    Equal to ``values_many`` up to rounding.

    Parameters
    ----------
    design : EmulatedDesign
        The design.
    index : int
        The held parameter.
    """

    LIMIT = 20000
    """Points kept at most (the oldest go first)."""

    def __init__(self, design: EmulatedDesign, index: int) -> None:
        self.design, self.index = design, int(index)
        self._parts: dict[bytes, np.ndarray] = {}

    def values(self, thetas: np.ndarray) -> np.ndarray:
        """Series (N, n) at theta' rows (N, P) that share the held parameter's value."""
        design, index = self.design, self.index
        thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
        value = thetas[0, index]
        if np.any(thetas[:, index] != value):
            raise HemolibError("the rows must share the held parameter's value")
        others = thetas.copy()
        others[:, index] = 0.0
        keys = [row.tobytes() for row in others]
        missing = [k for k, key in enumerate(keys) if key not in self._parts]
        if missing:
            found = design._scores.held_parts(design._unit(thetas[missing]), index)
            for k, part in zip(missing, found):
                self._parts[keys[k]] = part
            while len(self._parts) > self.LIMIT:
                del self._parts[next(iter(self._parts))]
        parts = np.array([self._parts[key] for key in keys])  # (N, d+1, m)
        u = (value - design._offset[index]) * design._scale[index] - 1.0
        psi = legendre(np.array([u]), design._basis.degree)[0][0]
        return design._mean + np.einsum("e,nem->nm", psi, parts) @ design._components.T


@njit(cache=True, error_model="numpy")
def _expansion_residuals(theta, wdata, args):
    """r = W y - W mu - W C s(theta) for one expansion (see :meth:`EmulatedDesign.kernel_args`)."""
    offset, scale, wmean, wcomp, degree, parent, var, deg, first_leaf, coef, _ = args
    u = (theta - offset) * scale - 1.0
    return wdata - wmean - wcomp @ expansion_values(u, degree, parent, var, deg, first_leaf, coef)


@njit(cache=True, error_model="numpy")
def _expansion_model(theta, free, args):
    """W M(theta) and its Jacobian (n, free) with respect to the free theta'."""
    offset, scale, wmean, wcomp, degree, parent, var, deg, first_leaf, coef, nodes = args
    u = (theta - offset) * scale - 1.0
    out = expansion_gradient(u, degree, parent, var, deg, first_leaf, coef, nodes)
    dscores = np.empty((out.shape[0], free.size))
    for j in range(free.size):
        dscores[:, j] = out[:, free[j] + 1] * scale[free[j]]
    return wmean + wcomp @ np.ascontiguousarray(out[:, 0]), wcomp @ dscores


@njit(cache=True, error_model="numpy")
def _expansion_jacobian(theta, free, wdata, args):
    """Residuals and their Jacobian (n, free) for one expansion."""
    model, jac = _expansion_model(theta, free, args)
    return wdata - model, -jac


@njit(cache=True, error_model="numpy")
def _expansion_fit(x, free, theta, lo, hi, max_iterations, tol, wdata, args):
    """The compiled optimiser on one expansion (see :class:`~hemolib.identifiability.lm.Kernel`)."""
    return levenberg_marquardt(x, free, theta, lo, hi, max_iterations, tol, _expansion_residuals,
                               _expansion_jacobian, wdata, args)


@dataclass(frozen=True)
class Region:
    """A box in theta' where a local emulator replaces the global one, with a smooth ramp.

    The weight of the local emulator is w(theta') = prod_d s_d(theta'_d): 1 inside
    the box less a ramp of ``ramp`` x the parameter's range at each side that
    lies inside the parameter bounds, falling to 0 at the box's edge along a C1
    smoothstep, and 0 outside. Sides on a parameter bound have no ramp (the
    bound is the end of the parameter's range).

    Attributes
    ----------
    lower, upper : numpy.ndarray
        (P,) the box in theta'.
    bounds : numpy.ndarray
        (P, 2) the parameters' theta' bounds (the global emulators' box).
    ramp : float
        Width of the ramps as a fraction of each parameter's range.
    """

    lower: np.ndarray
    upper: np.ndarray
    bounds: np.ndarray
    ramp: float = 0.1

    def __post_init__(self) -> None:
        lower, upper = np.asarray(self.lower, float), np.asarray(self.upper, float)
        bounds = np.asarray(self.bounds, float)
        if not (np.all(bounds[:, 0] <= lower) and np.all(lower < upper)
                and np.all(upper <= bounds[:, 1])):
            raise HemolibError("a region must be a non-empty box inside the parameter bounds")
        if not 0 < self.ramp:
            raise HemolibError(f"ramp = {self.ramp} must be positive")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "bounds", bounds)

    @property
    def arrays(self) -> tuple:
        """(lower, upper, ramp widths, ramped lower sides, ramped upper sides) of the kernels."""
        span = self.bounds[:, 1] - self.bounds[:, 0]
        ramp_lower = self.lower > self.bounds[:, 0] + 1e-12 * span
        ramp_upper = self.upper < self.bounds[:, 1] - 1e-12 * span
        sides = np.maximum(ramp_lower.astype(int) + ramp_upper, 1)  # ramps never overlap
        width = np.minimum(self.ramp * span, (self.upper - self.lower) / sides)
        return self.lower, self.upper, width, ramp_lower, ramp_upper

    def weight(self, thetas: np.ndarray) -> np.ndarray:
        """(N,) weight of the local emulator at theta' rows (N, P)."""
        return _blend_weights(np.atleast_2d(np.asarray(thetas, dtype=float)), *self.arrays)

    def space(self, space):
        """The ParameterSpace of the box (natural-unit bounds), for sampling and local fits."""
        natural = space.from_theta(np.column_stack([self.lower, self.upper]).T)
        return dataclasses.replace(space, lower=tuple(natural[0]), upper=tuple(natural[1]))

    def fraction(self) -> np.ndarray:
        """(P,) the box's width as a fraction of each parameter's range."""
        return (self.upper - self.lower) / (self.bounds[:, 1] - self.bounds[:, 0])


class BlendedDesign:
    """A design emulated by a local emulator inside a region and the global one outside.

    M(theta') = (1 - w) M_global + w M_local with the region's smooth weight w
    (:class:`Region`), so that a profile leaving the region continues on the
    global emulator without a jump.

    Parameters
    ----------
    global_design, local_design : EmulatedDesign
        The design's global and local emulated models (the same outputs).
    region : Region
        Where the local one holds.
    """

    def __init__(self, global_design: EmulatedDesign, local_design: EmulatedDesign,
                 region: Region) -> None:
        if global_design.outputs != local_design.outputs:
            raise HemolibError(f"the local emulators cover {local_design.outputs}, the design "
                               f"{global_design.outputs}")
        self.global_design, self.local_design, self.region = global_design, local_design, region
        for name in ("outputs", "space", "dim", "lower", "upper", "block_sizes", "n_components"):
            setattr(self, name, getattr(global_design, name))
        self._blend = region.arrays

    def evaluate(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Series (n,) and Jacobian (n, P) with respect to theta' at one point."""
        w, grad = _blend_weight(np.asarray(theta, dtype=float), *self._blend)
        if w == 1.0:
            return self.local_design.evaluate(theta)
        values, jac = self.global_design.evaluate(theta)
        if w == 0.0:
            return values, jac
        local, local_jac = self.local_design.evaluate(theta)
        return ((1 - w) * values + w * local,
                (1 - w) * jac + w * local_jac + np.outer(local - values, grad))

    def values(self, theta: np.ndarray) -> np.ndarray:
        """Series (n,) at one point."""
        return self.values_many(np.atleast_2d(theta))[0]

    def values_many(self, thetas: np.ndarray) -> np.ndarray:
        """Series (N, n) at several points theta' (N, P)."""
        return _blended(self, thetas, self.global_design.values_many,
                        self.local_design.values_many)

    def held(self, index: int) -> "BlendedHeldValues":
        """Series at many points that differ from points met before in parameter ``index``
        only (:class:`BlendedHeldValues`)."""
        return BlendedHeldValues(self, index)

    def kernel(self, whitening: np.ndarray) -> Kernel:
        """The compiled functions and arguments of the compiled optimiser."""
        return Kernel(_blended_residuals, _blended_jacobian, _blended_fit, (
            self.global_design.kernel_args(whitening), self.local_design.kernel_args(whitening),
            self._blend))

    def outside_training(self, thetas: np.ndarray) -> np.ndarray:
        """(n,) whether the global emulators were trained without samples like these."""
        return self.global_design.outside_training(thetas)


class BlendedHeldValues:
    """:class:`HeldValues` of a :class:`BlendedDesign`: those of its global and local
    designs, blended by the region's weight at each point."""

    def __init__(self, design: BlendedDesign, index: int) -> None:
        self.design = design
        self._global = HeldValues(design.global_design, index)
        self._local = HeldValues(design.local_design, index)

    def values(self, thetas: np.ndarray) -> np.ndarray:
        """Series (N, n) at theta' rows (N, P) that share the held parameter's value."""
        return _blended(self.design, thetas, self._global.values, self._local.values)


def _blended(design: BlendedDesign, thetas: np.ndarray, global_values, local_values
             ) -> np.ndarray:
    """Series (N, n) of a blended design at theta' rows (N, P) from its global and local
    designs' ``values(thetas)`` functions, each called only where its weight is positive."""
    thetas = np.atleast_2d(np.asarray(thetas, dtype=float))
    w = design.region.weight(thetas)
    values = np.zeros((thetas.shape[0], sum(design.block_sizes)))
    outside, inside = w < 1, w > 0
    if outside.any():
        values[outside] = (1 - w[outside, None]) * global_values(thetas[outside])
    if inside.any():
        values[inside] += w[inside, None] * local_values(thetas[inside])
    return values


@njit(cache=True)
def _smoothstep(t):
    """s(t) = 3t^2 - 2t^3 on [0, 1], 0 below, 1 above, and its derivative."""
    if t <= 0.0:
        return 0.0, 0.0
    if t >= 1.0:
        return 1.0, 0.0
    return t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t)


@njit(cache=True)
def _blend_weight(theta, lower, upper, width, ramp_lower, ramp_upper):
    """The weight of :class:`Region` at theta' and its gradient (P,)."""
    p = theta.size
    factor = np.ones(p)
    slope = np.zeros(p)
    for d in range(p):
        a, da, b, db = 1.0, 0.0, 1.0, 0.0
        if ramp_lower[d]:
            a, da = _smoothstep((theta[d] - lower[d]) / width[d])
            da /= width[d]
        elif theta[d] < lower[d]:
            a = 0.0
        if ramp_upper[d]:
            b, db = _smoothstep((upper[d] - theta[d]) / width[d])
            db = -db / width[d]
        elif theta[d] > upper[d]:
            b = 0.0
        factor[d] = a * b
        slope[d] = da * b + a * db
    grad = np.empty(p)
    for d in range(p):
        g = slope[d]
        for e in range(p):
            if e != d:
                g *= factor[e]
        grad[d] = g
    return np.prod(factor), grad


@njit(cache=True)
def _blend_weights(thetas, lower, upper, width, ramp_lower, ramp_upper):
    """(N,) weights of :class:`Region` at theta' rows (N, P)."""
    out = np.empty(thetas.shape[0])
    for n in range(thetas.shape[0]):
        out[n] = _blend_weight(thetas[n], lower, upper, width, ramp_lower, ramp_upper)[0]
    return out


@njit(cache=True, error_model="numpy")
def _blended_residuals(theta, wdata, args):
    """r = (1 - w) r_global + w r_local (see :class:`BlendedDesign`)."""
    global_args, local_args, (lower, upper, width, ramp_lower, ramp_upper) = args
    w, _ = _blend_weight(theta, lower, upper, width, ramp_lower, ramp_upper)
    if w == 1.0:
        return _expansion_residuals(theta, wdata, local_args)
    residuals = _expansion_residuals(theta, wdata, global_args)
    if w == 0.0:
        return residuals
    return (1.0 - w) * residuals + w * _expansion_residuals(theta, wdata, local_args)


@njit(cache=True, error_model="numpy")
def _blended_jacobian(theta, free, wdata, args):
    """Residuals and their Jacobian (n, free) of :class:`BlendedDesign`."""
    global_args, local_args, (lower, upper, width, ramp_lower, ramp_upper) = args
    w, grad = _blend_weight(theta, lower, upper, width, ramp_lower, ramp_upper)
    if w == 1.0:  # inside the ramps: the weight is flat
        return _expansion_jacobian(theta, free, wdata, local_args)
    residuals, jac = _expansion_jacobian(theta, free, wdata, global_args)
    if w == 0.0:
        return residuals, jac
    local, local_jac = _expansion_jacobian(theta, free, wdata, local_args)
    out = (1.0 - w) * jac + w * local_jac
    diff = local - residuals
    for j in range(free.size):
        out[:, j] += diff * grad[free[j]]
    return (1.0 - w) * residuals + w * local, out


@njit(cache=True, error_model="numpy")
def _blended_fit(x, free, theta, lo, hi, max_iterations, tol, wdata, args):
    """The compiled optimiser on :class:`BlendedDesign`."""
    return levenberg_marquardt(x, free, theta, lo, hi, max_iterations, tol, _blended_residuals,
                               _blended_jacobian, wdata, args)
