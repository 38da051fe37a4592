"""The one engine of fits: a local fit of any problem, and conditional fits with one
parameter held, each with a status.

Profiles, coverage replicates, interval ends and the PDE confirmation all fit through
:func:`local_fit` and :class:`Conditional`, whatever the model behind the problem:

* emulated and blended models (with compiled residual kernels): the compiled bounded
  Levenberg-Marquardt (:func:`~hemolib.identifiability.optimize.compiled_lm`), optionally
  preceded by scipy's trust-region reflective method (``reflective``);
* simulated models (with ``jacobian(theta, columns)``, the PDE): Levenberg-Marquardt on
  forward-difference Jacobians kept current by Broyden updates
  (:func:`~hemolib.identifiability.optimize.broyden_lm`), whose Jacobian is handed from
  one fit to the next (a warm start besides the starting point), as is the end of its
  chain of warm-started simulations
  (:meth:`~hemolib.identifiability.simulated.SimulatedDesign.chain`);
* any other model: scipy's trust-region reflective least squares.

Every fit returns a :class:`FitResult` whose :class:`FitStatus` says whether it
converged, in how many iterations, why it stopped, and which free parameters ended at a
bound. A fit that raised (a failed simulation, a singular step) is a result too, with
``nll`` NaN and the reason.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import HemolibError
from .likelihood import Problem
from .optimize import broyden_lm, compiled_lm, trust_region

SETTINGS = {"compiled": (100, 1e-9), "simulated": (10, 1e-4), "generic": (300, 1e-12)}
"""Default (iterations, tolerance) per kind of model: the compiled fit stops when the
predicted decrease of -LL is below tol x (1 + -LL); the simulated one below tol [-LL units];
scipy's x, f and g tolerances for the others (evaluations: 3 x iterations)."""

FEW = 8
"""Up to this many starts of an emulated problem are screened one by one
(:meth:`Conditional.screen`: each a compiled evaluation), more in one batch
(:meth:`~hemolib.identifiability.likelihood.Problem.nll_many`, whose set-up costs more than
a few single evaluations)."""

AT_BOUND = 1e-9
"""A parameter within this fraction of its range of a bound is at the bound."""


@dataclass(frozen=True)
class FitStatus:
    """How a fit ended.

    Attributes
    ----------
    converged : bool
        The optimiser's convergence test passed.
    iterations : int
        Its iterations (scipy: function evaluations).
    reason : str
        ``"converged"``, ``"iteration limit"``, ``"no free parameters"`` or
        ``"failed: <error>"``.
    at_bounds : tuple of int
        Free parameters (theta' indices) at a bound at the optimum.
    """

    converged: bool
    iterations: int
    reason: str
    at_bounds: tuple[int, ...] = ()

    @property
    def code(self) -> int:
        """1 converged, 0 iteration limit, -99 failed (the profiles' status arrays)."""
        return 1 if self.converged else (-99 if self.reason.startswith("failed") else 0)


@dataclass(frozen=True)
class FitResult:
    """A local fit.

    Attributes
    ----------
    theta : numpy.ndarray
        (P,) full theta' at the optimum (the start where the fit failed).
    nll : float
        -LL there (NaN where the fit failed).
    status : FitStatus
        How it ended.
    jacobian : numpy.ndarray or None
        The last Jacobian of the free parameters' residuals of a simulated model, the
        warm start of the next fit nearby.
    anchor : object or None
        A simulated model's last anchor of warm-started runs (the ``end`` of the fit's
        :meth:`~hemolib.identifiability.simulated.SimulatedDesign.chain`), where the next
        fit nearby starts its runs from.
    """

    theta: np.ndarray
    nll: float
    status: FitStatus
    jacobian: np.ndarray | None = None
    anchor: object | None = None

    @property
    def ok(self) -> bool:
        """Whether the fit produced a finite -LL."""
        return bool(np.isfinite(self.nll))


