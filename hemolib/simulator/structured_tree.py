"""Structured-tree outflow: input impedance and admittance kernel of a vascular tree.

The small arteries beyond a terminal vessel are modelled as an asymmetric,
self-similar binary tree of elastic segments (MODEL.md section 8):

* node (p, q) is reached by p branchings of scale ``alpha`` and q of scale
  ``beta``; its radius is r = alpha^p beta^q r_root [cm] and its length
  ``lrr`` * r;
* a node with r <= ``rmin`` is a leaf: still a segment, loaded by the terminal
  resistance ``settings.tree_terminal_resistance`` [dyn s cm^-5]; every other
  node is loaded by its daughters (p + 1, q) and (p, q + 1) in parallel;
* the impedance depends on r only, so it is computed once per distinct (p, q).

Each segment is a linearised Womersley tube with the Pries in-vivo apparent
viscosity (plasma viscosity ``settings.viscosity``, hematocrit term 1), the
compliance D = 3A/(2 Eh/r) of the wall law of :mod:`~hemolib.simulator.wall`
and the density ``settings.density``. The input impedance of a segment with
load Z_L is

    Z = (i sin(kappa)/g + cos(kappa) Z_L) / (cos(kappa) + i g sin(kappa) Z_L),

with g = sqrt(DA/rho) phi(w), c = sqrt(A/(D rho)) phi(w), kappa = omega l/c and
the Womersley factor phi of the Womersley number w = r sqrt(omega/nu); at
omega = 0 it is the Poiseuille resistance 8 mu l/(pi r^4) plus Z_L.
The root impedance is stored non-dimensional, Z~ = Z q_c/(rho g L_r), at the
M/2 + 1 harmonics j = 0..M/2 of the period (M = ``settings.steps_per_period``),
and turned into the admittance impulse response y_m on the solver's time grid
t~_m = m k by an inverse FFT; the outlet convolves the pressure with it.

Two quirks of the reference simulator are reproduced by default:

* ``settings.tree_frequency = "nondimensional"``: the angular frequency in the
  tree is the non-dimensional omega_j = 2 pi j/(T/time_scale) = 2 pi j/9,
  although radii, lengths and viscosity are dimensional; ``"physical"`` uses
  2 pi j/T [1/s];
* ``settings.pries_single_precision``: the constants of the Pries law are
  single-precision literals in the reference (a relative effect of about 3e-8).

``settings.max_tree_generations`` caps the depth p + q of a tree. The impedance
recursion runs in a numba kernel: a bottom-up sweep over the distinct nodes for
each block of frequencies, propagating input admittances in real arithmetic
that vectorises over the block (sine, cosine and expm1 of
:mod:`hemolib.simulator.vecmath`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import ParameterError, SettingsError
from . import vecmath
from .settings import SolverSettings
from .wall import stiffness

PRIES_CONSTANTS = (3.2, 0.085, 2.44, 0.06, 0.645, 1.1)
"""Constants of the Pries law that the reference writes as single-precision literals:
eta_0.45 offset and divisor 3.2, decay rates 0.085 and 0.06, amplitude 2.44,
exponent 0.645 and diameter offset 1.1 [um]."""

_SQRT_HALF = math.sqrt(0.5)
_KERNEL = dict(cache=True, inline="always", error_model="numpy")


@dataclass(frozen=True)
class TreeParameters:
    """Shape parameters of a structured tree.

    Attributes
    ----------
    alpha, beta : float
        Radius scale factors of the two daughters, each in (0, 1) [1].
    lrr : float
        Length-to-radius ratio of every segment, > 0 [1].
    rmin : float
        Radius at and below which a segment is a leaf, > 0 [cm].

    Raises
    ------
    ParameterError
        If a value is not finite or out of its range.
    """

    alpha: float
    beta: float
    lrr: float
    rmin: float

    def __post_init__(self) -> None:
        for name in ("alpha", "beta", "lrr", "rmin"):
            _check_finite(f"tree parameter {name}", getattr(self, name))
        for name in ("alpha", "beta"):
            value = getattr(self, name)
            if not 0.0 < value < 1.0:
                raise ParameterError(
                    f"tree parameter {name} = {value!r} must lie in the open interval (0, 1): "
                    "daughter radii must be smaller than the parent radius (the study samples "
                    "alpha in [0.75, 0.88] and beta in [0.60, 0.72])")
        if self.lrr <= 0.0:
            raise ParameterError(
                f"tree parameter lrr = {self.lrr!r} must be > 0 (the study samples it in [15, 60])")
        if self.rmin <= 0.0:
            raise ParameterError(
                f"tree parameter rmin = {self.rmin!r} cm must be > 0: it ends the tree "
                "(the study samples it in [0.001, 0.01] cm)")


@dataclass(frozen=True, eq=False)
class StructuredTree:
    """Input impedance and admittance kernel of one structured tree.

    Attributes
    ----------
    root_radius : float
        Radius of the root segment [cm].
    parameters : TreeParameters
        Shape parameters of the tree.
    omega : numpy.ndarray
        (M/2 + 1,) angular frequencies used inside the tree: non-dimensional
        2 pi j/(T/time_scale) or physical 2 pi j/T [1/s], as
        ``settings.tree_frequency`` says.
    frequency : numpy.ndarray
        (M/2 + 1,) physical frequencies j/T [Hz] of the harmonics.
    impedance : numpy.ndarray
        (M/2 + 1,) complex non-dimensional input impedance Z~(omega_j) [rho g L_r/q_c].
    kernel : numpy.ndarray
        (M,) non-dimensional admittance impulse response y_m at t~_m = m k
        [q_c/(rho g L_r) per time unit L_r^3/q_c]; k * sum(kernel) = 1/Z~(0).
    n_nodes : int
        Number of distinct (p, q) nodes, leaves included.
    max_generation : int
        Largest p + q over the nodes (the root is generation 0).
    settings : SolverSettings
        The settings the tree was computed with.
    """

    root_radius: float
    parameters: TreeParameters
    omega: np.ndarray
    frequency: np.ndarray
    impedance: np.ndarray
    kernel: np.ndarray
    n_nodes: int
    max_generation: int
    settings: SolverSettings

    @property
    def impedance_physical(self) -> np.ndarray:
        """(M/2 + 1,) complex input impedance [dyn s cm^-5] = Z~ rho g L_r/q_c."""
        return self.impedance * (self.settings.pressure_scale / self.settings.flow_scale)

    @property
    def resistance(self) -> float:
        """Non-dimensional zero-frequency resistance Z~(0) [rho g L_r/q_c]."""
        return float(self.impedance[0].real)

    @property
    def zero_frequency_admittance(self) -> float:
        """Non-dimensional zero-frequency admittance 1/Z~(0) [q_c/(rho g L_r)]."""
        return 1.0 / self.resistance

    @property
    def y0(self) -> float:
        """First kernel value y_0, the weight of the newest pressure in the outlet convolution."""
        return float(self.kernel[0])


@dataclass(frozen=True)
class _Topology:
    """Distinct nodes of a tree, ordered so that daughters precede their parent.

    Attributes
    ----------
    p, q : numpy.ndarray
        (n,) branching counts of each node; the root (0, 0) is last.
    radius : numpy.ndarray
        (n,) radii [cm].
    daughters : numpy.ndarray
        (n, 2) indices of the daughters (p + 1, q) and (p, q + 1), -1 for leaves.
    """

    p: np.ndarray
    q: np.ndarray
    radius: np.ndarray
    daughters: np.ndarray


# Validation ---------------------------------------------------------------------------


def _check_finite(what: str, value: float) -> None:
    """Raise :class:`ParameterError` unless ``value`` is a finite real number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(f"{what} = {value!r} must be a real number")
    if not math.isfinite(value):
        raise ParameterError(f"{what} = {value!r} must be finite")


