"""The emulated model of a design.

A model maps theta' (the PCE coordinates) to the concatenated series of a
design. Besides ``evaluate`` (values and Jacobian) and ``values``, the
emulated models offer ``values_many`` (a batch) and ``kernel(whitening)``:
compiled residual functions and their arguments, so that the compiled
optimiser of :mod:`~hemolib.identifiability.optimize` runs without Python in
its loop. Residuals are r = W (y - M(theta)) for a whitening matrix W.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.linalg
from numba import njit

from ..emulator import EmulatorSet, filter_applies, in_filter_region
from ..errors import HemolibError
from ..polynomials import expansion_gradient, expansion_values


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
        missing = [q for q in outputs if q not in emulators]
        if missing:
            raise HemolibError(f"no emulator for {missing}; fit_emulators(..., outputs=...) must "
                               "include every output of the design")
        self.outputs = tuple(outputs)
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

    def kernel_args(self, whitening: np.ndarray) -> tuple:
        """The arguments of :func:`_expansion_residuals` for whitening matrix W: the box,
        W mu, W C, the score evaluator's arrays and a work array."""
        return (self._offset, self._scale, whitening @ self._mean,
                np.ascontiguousarray(whitening @ self._components), *self._scores.arrays,
                np.zeros((self._scores.arrays[1].size, self.dim + 1)))

    def kernel(self, whitening: np.ndarray) -> tuple:
        """(residuals, residuals_and_jacobian, arguments) for the compiled optimiser."""
        return _expansion_residuals, _expansion_jacobian, self.kernel_args(whitening)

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
