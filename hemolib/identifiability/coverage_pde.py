"""PDE-confirmed replicates: the coverage of the simulator's own intervals at a setting.

Where the emulator arm of a coverage study under-covers, the question is whether the
answer a user acts on, the PDE-confirmed interval (:func:`~hemolib.identifiability.confirm.confirm`),
is calibrated there. For one setting of a study (truth, design, subset, noise level) and
some of its free parameters, :func:`pde_arm`

1. profiles the noise-free data with the simulator (:func:`~hemolib.identifiability.pde.pde_profile`,
   warm-started from the emulator arm's noise-free reference): the *PDE reference*;
2. confirms each replicate from it, on the very noisy data the emulator arm analysed
   (the same seeds): its PDE MLE from the reference's PDE MLE and profile points, each
   end bracketed from the reference's end, solved and verified, every end with its
   status (a replicate's end is closed only where its status is ``"closed"``);

and :func:`paired_coverage` compares the two arms replicate by replicate, :func:`pooled_paired`
pools the PDE's coverage over the settings with its one-sided bound. A confirmed end
costs 120-2200 simulations with its verification (:data:`SIMULATIONS_PER_END`, :func:`cost_estimate`); the
replicates run as resumable tasks on any executor (:func:`hemolib.tasks.map_resumable`),
their simulations cached on disk and shared by the workers.
"""

from __future__ import annotations

import pickle
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ..errors import HemolibError
from ..tasks import executor_scope, map_resumable
from .confirm import confirm
from .coverage import Replicate, noisy_data
from .coverage_stats import pooled_bound
from .coverage_study import Cell, relative_noise
from .intervals import Point
from .likelihood import Problem
from .noise import ErrorModel
from .pde import mle_candidates, pde_mle, pde_profile_task, profile_tasks

SIMULATIONS_PER_END = (120, 2200)
"""Simulations of one confirmed interval end with its verification, the replicate's PDE MLE
included: 120-250 on the study's problems; 260-2190 per end (1200 on average) for alpha at
the structured tree's deep-tree truth (test row 3, D3, subset (c), 2 %), where the
simulator's likelihood steps with the tree's generations (the recorded run of
``data/recorded/06_pde_replicates.json``)."""


@dataclass(frozen=True)
class PDEReference:
    """The simulator's analysis of a setting's noise-free data, the replicates' warm start.

    Attributes
    ----------
    problem : Problem
        The simulator's problem on the noise-free data (measurement noise only; the
        setting's free parameters, the others at the truth).
    fit : Point
        Its PDE MLE (``theta``, ``nll``).
    profiles : dict
        {parameter index: PDEProfile} of the parameters re-analysed.
    simulations : int
        Simulations run for it (cache hits excluded).
    """

    problem: Problem
    fit: Point
    profiles: dict
    simulations: int = 0


@dataclass
class PDEArm:
    """PDE-confirmed replicates of one setting, beside the emulator arm's.

    Attributes
    ----------
    cell : Cell
        The emulator arm's setting and replicates.
    indices : tuple of int
        The parameters re-analysed (theta' indices).
    reference : PDEReference
        The noise-free PDE profiles they start from.
    replicates : list of Replicate
        The PDE-confirmed replicates, in the order of ``cell.seeds`` (intervals of
        ``indices`` only).
    statuses : list of dict
        Per replicate {index: (lower status, upper status)} of its ends
        (:data:`~hemolib.identifiability.pde.END_STATUSES`; empty where it failed).
    simulations : int
        Simulations run (cache hits excluded).
    """

    cell: Cell
    indices: tuple
    reference: PDEReference
    replicates: list = field(default_factory=list)
    statuses: list = field(default_factory=list)
    simulations: int = 0


def _whitened(design, clean: dict, noise) -> tuple[np.ndarray, np.ndarray]:
    """(data, whitening) of the design's outputs of ``clean``, measurement noise only."""
    blocks = [np.asarray(clean[q], dtype=float) for q in design.outputs]
    return np.concatenate(blocks), ErrorModel(noise).whitening(design.outputs, blocks)


