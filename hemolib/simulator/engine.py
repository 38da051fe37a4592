"""The compiled problem: kernel arrays for one parameter set, and one-cycle runs.

:class:`CycleEngine` packs the grid, the outlets and the inflow into the flat
arrays the numba kernel takes, runs one period at a time and turns kernel
status codes into specific exceptions.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConvergenceError, SettingsError, StabilityError
from . import convolution as conv
from . import kernels, profiling
from .grid import Grid
from .settings import MMHG, SolverSettings


@dataclass(frozen=True)
class Outlet:
    """One outflow boundary condition.

    Attributes
    ----------
    vessel : int
        Index of the terminal vessel.
    windkessel : tuple of float or None
        Non-dimensional (Rp, Rd, C) for a Windkessel outlet.
    kernel : numpy.ndarray or None
        (M,) non-dimensional admittance kernel y_m for a structured-tree outlet.
    admittance : numpy.ndarray
        (M,) discrete admittance on the FFT frequencies (q-hat = Y p-hat).
    """

    vessel: int
    windkessel: tuple[float, float, float] | None
    kernel: np.ndarray | None
    admittance: np.ndarray


@dataclass
class State:
    """Solver state at a cycle boundary (non-dimensional).

    Attributes
    ----------
    u : numpy.ndarray
        (2, nodes) area A and flow Q at every node.
    history : numpy.ndarray
        (O, 2M) doubled buffers of outlet pressure histories (tree outlets).
    """

    u: np.ndarray
    history: np.ndarray


class CycleEngine:
    """Kernel arrays of one simulation and a one-period step function.

    Parameters
    ----------
    grid : Grid
        Discretised network.
    outlets : sequence of Outlet
        One per terminal vessel.
    schedule : numpy.ndarray
        (M+1,) non-dimensional inflow: entry n % M is applied at t_n, entry M at
        t = m T for m >= 1 (the reference's index mapping).
    settings : SolverSettings
        Constants and switches.
    names : sequence of str
        Vessel names, for messages.
    memory_from : int
        First step at which tree outlets use their convolution memory.
    """

    def __init__(self, grid: Grid, outlets, schedule: np.ndarray, settings: SolverSettings,
                 names, memory_from: int) -> None:
        self.grid = grid
        self.outlets = tuple(outlets)
        self.settings = settings
        self.names = tuple(names)
        self.schedule = schedule
        m = settings.steps_per_period
        self.m = m
        n_out = len(self.outlets)
        trees = [o.kernel is not None for o in self.outlets]
        self.has_trees = any(trees)
        partitioned = self.has_trees and settings.convolution == "partitioned"
        block = min(conv.BLOCK, m) if partitioned else 1
        if partitioned and m % block:
            raise SettingsError(f"the partitioned convolution needs steps_per_period = {m} to be a "
                                f"multiple of {block}; use settings convolution='direct'")
        n_part = m // block if partitioned else 1
        length = 2 * block if partitioned else 2
        self.out_vessel = np.array([o.vessel for o in self.outlets], dtype=np.int64)
        self.out_kind = np.array([kernels.OUTLET_TREE if t else kernels.OUTLET_WINDKESSEL
                                  for t in trees], dtype=np.int64)
        self.wk = np.array([o.windkessel or (0.0, 0.0, 0.0) for o in self.outlets]).reshape(n_out, 3)
        self.y0 = np.array([o.kernel[0] if t else 0.0 for o, t in zip(self.outlets, trees)])
        self.yrev = np.zeros((n_out, m if self.has_trees else 1))
        self.hspec = np.zeros((n_out, n_part, length), dtype=complex)
        for i, o in enumerate(self.outlets):
            if o.kernel is not None:
                self.yrev[i] = o.kernel[::-1]
                if partitioned:
                    self.hspec[i] = conv.partition_spectra(o.kernel, block)
        self.fdl = np.zeros_like(self.hspec)
        self.tail = np.zeros((n_out, block))
        self.acc = np.zeros(length, dtype=complex)
        self.fft_rev, self.fft_tw = conv.fft_tables(length)
        self.history_length = 2 * m if self.has_trees else 2
        scale = settings.pressure_scale
        self.consts = np.array([
            settings.time_step, settings.momentum_flux_coefficient, 1.0 / (3.0 * settings.froude2),
            1.0 / (2.0 * settings.froude2),
            2.0 * np.pi * (settings.profile_exponent + 2.0) / settings.reynolds,
            settings.froude2, scale / MMHG, settings.flow_scale, settings.length_scale**2])
        self.flags = np.array([m, settings.steps_per_output, int(settings.inlet == "ghost-flux"),
                               int(settings.junction_pressure == "total"), memory_from,
                               int(partitioned), 0], dtype=np.int64)
        self.geo = np.column_stack([grid.theta, grid.f, grid.a0, grid.sqrt_a0])
        self.rec_nodes, inverse = np.unique(grid.rec_nodes, return_inverse=True)
        self.rec_index = inverse.reshape(grid.rec_nodes.shape)
        self.info = np.zeros(4, dtype=np.int64)
        self.finfo = np.zeros(1)
        self.ticks = np.zeros(kernels.N_PARTS, dtype=np.int64)

    def empty_history(self) -> np.ndarray:
        """Zero outlet pressure histories."""
        return np.zeros((len(self.outlets), self.history_length))

    def run(self, n0: int, state: State) -> np.ndarray:
        """Advance ``state`` in place by one period starting at step ``n0``.

        Returns
        -------
        numpy.ndarray
            (3, V, 3, T) pressure [mmHg], flow [mL/s] and area [cm^2] at every
            vessel's proximal, midpoint and distal output, at the T output
            instants of the period.

        Raises
        ------
        StabilityError
            CFL violation, supercritical boundary flow or non-finite values.
        ConvergenceError
            A junction or outlet Newton iteration failed.
        """
        g = self.grid
        rec = np.empty((3, self.rec_nodes.size, self.settings.outputs_per_period))
        profile = profiling.active() is not None
        self.flags[6] = profiling.counting()
        self.ticks[:] = 0
        start = time.perf_counter()
        kernels.run_cycle(n0, state.u, state.history, g.off, g.ncell, self.geo, g.node_vessel,
                          g.junctions, self.out_vessel, self.out_kind,
                          self.wk, self.y0, self.yrev, self.hspec, self.fdl, self.tail, self.acc,
                          self.fft_rev, self.fft_tw, self.schedule, self.consts, self.flags,
                          self.rec_nodes, rec, self.info, self.finfo, self.ticks)
        if profile:
            profiling.add_cycle(self.ticks, time.perf_counter() - start)
        if self.info[0] != kernels.OK:
            self._raise(self.info.copy(), float(self.finfo[0]))
        values = rec[:, self.rec_index]  # (3, V, 3, 2, T)
        return np.einsum("qvlwt,vlw->qvlt", values, g.rec_weights)

    def _raise(self, info: np.ndarray, value: float) -> None:
        status, step, vessel, node = (int(i) for i in info)
        name = self.names[vessel]
        t = step * self.settings.period / self.m
        where = f"at step {step} (t = {t:.6f} s) in the {name}"
        if status == kernels.CFL:
            raise StabilityError(
                f"CFL condition violated {where}, node {node}: (|u| + c) k/h = {value:.3f} > 1. "
                "The wall is too soft or the flow too fast for this time step; increase "
                "settings.steps_per_period or check the stiffness parameters")
        if status == kernels.SUPERCRITICAL_INLET:
            raise StabilityError(f"supercritical flow at the inlet {where}: u/c = {value:.3f} > 1; "
                                 "the characteristic inflow condition is undefined")
        if status == kernels.SUPERCRITICAL_OUTLET:
            raise StabilityError(f"supercritical backflow at the outlet {where}: u + c = {value:.3g} "
                                 "< 0; the characteristic outflow condition is undefined")
        if status == kernels.NONFINITE:
            raise StabilityError(f"non-finite pressure or flow {where}, node {node}: the solution "
                                 "blew up")
        if status == kernels.JUNCTION_NEWTON:
            raise ConvergenceError(f"the junction Newton iteration did not converge {where} "
                                   "(parent vessel)")
        if status == kernels.OUTLET_NEWTON:
            raise ConvergenceError(f"the outlet Newton iteration did not converge {where}")
        raise RuntimeError(f"unknown kernel status {status}")  # pragma: no cover
