"""Periodic solution of a lumped model of the network, used as initial state.

The large vessels are lumped into one compliance node with the exact tube-law
volume V(P) = sum_v A0_v L_v (1 + P/f_v)^2 at a common pressure P; each outlet
draws the flow q_o = Y_o * P through its discrete admittance (Windkessel or
structured tree). With the solver's own backward-Euler time stepping and inflow
samples the periodic orbit satisfies, for n = 1..M,

    (V(P_n) - V(P_{n-1}))/k + sum_o (Y_o * P)_n = Q_in(t_n),

which is solved in the frequency domain by a Newton-like iteration with the
compliance linearised at the mean pressure. Starting the PDE from this orbit
instead of from rest removes most of the slow approach to periodicity. The
orbit is only an initial guess: if the iteration has not met its tolerance
after :data:`MAX_ITERATIONS` steps, the last iterate is used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .grid import Grid

MAX_ITERATIONS = 100
TOLERANCE = 1e-8


@dataclass(frozen=True)
class LumpedOrbit:
    """Periodic lumped solution at steps n = 1..M (non-dimensional).

    Attributes
    ----------
    pressure : numpy.ndarray
        (M,) vessel pressure P_n.
    outflow : numpy.ndarray
        (O, M) outlet flows q_{o,n}.
    """

    pressure: np.ndarray
    outflow: np.ndarray


def periodic_orbit(grid: Grid, inflow: np.ndarray, admittance: np.ndarray, k: float) -> LumpedOrbit:
    """Solve the lumped model for its periodic orbit.

    The vessel volume is quadratic in P, so each iteration solves the periodic
    problem linearised at the mean pressure exactly, by FFT.

    Parameters
    ----------
    grid : Grid
        Provides vessel volumes and stiffnesses.
    inflow : numpy.ndarray
        (M,) inflow Q_in(t_n) for n = 1..M (non-dimensional).
    admittance : numpy.ndarray
        (O, M) discrete admittance of each outlet on the FFT frequencies
        (q-hat = Y * p-hat).
    k : float
        Non-dimensional time step.
    """
    m = inflow.size
    c = grid.a0 * grid.ncell * grid.h  # unstressed vessel volumes
    # V(P) = sum_v c_v (1 + P/f_v)^2 = sum c + v1 P + v2 P^2 (the constant drops out)
    v1, v2 = np.sum(2.0 * c / grid.f), np.sum(c / grid.f**2)
    y_total = admittance[:, : m // 2 + 1].sum(axis=0)
    diff = (1.0 - np.exp(-2j * np.pi * np.arange(m // 2 + 1) / m)) / k
    p = np.full(m, inflow.mean() / y_total[0].real)
    scale = max(1.0, np.max(np.abs(inflow)))
    for _ in range(MAX_ITERATIONS):
        vol = v1 * p + v2 * p * p
        residual = (vol - np.roll(vol, 1)) / k + np.fft.irfft(y_total * np.fft.rfft(p), m) - inflow
        if np.max(np.abs(residual)) <= TOLERANCE * scale:
            break
        compliance = v1 + 2.0 * v2 * p.mean()  # dV/dP at the mean pressure
        p = p - np.fft.irfft(np.fft.rfft(residual) / (compliance * diff + y_total), m)
    outflow = np.fft.irfft(admittance[:, : m // 2 + 1] * np.fft.rfft(p)[None, :], m, axis=1)
    return LumpedOrbit(p, outflow)
