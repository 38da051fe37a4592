"""Discretisation of a network: per-vessel grid constants and output nodes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ParameterError
from ..network import Network
from .settings import SolverSettings
from .wall import stiffness

LOCATIONS = ("proximal", "midpoint", "distal")


@dataclass(frozen=True)
class Grid:
    """Non-dimensional grid constants of a network with given wall stiffness.

    Attributes
    ----------
    off, ncell : numpy.ndarray
        First node index and number of cells N of each vessel.
    h, theta : numpy.ndarray
        Grid spacing (non-dimensional) and k/h of each vessel.
    f, a0, sqrt_a0 : numpy.ndarray
        Stiffness (4/3)(Eh/r0)/(rho g L_r), unstressed area and its root.
    node_vessel : numpy.ndarray
        Vessel of every node.
    junctions : numpy.ndarray
        (J, 3) rows (parent, daughter 1, daughter 2).
    rec_nodes, rec_weights : numpy.ndarray
        (V, 3, 2) node indices and weights whose combination gives the output at
        each vessel's proximal, midpoint and distal location.
    x_out : numpy.ndarray
        (V, 3) positions of the outputs [cm].
    """

    off: np.ndarray
    ncell: np.ndarray
    h: np.ndarray
    theta: np.ndarray
    f: np.ndarray
    a0: np.ndarray
    sqrt_a0: np.ndarray
    node_vessel: np.ndarray
    junctions: np.ndarray
    rec_nodes: np.ndarray
    rec_weights: np.ndarray
    x_out: np.ndarray

    @property
    def n_nodes(self) -> int:
        """Total number of grid nodes."""
        return int(self.node_vessel.size)


def build_grid(network: Network, settings: SolverSettings, k1: float, k2: float, k3: float) -> Grid:
    """Discretise ``network`` for the wall stiffness (k1, k2, k3).

    Parameters
    ----------
    network : Network
        Vessel geometry [cm].
    settings : SolverSettings
        Grid density, scales and the length/midpoint conventions.
    k1, k3 : float
        Stiffness coefficients [dyn/cm^2].
    k2 : float
        Stiffness decay rate [1/cm].
    """
    lr = settings.length_scale
    ncell, h = [], []
    for v in network.vessels:
        cells = settings.points_per_cm * v.length
        n = int(cells) if settings.truncate_vessel_length else max(1, round(cells))
        if n < 2:
            raise ParameterError(f"vessel {v.name!r} ({v.length} cm) gets {n} grid cells at "
                                 f"{settings.points_per_cm} points per cm; at least 2 are needed")
        ncell.append(n)
        spacing = 1.0 / settings.points_per_cm if settings.truncate_vessel_length else v.length / n
        h.append(spacing / lr)
    ncell = np.array(ncell, dtype=np.int64)
    h = np.array(h)
    off = np.concatenate(([0], np.cumsum(ncell + 1)[:-1])).astype(np.int64)
    radius = np.array([v.radius for v in network.vessels])
    eh_r0 = stiffness(radius, k1, k2, k3)
    if np.any(eh_r0 <= 0):
        raise ParameterError(f"wall stiffness Eh/r0 = k1 exp(k2 r0) + k3 = {eh_r0.min():g} dyn/cm^2 "
                             "must be positive in every vessel")
    f = 4.0 / 3.0 * eh_r0 / settings.pressure_scale
    a0 = math.pi * (radius / lr) ** 2
    node_vessel = np.repeat(np.arange(len(ncell)), ncell + 1).astype(np.int64)
    junctions = np.array([(i, *v.daughters) for i, v in enumerate(network.vessels) if v.daughters],
                         dtype=np.int64).reshape(-1, 3)
    rec_nodes = np.zeros((len(ncell), 3, 2), dtype=np.int64)
    rec_weights = np.zeros((len(ncell), 3, 2))
    x_out = np.zeros((len(ncell), 3))
    for v, (o, n) in enumerate(zip(off, ncell)):
        rec_nodes[v, 0] = o
        rec_nodes[v, 2] = o + n
        rec_weights[v, 0] = rec_weights[v, 2] = (1.0, 0.0)
        if settings.midpoint == "floor-node" or n % 2 == 0:
            rec_nodes[v, 1] = o + n // 2
            rec_weights[v, 1] = (1.0, 0.0)
            x_mid = n // 2 * h[v]
        else:
            rec_nodes[v, 1] = (o + n // 2, o + n // 2 + 1)
            rec_weights[v, 1] = (0.5, 0.5)
            x_mid = 0.5 * n * h[v]
        x_out[v] = np.array([0.0, x_mid, n * h[v]]) * lr
    return Grid(off, ncell, h, settings.time_step / h, f, a0, np.sqrt(a0), node_vessel, junctions,
                rec_nodes, rec_weights, x_out)
