"""Measurement designs, the emulated model of a design and the weighted least-squares problem.

A design is a set of measured series (e.g. D3 = MPA pressure and LPA and RPA
flow). With data y (the blocks of 32 samples of each series) the weighted
residuals are r = (y - M(theta')) * w, the cost J = sum r^2 and the negative
log-likelihood -LL = J/2, all in the PCE coordinates theta' (ln k1, k2,
ln k3, ...). The study's weights are w = 1/sqrt(sigma2), sigma2 the mean of
each data block.

Models are objects with ``dim``, ``lower``/``upper`` (theta' bounds) and
``evaluate(theta) -> (values, jacobian)``, optionally ``values(theta)``;
:class:`EmulatedDesign` is the emulator of a design, fast enough for
thousands of fits.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import scipy.linalg

from ..emulator import EmulatorSet, filter_applies, in_filter_region
from ..errors import HemolibError

DESIGNS = {"D1": ("P1",), "D2": ("P1", "A2", "A3"), "D3": ("P1", "Q2", "Q3")}
"""The study's measurement designs: D1 MPA pressure; D2 plus LPA and RPA area; D3 plus flow."""


def design_outputs(design: str) -> tuple[str, ...]:
    """The quantities of a design: a key of :data:`DESIGNS` or QoIs joined by ``+`` (``"P1+A3"``)."""
    return DESIGNS.get(design) or tuple(design.split("+"))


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
    block_sizes : tuple of int
        Length of each output's series.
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
        ems = [emulators[q] for q in outputs]
        # all scores side by side; series = mean + (block-diagonal components) @ scores
        self._basis = emulators.basis
        self._coef = np.concatenate([e.coefficients_ for e in ems]).T
        self._scores = self._basis.point_evaluator(self._coef)
        self._components = np.ascontiguousarray(scipy.linalg.block_diag(*[e.components_.T for e in ems]))
        self._mean = np.concatenate([e.mean_ for e in ems])
        self._scale = 2.0 / (self.upper - self.lower)  # du/dtheta'
        self.block_sizes = tuple(e.components_.shape[1] for e in ems)
        self.n_components = ems[0].n_components
        self._filtered = filter_applies(self.space.model, emulators.training_filter)
        self._mpa = emulators["P1"] if self._filtered and "P1" in emulators else None

    def _unit(self, theta: np.ndarray) -> np.ndarray:
        return (np.asarray(theta, dtype=float) - self.lower) * self._scale - 1.0

    def evaluate(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Series (n,) and Jacobian (n, P) with respect to theta' at one point."""
        scores, gradient = self._scores.gradient(self._unit(theta))
        return self._mean + self._components @ scores, self._components @ (gradient * self._scale)

    def values(self, theta: np.ndarray) -> np.ndarray:
        """Series (n,) at one point, without the Jacobian (several times cheaper)."""
        return self._mean + self._components @ self._scores.values(self._unit(theta))

    def kernel_arrays(self) -> tuple:
        """What compiled optimisers need to evaluate the design: (lower, du/dtheta', mean,
        components, *the score evaluator's arrays) (see
        :class:`~hemolib.polynomials.PointEvaluator`)."""
        return (self.lower, self._scale, self._mean, self._components) + self._scores.arrays

    def values_many(self, thetas: np.ndarray) -> np.ndarray:
        """Series (n, N) at several points theta' (n, P), in one pass over the basis."""
        scores = self._basis.project(self._unit(np.atleast_2d(thetas)), self._coef)
        return self._mean + scores @ self._components.T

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
        """(n,) weighted residuals (y - M) w at the free values ``x``."""
        values, _ = self._evaluate(x, with_jacobian=False)
        return (self.data - values) * self.weights

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """(n, n_free) Jacobian of :meth:`residuals`."""
        _, jac = self._evaluate(x, with_jacobian=True)
        return -jac[:, self.free] * self.weights[:, None]

    def nll(self, x: np.ndarray) -> float:
        """-LL = J/2 at the free values ``x``."""
        return 0.5 * float(np.sum(self.residuals(x) ** 2))

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper theta' bounds of the free parameters."""
        return self.model.lower[self.free], self.model.upper[self.free]

    def with_free(self, free: np.ndarray, theta_fixed: np.ndarray) -> "Problem":
        """The same data and model with other free parameters and fixed values."""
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
