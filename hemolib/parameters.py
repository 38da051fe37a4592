"""Parameter spaces of the two models: names, units, bounds and coordinates.

Three coordinate systems are used:

* natural units (what :func:`hemolib.simulate` takes): k1, k3 [dyn/cm^2],
  k2 [1/cm], Windkessel Rp, Rd, CT non-dimensional, tree alpha, beta, lrr
  dimensionless and rmin [cm];
* the PCE coordinates theta' = (ln k1, k2, ln k3, ...): log of the log-scaled
  parameters, the others unchanged; the emulator and the profile likelihood
  work here;
* the Legendre box u in [-1, 1]^P, the affine image of the theta' bounds.

Sampling is uniform in theta', so k1 and k3 are log-uniform.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
from scipy.stats import qmc

from .errors import BoundsError, ParameterError, SettingsError

MODELS = ("windkessel", "structured-tree")


def unit_text(unit: str) -> str:
    """A unit of :class:`ParameterSpace` as a reader says it.

    ``"1"`` -> ``"dimensionless"``, ``"1 (x 9.66e-4 cm^5/dyn)"`` ->
    ``"non-dimensional, x 9.66e-4 cm^5/dyn"``; physical units are unchanged.
    """
    if unit == "1":
        return "dimensionless"
    if unit.startswith("1 (") and unit.endswith(")"):
        return f"non-dimensional, {unit[3:-1]}"
    return unit


def with_unit(value: float, unit: str) -> str:
    """``5, "1 (x 9.66e-4 cm^5/dyn)"`` -> ``"5 (non-dimensional, x 9.66e-4 cm^5/dyn)"``;
    ``5e8, "g cm^-1 s^-2"`` -> ``"5e+08 g cm^-1 s^-2"``."""
    text = unit_text(unit)
    return f"{value:g} {text}" if text == unit else f"{value:g} ({text})"


def check_model(model: str) -> str:
    """Validate a model name and return it."""
    if model not in MODELS:
        raise SettingsError(f"unknown model {model!r}; choose one of {MODELS}")
    return model


@dataclass(frozen=True)
class ParameterSpace:
    """Names, units and bounds of a model's parameters.

    Attributes
    ----------
    model : str
        ``"windkessel"`` or ``"structured-tree"``.
    names : tuple of str
        Parameter names in column order.
    units : tuple of str
        Unit of each parameter in natural units: ``"1"`` for a pure number,
        ``"1 (x scale)"`` for a non-dimensional value of that scale (see
        :func:`unit_text`).
    lower, upper : tuple of float
        Sampling bounds in natural units.
    log_scaled : tuple of bool
        Whether a parameter is sampled (and emulated) in log scale.
    descriptions : tuple of str
        One-line meaning of each parameter.
    """

    model: str
    names: tuple[str, ...]
    units: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    log_scaled: tuple[bool, ...]
    descriptions: tuple[str, ...]

    @property
    def dim(self) -> int:
        """Number of parameters P."""
        return len(self.names)

    @property
    def bounds(self) -> np.ndarray:
        """(P, 2) natural-unit bounds."""
        return np.column_stack([self.lower, self.upper])

    @property
    def theta_bounds(self) -> np.ndarray:
        """(P, 2) bounds in PCE coordinates theta'."""
        return self.to_theta(self.bounds.T).T

    def index(self, name: str) -> int:
        """Column of parameter ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ParameterError(f"{self.model} has no parameter {name!r}; "
                                 f"parameters are {', '.join(self.names)}") from None

    # coordinates -----------------------------------------------------------------

    def to_theta(self, params: np.ndarray) -> np.ndarray:
        """Natural units -> theta' (log of the log-scaled columns); shape (..., P)."""
        params = np.asarray(params, dtype=float)
        out = params.copy()
        logs = np.array(self.log_scaled)
        out[..., logs] = np.log(params[..., logs])
        return out

    def from_theta(self, theta: np.ndarray) -> np.ndarray:
        """theta' -> natural units; shape (..., P)."""
        theta = np.asarray(theta, dtype=float)
        out = theta.copy()
        logs = np.array(self.log_scaled)
        out[..., logs] = np.exp(theta[..., logs])
        return out

    def theta_to_unit(self, theta: np.ndarray) -> np.ndarray:
        """theta' -> the Legendre box [-1, 1]^P."""
        lo, hi = self.theta_bounds.T
        return 2.0 * (np.asarray(theta, dtype=float) - lo) / (hi - lo) - 1.0

    def unit_to_theta(self, u: np.ndarray) -> np.ndarray:
        """The Legendre box [-1, 1]^P -> theta'."""
        lo, hi = self.theta_bounds.T
        return lo + 0.5 * (np.asarray(u, dtype=float) + 1.0) * (hi - lo)

    def to_unit(self, params: np.ndarray) -> np.ndarray:
        """Natural units -> the Legendre box [-1, 1]^P."""
        return self.theta_to_unit(self.to_theta(params))

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """The Legendre box [-1, 1]^P -> natural units."""
        return self.from_theta(self.unit_to_theta(u))

    # sampling and validation ---------------------------------------------------

    def sample(self, n: int, seed: int) -> np.ndarray:
        """Latin-hypercube design of ``n`` points, uniform in theta' (natural units).

        Parameters
        ----------
        n : int
            Number of samples.
        seed : int
            Seed of :class:`scipy.stats.qmc.LatinHypercube`; the same seed gives
            the same design.

        Returns
        -------
        numpy.ndarray
            (n, P) parameters in natural units.
        """
        if n < 1:
            raise ParameterError(f"sample size n = {n} must be at least 1")
        unit = qmc.LatinHypercube(d=self.dim, seed=np.random.default_rng(seed)).random(n)
        return self.from_unit(2.0 * unit - 1.0)

    def as_dict(self, row: np.ndarray) -> dict[str, float]:
        """One parameter row as a name -> value mapping."""
        row = np.asarray(row, dtype=float)
        if row.shape != (self.dim,):
            raise ParameterError(f"expected {self.dim} values ({', '.join(self.names)}), "
                                 f"got shape {row.shape}")
        return dict(zip(self.names, row.tolist()))

    def validate(self, params: Mapping[str, float], check_bounds: bool = True) -> np.ndarray:
        """Check a parameter mapping and return it as a row in column order.

        Raises
        ------
        ParameterError
            For unknown or missing names and non-finite values; a
            :class:`~hemolib.errors.BoundsError` for values outside the
            sampling bounds when ``check_bounds`` is true.
        """
        if not isinstance(params, Mapping):
            raise ParameterError(f"parameters must be a mapping of name -> value, got "
                                 f"{type(params).__name__}")
        unknown = sorted(set(params) - set(self.names))
        missing = [n for n in self.names if n not in params]
        if unknown or missing:
            raise ParameterError(
                f"{self.model} parameters are {', '.join(self.names)}; "
                + (f"unknown: {', '.join(unknown)}" if unknown else "")
                + ("; " if unknown and missing else "")
                + (f"missing: {', '.join(missing)}" if missing else ""))
        row = np.empty(self.dim)
        for i, name in enumerate(self.names):
            try:
                value = float(params[name])
            except (TypeError, ValueError):
                raise ParameterError(f"parameter {name} = {params[name]!r} is not a number") from None
            if not np.isfinite(value):
                raise ParameterError(f"parameter {name} = {value} must be finite")
            if check_bounds and not self.lower[i] <= value <= self.upper[i]:
                raise BoundsError(
                    f"parameter {name} = {with_unit(value, self.units[i])} is outside the sampling "
                    f"bounds [{self.lower[i]:g}, {self.upper[i]:g}]")
            row[i] = value
        return row