def pde_reference(cell: Cell, indices: Sequence[int], design, clean: dict, n_points: int = 9,
                  executor=None) -> PDEReference:
    """The PDE profiles of ``indices`` on a setting's noise-free data ``clean``.

    Each spans the emulator reference profile's range on ``n_points`` values, warm-started
    from its path; the PDE MLE (from the emulator reference's MLE and points) is a point of
    each. Runs the profiles on ``executor`` (default in this process).
    """
    data, whitening = _whitened(design, clean, relative_noise(clean, cell.noise))
    free = np.array(sorted(cell.reference.profiles), dtype=np.int64)
    problem = Problem(design, data, whitening, free, np.asarray(cell.truth, dtype=float).copy())
    start = design.simulations
    with executor_scope(executor) as pool:
        minimum = pde_mle(problem, mle_candidates(cell.reference), executor=pool)
        simulations = design.simulations - start
        tasks = profile_tasks(problem, cell.reference.profiles, indices, n_points, minimum)
        found = list((map if pool is None else pool.map)(pde_profile_task, tasks))
    simulations += sum(p.simulations for p in found)
    return PDEReference(problem, minimum, dict(zip(indices, found)), simulations)


def _replicate_task(args) -> tuple[Replicate, dict, int]:
    """One replicate confirmed from the PDE reference: (Replicate, statuses, simulations)."""
    reference, design, clean, noise, seed = args
    data = np.concatenate([noisy_data(clean, noise, seed)[q] for q in design.outputs])
    _, whitening = _whitened(design, clean, noise)
    try:
        found = confirm(reference, design, data, whitening, progress=False)
    except (HemolibError, ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
        failed = Replicate(np.full(reference.problem.theta_fixed.size, np.nan), np.nan,
                           failed=f"{type(exc).__name__}: {exc}")
        return failed, {}, 0
    intervals = {i: p.interval for i, p in found.profiles.items()}
    statuses = {i: tuple(end.status for end in p.class_ends) for i, p in found.profiles.items()}
    return Replicate(found.theta, found.nll, intervals), statuses, found.simulations


def pde_arm(cell: Cell, indices: Sequence[int], design, clean: dict, store, *,
            replicates: int | None = None, n_points: int = 9, executor=None,
            progress: bool = True) -> PDEArm:
    """Confirm the first ``replicates`` replicates of a setting with the simulator.

    Parameters
    ----------
    cell : Cell
        A setting of :func:`~hemolib.identifiability.coverage_study.coverage_study`
        (its seeds give the same noisy data as its emulator replicates).
    indices : sequence of int
        The parameters re-analysed (free in the setting).
    design : SimulatedDesign
        The simulator of the setting's design (picklable, with a disk cache shared by
        the workers, when ``executor`` is given).
    clean : dict
        {qoi: (T,) series} the setting's noise-free data (e.g.
        :func:`~hemolib.identifiability.coverage_study.noise_free_data` of its truth).
    store : path
        Folder of the resumable replicate results (a subfolder per set of tasks).
    replicates : int, optional
        How many (default all of the cell's).
    n_points : int
        Grid points of the noise-free PDE profiles.
    executor : concurrent.futures.Executor, optional
        Runs the reference's profiles and the replicates (default: the profiles in this
        process, the replicates on local processes).
    progress : bool
        Progress bar over the replicates.

    Returns
    -------
    PDEArm
    """
    indices = tuple(int(i) for i in indices)
    missing = [i for i in indices if i not in cell.reference.profiles]
    if missing:
        raise HemolibError(f"parameters {missing} are not free in the setting")
    seeds = cell.seeds[:replicates] if replicates is not None else cell.seeds
    reference = pde_reference(cell, indices, design, clean, n_points, executor)
    tasks = [(reference, design, clean, relative_noise(clean, cell.noise), seed) for seed in seeds]
    identity = pickle.dumps((getattr(design, "model", None), tuple(design.outputs),
                             repr(getattr(design, "settings", None)), indices, tuple(seeds),
                             n_points, np.asarray(cell.truth).tobytes(), sorted(cell.reference.profiles),
                             cell.noise, {q: np.asarray(y).tobytes() for q, y in clean.items()}))
    found = map_resumable(_replicate_task, tasks, store, executor=executor, progress=progress,
                          name="PDE-confirmed replicates", keyed=True, identity=identity)
    return PDEArm(cell, indices, reference, [r for r, _, _ in found], [s for _, s, _ in found],
                  reference.simulations + sum(n for _, _, n in found))


def paired_coverage(arm: PDEArm, index: int) -> dict:
    """Replicate by replicate, whether each arm's interval of parameter ``index`` contains
    the truth (an open end contains everything beyond it).

    Returns
    -------
    dict
        ``n`` (replicates analysed by both arms), ``emulator`` and ``pde`` (how many each
        covers), ``both``, ``emulator_only``, ``pde_only``, ``neither``; per arm the
        replicates it classes identifiable (``pde_identifiable``, ``emulator_identifiable``)
        and how many of those it covers (``pde_identifiable_covered``,
        ``emulator_identifiable_covered``), and the positions in the setting's seeds of the
        PDE's identifiable ones (``pde_identifiable_replicates``: which noisy data sets,
        for :func:`pooled_paired`).
    """
    truth = arm.cell.truth[index]
    pairs = [(k, e.intervals[index], p.intervals[index])
             for k, (e, p) in enumerate(zip(arm.cell.replicates, arm.replicates))
             if e.failed is None and p.failed is None]
    emulator = np.array([e.contains(truth) for _, e, _ in pairs], dtype=bool)
    pde = np.array([p.contains(truth) for _, _, p in pairs], dtype=bool)
    emulator_id = np.array([e.classification == "identifiable" for _, e, _ in pairs], dtype=bool)
    pde_id = np.array([p.classification == "identifiable" for _, _, p in pairs], dtype=bool)
    return {"n": len(pairs), "emulator": int(emulator.sum()), "pde": int(pde.sum()),
            "both": int(np.sum(emulator & pde)), "emulator_only": int(np.sum(emulator & ~pde)),
            "pde_only": int(np.sum(~emulator & pde)), "neither": int(np.sum(~emulator & ~pde)),
            "pde_identifiable": int(pde_id.sum()),
            "pde_identifiable_covered": int(np.sum(pde & pde_id)),
            "emulator_identifiable": int(emulator_id.sum()),
            "emulator_identifiable_covered": int(np.sum(emulator & emulator_id)),
            "pde_identifiable_replicates": [pairs[j][0] for j in np.flatnonzero(pde_id)]}


def pooled_paired(records: Sequence[dict], confidence: float = 0.95) -> dict:
    """The PDE-confirmed coverage among the intervals the PDE classes identifiable, pooled
    over the re-analysed settings and parameters, per model, design and noise level.

    As in :func:`~hemolib.identifiability.coverage_stats.pooled_coverage`, the intervals of
    several parameters and subsets come from one noisy data set (the same seeds in every
    subset): the bound ``upper`` is the one-sided Clopper-Pearson bound of the pooled
    coverage on ``n_independent`` trials, the distinct data sets (truth, replicate) behind
    the identifiable intervals.

    Parameters
    ----------
    records : sequence of dict
        One per (setting, parameter): ``model``, ``design``, ``noise``, ``row`` and the
        entries of :func:`paired_coverage`.
    confidence : float
        Confidence of the one-sided bound.

    Returns
    -------
    list of dict
        Per (model, design, noise): ``coverage`` (None without any identifiable interval),
        ``n``, ``n_independent``, ``upper``, and the emulator arm's pooled coverage among
        its own identifiable intervals of the same settings (``emulator_coverage``,
        ``emulator_n``).
    """
    groups: dict = {}
    for r in records:
        g = groups.setdefault((r["model"], r["design"], float(r["noise"])),
                              {"covered": 0, "n": 0, "data_sets": set(), "e_covered": 0, "e_n": 0})
        g["covered"] += r["pde_identifiable_covered"]
        g["n"] += r["pde_identifiable"]
        g["data_sets"].update((int(r["row"]), int(k)) for k in r["pde_identifiable_replicates"])
        g["e_covered"] += r["emulator_identifiable_covered"]
        g["e_n"] += r["emulator_identifiable"]
    pooled = []
    for (model, design, noise), g in groups.items():
        coverage = g["covered"] / g["n"] if g["n"] else None
        independent = len(g["data_sets"])
        pooled.append({"model": model, "design": design, "noise": noise, "coverage": coverage,
                       "n": g["n"], "n_independent": independent,
                       "upper": pooled_bound(g["covered"], g["n"], independent, confidence),
                       "emulator_coverage": g["e_covered"] / g["e_n"] if g["e_n"] else None,
                       "emulator_n": g["e_n"]})
    return pooled


def seconds_per_simulation(design, theta: np.ndarray, runs: int = 3) -> float:
    """Wall time of one simulation of ``design`` near ``theta`` [s], the median of ``runs``
    fresh runs (points off the cache)."""
    times = []
    for k in range(runs):
        shifted = np.asarray(theta, dtype=float).copy()
        shifted += (k + 1) * 1e-7 * (design.upper - design.lower)
        start = time.perf_counter()
        design.values(shifted)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def cost_estimate(ends: int, replicates: int, seconds: float, workers: int) -> tuple[float, float]:
    """(low, high) wall time [s] of ``replicates`` replicates confirming ``ends`` interval
    ends each, at ``seconds`` per simulation on ``workers`` processes
    (:data:`SIMULATIONS_PER_END` per end; the replicates' MLE fits and the noise-free
    reference are extra, typically a tenth)."""
    low, high = SIMULATIONS_PER_END
    scale = ends * replicates * seconds / max(workers, 1)
    return low * scale, high * scale