def model_kind(model) -> str:
    """``"compiled"``, ``"simulated"`` or ``"generic"``: which optimiser fits the model."""
    if hasattr(model, "kernel"):
        return "compiled"
    return "simulated" if hasattr(model, "jacobian") else "generic"


def _at_bounds(problem: Problem, x: np.ndarray) -> tuple[int, ...]:
    lo, hi = problem.bounds
    margin = AT_BOUND * (hi - lo)
    return tuple(int(i) for i in problem.free[(x <= lo + margin) | (x >= hi - margin)])


def local_fit(problem: Problem, x0: np.ndarray, *, reflective: bool = False,
              max_iterations: int | None = None, tol: float | None = None,
              jacobian: np.ndarray | None = None, anchor: object | None = None) -> FitResult:
    """A bounded local fit of the free parameters of ``problem`` from ``x0``.

    Parameters
    ----------
    problem : Problem
        The problem (its fixed parameters held).
    x0 : numpy.ndarray
        Start of the free parameters (clipped to their bounds).
    reflective : bool
        Compiled models: scipy's trust-region reflective method first (to a loose
        tolerance), whose interior path reaches basins next to the bounds that projected
        steps miss; the compiled fit converges from where it stopped.
    max_iterations, tol : optional
        Default :data:`SETTINGS` of the model's kind.
    jacobian : numpy.ndarray, optional
        Simulated models: a Jacobian to start from.
    anchor : optional
        Simulated models: the ``anchor`` of a previous fit nearby, where this fit's first
        simulations start from (each fit's simulations form one chain of warm starts).

    Returns
    -------
    FitResult
    """
    lo, hi = problem.bounds
    x0 = np.clip(np.asarray(x0, dtype=float), lo, hi)
    kind = model_kind(problem.model)
    iterations, tol = [given if given is not None else default
                       for given, default in zip((max_iterations, tol), SETTINGS[kind])]
    if not problem.free.size:
        try:
            return FitResult(problem.full(x0), problem.nll(x0),
                             FitStatus(True, 0, "no free parameters"))
        except (HemolibError, ValueError, FloatingPointError) as exc:
            return _failed(problem, x0, exc)
    jac, end = None, None
    try:
        if kind == "compiled":
            if reflective:
                x0 = trust_region(problem, x0, max_nfev=60, tol=1e-6)[0]
            x, nll, converged, steps = compiled_lm(problem, x0, iterations, tol)
        elif kind == "simulated":  # one chain of warm starts per fit, if the model has them
            chain = getattr(problem.model, "chain", None)
            with chain(anchor) if chain else contextlib.nullcontext() as link:
                x, nll, converged, steps, jac = broyden_lm(
                    problem.residuals, problem.jacobian, x0, lo, hi, iterations, tol, jacobian)
            end = link.end if chain else None
        else:
            x, nll, converged, steps = trust_region(problem, x0, 3 * iterations, tol)
    except (HemolibError, ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
        return _failed(problem, x0, exc)
    if not np.isfinite(nll):
        return _failed(problem, x0, FloatingPointError("the -LL is not finite"))
    status = FitStatus(bool(converged), int(steps),
                       "converged" if converged else "iteration limit", _at_bounds(problem, x))
    return FitResult(problem.full(x), float(nll), status, jac, end)


def _failed(problem: Problem, x0: np.ndarray, exc: Exception) -> FitResult:
    return FitResult(problem.full(x0), float("nan"),
                     FitStatus(False, 0, f"failed: {type(exc).__name__}: {exc}"))


class Conditional:
    """Fits of a problem with parameter ``index`` held at a value, the other free
    parameters re-optimised.

    For simulated models the Jacobian of one fit, and the end of its chain of warm-started
    simulations, are the warm start of the next (neighbouring values along a profile or an
    end's bracket).

    Parameters
    ----------
    problem : Problem
        The problem; ``index`` is one of its free parameters.
    index : int
        The held parameter.
    held : HeldValues, optional
        The model's :class:`~hemolib.identifiability.models.HeldValues` of ``index``,
        which screens many starts cheaply (shared by the fits of problems with the same
        model, e.g. noisy replicates).
    **settings
        ``max_iterations`` and ``tol`` of :func:`local_fit`.
    """

    def __init__(self, problem: Problem, index: int, held=None, **settings) -> None:
        self.problem = problem
        self.held_values = held
        self.index = int(index)
        self.others = problem.free[problem.free != index]
        self.settings = settings
        self._jacobian = None
        self._anchor = None

    def held(self, value: float, start: np.ndarray) -> np.ndarray:
        """Full theta' of ``start`` with the held parameter at ``value``, the others clipped
        to their bounds and the problem's fixed parameters at their values."""
        theta = self.problem.theta_fixed.copy()
        theta[self.others] = np.clip(np.asarray(start, dtype=float)[self.others],
                                     self.problem.model.lower[self.others],
                                     self.problem.model.upper[self.others])
        theta[self.index] = value
        return theta

    def subproblem(self, value: float, start: np.ndarray) -> Problem:
        """The problem of the other free parameters with the held one at ``value``."""
        return self.problem.with_free(self.others, self.held(value, start))

    def fit(self, value: float, start: np.ndarray, reflective: bool = False) -> FitResult:
        """The conditional optimum at ``value`` from ``start`` (full theta')."""
        sub = self.subproblem(value, start)
        result = local_fit(sub, sub.theta_fixed[self.others], reflective=reflective,
                           jacobian=self._jacobian, anchor=self._anchor, **self.settings)
        if result.jacobian is not None:
            self._jacobian = result.jacobian
        if result.anchor is not None:
            self._anchor = result.anchor
        return result

    def screen(self, value: float, starts: Sequence[np.ndarray], n: int) -> list[np.ndarray]:
        """The ``n`` distinct finite starts with the lowest -LL once the held parameter is at
        ``value`` (emulated models: up to :data:`FEW` one by one, more in one batch; one
        simulation each for simulated ones)."""
        given = [s for s in starts if s is not None]
        if not given:
            return []
        given = np.array(given, dtype=float)  # libraries grow to thousands of rows
        given = given[np.isfinite(given).all(axis=1)]
        rows = np.tile(self.problem.theta_fixed, (len(given), 1))
        rows[:, self.others] = np.clip(given[:, self.others],
                                       self.problem.model.lower[self.others],
                                       self.problem.model.upper[self.others])
        rows[:, self.index] = value
        if len(rows) > FEW:
            _, first = np.unique(rows, axis=0, return_index=True)
        else:  # a few: the first of each, without sorting
            keys = [row.tobytes() for row in rows]
            first = [k for k, key in enumerate(keys) if key not in keys[:k]]
        rows = rows[np.sort(first)]
        if len(rows) <= n:
            return list(rows)
        if len(rows) <= FEW and model_kind(self.problem.model) == "compiled":
            nll = np.array([self._nll(row) for row in rows])  # cheaper than a batch
        else:
            nll = np.nan_to_num(self.problem.nll_many(rows, self.held_values), nan=np.inf)
        return [rows[k] for k in np.argsort(nll, kind="stable")[:n]]

    def _nll(self, theta: np.ndarray) -> float:
        """-LL at full theta' (inf where it cannot be evaluated)."""
        try:
            value = self.problem.nll(theta[self.problem.free])
        except (HemolibError, ValueError, FloatingPointError):
            return np.inf
        return float(value) if np.isfinite(value) else np.inf

    def best(self, value: float, starts: Sequence[np.ndarray], n_fits: int | None = None,
             reflective: bool = False) -> FitResult | None:
        """The lowest of the fits from ``starts`` (from the ``n_fits`` that screen best, all
        when None); None when every fit failed or there is no start."""
        rows = self.screen(value, starts, len(starts) if n_fits is None else n_fits)
        results = [r for r in (self.fit(value, row, reflective) for row in rows) if r.ok]
        return min(results, key=lambda r: r.nll) if results else None
