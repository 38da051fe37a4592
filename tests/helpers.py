"""Shared helpers of the test suite."""

from __future__ import annotations

import dataclasses

import numpy as np

from hemolib.simulator.settings import SolverSettings, preset


def relative_error(mine: np.ndarray, reference: np.ndarray) -> float:
    """max|mine - reference| / max|reference| (the acceptance measure of the reference checks)."""
    return float(np.max(np.abs(np.asarray(mine) - reference)) / np.max(np.abs(reference)))


def row_params(data, row: int) -> dict[str, float]:
    """Parameters of one row of a reference npz as a name -> value mapping."""
    return {str(n): float(v) for n, v in zip(data["param_names"], data["params"][row])}


def load_reference(folder, name: str) -> dict[str, np.ndarray]:
    """A reference npz file as a dict of arrays."""
    with np.load(folder / name) as data:
        return {k: data[k] for k in data.files}


def coarse_windkessel(**changes) -> SolverSettings:
    """The Windkessel preset on a coarse grid, 5 points per cm and 4096 steps per period (half
    the points and half the steps: the same CFL number), which keeps simulating tests fast;
    ``changes`` replace further fields."""
    return dataclasses.replace(preset("windkessel"), points_per_cm=5.0, steps_per_period=4096,
                               **changes)
