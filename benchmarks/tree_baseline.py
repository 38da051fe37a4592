"""Structured-tree input impedance in plain vectorised NumPy.

A direct transcription of MODEL.md section 8.3: a recursion over the (p, q)
nodes, memoised per node, with one complex array over the M/2 + 1 frequencies
per node. It serves as the baseline of ``tree_speed.py`` and as an independent
check of the numba kernel of :mod:`hemolib.simulator.structured_tree`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hemolib.simulator.settings import SolverSettings  # noqa: E402
from hemolib.simulator.structured_tree import (  # noqa: E402
    TreeParameters,
    angular_frequencies,
    apparent_viscosity,
    segment_radius,
)
from hemolib.simulator.wall import stiffness  # noqa: E402


def womersley_factor(w: np.ndarray) -> np.ndarray:
    """Womersley factor phi(w) for w > 0, all three branches evaluated."""
    sqrt_i = np.exp(0.25j * np.pi)
    low = np.sqrt(1j * w**2 / 8.0 + w**4 / 48.0)
    high = np.sqrt(1.0 - (2.0 / (sqrt_i * w)) * (1.0 + 1.0 / (2.0 * w)))
    return np.where(w > 3.0, high, np.where(w > 2.0, (3.0 - w) * low + (w - 2.0) * high, low))


def tree_impedance_numpy(root_radius: float, parameters: TreeParameters, k1: float, k2: float,
                         k3: float, settings: SolverSettings) -> np.ndarray:
    """Non-dimensional input impedance Z~(omega_j), j = 0..M/2, of a structured tree.

    Parameters
    ----------
    root_radius : float
        Radius of the root segment [cm].
    parameters : TreeParameters
        Shape parameters of the tree.
    k1, k2, k3 : float
        Wall stiffness coefficients [dyn/cm^2, 1/cm, dyn/cm^2].
    settings : SolverSettings
        Solver settings (density, viscosity, scales, tree switches).

    Returns
    -------
    numpy.ndarray
        (M/2 + 1,) complex impedance [rho g L_r/q_c].
    """
    omega = angular_frequencies(settings)[1:]
    rho = settings.density
    memo: dict[tuple[int, int], np.ndarray] = {}

    def impedance(p: int, q: int) -> np.ndarray:
        if (p, q) in memo:
            return memo[(p, q)]
        r = segment_radius(root_radius, parameters, p, q)
        length = parameters.lrr * r
        area = np.pi * r**2
        mu = apparent_viscosity(r, settings)
        compliance = 3.0 * area / (2.0 * stiffness(r, k1, k2, k3))
        if r <= parameters.rmin:
            load = np.full(omega.size + 1, settings.tree_terminal_resistance, dtype=complex)
        else:
            load = 1.0 / (1.0 / impedance(p + 1, q) + 1.0 / impedance(p, q + 1))
        phi = womersley_factor(r * np.sqrt(omega / (mu / rho)))
        g = np.sqrt(compliance * area / rho) * phi
        c = np.sqrt(area / (compliance * rho)) * phi
        kappa = omega * length / c
        z = np.empty(omega.size + 1, dtype=complex)
        z[0] = 8.0 * mu * length / (area * r**2) + load[0]
        z[1:] = ((1j * np.sin(kappa) / g + np.cos(kappa) * load[1:])
                 / (np.cos(kappa) + 1j * g * np.sin(kappa) * load[1:]))
        memo[(p, q)] = z
        return z

    return impedance(0, 0) * settings.flow_scale / settings.pressure_scale
