"""Chains of warm-started simulations: many parameter sets, each started from the last.

:func:`simulate_chain` runs the rows of a parameter table in nearest-neighbour
order (:func:`chain_order`, in the Legendre box of the parameter space, where
every parameter's range has length 2) and warm-starts each run from the last
converged one (:mod:`hemolib.simulator.warm`) if that lies within
:data:`REACH`; a run that fails warm is repeated cold, so that a sample fails
only where it fails on its own, and after a failure the chain goes on cold from
the next row. Results come back with the row index, in chain order.
"""

from __future__ import annotations

import time
from typing import Iterator

import numpy as np

from ..errors import HemolibError
from ..parameters import ParameterSpace
from .result import SimulationResult
from .run import simulate

REACH = 1.25
"""Largest distance (Legendre box, every range of length 2) from which a chain warm-starts a
run. From farther, the warm start's error lies in slowly contracting modes that the periodic
test does not see: in chains of Latin-hypercube chunks of 50 (the first 500 samples of the
Windkessel training design) 2 samples ended 3.6 times the tolerance from their cold starts
with a reach of 1.5, none with 1.25 (the largest 0.59 times it); the structured tree's
(400 samples) stayed below 0.52 times it with either. Cycles saved: 1-2 %; the neighbours of
such designs lie far apart."""


def chain_order(points: np.ndarray) -> np.ndarray:
    """Greedy nearest-neighbour tour through ``points``, from the first.

    Parameters
    ----------
    points : numpy.ndarray
        (N, P) coordinates (e.g. the Legendre box of a parameter space). Rows
        with non-finite entries go last, in their own order.

    Returns
    -------
    numpy.ndarray
        (N,) row indices: each after the first is the nearest (Euclidean) row
        not yet visited to the one before.
    """
    points = np.asarray(points, dtype=float)
    finite = np.all(np.isfinite(points), axis=1)
    left = list(np.flatnonzero(finite))
    order = []
    while left:
        if order:
            gaps = np.sum((points[left] - points[order[-1]]) ** 2, axis=1)
            order.append(left.pop(int(np.argmin(gaps))))
        else:
            order.append(left.pop(0))
    return np.array(order + list(np.flatnonzero(~finite)), dtype=np.int64)


def simulate_chain(model: str, rows: np.ndarray, space: ParameterSpace, *, chain: bool = True,
                   **options) -> Iterator[tuple[int, SimulationResult | HemolibError, float]]:
    """Simulate every row of ``rows``, as a warm-started chain or one by one.

    Parameters
    ----------
    model : {"windkessel", "structured-tree"}
        The model.
    rows : numpy.ndarray
        (N, P) parameters in natural units, columns as ``space.names``.
    space : ParameterSpace
        The parameters' space: names, bounds of the bounds check, and the
        coordinates of the chain's distances.
    chain : bool
        True: in :func:`chain_order`, each run warm-started from the last
        converged one if that lies within :data:`REACH` (a run failing warm
        repeated cold). False: in row order, every run cold, as
        :func:`~hemolib.simulate` alone.
    **options
        ``inflow``, ``settings``, ``network``, ... of :func:`~hemolib.simulate`.

    Yields
    ------
    index : int
        The row.
    outcome : SimulationResult or HemolibError
        Its result, or the hemolib error its (cold) run raised.
    seconds : float
        Wall time spent on the row (both runs where it was repeated cold).
    """
    rows = np.asarray(rows, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):  # rows the bounds check refuses
        unit = space.to_unit(rows)
    order = chain_order(unit) if chain else np.arange(rows.shape[0])
    last, previous = None, -1
    for i in order:
        start = time.perf_counter()
        params = space.as_dict(rows[i])
        near = last is not None and np.linalg.norm(unit[i] - unit[previous]) <= REACH
        outcome = _attempt(model, params, space, last if near else None, options)
        if near and isinstance(outcome, HemolibError):
            outcome = _attempt(model, params, space, None, options)
        ok = isinstance(outcome, SimulationResult) and outcome.converged
        last, previous = (outcome, i) if chain and ok else (None, -1)
        yield int(i), outcome, time.perf_counter() - start


def _attempt(model: str, params: dict, space: ParameterSpace, warm: SimulationResult | None,
             options: dict) -> SimulationResult | HemolibError:
    try:
        return simulate(model, params, bounds=space, warm_start=warm, **options)
    except HemolibError as exc:
        return exc
