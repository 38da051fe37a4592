"""Linear elastic wall: stiffness law, pressure-area relation and wave speed.

The stiffness law is Eh/r0 = k1 exp(k2 r0) + k3 [dyn/cm^2] with r0 in cm and
k2 < 0 in 1/cm. The tube law is p = (4/3)(Eh/r0)(sqrt(A/A0) - 1). Inside the
solver everything is non-dimensional: the stiffness f = (4/3)(Eh/r0)/(rho g L_r)
and pressures in units of rho g L_r. The scalar functions here are numba
functions used by the kernels; they take the vessel constants f, A0 and
sqrt(A0) as arguments.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def stiffness(radius: float | np.ndarray, k1: float, k2: float, k3: float) -> float | np.ndarray:
    """Wall stiffness Eh/r0 [dyn/cm^2] at unstressed radius ``radius`` [cm].

    Parameters
    ----------
    radius : float or array
        Unstressed radius r0 [cm].
    k1, k3 : float
        Stiffness coefficients [dyn/cm^2 = g cm^-1 s^-2].
    k2 : float
        Exponential decay rate [1/cm] (negative in the study).
    """
    return k1 * np.exp(k2 * radius) + k3


@njit(cache=True, error_model="numpy", inline="always")
def pressure(a, f, sqrt_a0):
    """Non-dimensional transmural pressure p(A) = f (sqrt(A/A0) - 1)."""
    return f * (math.sqrt(a) / sqrt_a0 - 1.0)


@njit(cache=True, error_model="numpy", inline="always")
def dpressure(a, f, sqrt_a0):
    """Derivative dp/dA = f/(2 sqrt(A0 A))."""
    return f / (2.0 * sqrt_a0 * math.sqrt(a))


@njit(cache=True, error_model="numpy", inline="always")
def pressure_flux(a, sqrt_a, f, a0, sqrt_a0, inv_3fr2):
    """B(A) = (1/Fr^2) int_A0^A a dp/da da = f (A^{3/2}/sqrt(A0) - A0)/(3 Fr^2)."""
    return f * (a * sqrt_a / sqrt_a0 - a0) * inv_3fr2


@njit(cache=True, error_model="numpy", inline="always")
def dpressure_flux(sqrt_a, f, sqrt_a0, inv_2fr2):
    """dB/dA = f sqrt(A/A0)/(2 Fr^2)."""
    return f * sqrt_a / sqrt_a0 * inv_2fr2


@njit(cache=True, error_model="numpy", inline="always")
def wave_speed(sqrt_a, f, sqrt_a0, inv_2fr2):
    """Non-dimensional wave speed c = sqrt(A dp/dA/Fr^2) = sqrt(f sqrt(A/A0)/(2 Fr^2))."""
    return math.sqrt(f * sqrt_a / sqrt_a0 * inv_2fr2)
