"""Numba kernels of the network solver: one cardiac cycle of time steps.

Data layout (everything non-dimensional):

* ``u[0]`` and ``u[1]`` hold the area A and flow Q of all nodes, vessels back
  to back; vessel v has ``ncell[v] + 1`` nodes starting at ``off[v]``; column
  i of ``half`` is the half point between nodes i and i + 1, its rows the
  half-step A, Q, momentum flux R2 and source S2;
* ``geo[v]`` = (k/h, f, A0, sqrt(A0)) of vessel v (straight vessels);
* ``junctions`` rows are (parent, daughter 1, daughter 2);
* outlets are numbered in ``out_vessel``; kind 1 is a three-element Windkessel
  with ``wk[o]`` = (Rp, Rd, C), kind 2 a structured tree with admittance kernel
  ``y0[o]``, ``yrev[o]`` (reversed) and pressure history ``hist[o]``;
* ``consts`` = (k, alpha, 1/(3 Fr^2), 1/(2 Fr^2), friction coefficient
  2 pi (gamma+2)/Re, Fr^2, mmHg per unit pressure, mL/s per unit flow, cm^2
  per unit area);
* ``flags`` = (steps per period M, steps per output, inlet kind
  [0 characteristic, 1 ghost flux], total-pressure junction [0/1], first step
  using the outlet memory, partitioned convolution [0/1], profile [0/1]);
* with the profile flag set, ``ticks[part]`` accumulates the processor cycles
  (:func:`~hemolib.simulator.clock.tick`) spent in each ``PART_*`` of the steps.

Helpers take and return scalars where they can: numba passes every array as
a multi-field structure, so lean signatures keep the per-step cost down. The
kernel reports failures through ``info`` = (status, step, vessel, node) and
``finfo`` = (value,) instead of raising, so that Python can raise a specific
exception with a helpful message.

numba's cache of a kernel is keyed on its own source file only: the compiled
``run_cycle`` keeps the helpers it calls from :mod:`~hemolib.simulator.convolution`,
:mod:`~hemolib.simulator.wall` and :mod:`~hemolib.simulator.clock` as they were
when it was compiled, so a change there needs a change of this file (or
``make clean``) to take effect.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import convolution as conv
from .clock import tick
from .wall import dpressure, dpressure_flux, pressure, pressure_flux, wave_speed

OK = 0
CFL = 1
SUPERCRITICAL_INLET = 2
SUPERCRITICAL_OUTLET = 3
JUNCTION_NEWTON = 4
OUTLET_NEWTON = 5
NONFINITE = 6

OUTLET_WINDKESSEL = 1
OUTLET_TREE = 2

PART_LAX_WENDROFF = 0
PART_INLET = 1
PART_JUNCTION = 2
PART_OUTLET = 3
PART_CONVOLUTION = 4
PART_REST = 5
"""Kernel parts of the profile: Lax-Wendroff steps, inlet, junction and outlet Newton
solves, outlet convolution, and the rest (recording outputs, loop, set-up)."""
N_PARTS = 6

OUTLET_TOL = 1e-4
"""Outlet Newton tolerance on both the step and the residual (the reference's)."""
WK_OUTLET_MAXIT = 50
TREE_OUTLET_MAXIT = 500
JUNCTION_TOL = 1e-12
"""Junction Newton: L1 residual accepted at once (non-dimensional)."""
JUNCTION_STEP_TOL = 1e-10
"""Junction Newton: relative L1 step after which the iterate is converged."""
JUNCTION_STALL_TOL = 1e-8
"""Junction Newton: largest L1 residual accepted at the end (the reference's tolerance)."""
JUNCTION_MAXIT = 50

_JIT = dict(cache=True, error_model="numpy")


@njit(**_JIT)
def _lap(ticks, part, start):
    """Add the cycles since ``start`` to ``ticks[part]``; return the current count."""
    now = tick()
    ticks[part] += now - start
    return now


@njit(**_JIT)
def _solve(mat, rhs, n):
    """Solve mat x = rhs in place (Gaussian elimination, partial pivoting); x in rhs."""
    for col in range(n):
        piv = col
        big = abs(mat[col, col])
        for r in range(col + 1, n):
            if abs(mat[r, col]) > big:
                big = abs(mat[r, col])
                piv = r
        if big == 0.0:
            return False
        if piv != col:
            for c in range(n):
                mat[col, c], mat[piv, c] = mat[piv, c], mat[col, c]
            rhs[col], rhs[piv] = rhs[piv], rhs[col]
        inv = 1.0 / mat[col, col]
        for r in range(col + 1, n):
            fac = mat[r, col] * inv
            if fac != 0.0:
                for c in range(col, n):
                    mat[r, c] -= fac * mat[col, c]
                rhs[r] -= fac * rhs[col]
    for r in range(n - 1, -1, -1):
        s = rhs[r]
        for c in range(r + 1, n):
            s -= mat[r, c] * rhs[c]
        rhs[r] = s / mat[r, r]
    return True


@njit(**_JIT)
def _lw_step(u_old, u_new, half, scratch, node_geo, consts):
    """Two-step Lax-Wendroff update of all nodes of the network at once.

    Fills the half-step A, Q, R2 and S2 at every half point i + 1/2 and the
    new values of nodes 1..nodes-2, after checking the CFL condition at every
    node; ``node_geo`` rows are (k/h, h/k, f, A0, 1/sqrt(A0)) per node.
    Half points between the last node of one vessel and the first of the next
    and the updates of vessel end nodes are meaningless; the boundary
    conditions overwrite every end node. ``scratch`` receives the node fluxes,
    sources and CFL margins. Returns the index of the first node violating the
    CFL condition, or -1. Sweeping the whole network in four dependency-free
    loops (rather than vessel by vessel) lets them vectorise well.
    """
    k = consts[0]
    alpha = consts[1]
    inv3 = consts[2]
    inv2 = consts[3]
    cf = consts[4]
    n = u_old.shape[1]
    violations = 0
    for i in range(n):
        a = u_old[0, i]
        q = u_old[1, i]
        f = node_geo[2, i]
        inv_sa0 = node_geo[4, i]
        root = math.sqrt(a)
        v = q / a
        scratch[0, i] = alpha * q * v + f * (a * root * inv_sa0 - node_geo[3, i]) * inv3
        scratch[1, i] = -cf * v
        # CFL margin without a square root: |u| + c <= h/k  <=>  d |d| >= c^2, d = h/k - |u|
        d = node_geo[1, i] - abs(v)
        margin = d * abs(d) - f * root * inv_sa0 * inv2
        scratch[2, i] = margin
        violations += 0 if margin >= 0.0 else 1  # a count vectorises, a search does not
    if violations:
        for i in range(n):
            if not scratch[2, i] >= 0.0:
                return i
    for i in range(n - 1):
        th = node_geo[0, i]
        a = 0.5 * (u_old[0, i] + u_old[0, i + 1]) - 0.5 * th * (u_old[1, i + 1] - u_old[1, i])
        q = 0.5 * (u_old[1, i] + u_old[1, i + 1]) \
            - 0.5 * th * (scratch[0, i + 1] - scratch[0, i]) \
            + 0.25 * k * (scratch[1, i + 1] + scratch[1, i])
        v = q / a
        half[0, i] = a
        half[1, i] = q
        half[2, i] = alpha * q * v \
            + node_geo[2, i] * (a * math.sqrt(a) * node_geo[4, i] - node_geo[3, i]) * inv3
        half[3, i] = -cf * v
    for i in range(1, n - 1):
        th = node_geo[0, i]
        u_new[0, i] = u_old[0, i] - th * (half[1, i] - half[1, i - 1])
        u_new[1, i] = u_old[1, i] - th * (half[2, i] - half[2, i - 1]) \
            + 0.5 * k * (half[3, i] + half[3, i - 1])
    return -1


@njit(**_JIT)
def _solve_static_junction(jac, rhs):
    """Solve jac x = rhs in place (x in rhs) for the Jacobian of a static-pressure junction.

    With static pressure, flow conservation at level n+1/2 (row 0) and pressure
    continuity at level n+1 (rows 4, 5) involve the ghost flows only, pressure
    continuity at level n+1/2 (rows 2, 3) the ghost areas only; eliminating the
    daughters' unknowns leaves one equation for each of the parent's. Takes
    about a fifth of the time of the general elimination :func:`_solve` and
    returns False where a pivot vanishes (supercritical flow).
    """
    n0, n1, n2 = jac[4, 0], -jac[4, 2], -jac[5, 4]  # dp_new/dQ_ghost of each slot
    h0, h1, h2 = jac[2, 1], -jac[2, 3], -jac[3, 5]  # dp_half/dA_ghost
    pivot_q = 0.5 * (1.0 - n0 / n1 - n0 / n2)
    if pivot_q == 0.0 or n1 == 0.0 or n2 == 0.0 or h1 == 0.0 or h2 == 0.0:
        return False
    r0, r1, r2, r3, r4, r5 = rhs[0], rhs[1], rhs[2], rhs[3], rhs[4], rhs[5]
    q0 = (r0 - 0.5 * (r4 / n1 + r5 / n2)) / pivot_q
    q1 = (n0 * q0 - r4) / n1
    q2 = (n0 * q0 - r5) / n2
    pivot_a = jac[1, 1] + jac[1, 3] * h0 / h1 + jac[1, 5] * h0 / h2
    if pivot_a == 0.0:
        return False
    a0 = (r1 - jac[1, 0] * q0 - jac[1, 2] * q1 - jac[1, 4] * q2
          + jac[1, 3] * r2 / h1 + jac[1, 5] * r3 / h2) / pivot_a
    rhs[0], rhs[2], rhs[4] = q0, q1, q2
    rhs[1], rhs[3], rhs[5] = a0, (h0 * a0 - r2) / h1, (h0 * a0 - r3) / h2
    return True


@njit(**_JIT)
def _characteristic_source(q, a, c, cf, sign):
    """H = F/(c - u) (sign +1, outgoing at an outlet) or F/(-u - c) (sign -1, at an inlet)."""
    u = q / a
    if sign > 0:
        return -cf * u / (c - u)
    return -cf * u / (-u - c)


@njit(**_JIT)
def _inlet_characteristic(a0_, q0_, a1_, q1_, q_in, th, f, sa0, consts):
    """Area at a prescribed-flow inlet from the outgoing (negative) characteristic.

    Returns (A_new, u/c); u/c > 1 means supercritical flow and no valid update.
    """
    k = consts[0]
    inv2 = consts[3]
    cf = consts[4]
    c0 = wave_speed(math.sqrt(a0_), f, sa0, inv2)
    c1 = wave_speed(math.sqrt(a1_), f, sa0, inv2)
    u0 = q0_ / a0_
    if c0 - u0 < 0.0:
        return np.nan, u0 / c0
    h0 = _characteristic_source(q0_, a0_, c0, cf, -1)
    h1 = _characteristic_source(q1_, a1_, c1, cf, -1)
    s = (u0 - c0) * th
    q_s = q0_ + s * (q0_ - q1_)
    a_s = a0_ + s * (a0_ - a1_)
    c_s = c0 + s * (c0 - c1)
    h_s = h0 + s * (h0 - h1)
    u_s = q_s / a_s
    return a_s + (q_in - q_s) / (u_s + c_s) + k * h_s, u0 / c0


@njit(**_JIT)
def _outlet_characteristic(a_n, q_n, a_m, q_m, th, f, sa0, consts):
    """Outgoing characteristic at the last node: (q_R, a_R, c_R, H_R, u_R, u_N + c_N)."""
    inv2 = consts[3]
    cf = consts[4]
    c_n = wave_speed(math.sqrt(a_n), f, sa0, inv2)
    c_m = wave_speed(math.sqrt(a_m), f, sa0, inv2)
    u_n = q_n / a_n
    h_n = _characteristic_source(q_n, a_n, c_n, cf, 1)
    h_m = _characteristic_source(q_m, a_m, c_m, cf, 1)
    s = (u_n + c_n) * th
    q_r = q_n - s * (q_n - q_m)
    a_r = a_n - s * (a_n - a_m)
    c_r = c_n - s * (c_n - c_m)
    h_r = h_n - s * (h_n - h_m)
    return q_r, a_r, c_r, h_r, q_r / a_r, u_n + c_n


@njit(**_JIT)
def _outlet_windkessel(a_n, q_n, a_m, q_m, guess, a_half, q_half, th, f, sa0, rp, rd, ct, consts):
    """Three-element Windkessel (backward Euler) coupled to the outgoing characteristic.

    Returns (A_new, Q_new, u_N + c_N); a negative last value means supercritical
    backflow and no valid update. If Newton fails, the reference's fallback
    (the last half-step state) is returned.
    """
    k = consts[0]
    q_r, a_r, c_r, h_r, u_r, lam = _outlet_characteristic(a_n, q_n, a_m, q_m, th, f, sa0, consts)
    if lam < 0.0:
        return np.nan, np.nan, lam
    kappa1 = 1.0 / (1.0 + k * (rp + rd) / (rp * rd * ct))
    kappa2 = k / (rp * rd * ct)
    p_old = pressure(a_n, f, sa0)
    a = guess
    count = 0
    while count < WK_OUTLET_MAXIT:
        count += 1
        p = pressure(a, f, sa0)
        fa = a - a_r - k * h_r + (kappa1 * (q_n - p_old / rp + (1.0 / rp + kappa2) * p) - q_r) \
            / (c_r - u_r)
        dfa = 1.0 + kappa1 * (1.0 / rp + kappa2) * dpressure(a, f, sa0) / (c_r - u_r)
        delta = fa / dfa
        a -= delta
        if a <= 0.0:
            a = guess
        if abs(delta) < OUTLET_TOL and abs(fa) < OUTLET_TOL:
            break
    if count >= WK_OUTLET_MAXIT - 1:
        return a_half, q_half, lam
    p = pressure(a, f, sa0)
    return a, kappa1 * (q_n + (p - p_old) / rp + kappa2 * p), lam


@njit(**_JIT)
def _outlet_tree(a_n, q_n, a_m, q_m, guess, th, f, sa0, y0, memory, consts):
    """Structured-tree outlet: Q = k y0 p(A) + memory, coupled to the outgoing characteristic.

    Returns (A_new, Q_new, p_new, u_N + c_N); a negative last value means
    supercritical backflow, a NaN area a failed Newton iteration.
    """
    k = consts[0]
    q_r, a_r, c_r, h_r, u_r, lam = _outlet_characteristic(a_n, q_n, a_m, q_m, th, f, sa0, consts)
    if lam < 0.0:
        return np.nan, np.nan, np.nan, lam
    a = guess
    count = 0
    while count < TREE_OUTLET_MAXIT:
        count += 1
        p = pressure(a, f, sa0)
        fa = a - a_r - k * h_r + (k * y0 * p + memory - q_r) / (c_r - u_r)
        dfa = 1.0 + k * y0 * dpressure(a, f, sa0) / (c_r - u_r)
        delta = fa / dfa
        a -= delta
        if count == 1 and a <= 0.0:
            a = guess
        if abs(delta) < OUTLET_TOL and abs(fa) < OUTLET_TOL:
            break
    if count >= TREE_OUTLET_MAXIT - 1 or not a > 0.0:
        return np.nan, np.nan, np.nan, lam
    p = pressure(a, f, sa0)
    return a, k * y0 * p + memory, p, lam


@njit(**_JIT)
def _junction_data(jrow, u, half, off, ncell, geo, jd, nodes):
    """Gather what the junction equations need into ``jd`` (3 slots x 10).

    Slot s (0 parent, 1 and 2 daughters) holds the old node (A, Q), the
    adjacent half-step (A, Q, R2, S2), the vessel's (k/h, f, A0, sqrt(A0)).
    ``nodes`` receives the three junction node indices.
    """
    for s in range(3):
        v = jrow[s]
        if s == 0:
            node = off[v] + ncell[v]
            h = node - 1
        else:
            node = off[v]
            h = node
        nodes[s] = node
        jd[s, 0] = u[0, node]
        jd[s, 1] = u[1, node]
        for r in range(4):
            jd[s, 2 + r] = half[r, h]
        for r in range(4):
            jd[s, 6 + r] = geo[v, r]


@njit(**_JIT)
def _junction_residual(x, jd, consts, total, res, jac, lev, want_jac):
    """Residual (and, if ``want_jac``, Jacobian) of the junction equations at ghost states ``x``.

    ``lev[s]`` receives (Q, A, pi) at level n+1/2 followed by (Q, A, pi) at level
    n+1 for vessel slot s, pi being the static or total pressure.
    """
    k = consts[0]
    alpha = consts[1]
    inv3 = consts[2]
    inv2 = consts[3]
    cf = consts[4]
    fr2 = consts[5]
    if want_jac:
        for i in range(6):
            for j in range(6):
                jac[i, j] = 0.0
    for s in range(3):
        sigma = 1.0 if s == 0 else -1.0
        th, f, a0, sa0 = jd[s, 6], jd[s, 7], jd[s, 8], jd[s, 9]
        qg = x[2 * s]
        ag = x[2 * s + 1]
        sg = math.sqrt(ag)
        r2g = alpha * qg * qg / ag + pressure_flux(ag, sg, f, a0, sa0, inv3)
        s2g = -cf * qg / ag
        # states at both levels
        q_half = 0.5 * (qg + jd[s, 3])
        a_half = 0.5 * (ag + jd[s, 2])
        q_new = jd[s, 1] - sigma * th * (r2g - jd[s, 4]) + 0.5 * k * (s2g + jd[s, 5])
        a_new = jd[s, 0] - sigma * th * (qg - jd[s, 3])
        for level in range(2):
            if level == 0:
                qq, aa = q_half, a_half
            else:
                qq, aa = q_new, a_new
            pi = pressure(aa, f, sa0)
            if total:
                vel = qq / aa
                pi += 0.5 * fr2 * vel * vel
            lev[s, 3 * level] = qq
            lev[s, 3 * level + 1] = aa
            lev[s, 3 * level + 2] = pi
        if not want_jac:
            continue
        # derivatives of the level states with respect to (Q_ghost, A_ghost)
        dqn_dq = -sigma * th * 2.0 * alpha * qg / ag - 0.5 * k * cf / ag
        dqn_da = -sigma * th * (dpressure_flux(sg, f, sa0, inv2) - alpha * qg * qg / (ag * ag)) \
            + 0.5 * k * cf * qg / (ag * ag)
        dan_dq = -sigma * th
        for level in range(2):
            qq = lev[s, 3 * level]
            aa = lev[s, 3 * level + 1]
            dpi_da = dpressure(aa, f, sa0)
            dpi_dq = 0.0
            if total:
                vel = qq / aa
                dpi_da -= fr2 * vel * vel / aa
                dpi_dq = fr2 * vel / aa
            if level == 0:
                d_q = 0.5 * dpi_dq
                d_a = 0.5 * dpi_da
            else:
                d_q = dpi_dq * dqn_dq + dpi_da * dan_dq
                d_a = dpi_dq * dqn_da
            # pressure continuity rows: level 0 -> rows 2, 3; level 1 -> rows 4, 5
            row = 2 + 2 * level
            if s == 0:
                jac[row, 0] += d_q
                jac[row, 1] += d_a
                jac[row + 1, 0] += d_q
                jac[row + 1, 1] += d_a
            else:
                jac[row + s - 1, 2 * s] -= d_q
                jac[row + s - 1, 2 * s + 1] -= d_a
        # flow conservation rows: + parent, - daughters
        jac[0, 2 * s] += sigma * 0.5
        jac[1, 2 * s] += sigma * dqn_dq
        jac[1, 2 * s + 1] += sigma * dqn_da
    res[0] = lev[0, 0] - lev[1, 0] - lev[2, 0]
    res[1] = lev[0, 3] - lev[1, 3] - lev[2, 3]
    res[2] = lev[0, 2] - lev[1, 2]
    res[3] = lev[0, 2] - lev[2, 2]
    res[4] = lev[0, 5] - lev[1, 5]
    res[5] = lev[0, 5] - lev[2, 5]


@njit(**_JIT)
def _junction_newton(x, jd, consts, total, res, jac, dx, lev):
    """Newton solve of a bifurcation for the ghost states of its three vessels.

    Unknowns x = (Q_ghost, A_ghost) per vessel slot, holding the initial guess on
    entry and the solution on exit; equations: flow conservation at levels
    n+1/2 and n+1 and pressure continuity between the parent and each daughter
    at both levels. Newton stops when the L1 norm of the residual is below
    ``JUNCTION_TOL`` or that of the step below ``JUNCTION_STEP_TOL * (1 + |x|)``;
    by quadratic convergence the error after such a step is far below
    round-off. The Jacobian is assembled only where a Newton step follows
    (the initial guess is assumed inexact). On success ``lev`` holds the node
    states. Returns the number of iterations, or -1 on failure.
    """
    ok = False
    evaluated = False
    it = 0
    want_jac = True
    while it < JUNCTION_MAXIT:
        _junction_residual(x, jd, consts, total, res, jac, lev, want_jac)
        evaluated = True
        norm = 0.0
        for i in range(6):
            norm += abs(res[i])
        if norm <= JUNCTION_TOL:
            ok = True
            break
        if not want_jac:
            _junction_residual(x, jd, consts, total, res, jac, lev, True)
        want_jac = False
        it += 1
        for i in range(6):
            dx[i] = res[i]
        if not (_solve(jac, dx, 6) if total else _solve_static_junction(jac, dx)):
            break
        evaluated = False
        step = 0.0
        size = 0.0
        for i in range(6):
            x[i] -= dx[i]
            step += abs(dx[i])
            size += abs(x[i])
        if step <= JUNCTION_STEP_TOL * (1.0 + size):
            ok = True
            break
    if not evaluated:
        _junction_residual(x, jd, consts, total, res, jac, lev, False)
    norm = 0.0
    for i in range(6):
        norm += abs(res[i])
    if not (ok and norm <= JUNCTION_STALL_TOL):
        return -1
    return it


@njit(**_JIT)
def run_cycle(n0, state, hist, off, ncell, geo, node_vessel, junctions, out_vessel, out_kind, wk,
              y0, yrev, hspec, fdl, tail, acc, fft_rev, fft_tw, inflow, consts, flags, rec_nodes,
              rec, info, finfo, ticks):
    """Advance the network by one period of M steps, from global step ``n0``.

    ``state`` (2, nodes) holds A and Q at step n0 on entry and at n0 + M on exit;
    ``hist`` the outlet pressure histories (doubled buffers). ``rec[0..2, r, j]``
    receive pressure [mmHg], flow [mL/s] and area [cm^2] at node ``rec_nodes[r]``
    after step n0 + (j+1) * steps_per_output. On failure ``info[0]`` is set and
    the function returns early.
    """
    m = flags[0]
    every = flags[1]
    inlet = flags[2]
    total = flags[3]
    mem_from = flags[4]
    partitioned = flags[5]
    profile = flags[6]
    t0 = tick() if profile else 0
    k = consts[0]
    u_old = state.copy()
    u_new = state.copy()
    n_nodes = state.shape[1]
    half = np.empty((4, n_nodes - 1))
    scratch = np.empty((3, n_nodes))
    node_geo = np.empty((5, n_nodes))
    for i in range(n_nodes):
        v = node_vessel[i]
        node_geo[0, i] = geo[v, 0]
        node_geo[1, i] = 1.0 / geo[v, 0]
        node_geo[2, i] = geo[v, 1]
        node_geo[3, i] = geo[v, 2]
        node_geo[4, i] = 1.0 / geo[v, 3]
    x = np.empty(6)
    res = np.empty(6)
    jac = np.empty((6, 6))
    dx = np.empty(6)
    lev = np.empty((3, 6))
    jd = np.empty((3, 10))
    nodes = np.empty(3, dtype=np.int64)
    n_junc = junctions.shape[0]
    ghost = np.empty((n_junc, 3, 6))  # last three junction solutions, newest first
    n_out = out_vessel.size
    block = tail.shape[1]
    if profile:
        t0 = _lap(ticks, PART_REST, t0)
    if partitioned:
        for o in range(n_out):
            if out_kind[o] == OUTLET_TREE:
                conv.rebuild_delay_line(hist[o], n0, fdl[o], m, fft_rev, fft_tw)
        if profile:
            t0 = _lap(ticks, PART_CONVOLUTION, t0)
    info[0] = OK
    for step in range(m):
        n = n0 + step
        info[1] = n
        bad = _lw_step(u_old, u_new, half, scratch, node_geo, consts)
        if profile:
            t0 = _lap(ticks, PART_LAX_WENDROFF, t0)
        if bad >= 0:
            v = node_vessel[bad]
            info[0] = CFL
            info[2] = v
            info[3] = bad - off[v]
            a = u_old[0, bad]
            finfo[0] = (abs(u_old[1, bad] / a)
                        + wave_speed(math.sqrt(a), geo[v, 1], geo[v, 3], consts[3])) * geo[v, 0]
            return
        # prescribed inflow at t_{n+1}
        q_in = inflow[(n + 1) % m] if (n + 1) % m != 0 else inflow[m]
        if inlet == 0:
            a_in, ratio = _inlet_characteristic(u_old[0, 0], u_old[1, 0], u_old[0, 1],
                                                u_old[1, 1], q_in, geo[0, 0], geo[0, 1],
                                                geo[0, 3], consts)
            if ratio > 1.0:
                info[0] = SUPERCRITICAL_INLET
                info[2] = 0
                finfo[0] = ratio
                return
        else:
            if n == 0:
                q_in_old = inflow[0]
            elif n % m == 0:
                q_in_old = inflow[m]
            else:
                q_in_old = inflow[n % m]
            ghost_flux = q_in + q_in_old - half[1, 0]
            a_in = u_old[0, 0] - geo[0, 0] * (half[1, 0] - ghost_flux)
        u_new[0, 0] = a_in
        u_new[1, 0] = q_in
        if profile:
            t0 = _lap(ticks, PART_INLET, t0)
        for jr in range(n_junc):
            _junction_data(junctions[jr], u_old, half, off, ncell, geo, jd, nodes)
            if step >= 3:  # quadratic extrapolation of the last three solutions
                for i in range(6):
                    x[i] = 3.0 * (ghost[jr, 0, i] - ghost[jr, 1, i]) + ghost[jr, 2, i]
            else:  # the old node values
                for s in range(3):
                    x[2 * s] = jd[s, 1]
                    x[2 * s + 1] = jd[s, 0]
            if _junction_newton(x, jd, consts, total, res, jac, dx, lev) < 0:
                info[0] = JUNCTION_NEWTON
                info[2] = junctions[jr, 0]
                return
            for s in range(3):
                u_new[0, nodes[s]] = lev[s, 4]
                u_new[1, nodes[s]] = lev[s, 3]
            for i in range(6):
                ghost[jr, 2, i] = ghost[jr, 1, i]
                ghost[jr, 1, i] = ghost[jr, 0, i]
                ghost[jr, 0, i] = x[i]
        if profile:
            t0 = _lap(ticks, PART_JUNCTION, t0)
        j1 = (n + 1) % m
        for o in range(n_out):
            v = out_vessel[o]
            node = off[v] + ncell[v]
            hl = node - 1
            a_n, q_n = u_old[0, node], u_old[1, node]
            a_m, q_m = u_old[0, node - 1], u_old[1, node - 1]
            guess = u_new[0, node - 1]
            th, f, sa0 = geo[v, 0], geo[v, 1], geo[v, 3]
            if out_kind[o] == OUTLET_WINDKESSEL:
                a_out, q_out, lam = _outlet_windkessel(a_n, q_n, a_m, q_m, guess, half[0, hl],
                                                       half[1, hl], th, f, sa0, wk[o, 0],
                                                       wk[o, 1], wk[o, 2], consts)
            else:
                memory = 0.0
                if partitioned:
                    r = n % block
                    if r == 0:
                        conv.tail_memory(hist[o], n, fdl[o], hspec[o], acc, tail[o], m,
                                         fft_rev, fft_tw)
                    if n >= mem_from:
                        memory = k * (conv.head_memory(yrev[o], hist[o], j1, block) + tail[o, r])
                elif n >= mem_from:
                    memory = k * conv.direct_memory(yrev[o], hist[o], j1)
                if profile:
                    t0 = _lap(ticks, PART_CONVOLUTION, t0)
                a_out, q_out, p_out, lam = _outlet_tree(a_n, q_n, a_m, q_m, guess, th, f, sa0,
                                                        y0[o], memory, consts)
                hist[o, j1] = p_out
                hist[o, j1 + m] = p_out
            if lam < 0.0:
                info[0] = SUPERCRITICAL_OUTLET
                info[2] = v
                finfo[0] = lam
                return
            if not a_out > 0.0:
                info[0] = OUTLET_NEWTON
                info[2] = v
                return
            u_new[0, node] = a_out
            u_new[1, node] = q_out
            if profile:
                t0 = _lap(ticks, PART_OUTLET, t0)
        u_old, u_new = u_new, u_old
        if (step + 1) % every == 0:
            j = (step + 1) // every - 1
            for r in range(rec_nodes.size):
                node = rec_nodes[r]
                vv = node_vessel[node]
                pr = pressure(u_old[0, node], geo[vv, 1], geo[vv, 3])
                if not (math.isfinite(pr) and math.isfinite(u_old[1, node])):
                    info[0] = NONFINITE
                    info[2] = vv
                    info[3] = node - off[vv]
                    return
                rec[0, r, j] = pr * consts[6]
                rec[1, r, j] = u_old[1, node] * consts[7]
                rec[2, r, j] = u_old[0, node] * consts[8]
        if profile:
            t0 = _lap(ticks, PART_REST, t0)
    state[:] = u_old