_STIFFNESS = (
    ("k1", "g cm^-1 s^-2", 1e6, 1e8, True, "stiffness amplitude in Eh/r0 = k1 exp(k2 r0) + k3"),
    ("k2", "cm^-1", -30.0, -10.0, False, "stiffness decay rate with radius"),
)

_SPACES = {
    "windkessel": _STIFFNESS + (
        ("k3", "g cm^-1 s^-2", 3e4, 5e5, True, "large-radius stiffness offset"),
        ("Rp1", "1 (x 103.5 dyn s cm^-5)", 0.5, 10.0, False, "LPA proximal resistance"),
        ("Rp2", "1 (x 103.5 dyn s cm^-5)", 0.5, 10.0, False, "RPA proximal resistance"),
        ("Rd1", "1 (x 103.5 dyn s cm^-5)", 0.8, 20.0, False, "LPA distal resistance"),
        ("Rd2", "1 (x 103.5 dyn s cm^-5)", 0.8, 20.0, False, "RPA distal resistance"),
        ("CT1", "1 (x 9.66e-4 cm^5/dyn)", 1e-5, 1.2, False, "LPA compliance"),
        ("CT2", "1 (x 9.66e-4 cm^5/dyn)", 1e-5, 1.2, False, "RPA compliance"),
    ),
    "structured-tree": _STIFFNESS + (
        ("k3", "g cm^-1 s^-2", 1e5, 8e5, True, "large-radius stiffness offset"),
        ("alpha", "1", 0.75, 0.88, False, "radius scaling of the larger daughter"),
        ("beta", "1", 0.60, 0.72, False, "radius scaling of the smaller daughter"),
        ("lrr", "1", 15.0, 60.0, False, "length-to-radius ratio of tree segments"),
        ("rmin", "cm", 0.001, 0.01, False, "radius at which the tree is cut off"),
    ),
}


def parameter_space(model: str) -> ParameterSpace:
    """The parameter space of ``model`` (``"windkessel"`` or ``"structured-tree"``).

    Examples
    --------
    >>> space = parameter_space("windkessel")
    >>> space.names[:3]
    ('k1', 'k2', 'k3')
    """
    rows = _SPACES[check_model(model)]
    names, units, lower, upper, logs, descriptions = zip(*rows)
    return ParameterSpace(model, names, units, lower, upper, logs, descriptions)
