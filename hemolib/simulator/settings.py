"""Solver settings: every constant and every reference quirk as a named field.

The presets reproduce the two published reference simulators (Windkessel and
structured tree). Each deviation of the reference from textbook physics is a
field whose docstring says what the reference does, so a physically
consistent variant is a :func:`dataclasses.replace` away.

Presets (see :func:`preset`):

``"windkessel"``
    The Windkessel reference model with accelerated convergence (lumped
    initial state, Anderson mixing, the last tested cycle as output; default).
``"windkessel-reference"``
    The Windkessel reference simulator, step by step: initial state at rest,
    plain cycles until the periodic test passes, then one more output cycle.
``"structured-tree"``
    The structured-tree reference model with accelerated convergence and the
    partitioned (FFT) outlet convolution (default).
``"structured-tree-reference"``
    The structured-tree reference simulator, step by step.
``"structured-tree-physical"``
    As ``"structured-tree"`` but physically consistent where the reference is
    not: physical angular frequency inside the tree, convolution memory from the
    first step and a zero inflow sample at the cycle boundary.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal, Mapping

import numpy as np

from ..errors import SettingsError

MMHG = 1333.22
"""Conversion factor used by the reference: 1 mmHg = 1333.22 dyn/cm^2."""


@dataclass(frozen=True)
class SolverSettings:
    """All constants and switches of the 1D network solver.

    Attributes
    ----------
    name : str
        Name of the preset these settings derive from (recorded in manifests).
    density : float
        Blood density rho [g/cm^3]. Windkessel reference 1.055, structured tree 1.057.
    viscosity : float
        Blood viscosity mu [g/(cm s)]. Windkessel 0.049, structured tree 0.032
        (also the plasma viscosity of the Pries law inside the trees).
    gravity : float
        Gravitational acceleration g [cm/s^2], used only to build the pressure
        scale rho*g*L_r.
    length_scale : float
        Length scale L_r [cm] of the non-dimensionalisation.
    flow_scale : float
        Flow scale q_c [cm^3/s] of the non-dimensionalisation.
    period : float
        Cardiac period [s].
    steps_per_period : int
        Time steps per period M; the step is period/M. The reference uses 8192.
    outputs_per_period : int
        Output instants per period (every M/outputs steps). Windkessel 512,
        structured tree 1024. Must divide ``steps_per_period``.
    points_per_cm : float
        Grid nodes per cm of vessel length (the reference's 10).
    truncate_vessel_length : bool
        Reference quirk: the number of cells is int(points_per_cm * length), so a
        5.75 cm RPA is simulated as 5.7 cm. ``False`` rounds the number of cells
        and shrinks the spacing so that the simulated length is exact.
    midpoint : {"floor-node", "interpolate"}
        Reference quirk: the "midpoint" output is node N//2 (2.1, 1.2 and 2.8 cm
        for the pulmonary network). ``"interpolate"`` reports the linear
        interpolation at the true midpoint of the simulated length.
    profile_exponent : float
        Power-law velocity profile exponent gamma; friction -2 pi (gamma+2) nu q/A.
    momentum_flux_coefficient : float
        Coefficient alpha of d(alpha q^2/A)/dx. The power-law profile gives
        (gamma+2)/(gamma+1) = 1.1, which the Windkessel reference uses; the
        structured-tree reference uses 1.
    initial_flow : float
        Initial flow in every node (non-dimensional, units of q_c) when starting
        at rest. Windkessel 1e-8, structured tree 1e-3.
    inlet : {"characteristic", "ghost-flux"}
        Treatment of the prescribed inflow: the Windkessel reference solves the
        outgoing characteristic for the area; the structured-tree reference
        applies a Lax-Wendroff corrector with a ghost flux.
    inflow_lead_one_sample : bool
        Reference quirk: at time t_n the reference applies inflow sample n of the
        file, which belongs to t_{n+1} (the file starts at t = T/M). ``False``
        applies each sample at its own instant.
    inflow_wrap : {"zero", "lpa-admittance"}
        Reference quirk: at t = m*T (m >= 1) the reference reads a 8193rd inflow
        value that the 8192-line file does not hold. It is 0 in the Windkessel
        build; the structured-tree build holds the zero-frequency admittance of
        the LPA tree there (``"lpa-admittance"``, non-dimensional).
    junction_pressure : {"static", "total"}
        Pressure continuity imposed at junctions. The reference uses static
        pressure (its loss coefficients are 0); ``"total"`` adds rho u^2/2.
    cycle_tolerance : float
        Periodic steady state test [mmHg^2]: the sum over the output instants of
        the squared change of MPA inlet pressure between consecutive cycles.
        Windkessel 1e-5, structured tree 1e-2.
    max_cycles : int
        Cycle cap. Windkessel 100; structured tree 50 (where the reference stops
        silently; hemolib reports it).
    raise_on_nonconvergence : bool
        Raise :class:`~hemolib.errors.ConvergenceError` at the cycle cap
        (default). ``False`` returns the last cycle with ``converged=False``.
    acceleration : {"none", "anderson"}
        ``"none"`` runs plain cycles from the initial state, as the reference.
        ``"anderson"`` applies Anderson mixing to the cycle map until the state
        is periodic to within the tolerance, then finishes with plain cycles and
        the unchanged periodic test.
    anderson_memory : int
        Number of previous cycles kept by Anderson mixing.
    output_cycle : {"extra", "last-tested"}
        ``"extra"``: after the periodic test passes, run one more cycle and
        output it (the reference). ``"last-tested"``: output the second of the
        two cycles that passed the test, which saves a cycle; the two differ by
        less than the test tolerance.
    initial_state : {"rest", "lumped"}
        ``"rest"``: A = A0, Q = ``initial_flow`` everywhere (the reference).
        ``"lumped"``: the periodic solution of a lumped model of the network
        (vessel compliance plus the outlet models), which is much closer to the
        periodic state of the PDE.
    tree_terminal_resistance : float
        Load at the leaves of a structured tree [dyn s/cm^5] (reference 0.1).
    tree_frequency : {"nondimensional", "physical"}
        Reference quirk: the angular frequency used inside the tree (Womersley
        number and wave number) is the non-dimensional 2 pi j/(T q_c/L_r^3),
        combined with dimensional radii and viscosity. ``"physical"`` uses
        2 pi j/T [1/s].
    tree_memory_first_cycle : bool
        Reference quirk (``False``): the outlet convolution ignores its memory
        during the whole first period. ``True`` uses it from the first step.
    pries_single_precision : bool
        Reference quirk: the constants of the Pries viscosity law are single
        precision literals in the reference (a 3e-8 relative effect).
    max_tree_generations : int
        Largest number of branchings p + q from the root allowed in a tree.
    convolution : {"partitioned", "direct"}
        Outlet convolution: ``"direct"`` sums all M products every step as the
        reference; ``"partitioned"`` uses a uniformly partitioned FFT
        convolution with identical results to round-off.
    tree_overrides : mapping
        Tree parameters per outlet vessel, overriding the shared ones, e.g.
        ``{"RPA": {"alpha": 0.8}}``. Keys are vessel names, values map any of
        ``alpha``, ``beta``, ``lrr``, ``rmin`` to a value.
    """

    name: str = "windkessel"
    density: float = 1.055
    viscosity: float = 0.049
    gravity: float = 981.0
    length_scale: float = 1.0
    flow_scale: float = 10.0
    period: float = 0.9
    steps_per_period: int = 8192
    outputs_per_period: int = 512
    points_per_cm: float = 10.0
    truncate_vessel_length: bool = True
    midpoint: Literal["floor-node", "interpolate"] = "floor-node"
    profile_exponent: float = 9.0
    momentum_flux_coefficient: float = 1.1
    initial_flow: float = 1e-8
    inlet: Literal["characteristic", "ghost-flux"] = "characteristic"
    inflow_lead_one_sample: bool = True
    inflow_wrap: Literal["zero", "lpa-admittance"] = "zero"
    junction_pressure: Literal["static", "total"] = "static"
    cycle_tolerance: float = 1e-5
    max_cycles: int = 100
    raise_on_nonconvergence: bool = True
    acceleration: Literal["none", "anderson"] = "anderson"
    anderson_memory: int = 8
    output_cycle: Literal["extra", "last-tested"] = "last-tested"
    initial_state: Literal["rest", "lumped"] = "lumped"
    tree_terminal_resistance: float = 0.1
    tree_frequency: Literal["nondimensional", "physical"] = "nondimensional"
    tree_memory_first_cycle: bool = False
    pries_single_precision: bool = True
    max_tree_generations: int = 100
    convolution: Literal["partitioned", "direct"] = "partitioned"
    tree_overrides: Mapping[str, Mapping[str, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        choices = {
            "midpoint": ("floor-node", "interpolate"),
            "inlet": ("characteristic", "ghost-flux"),
            "inflow_wrap": ("zero", "lpa-admittance"),
            "junction_pressure": ("static", "total"),
            "acceleration": ("none", "anderson"),
            "output_cycle": ("extra", "last-tested"),
            "initial_state": ("rest", "lumped"),
            "tree_frequency": ("nondimensional", "physical"),
            "convolution": ("partitioned", "direct"),
        }
        for name, allowed in choices.items():
            value = getattr(self, name)
            if value not in allowed:
                raise SettingsError(f"settings.{name} = {value!r} is not one of {allowed}")
        positive = ("density", "viscosity", "gravity", "length_scale", "flow_scale", "period",
                    "points_per_cm", "cycle_tolerance", "tree_terminal_resistance")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise SettingsError(f"settings.{name} = {value!r} must be a positive finite number")
        for name in ("steps_per_period", "outputs_per_period", "max_cycles", "anderson_memory",
                     "max_tree_generations"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise SettingsError(f"settings.{name} = {value!r} must be a positive integer")
        if self.max_cycles < 2:
            raise SettingsError(f"settings.max_cycles = {self.max_cycles} must be at least 2 "
                                "(the periodic test compares two cycles)")
        if self.steps_per_period % self.outputs_per_period:
            raise SettingsError(
                f"settings.outputs_per_period = {self.outputs_per_period} must divide "
                f"steps_per_period = {self.steps_per_period}")
        for vessel, values in self.tree_overrides.items():
            unknown = set(values) - {"alpha", "beta", "lrr", "rmin"}
            if unknown:
                raise SettingsError(f"settings.tree_overrides[{vessel!r}] has unknown keys "
                                    f"{sorted(unknown)}; allowed: alpha, beta, lrr, rmin")

    # Derived scales ---------------------------------------------------------------

    @property
    def pressure_scale(self) -> float:
        """Pressure unit rho g L_r [dyn/cm^2]."""
        return self.density * self.gravity * self.length_scale

    @property
    def time_scale(self) -> float:
        """Time unit L_r^3/q_c [s]."""
        return self.length_scale**3 / self.flow_scale

    @property
    def froude2(self) -> float:
        """Squared Froude number Fr^2 = q_c^2/(g L_r^5)."""
        return self.flow_scale**2 / (self.gravity * self.length_scale**5)

    @property
    def reynolds(self) -> float:
        """Reynolds number Re = q_c rho/(mu L_r)."""
        return self.flow_scale * self.density / (self.viscosity * self.length_scale)

    @property
    def time_step(self) -> float:
        """Non-dimensional time step k = (T/time_scale)/M."""
        return self.period / self.time_scale / self.steps_per_period

    @property
    def steps_per_output(self) -> int:
        """Time steps between two output instants."""
        return self.steps_per_period // self.outputs_per_period

    @property
    def output_times(self) -> np.ndarray:
        """(T,) output instants [s] into the output cycle, j T/T_out for j = 1..T_out."""
        m = self.outputs_per_period
        return np.arange(1, m + 1) * (self.period / m)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form of the settings (JSON serialisable)."""
        data = dataclasses.asdict(self)
        data["tree_overrides"] = {k: dict(v) for k, v in self.tree_overrides.items()}
        return data

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "SolverSettings":
        """Inverse of :meth:`to_dict`."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise SettingsError(f"unknown settings fields {sorted(unknown)}")
        return cls(**data)


_WINDKESSEL_REFERENCE = SolverSettings(
    name="windkessel-reference", acceleration="none", initial_state="rest", output_cycle="extra")

_STRUCTURED_TREE = SolverSettings(
    name="structured-tree", density=1.057, viscosity=0.032, outputs_per_period=1024,
    momentum_flux_coefficient=1.0, initial_flow=1e-3, inlet="ghost-flux",
    inflow_wrap="lpa-admittance", cycle_tolerance=1e-2, max_cycles=50)

_PRESETS = {
    "windkessel": SolverSettings(),
    "windkessel-reference": _WINDKESSEL_REFERENCE,
    "structured-tree": _STRUCTURED_TREE,
    "structured-tree-reference": dataclasses.replace(
        _STRUCTURED_TREE, name="structured-tree-reference", acceleration="none",
        initial_state="rest", convolution="direct", output_cycle="extra"),
    "structured-tree-physical": dataclasses.replace(
        _STRUCTURED_TREE, name="structured-tree-physical", tree_frequency="physical",
        tree_memory_first_cycle=True, inflow_wrap="zero"),
}

PRESETS = tuple(_PRESETS)


def preset(name: str) -> SolverSettings:
    """Return the named settings preset.

    Parameters
    ----------
    name : str
        One of :data:`PRESETS`.
    """
    try:
        return _PRESETS[name]
    except KeyError:
        raise SettingsError(f"unknown settings preset {name!r}; choose one of {PRESETS}") from None
