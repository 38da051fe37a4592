"""Measurement designs and the weighted least-squares problem.

A design is a set of measured series (e.g. D3 = MPA pressure and LPA and RPA
flow). With data y (the blocks of 32 samples of each series) and a whitening
matrix W of their covariance, the residuals are r = W (y - M(theta')), the
cost J = |r|^2 and the negative log-likelihood -LL = J/2, all in the PCE
coordinates theta' (ln k1, k2, ln k3, ...). The study's weights are
W = diag(1/sqrt(sigma2)), sigma2 the mean of each data block.

Models are objects with ``dim``, ``lower``/``upper`` (theta' bounds) and
``evaluate(theta) -> (values, jacobian)`` or, for simulated ones,
``jacobian(theta, columns)``; optionally ``values(theta)`` and
``values_many(thetas)``. The emulated ones are in
:mod:`~hemolib.identifiability.models`, the simulated one in
:mod:`~hemolib.identifiability.simulated`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import HemolibError

DESIGNS = {"D1": ("P1",), "D2": ("P1", "A2", "A3"), "D3": ("P1", "Q2", "Q3")}
"""The study's measurement designs: D1 MPA pressure; D2 plus LPA and RPA area; D3 plus flow."""


def design_outputs(design: str) -> tuple[str, ...]:
    """The quantities of a design: a key of :data:`DESIGNS` or QoIs joined by ``+`` (``"P1+A3"``)."""
    return DESIGNS.get(design) or tuple(design.split("+"))


@dataclass(frozen=True)
class Problem:
    """A weighted least-squares problem: model, data, whitening, free and fixed parameters.

    Residuals are r = W (y - M(theta')) and -LL = |r|^2 / 2 (plus a constant), W the
    whitening matrix of the data's covariance (W^T W = Sigma^-1).

    Attributes
    ----------
    model : object
        ``dim``, ``lower``, ``upper`` and ``evaluate(theta) -> (values, jacobian)``;
        optionally ``values(theta)``, used where the Jacobian is not needed, and
        ``kernel(whitening)`` for the compiled optimiser. A model whose series depend on
        the data (``bind(data, whitening)``, e.g. an
        :class:`~hemolib.identifiability.offsets.OffsetDesign`, whose time offsets are
        fitted at every theta') is replaced by the model it binds.
    data : numpy.ndarray
        (n,) measurements, the design's blocks one after the other.
    whitening : numpy.ndarray
        (n, n) W, e.g. diag(1/sigma) for independent errors.
    free : numpy.ndarray
        Indices of the free parameters.
    theta_fixed : numpy.ndarray
        (P,) theta' whose non-free entries are held fixed.
    """

    model: object
    data: np.ndarray
    whitening: np.ndarray
    free: np.ndarray
    theta_fixed: np.ndarray
    _last: dict = field(default_factory=dict, repr=False, compare=False)
    _shared: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        if hasattr(self.model, "bind"):
            object.__setattr__(self, "model", self.model.bind(self.data, self.whitening))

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
        """(n,) whitened residuals W (y - M) at the free values ``x`` (by the compiled kernel
        where the model has one)."""
        if hasattr(self.model, "kernel"):
            residuals, _, _, wdata, args = self.kernel()
            return residuals(self.full(np.asarray(x, dtype=float)), wdata, args)
        values, _ = self._evaluate(x, with_jacobian=False)
        return self.whitening @ (self.data - values)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """(n, n_free) Jacobian of :meth:`residuals` (a simulated model, with
        ``jacobian(theta, columns)``, differentiates in the free parameters only)."""
        if hasattr(self.model, "kernel"):
            _, jacobian, _, wdata, args = self.kernel()
            return jacobian(self.full(np.asarray(x, dtype=float)), self.free, wdata, args)[1]
        if hasattr(self.model, "jacobian"):
            return -(self.whitening @ self.model.jacobian(self.full(np.asarray(x, dtype=float)),
                                                          self.free))
        _, jac = self._evaluate(x, with_jacobian=True)
        return -(self.whitening @ jac[:, self.free])

    def nll(self, x: np.ndarray) -> float:
        """-LL = |r|^2 / 2 at the free values ``x``."""
        return 0.5 * float(np.sum(self.residuals(x) ** 2))

    def nll_many(self, thetas: np.ndarray, held=None) -> np.ndarray:
        """-LL at several full theta' rows (N, P), in one batch where the model offers
        ``values_many`` (or from ``held``, the model's
        :class:`~hemolib.identifiability.models.HeldValues` of a parameter the rows share);
        NaN where the model fails (a simulation without periodic state)."""
        thetas = np.atleast_2d(thetas)
        if held is not None:
            values = held.values(thetas)
        elif hasattr(self.model, "values_many"):
            values = self.model.values_many(thetas)
        else:
            values = np.array([self._values_or_nan(t) for t in thetas])
        return 0.5 * np.sum(((self.data - values) @ self.whitening.T) ** 2, axis=1)

    def _values_or_nan(self, theta: np.ndarray) -> np.ndarray:
        try:
            return (self.model.values(theta) if hasattr(self.model, "values")
                    else self.model.evaluate(theta)[0])
        except HemolibError:
            return np.full(self.data.size, np.nan)

    def kernel(self) -> tuple:
        """(residual function, Jacobian function, fit, W y, model arguments) of the compiled
        optimiser (see :class:`~hemolib.identifiability.lm.Kernel`), computed once per data,
        whitening and model."""
        if "kernel" not in self._shared:
            residuals, jacobian, fit, args = self.model.kernel(self.whitening)
            self._shared["kernel"] = (residuals, jacobian, fit, self.whitening @ self.data, args)
        return self._shared["kernel"]

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper theta' bounds of the free parameters."""
        return self.model.lower[self.free], self.model.upper[self.free]

    def with_free(self, free: np.ndarray, theta_fixed: np.ndarray) -> "Problem":
        """The same data, whitening and model with other free parameters and fixed values."""
        return dataclasses.replace(self, free=np.asarray(free, dtype=np.int64),
                                   theta_fixed=np.asarray(theta_fixed, dtype=float), _last={},
                                   _shared=self._shared)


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
                 theta_fixed: np.ndarray | None = None, whitening: np.ndarray | None = None
                 ) -> Problem:
    """A :class:`Problem` for data ``data`` of a design, by default with the study's weights.

    Parameters
    ----------
    model : object
        See :class:`Problem`.
    data : numpy.ndarray
        (n,) measurements.
    block_sizes : sequence of int
        Lengths of the data blocks (one per measured series).
    fixed : sequence of int
        Indices of the parameters held fixed.
    theta_fixed : numpy.ndarray, optional
        theta' with the fixed values (others ignored); required when ``fixed``.
    whitening : numpy.ndarray, optional
        (n, n) whitening matrix (see :class:`~hemolib.identifiability.ErrorModel`);
        default diag(1/sqrt(block mean)), the study's weights.
    """
    data = np.asarray(data, dtype=float)
    free = np.setdiff1d(np.arange(model.dim), np.asarray(fixed, dtype=np.int64))
    if len(fixed) and theta_fixed is None:
        raise HemolibError("theta_fixed must give the values of the fixed parameters")
    theta = np.zeros(model.dim) if theta_fixed is None else np.asarray(theta_fixed, dtype=float)
    if whitening is None:
        whitening = np.diag(block_weights(data, block_sizes))
    return Problem(model, data, np.asarray(whitening, dtype=float), free, theta)