def _check_tree(root_radius: float, parameters: TreeParameters, settings: SolverSettings) -> None:
    """Check the root radius against the tree parameters, the depth and the frequency grid."""
    _check_finite("tree root radius", root_radius)
    if root_radius <= 0.0:
        raise ParameterError(f"tree root radius = {root_radius!r} cm must be > 0")
    if not parameters.rmin < root_radius:
        raise ParameterError(
            f"tree parameter rmin = {parameters.rmin!r} cm must be smaller than the root radius "
            f"{root_radius!r} cm, otherwise the tree has no branches; decrease rmin")
    generations = tree_generations(root_radius, parameters)
    if generations > settings.max_tree_generations:
        raise ParameterError(
            f"a tree with root radius {root_radius!r} cm, alpha = {parameters.alpha!r}, "
            f"beta = {parameters.beta!r} and rmin = {parameters.rmin!r} cm has {generations} "
            f"generations, more than settings.max_tree_generations = "
            f"{settings.max_tree_generations}; increase rmin, decrease alpha or beta, or raise "
            "settings.max_tree_generations")
    if settings.steps_per_period % 2:
        raise SettingsError(
            f"settings.steps_per_period = {settings.steps_per_period} must be even for the "
            "structured-tree frequency grid j = 0..M/2")


