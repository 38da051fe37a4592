"""Three-element Windkessel outlet.

The outlet obeys dp/dt = Rp dq/dt + q (Rp + Rd)/(Rd C) - p/(Rd C) with zero
venous pressure, discretised by backward Euler at the outlet node (the kernel
is :func:`hemolib.simulator.kernels._outlet_windkessel`). The parameters are
non-dimensional, as in the reference: one resistance unit is rho g L_r/q_c
(103.5 dyn s/cm^5 = 0.0776 mmHg s/mL for rho = 1.055) and one compliance unit
L_r^2/(rho g) (9.66e-4 cm^5/dyn = 1.288 mL/mmHg).
"""

from __future__ import annotations

import functools

import numpy as np

from ..errors import ParameterError


def check_windkessel(vessel: str, rp: float, rd: float, ct: float) -> None:
    """Raise :class:`ParameterError` unless Rp, Rd and C are positive."""
    for name, value in (("Rp", rp), ("Rd", rd), ("CT", ct)):
        if not value > 0:
            raise ParameterError(f"Windkessel {name} = {value} at the {vessel} outlet must be "
                                 "positive (a non-dimensional resistance or compliance)")


def windkessel_admittance(rp: float, rd: float, ct: float, k: float, m: int) -> np.ndarray:
    """Discrete admittance of the backward-Euler Windkessel on the FFT frequencies.

    The update q_{n+1} = kappa1 [q_n + (p_{n+1} - p_n)/Rp + kappa2 p_{n+1}] has the
    transfer function Y(z) = kappa1 ((1 - 1/z)/Rp + kappa2)/(1 - kappa1/z),
    evaluated at z = exp(2 pi i j/M), j = 0..M-1; Y(1) = 1/(Rp + Rd).

    Parameters
    ----------
    rp, rd, ct : float
        Non-dimensional proximal and distal resistance and compliance.
    k : float
        Non-dimensional time step.
    m : int
        Steps per period.
    """
    kappa1 = 1.0 / (1.0 + k * (rp + rd) / (rp * rd * ct))
    kappa2 = k / (rp * rd * ct)
    zinv = _unit_roots(m)
    return kappa1 * ((1.0 - zinv) / rp + kappa2) / (1.0 - kappa1 * zinv)


@functools.lru_cache(maxsize=4)
def _unit_roots(m: int) -> np.ndarray:
    """exp(-2 pi i j/M), j = 0..M-1 (read-only; every outlet of every run shares them)."""
    roots = np.exp(-2j * np.pi * np.arange(m) / m)
    roots.setflags(write=False)
    return roots
