"""The simulator as the model of a design: the PDE's series as a function of theta'.

:class:`SimulatedDesign` has the interface the fit engine
(:mod:`~hemolib.identifiability.fits`) expects of a simulated model: ``values(theta)``,
``values_many(thetas)`` and forward-difference ``jacobian(theta, columns)``. Its runs are
cached in memory and, given a folder, on disk (:class:`RunCache`), keyed by the setup, the
parameter vector and the run it was warm-started from, so that processes working on the same
problem share them.

Warm starts (``warm=True``, the default): the runs of a fit lie close together, and a run
started from a neighbour's periodic state (:mod:`hemolib.simulator.warm`) needs fewer cycles
than one started from the lumped model. A Jacobian's steps start from its base run. Inside a
*chain* (:meth:`SimulatedDesign.chain`: the fit engine opens one per fit, and hands its end
to the next fit of a profile), every other run starts from the *anchor*, the base of the
chain's latest Jacobian (the fit's current iterate), where that lies within
:data:`~hemolib.simulator.chain.REACH`; outside chains, and farther away, runs start cold.
Which run a run starts from is part of its identity (its cache key chains its source's), and
a chain belongs to one fit (and one thread), so a run's series does not depend on which
process or thread computed it, in which order, or on whether the run was resumed: results
stay bit for bit reproducible. A warm run differs from the cold run at the same parameters
by less than the periodic test's tolerance (``benchmarks/pde_fit_speed.py`` states by how
much, and how the fits' -LL, ends and classes compare).

The periodic steady state is computed to a tight cycle tolerance
(:data:`PDE_CYCLE_TOLERANCE`) so that -LL changes smoothly with the parameters (the
default tolerance lets a small step change the number of cycles, and with it -LL by about
1e-3, which spoils finite differences).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import threading
import time
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from ..datasets import array_sha256
from ..quantities import parse_qoi
from ..errors import HemolibError
from ..network import Network, study_network
from ..parameters import ParameterSpace, parameter_space
from ..simulator import preset, simulate
from ..simulator.chain import REACH
from ..simulator.result import CONDENSED_SAMPLES
from ..simulator.inflow import resolve_inflow
from ..simulator.warm import PeriodicState, problem_key

PDE_CYCLE_TOLERANCE = 1e-9
"""Periodicity tolerance of the simulations of PDE fits (the fast presets' are looser)."""

DIFFERENCE_STEP = {"windkessel": 1e-3, "structured-tree": 1e-2}
"""Forward-difference step of each model, as a fraction of each parameter's theta' range.
The structured tree's outputs change in small steps where a branch gains or loses a
generation (about every 0.2 % of alpha's range at deep trees): a step of 1e-3 measures
those steps instead of the trend, which stalls the fits; 1e-2 averages over several."""

QUANTITIES = ("pressure", "flow", "area")

KEPT_STATES = 16
"""Periodic states of this many recent runs are kept in memory (a base's state is needed
when its Jacobian is taken, usually right after the run)."""


class RunCache:
    """Simulated midpoint series on disk, one ``.npy`` file per run, named by the run's
    digest (:meth:`SimulatedDesign.digest`: the setup, the parameter vector and the run it
    started from); written atomically (temporary file and rename), so that several
    processes may share a folder. A failed run is stored as a ``.txt`` file holding its
    error, so that it is not simulated again; the periodic state of a run that warm starts
    others as a ``.state.npz`` file.

    Parameters
    ----------
    folder : path
        Where the runs go (created).
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def get(self, digest: str) -> np.ndarray | str | None:
        """The stored (3, V, T) series, the stored failure message, or None."""
        path = self.folder / f"{digest}.npy"
        if path.is_file():
            return np.load(path)
        failure = self.folder / f"{digest}.txt"
        return failure.read_text() if failure.is_file() else None

    def put(self, digest: str, result: np.ndarray | str) -> None:
        """Store the series of a run, or the message of its failure."""
        if isinstance(result, str):
            self._write(f"{digest}.txt", lambda handle: handle.write(result.encode()))
        else:
            self._write(f"{digest}.npy", lambda handle: np.save(handle, result))

    def holds(self, digest: str) -> bool:
        """Whether the outcome of run ``digest`` is stored."""
        return any((self.folder / f"{digest}{suffix}").is_file() for suffix in (".npy", ".txt"))

    def get_state(self, digest: str) -> dict | None:
        """The stored offsets of a run's periodic state (``u_offset``, ``history_offset``), or
        None."""
        path = self.folder / f"{digest}.state.npz"
        if not path.is_file():
            return None
        with np.load(path) as stored:
            return {"u_offset": stored["u_offset"],
                    "history_offset": stored["history_offset"] if "history_offset" in stored
                    else None}

    def put_state(self, digest: str, state: PeriodicState) -> None:
        """Store the offsets of a run's periodic state."""
        arrays = {"u_offset": state.u_offset}
        if state.history_offset is not None:
            arrays["history_offset"] = state.history_offset
        self._write(f"{digest}.state.npz", lambda handle: np.savez(handle, **arrays))

    def _write(self, name: str, write) -> None:
        path = self.folder / name
        temporary = path.with_name(f".{name}.{os.getpid()}.tmp")
        with open(temporary, "wb") as handle:
            write(handle)
        os.replace(temporary, path)


@dataclass(frozen=True, eq=False)
class _Run:
    """A run of the design: its parameters, outcome (the (3, V, T) series or the failure's
    message), digest (its identity, chaining its source's) and the anchor it started from
    (None: cold)."""

    theta: np.ndarray
    outcome: np.ndarray | str
    digest: str
    source: "Anchor | None" = None


@dataclass(frozen=True, eq=False)
class Anchor:
    """A converged run other runs start from, with its periodic state (opaque to callers:
    what :class:`Chain` hands from one fit to the next)."""

    run: _Run
    state: PeriodicState


@dataclass(eq=False)
class Chain:
    """A chain of warm starts (:meth:`SimulatedDesign.chain`); ``end`` is its last anchor
    once the block has left, the start of the next chain nearby."""

    end: Anchor | None = None


COUNTERS = ("simulations", "warm_simulations", "cycles", "warm_cycles", "seconds")
"""What a :class:`SimulatedDesign` counts of its runs (its attributes of these names)."""


def _cold_run(args) -> tuple:
    """A design's cold run at theta' in a worker (:meth:`SimulatedDesign.prefetch`): its
    outcome, periodic state (None unless converged) and the counts of the run."""
    design, theta = args
    digest = design.digest(theta)
    before = design.counts()
    outcome = design._simulate(theta, digest, None)
    return outcome, design._states().get(digest), design.counts_since(before)


class SimulatedDesign:
    """The simulated series of a design as a function of theta', with caches.

    Parameters
    ----------
    model : {"windkessel", "structured-tree"}
        The outlet model.
    outputs : sequence of str
        The design's quantities, e.g. ``("P1", "Q2", "Q3")``.
    settings : SolverSettings, optional
        Default: the model's fast preset; its cycle tolerance is tightened to
        :data:`PDE_CYCLE_TOLERANCE` unless ``tight=False``.
    inflow : optional
        MPA inflow, as for :func:`hemolib.simulate` (default the built-in pulse; a CSV
        file sets the period).
    network : None, path or Network, optional
        The vessels (default the study's).
    bounds : None, mapping or ParameterSpace, optional
        The parameter space (default the study's bounds): theta' and its box.
    cache : path, optional
        A folder of :class:`RunCache` shared by processes.
    step : float, optional
        Forward-difference step, as a fraction of each parameter's theta' range (default
        :data:`DIFFERENCE_STEP` of the model).
    tight : bool
        Tighten the settings' cycle tolerance to :data:`PDE_CYCLE_TOLERANCE`.
    warm : bool
        Warm-start runs from their neighbours (see the module's description); False: every
        run from the lumped model's state.

    Attributes
    ----------
    block_sizes : tuple of int
        Length of each output's series (the condensed instants).
    simulations : int
        Runs simulated by this object (not found in a cache).
    warm_simulations : int
        Those of them started warm.
    cycles, warm_cycles : int
        Cycles of those runs that produced series, and of those started warm.
    seconds : float
        Wall time of those runs [s].
    """

    def __init__(self, model: str, outputs: Sequence[str], settings=None, inflow=None,
                 network: None | str | os.PathLike | Network = None,
                 bounds: None | dict | ParameterSpace = None,
                 cache: str | os.PathLike | None = None, step: float | None = None,
                 tight: bool = True, warm: bool = True) -> None:
        self.model = model
        self.space = parameter_space(model, bounds)
        self.dim = self.space.dim
        self.lower, self.upper = self.space.theta_bounds.T
        self.outputs = tuple(outputs)
        self.block_sizes = (CONDENSED_SAMPLES,) * len(self.outputs)
        settings, self.inflow = resolve_inflow(inflow, settings or preset(model))
        self.settings = (dataclasses.replace(settings, cycle_tolerance=PDE_CYCLE_TOLERANCE)
                         if tight else settings)
        self.network = study_network(network)
        self.step = float(DIFFERENCE_STEP[self.space.model] if step is None else step)
        self.warm = bool(warm)
        self.simulations = 0
        self.warm_simulations = 0
        self.cycles = self.warm_cycles = 0
        self.seconds = 0.0
        self._series = [(QUANTITIES.index(quantity), vessel)
                        for quantity, vessel in map(parse_qoi, self.outputs)]
        self._prefix = json.dumps({
            "model": model, "settings": self.settings.to_dict(),
            "inflow_sha256": array_sha256(self.inflow), "network": self.network.to_dict()},
            sort_keys=True).encode()
        self._problem = problem_key(self.space.model, self.settings, self.network, self.inflow)
        self._disk = None if cache is None else RunCache(cache)
        self._reset()

    def _reset(self) -> None:
        self._memory: dict[str, np.ndarray | str] = {}
        self._local = threading.local()  # each thread's chain: its anchor and recent states

    def __getstate__(self) -> dict:  # a worker starts with empty caches and no chain
        return {k: v for k, v in self.__dict__.items() if k not in ("_memory", "_local")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._reset()

    @property
    def _anchor(self) -> Anchor | None:
        return getattr(self._local, "anchor", None)

    def _states(self) -> OrderedDict:
        if not hasattr(self._local, "states"):
            self._local.states = OrderedDict()
        return self._local.states

    @contextmanager
    def chain(self, start: Anchor | None = None) -> Iterator[Chain]:
        """A chain of warm starts for this thread: inside the block, runs start from the
        latest Jacobian's base (see the module's description), before the first Jacobian
        from ``start`` (a previous chain's ``end``) if near; the block's first run (a fit's
        start, which a screen of starts has simulated cold) starts cold. Yields the
        :class:`Chain`, whose ``end`` is set when the block leaves; outside chains, runs but
        a Jacobian's steps start cold."""
        link = Chain()
        local = self._local
        outer = (getattr(local, "active", False), self._anchor, getattr(local, "runs", None))
        local.active, local.anchor, local.runs = True, start if self.warm else None, {}
        try:
            yield link
        finally:
            link.end = self._anchor
            local.active, local.anchor, local.runs = outer

    def digest(self, theta: np.ndarray, source: str | None = None) -> str:
        """The identity of the run at theta' started from the run of digest ``source`` (cold
        when None): the sha256 of the setup, theta' and the source's digest."""
        content = self._prefix + np.asarray(theta, dtype=float).tobytes()
        if source is not None:
            content += b" warm from " + source.encode()
        return hashlib.sha256(content).hexdigest()

    def _source(self, theta: np.ndarray) -> Anchor | None:
        """The anchor if a run at theta' starts from it: within
        :data:`~hemolib.simulator.chain.REACH` (Legendre box)."""
        anchor = self._anchor
        if anchor is None:
            return None
        distance = np.linalg.norm(2.0 * (theta - anchor.run.theta) / (self.upper - self.lower))
        return anchor if distance <= REACH else None

    def _run(self, theta: np.ndarray) -> _Run:
        """The run at theta' (cached): the anchor's own, or one started from the anchor if
        near, else cold."""
        anchor = self._anchor
        if anchor is not None and np.array_equal(theta, anchor.run.theta):
            return anchor.run
        runs = getattr(self._local, "runs", None)  # a chain's runs so far, by theta'
        if runs and theta.tobytes() in runs:
            return runs[theta.tobytes()]
        # a chain's first run is the fit's start, which screens of starts simulated cold
        source = None if runs == {} else self._source(theta)
        digest = self.digest(theta, None if source is None else source.run.digest)
        found = self._memory.get(digest)
        if found is None and self._disk is not None:
            found = self._disk.get(digest)
        if found is None:
            found = self._simulate(theta, digest, source)
        self._memory[digest] = found
        run = _Run(theta, found, digest, source)
        if runs is not None:
            runs[theta.tobytes()] = run
        return run

    def _simulate(self, theta: np.ndarray, digest: str, source: Anchor | None
                  ) -> np.ndarray | str:
        """Simulate at theta' (from ``source``'s state; cold again if that fails), keep the
        periodic state of a converged run, store the outcome."""
        params = self.space.as_dict(self.space.from_theta(theta))
        start = time.perf_counter()
        outcome = None
        for warm_start in ([] if source is None else [source.state]) + [None]:
            try:
                result = simulate(self.model, params, inflow=self.inflow, settings=self.settings,
                                  network=self.network, bounds=self.space,
                                  warm_start=warm_start)
            except HemolibError as exc:
                outcome = f"{type(exc).__name__}: {exc}"
                continue
            condensed = result.condensed()
            outcome = np.stack([condensed.pressure, condensed.flow, condensed.area])
            self.cycles += result.cycles
            self.warm_cycles += result.cycles if source is not None else 0
            if result.end_state is not None and result.end_state.converged:
                self._keep_state(digest, result.end_state)
            break
        self.simulations += 1
        self.warm_simulations += source is not None
        self.seconds += time.perf_counter() - start
        if self._disk is not None:
            self._disk.put(digest, outcome)
        return outcome

    def _keep_state(self, digest: str, state: PeriodicState) -> None:
        """Keep a converged run's periodic state among the :data:`KEPT_STATES` latest."""
        states = self._states()
        states[digest] = state
        while len(states) > KEPT_STATES:
            states.popitem(last=False)

    def prefetch(self, thetas: np.ndarray, executor=None) -> None:
        """Simulate on ``executor``'s workers the cold runs at theta' rows (N, P) that no cache
        holds yet, so that evaluating them afterwards outside a chain (a screen of starts)
        finds them: the runs this process would simulate, bit for bit (a cold run does not
        depend on where it runs), their periodic states kept in the same order. Nothing is
        done without an executor, inside a chain (whose runs start warm) or for fewer than
        two missing runs."""
        if executor is None or getattr(self._local, "active", False):
            return
        missing: dict[str, np.ndarray] = {}
        for theta in np.atleast_2d(np.asarray(thetas, dtype=float)):
            theta = np.clip(theta, self.lower, self.upper)
            digest = self.digest(theta)
            if digest not in self._memory and digest not in missing and not (
                    self._disk is not None and self._disk.holds(digest)):
                missing[digest] = theta
        if len(missing) < 2:
            return
        tasks = [(self, theta) for theta in missing.values()]
        for digest, (outcome, state, counts) in zip(missing, executor.map(_cold_run, tasks)):
            self._memory[digest] = outcome
            if state is not None:
                self._keep_state(digest, state)
            self.add_counts(counts)

    def counts(self) -> dict:
        """The counters of this design's runs (:data:`COUNTERS`)."""
        return {name: getattr(self, name) for name in COUNTERS}

    def counts_since(self, before: dict) -> dict:
        """The runs counted since :meth:`counts` gave ``before``."""
        return {name: value - before[name] for name, value in self.counts().items()}

    def add_counts(self, counts: dict) -> None:
        """Count runs made for this design elsewhere (a worker's :meth:`counts_since`)."""
        for name, value in counts.items():
            setattr(self, name, getattr(self, name) + value)

    def _anchor_of(self, run: _Run) -> Anchor | None:
        """``run`` (a Jacobian's base) as an anchor if its periodic state is known: kept,
        stored, or simulated again from the same start (the same run, bit for bit); stored
        on disk before the steps start from it. None for a failed or unconverged run."""
        anchor = self._anchor
        if anchor is not None and run is anchor.run:
            return anchor
        if isinstance(run.outcome, str):
            return None
        state = self._states().get(run.digest)
        stored = state is None and self._disk is not None and self._disk.get_state(run.digest)
        if stored:
            state = PeriodicState(self._problem, {}, True, **stored)
        if state is None:  # from the run's own start: the same run, bit for bit
            self._simulate(run.theta, run.digest, run.source)
            state = self._states().get(run.digest)
        if state is None:
            return None
        if self._disk is not None and not stored:
            self._disk.put_state(run.digest, state)
        return Anchor(run, state)

    def _checked(self, run: _Run) -> np.ndarray:
        if isinstance(run.outcome, str):
            raise HemolibError(f"the simulation at "
                               f"{self.space.as_dict(self.space.from_theta(run.theta))} "
                               f"failed: {run.outcome}")
        return np.concatenate([run.outcome[q, v] for q, v in self._series])

    def values(self, theta: np.ndarray) -> np.ndarray:
        """Concatenated midpoint series (n,) of the design's outputs at theta' (one
        simulation, cached; warm from the anchor when that is near).

        Raises
        ------
        HemolibError
            When the simulation fails (e.g. no periodic state), naming the parameters.
        """
        theta = np.clip(np.asarray(theta, dtype=float), self.lower, self.upper)
        return self._checked(self._run(theta))

    def values_many(self, thetas: np.ndarray) -> np.ndarray:
        """(N, n) series at theta' rows (N, P); NaN rows where a simulation failed."""
        out = []
        for theta in np.atleast_2d(thetas):
            try:
                out.append(self.values(theta))
            except HemolibError:
                out.append(None)
        size = next((v.size for v in out if v is not None), 0)
        return np.array([np.full(size, np.nan) if v is None else v for v in out])

    def jacobian(self, theta: np.ndarray, columns: Sequence[int]) -> np.ndarray:
        """(n, len(columns)) forward differences of :meth:`values` in the theta' of ``columns``
        (stepping inwards at an upper bound). The steps start warm from the base run, which
        becomes the anchor of the chain's runs that follow."""
        theta = np.asarray(theta, dtype=float)
        base_run = self._run(np.clip(theta, self.lower, self.upper))
        base = self._checked(base_run)
        outer = self._anchor
        anchor = self._anchor_of(base_run) if self.warm else None
        if anchor is not None:
            self._local.anchor = anchor
        out = np.empty((base.size, len(columns)))
        try:
            for k, i in enumerate(columns):
                h = self.step * (self.upper[i] - self.lower[i])
                if theta[i] + h > self.upper[i]:
                    h = -h
                shifted = theta.copy()
                shifted[i] += h
                out[:, k] = (self.values(shifted) - base) / h
        finally:
            if not getattr(self._local, "active", False):
                self._local.anchor = outer  # outside a chain only the steps start warm
        return out