def _check_segments(radius: np.ndarray, wall: np.ndarray, k: tuple[float, float, float],
                    settings: SolverSettings) -> None:
    """Check that the Pries law and the wall law are defined on every segment."""
    offset = _pries_constants(settings)[5]
    smallest = float(radius.min())
    if not 2.0e4 * smallest > offset:
        raise ParameterError(
            f"the smallest tree segment has radius {smallest!r} cm, at or below the "
            f"{offset / 2.0e4!r} cm where the Pries viscosity law is singular; increase rmin")
    bad = ~(np.isfinite(wall) & (wall > 0.0))
    if bad.any():
        r = float(radius[bad][0])
        raise ParameterError(
            f"wall stiffness k1 exp(k2 r) + k3 = {float(wall[bad][0])!r} dyn/cm^2 at tree radius "
            f"{r!r} cm (k1, k2, k3 = {k}) must be positive and finite; choose k1, k3 > 0")


# Geometry and segment properties ------------------------------------------------------


def segment_radius(root_radius: float, parameters: TreeParameters, p: int, q: int) -> float:
    """Radius r = alpha^p beta^q r_root [cm] of node (p, q)."""
    return root_radius * parameters.alpha**p * parameters.beta**q


def tree_generations(root_radius: float, parameters: TreeParameters) -> int:
    """Largest generation p + q of a tree (leaves included), without building it.

    The deepest leaf lies on the branch of the larger scale factor, so this is
    one more than the largest n with max(alpha, beta)^n r_root > rmin.

    Parameters
    ----------
    root_radius : float
        Radius of the root segment [cm], larger than ``parameters.rmin``.
    parameters : TreeParameters
        Shape parameters of the tree.
    """
    along_alpha = parameters.alpha >= parameters.beta
    scale = max(parameters.alpha, parameters.beta)

    def internal(n: int) -> bool:
        p, q = (n, 0) if along_alpha else (0, n)
        return segment_radius(root_radius, parameters, p, q) > parameters.rmin

    n = max(int(math.log(parameters.rmin / root_radius) / math.log(scale)) - 1, 0)
    while n > 0 and not internal(n):
        n -= 1
    while internal(n + 1):
        n += 1
    return n + 1


def _topology(root_radius: float, parameters: TreeParameters) -> _Topology:
    """Enumerate the distinct (p, q) nodes of a tree, deepest generation first."""
    internal = set()
    q = 0
    while segment_radius(root_radius, parameters, 0, q) > parameters.rmin:
        p = 0
        while segment_radius(root_radius, parameters, p, q) > parameters.rmin:
            internal.add((p, q))
            p += 1
        q += 1
    leaves = {child for p, q in internal for child in ((p + 1, q), (p, q + 1))} - internal
    nodes = sorted(internal | leaves, key=lambda pq: (-(pq[0] + pq[1]), pq[0]))
    index = {pq: i for i, pq in enumerate(nodes)}
    daughters = np.full((len(nodes), 2), -1, dtype=np.int64)
    for (p, q), i in index.items():
        if (p, q) in internal:
            daughters[i] = index[(p + 1, q)], index[(p, q + 1)]
    p_arr = np.array([pq[0] for pq in nodes], dtype=np.int64)
    q_arr = np.array([pq[1] for pq in nodes], dtype=np.int64)
    radius = np.array([segment_radius(root_radius, parameters, p, q) for p, q in nodes])
    return _Topology(p_arr, q_arr, radius, daughters)


