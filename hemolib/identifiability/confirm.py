"""The simulator decides: PDE confirmation of the classes and interval ends of emulator
profiles.

The emulator-based robust profiles are the fast screen. :func:`confirm` takes the
profiles of one problem and answers with the simulator itself, whose likelihood has the
measurement noise alone (no emulator error):

1. the MLE is fitted again with the PDE, from the emulator MLE and the emulator
   profiles' best solutions (each screened by one simulation, the two best fitted);
2. each interval end is *bracketed* from the emulator's end: PDE conditional fits there
   and, while the profile stays below the level, outward at growing steps until it
   crosses the level or the bound is reached (an open emulator end: the fit at the
   bound); a flat emulator profile is thus confirmed by PDE fits at the range ends;
3. the crossing is solved and its deciding point verified
   (:func:`~hemolib.identifiability.pde.decide_end`): each end records its status
   (:data:`~hemolib.identifiability.pde.END_STATUSES`) and is closed only by a
   verified, converged fit with no jump across the level;
4. a PDE point below the PDE MLE by more than :data:`CONFIRM_TOLERANCE` replaces the
   MLE, and the ends are decided again from the new one.

Further confidence levels (e.g. 99.9 %) are decided on the same brackets: the march
continues until the profile exceeds each level in turn.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .intervals import CLASSES, Interval, Point, level_delta
from .likelihood import Problem
from .pde import End, PDEFits, decide_end, end_interval, mle_candidates, pde_mle

CONFIRM_TOLERANCE = 0.01
"""A PDE point lower than the PDE MLE by more than this [-LL] replaces the MLE."""

GROWTH = 1.5
"""Each step of an end's march outward is this many times the previous distance from the
MLE."""


@dataclass
class ConfirmedProfile:
    """The PDE's answer for one parameter, beside the emulator screen's.

    Attributes
    ----------
    index : int
        The parameter (theta').
    emulator : Interval
        The emulator profile's interval at the class level.
    intervals : dict
        {level: Interval} decided with the PDE (ends closed only where their status is
        ``"closed"``).
    ends : dict
        {level: (lower End, upper End)}.
    simulations : int
        Simulations run for this parameter (cache hits excluded).
    """

    index: int
    emulator: Interval
    intervals: dict
    ends: dict
    simulations: int = 0

    @property
    def interval(self) -> Interval:
        """The interval at the class level (the first)."""
        return next(iter(self.intervals.values()))

    @property
    def class_ends(self) -> tuple:
        """The (lower, upper) Ends at the class level."""
        return next(iter(self.ends.values()))

    @property
    def classification(self) -> str:
        return self.interval.classification

    @property
    def agrees(self) -> bool:
        """Whether the emulator screen's class is the PDE's."""
        return self.emulator.classification == self.classification


@dataclass
class Confirmation:
    """The PDE's answer for one problem.

    Attributes
    ----------
    levels : tuple of float
        Confidence levels; the class is decided at the first.
    theta : numpy.ndarray
        (P,) theta' of the PDE MLE.
    nll : float
        Its -LL (measurement noise only).
    emulator_theta : numpy.ndarray
        (P,) the emulator MLE it started from.
    profiles : dict
        {parameter index: ConfirmedProfile}.
    replaced : int
        How often a PDE point below the MLE replaced it.
    simulations : int
        Simulations run (cache hits excluded).
    """

    levels: tuple
    theta: np.ndarray
    nll: float
    emulator_theta: np.ndarray
    profiles: dict = field(default_factory=dict)
    replaced: int = 0
    simulations: int = 0

    def classes(self, names: Sequence[str]) -> dict[str, str]:
        """{name: the PDE's class}."""
        return {names[i]: p.classification for i, p in self.profiles.items()}

    def describe(self, space) -> dict:
        """Plain data in natural units: the PDE MLE, per parameter the PDE's and the
        emulator's class and intervals (None where open), whether they agree, and every
        end's status with the -LL at its deciding points."""
        def natural(i):
            return lambda v: space.natural(i, v)

        out = {"mle": space.as_dict(space.from_theta(self.theta)), "nll": self.nll,
               "replaced": self.replaced, "simulations": self.simulations, "parameters": {}}
        for i, prof in self.profiles.items():
            out["parameters"][space.names[i]] = {
                "class": prof.classification, "emulator_class": prof.emulator.classification,
                "agrees": prof.agrees,
                "emulator_ci": [space.natural(i, prof.emulator.lower),
                                space.natural(i, prof.emulator.upper)],
                "ci": {str(level): [space.natural(i, iv.lower), space.natural(i, iv.upper)]
                       for level, iv in prof.intervals.items()},
                "ends": {str(level): [end.describe(natural(i), space.names) for end in pair]
                         for level, pair in prof.ends.items()},
                "level": {str(level): iv.threshold for level, iv in prof.intervals.items()},
                "simulations": prof.simulations}
        return out


def _hints(prof, count: int = 2):
    """``hints(value)``: the emulator profile's ``count`` finite points nearest ``value``."""
    finite = np.flatnonzero(np.isfinite(prof.nll))
    grid, theta = prof.grid[finite], prof.theta[finite]

    def hints(value: float) -> list[np.ndarray]:
        return list(theta[np.argsort(np.abs(grid - value), kind="stable")[:count]])

    return hints


def march_values(centre: float, first: float | None, bound: float, side: int) -> list[float]:
    """Where an end's march fits, outward from ``centre`` toward ``bound``: the emulator's
    end ``first`` and steps growing by :data:`GROWTH`, the bound last; the bound alone when
    the emulator's end is open (None) or not on this side."""
    if first is None or not side * (first - centre) > 0:
        return [bound]
    values, distance = [], abs(first - centre)
    while side * (centre + side * distance - bound) < 0:
        values.append(centre + side * distance)
        distance *= GROWTH
    return values + [bound]


def confirm_side(fits: PDEFits, mle: Point, levels: Sequence[float], trials: Sequence[float],
                 attempts: int = 4) -> list[End]:
    """The ends of one side at the -LL ``levels`` (ascending): march over ``trials`` until
    the profile exceeds each level, and decide the end between the last point below it
    and the first above (:func:`~hemolib.identifiability.pde.decide_end`)."""
    points, pending, ends = [mle], list(trials), []
    for level in levels:
        for _ in range(attempts):
            beyond = next((k for k, p in enumerate(points) if p.nll > level), None)
            while beyond is None and pending:
                point = fits.at(pending.pop(0), [points[-1].theta])
                if point is None:
                    return ends + [End(None, "failed fits", points[-1])] * (len(levels) - len(ends))
                if point.nll > level:  # a stuck fit would bracket the end too early
                    point = fits.verify(point, [points[-1].theta], thorough=False)
                points.append(point)
                beyond = len(points) - 1 if point.nll > level else None
            if beyond is None:
                ends.append(End(None, "open at bound", points[-1]))
                break
            decided = decide_end(fits, points[beyond - 1], points[beyond], mle.nll, level,
                                 mle.value)
            if isinstance(decided, End):
                ends.append(decided)
                break
            # the fit beyond was stuck: the lower point joins, the one beyond is fitted from it
            points.insert(beyond, decided)
            refit = fits.at(points[beyond + 1].value, [decided.theta])
            if refit is not None and refit.nll < points[beyond + 1].nll:
                points[beyond + 1] = refit
        else:
            ends.append(End(None, "not converged", points[beyond - 1], points[beyond]))
    return ends


def _confirm_task(args) -> tuple[ConfirmedProfile, Point | None]:
    """Decide both ends of one parameter at every level (single-threaded BLAS)."""
    from threadpoolctl import threadpool_limits

    problem, prof, mle, levels, dof, seed = args
    with threadpool_limits(1, "blas"):
        start = problem.model.simulations
        i = prof.index
        fits = PDEFits(problem, i, _hints(prof), seed)
        centre = Point(mle.theta[i], mle.theta, mle.nll)
        absolute = [mle.nll + level_delta(level, dof) for level in levels]
        sides = []
        for side, first in ((-1, prof.interval.lower), (1, prof.interval.upper)):
            bound = problem.model.lower[i] if side < 0 else problem.model.upper[i]
            sides.append(confirm_side(fits, centre, absolute,
                                      march_values(centre.value, first, bound, side)))
        ends = {level: (lower, upper) for level, lower, upper in zip(levels, *sides)}
        intervals = {level: end_interval(pair, a) for (level, pair), a in zip(ends.items(),
                                                                             absolute)}
        return (ConfirmedProfile(i, prof.interval, intervals, ends,
                                 problem.model.simulations - start), fits.lowest)


def confirm(result, design, data: np.ndarray, whitening: np.ndarray,
            levels: Sequence[float] = (0.95,), *, dof: float | None = None, seed: int = 0,
            max_replacements: int = 2, executor=None, progress: bool = True) -> Confirmation:
    """Confirm the emulator profiles of one problem with the simulator.

    Parameters
    ----------
    result : StudyResult
        Emulator profiles with their problem (its free and fixed parameters are kept).
    design : SimulatedDesign
        The simulator of the design's outputs (or a model with its interface).
    data : numpy.ndarray
        (n,) the measurements the emulator problem was fitted to.
    whitening : numpy.ndarray
        (n, n) whitening of the measurement covariance alone.
    levels : sequence of float
        Confidence levels; the class is decided at the first.
    dof : float, optional
        Degrees of freedom of noise variances estimated from the data: the thresholds'
        small-sample correction (:func:`~hemolib.identifiability.intervals.level_delta`).
    seed : int
        Seed of the verifying Latin-hypercube starts.
    max_replacements : int
        How often a PDE point below the MLE may replace it.
    executor : concurrent.futures.Executor, optional
        Decides the parameters in parallel (the design then picklable; give it a disk
        cache to share runs).
    progress : bool
        Progress bar over the parameters.

    Returns
    -------
    Confirmation
    """
    from tqdm.auto import tqdm

    levels = tuple(float(level) for level in levels)
    problem = Problem(design, np.asarray(data, dtype=float), np.asarray(whitening, dtype=float),
                      result.problem.free, result.problem.theta_fixed.copy())
    start = design.simulations
    mle = pde_mle(problem, mle_candidates(result), executor=executor)
    mapper = map if executor is None else executor.map
    replaced, spent = 0, 0
    # the dearest first, so that the workers finish together: the screen's identifiable
    # parameters (each closed end a solved and verified end, an open one a fit at the bound)
    order = sorted(result.profiles.values(),
                   key=lambda prof: CLASSES.index(prof.interval.classification))
    while True:
        tasks = [(problem, prof, mle, levels, dof, seed) for prof in order]
        bar = tqdm(total=len(tasks), disable=not progress, desc="PDE confirmation", unit="parameter")
        found, lowest = {}, mle
        for confirmed, low in mapper(_confirm_task, tasks):
            found[confirmed.index] = confirmed
            spent += confirmed.simulations
            lowest = low if low is not None and low.nll < lowest.nll else lowest
            bar.update()
        bar.close()
        profiles = {i: found[i] for i in result.profiles}
        if not lowest.nll < mle.nll - CONFIRM_TOLERANCE or replaced >= max_replacements:
            break
        mle = pde_mle(problem, [lowest.theta, mle.theta], n_fits=1)
        replaced += 1
    own = design.simulations - start  # this process's runs; the workers' are in ``spent``
    return Confirmation(levels, mle.theta, mle.nll, result.fit.theta, profiles, replaced,
                        own + (spent if executor is not None else 0))