def _pries_constants(settings: SolverSettings) -> tuple[float, ...]:
    """:data:`PRIES_CONSTANTS`, rounded to single precision if the settings ask for it."""
    if settings.pries_single_precision:
        return tuple(float(np.float32(c)) for c in PRIES_CONSTANTS)
    return PRIES_CONSTANTS


def apparent_viscosity(radius: float | np.ndarray, settings: SolverSettings) -> float | np.ndarray:
    """Pries in-vivo apparent viscosity mu_eff [g/(cm s)] of a segment.

    With the diameter d = 2 r 10^4 [um],
    eta = 3.2 + 6 exp(-0.085 d) - 2.44 exp(-0.06 d^0.645),
    mu_rel = (1 + (eta - 1) s) s with s = (d/(d - 1.1))^2 (hematocrit term 1),
    and mu_eff = mu_pl mu_rel/3.2 with mu_pl = ``settings.viscosity``.

    Parameters
    ----------
    radius : float or numpy.ndarray
        Segment radius [cm], above 0.55e-4 cm.
    settings : SolverSettings
        Supplies the plasma viscosity and ``pries_single_precision``.
    """
    eta_offset, decay1, amplitude, decay2, exponent, d_offset = _pries_constants(settings)
    d = 2.0e4 * radius
    eta = eta_offset + 6.0 * np.exp(-decay1 * d) - amplitude * np.exp(-decay2 * d**exponent)
    s = (d / (d - d_offset)) ** 2
    return settings.viscosity * (1.0 + (eta - 1.0) * s) * s / eta_offset


def angular_frequencies(settings: SolverSettings) -> np.ndarray:
    """(M/2 + 1,) angular frequencies 2 pi j/T_tree used inside the tree.

    T_tree is the non-dimensional period T/time_scale if
    ``settings.tree_frequency == "nondimensional"`` (the reference) and the
    period T [s] if it is ``"physical"`` (then omega is in 1/s).
    """
    period = settings.period
    if settings.tree_frequency == "nondimensional":
        period = settings.period / settings.time_scale
    return 2.0 * np.pi * np.arange(settings.steps_per_period // 2 + 1) / period


# Impedance kernel ---------------------------------------------------------------------

FREQUENCY_BLOCK = 64
"""Frequencies of one block of the impedance kernel: the input admittances of every node at
a block's frequencies are kept (2 x nodes x block floats, at most about 700 kB)."""


@njit(**_KERNEL)
def _sqrt_upper(a, b):
    """Principal square root (re, im) of a + ib for b >= 0, and |a + ib|."""
    modulus = math.sqrt(a * a + b * b)
    re = math.sqrt(0.5 * (modulus + a))
    return re, 0.5 * b / re, modulus


@njit(**_KERNEL)
def _womersley_factor(w, inv_w):
    """Womersley factor phi(w) = (re, im) and |phi|^2 for w > 0 (MODEL.md 8.3).

    phi = sqrt(1 - (2/(sqrt(i) w))(1 + 1/(2w))) for w > 3, sqrt(i w^2/8 + w^4/48)
    for w <= 2 and the linear blend (3 - w) phi_low + (w - 2) phi_high between.
    Both branches are evaluated and one selected, so that loops over w vectorise
    (the branch not taken may be non-finite).
    """
    b = 2.0 * inv_w * (1.0 + 0.5 * inv_w) * _SQRT_HALF
    high_re, high_im, high_abs2 = _sqrt_upper(1.0 - b, b)
    w2 = w * w
    low_re, low_im, low_abs2 = _sqrt_upper(w2 * w2 / 48.0, 0.125 * w2)
    mid_re = (3.0 - w) * low_re + (w - 2.0) * high_re
    mid_im = (3.0 - w) * low_im + (w - 2.0) * high_im
    if w > 3.0:
        return high_re, high_im, high_abs2
    if w > 2.0:
        return mid_re, mid_im, mid_re * mid_re + mid_im * mid_im
    return low_re, low_im, low_abs2


@njit(**_KERNEL)
def _segment_admittance(omega, sqrt_omega, w_coef, inv_w_coef, kappa_coef, g_coef, yl_re, yl_im):
    """Input admittance 1/Z = (re, im) of one segment at omega > 0 given its load admittance.

    With c = cos(kappa), s = sin(kappa): Y = g (c Y_L + i g s)/(i s Y_L + g c),
    the reciprocal of the segment impedance of MODEL.md 8.3, in real arithmetic.
    """
    phi_re, phi_im, phi_abs2 = _womersley_factor(w_coef * sqrt_omega, inv_w_coef / sqrt_omega)
    # kappa = omega l/(sqrt(A/(D rho)) phi) = (omega l/sqrt(A/(D rho))) conj(phi)/|phi|^2
    scale = omega * kappa_coef / phi_abs2
    u = vecmath.expm1(-scale * phi_im)
    inv_e = 1.0 / (1.0 + u)
    cosh = 0.5 * (1.0 + u + inv_e)
    sinh = 0.5 * u * (1.0 + inv_e)
    sin_x, cos_x = vecmath.sincos(scale * phi_re)
    # i sin(kappa) = (is_re, is_im), cos(kappa) = (c_re, c_im), g = (g_re, g_im)
    is_re, is_im = -cos_x * sinh, sin_x * cosh
    c_re, c_im = cos_x * cosh, -sin_x * sinh
    g_re, g_im = g_coef * phi_re, g_coef * phi_im
    t_re = c_re * yl_re - c_im * yl_im + g_re * is_re - g_im * is_im
    t_im = c_re * yl_im + c_im * yl_re + g_re * is_im + g_im * is_re
    num_re, num_im = g_re * t_re - g_im * t_im, g_re * t_im + g_im * t_re
    den_re = is_re * yl_re - is_im * yl_im + g_re * c_re - g_im * c_im
    den_im = is_re * yl_im + is_im * yl_re + g_re * c_im + g_im * c_re
    inv = 1.0 / (den_re * den_re + den_im * den_im)
    return (num_re * den_re + num_im * den_im) * inv, (num_im * den_re - num_re * den_im) * inv


@njit(cache=True, error_model="numpy")
def _impedance_kernel(omega, w_coef, kappa_coef, g_coef, poiseuille, daughters, z_leaf):
    """Dimensional root input impedance [dyn s cm^-5] at each angular frequency.

    The nodes are swept bottom-up; the input admittance of a node is computed
    from the load admittance of its daughters (their sum) or of the terminal
    resistance. The frequencies go in blocks of :data:`FREQUENCY_BLOCK`, the loop
    over a block's frequencies innermost, which vectorises; at omega = 0 the
    segments are Poiseuille resistances.

    Parameters
    ----------
    omega : (F,) float64
        Angular frequencies (units as ``settings.tree_frequency``), omega >= 0.
    w_coef : (n,) float64
        r/sqrt(nu_eff) per node, so that w = w_coef sqrt(omega).
    kappa_coef : (n,) float64
        l/sqrt(A/(D rho)) per node, so that kappa = omega kappa_coef/phi.
    g_coef : (n,) float64
        sqrt(D A/rho) per node, so that g = g_coef phi.
    poiseuille : (n,) float64
        Poiseuille resistance 8 mu_eff l/(pi r^4) per node [dyn s cm^-5].
    daughters : (n, 2) int64
        Daughter indices (-1 for leaves); daughters precede parents, root last.
    z_leaf : float
        Terminal resistance at the leaves [dyn s cm^-5].
    """
    n = w_coef.size
    z = np.empty(omega.size, dtype=np.complex128)
    y_leaf = 1.0 / z_leaf
    y_re = np.empty((n, FREQUENCY_BLOCK))
    y_im = np.empty((n, FREQUENCY_BLOCK))
    sqrt_omega = np.empty(FREQUENCY_BLOCK)
    for start in range(0, omega.size, FREQUENCY_BLOCK):
        size = min(FREQUENCY_BLOCK, omega.size - start)
        for t in range(size):
            sqrt_omega[t] = math.sqrt(omega[start + t])
        for i in range(n):  # (omega = 0 gives NaN here, replaced below)
            d1, d2 = daughters[i, 0], daughters[i, 1]
            wc, kc, gc = w_coef[i], kappa_coef[i], g_coef[i]
            inv_wc = 1.0 / wc
            if d1 < 0:
                for t in range(size):
                    y_re[i, t], y_im[i, t] = _segment_admittance(
                        omega[start + t], sqrt_omega[t], wc, inv_wc, kc, gc, y_leaf, 0.0)
            else:
                for t in range(size):
                    y_re[i, t], y_im[i, t] = _segment_admittance(
                        omega[start + t], sqrt_omega[t], wc, inv_wc, kc, gc,
                        y_re[d1, t] + y_re[d2, t], y_im[d1, t] + y_im[d2, t])
        for t in range(size):
            z[start + t] = 1.0 / complex(y_re[n - 1, t], y_im[n - 1, t])
    for j in range(omega.size):
        if omega[j] == 0.0:  # Poiseuille resistances
            for i in range(n):
                d1 = daughters[i, 0]
                y_load = y_leaf if d1 < 0 else y_re[d1, 0] + y_re[daughters[i, 1], 0]
                y_re[i, 0] = 1.0 / (poiseuille[i] + 1.0 / y_load)
            z[j] = 1.0 / y_re[n - 1, 0]
    return z


def _nondimensional_impedance(topology: _Topology, parameters: TreeParameters, k1: float,
                              k2: float, k3: float, settings: SolverSettings) -> np.ndarray:
    """Non-dimensional root impedance Z~(omega_j), j = 0..M/2, of a checked topology."""
    r = topology.radius
    wall = stiffness(r, k1, k2, k3)
    _check_segments(r, wall, (k1, k2, k3), settings)
    rho = settings.density
    length = parameters.lrr * r
    area = np.pi * r**2
    mu = apparent_viscosity(r, settings)
    compliance = 3.0 * area / (2.0 * wall)
    z = _impedance_kernel(
        angular_frequencies(settings),
        r / np.sqrt(mu / rho),
        length / np.sqrt(area / (compliance * rho)),
        np.sqrt(compliance * area / rho),
        8.0 * mu * length / (area * r**2),
        topology.daughters,
        float(settings.tree_terminal_resistance))
    return z * (settings.flow_scale / settings.pressure_scale)


def _checked_topology(root_radius: float, parameters: TreeParameters,
                      settings: SolverSettings) -> _Topology:
    """Validate the tree and enumerate its nodes."""
    _check_tree(root_radius, parameters, settings)
    return _topology(float(root_radius), parameters)


def _check_stiffness(k1: float, k2: float, k3: float) -> None:
    """Raise :class:`ParameterError` for non-finite stiffness coefficients."""
    for name, value in (("k1", k1), ("k2", k2), ("k3", k3)):
        _check_finite(f"stiffness coefficient {name}", value)


# Public interface ---------------------------------------------------------------------


def tree_impedance(root_radius: float, parameters: TreeParameters, k1: float, k2: float,
                   k3: float, settings: SolverSettings) -> np.ndarray:
    """Non-dimensional input impedance Z~(omega_j), j = 0..M/2, of a structured tree.

    Parameters
    ----------
    root_radius : float
        Radius of the root segment [cm].
    parameters : TreeParameters
        Shape parameters of the tree.
    k1, k3 : float
        Wall stiffness coefficients [dyn/cm^2], Eh/r = k1 exp(k2 r) + k3.
    k2 : float
        Wall stiffness decay rate [1/cm].
    settings : SolverSettings
        Density, plasma viscosity, scales, period, M and the tree switches.

    Returns
    -------
    numpy.ndarray
        (M/2 + 1,) complex impedance [rho g L_r/q_c].

    Raises
    ------
    ParameterError
        For invalid or non-finite values, or a tree deeper than
        ``settings.max_tree_generations``.
    """
    _check_stiffness(k1, k2, k3)
    topology = _checked_topology(root_radius, parameters, settings)
    return _nondimensional_impedance(topology, parameters, k1, k2, k3, settings)


def admittance_kernel(impedance: np.ndarray, settings: SolverSettings) -> np.ndarray:
    """Admittance impulse response y_m, m = 0..M-1, from Z~(omega_j), j = 0..M/2.

    The admittance is laid out in FFT order, Y_j = 1/Z~_j for j < M/2 and
    Y_{M-j} = 1/conj(Z~_j) for 0 < j <= M/2, and y = M Re(ifft(Y))/T~ with the
    non-dimensional period T~ = T/time_scale (MODEL.md 8.4).

    Parameters
    ----------
    impedance : numpy.ndarray
        (M/2 + 1,) complex non-dimensional impedance.
    settings : SolverSettings
        Supplies M, the period and the time scale.

    Returns
    -------
    numpy.ndarray
        (M,) kernel, non-dimensional; settings.time_step * sum(y) = 1/Z~(0).
    """
    m = settings.steps_per_period
    half = m // 2
    spectrum = np.empty(m, dtype=np.complex128)
    spectrum[:half] = 1.0 / impedance[:half]
    spectrum[half] = 1.0 / np.conj(impedance[half])
    spectrum[half + 1:] = 1.0 / np.conj(impedance[1:half][::-1])
    return m * np.fft.ifft(spectrum).real / (settings.period / settings.time_scale)


def structured_tree(root_radius: float, parameters: TreeParameters, k1: float, k2: float,
                    k3: float, settings: SolverSettings) -> StructuredTree:
    """Build a structured tree: its input impedance and admittance kernel.

    Parameters
    ----------
    root_radius : float
        Radius of the root segment [cm], the outlet radius of the terminal vessel.
    parameters : TreeParameters
        Shape parameters of the tree.
    k1, k3 : float
        Wall stiffness coefficients [dyn/cm^2], Eh/r = k1 exp(k2 r) + k3.
    k2 : float
        Wall stiffness decay rate [1/cm].
    settings : SolverSettings
        Density, plasma viscosity, scales, period, M and the tree switches
        ``tree_terminal_resistance``, ``tree_frequency``,
        ``pries_single_precision`` and ``max_tree_generations``.

    Raises
    ------
    ParameterError
        For invalid or non-finite values, or a tree deeper than
        ``settings.max_tree_generations``.

    Examples
    --------
    >>> from hemolib.simulator.settings import preset
    >>> tree = structured_tree(0.9, TreeParameters(0.804578, 0.63896, 33.5353, 0.00943627),
    ...                        7.10651e7, -25.764, 211734.0, preset("structured-tree"))
    >>> tree.n_nodes, tree.max_generation, round(tree.resistance, 3)
    (143, 21, 6.933)
    """
    _check_stiffness(k1, k2, k3)
    topology = _checked_topology(root_radius, parameters, settings)
    impedance = _nondimensional_impedance(topology, parameters, k1, k2, k3, settings)
    harmonics = np.arange(settings.steps_per_period // 2 + 1)
    arrays = (angular_frequencies(settings), harmonics / settings.period, impedance,
              admittance_kernel(impedance, settings))
    for array in arrays:
        array.setflags(write=False)
    return StructuredTree(
        root_radius=float(root_radius), parameters=parameters, omega=arrays[0],
        frequency=arrays[1], impedance=arrays[2], kernel=arrays[3],
        n_nodes=int(topology.radius.size),
        max_generation=int((topology.p + topology.q).max()), settings=settings)


def poiseuille_resistance(root_radius: float, parameters: TreeParameters,
                          settings: SolverSettings) -> float:
    """Non-dimensional zero-frequency resistance of a tree by direct recursion.

    R(p, q) = 8 mu_eff l/(pi r^4) + R_L with R_L the terminal resistance at a
    leaf and 1/(1/R(p + 1, q) + 1/R(p, q + 1)) otherwise, memoised per (p, q)
    (the unmemoised recursion visits every one of the exponentially many
    segments). It is independent of the impedance kernel and equals Z~(0).

    Parameters
    ----------
    root_radius : float
        Radius of the root segment [cm].
    parameters : TreeParameters
        Shape parameters of the tree.
    settings : SolverSettings
        Viscosity, terminal resistance and scales.

    Returns
    -------
    float
        Resistance [rho g L_r/q_c].
    """
    _check_tree(root_radius, parameters, settings)

    @functools.lru_cache(maxsize=None)
    def resistance(p: int, q: int) -> float:
        r = segment_radius(root_radius, parameters, p, q)
        segment = 8.0 * float(apparent_viscosity(r, settings)) * parameters.lrr * r / (math.pi * r**4)
        if r <= parameters.rmin:
            return segment + settings.tree_terminal_resistance
        return segment + 1.0 / (1.0 / resistance(p + 1, q) + 1.0 / resistance(p, q + 1))

    return resistance(0, 0) * settings.flow_scale / settings.pressure_scale
