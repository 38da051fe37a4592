"""Local refinement: emulators fitted to new simulations where the likelihood is high.

The global emulators are fitted over the whole parameter box, and their error
(part of the likelihood, :mod:`~hemolib.identifiability.noise`) is an average
over it. The data constrain only a small part of the box, so a few hundred
simulations there buy a much more accurate emulator where it matters. One
round of :func:`refine_studies` per data set and design:

1. the **region**: the box around the design's current MLE and every profile
   point within ``margin`` of its level (:func:`region_around`), padded, in
   the directions the profiles confine, the whole range in the others;
2. a Latin-hypercube **design** of ``runs`` simulations in it
   (:func:`~hemolib.run_ensemble`: parallel, resumable, cached under
   ``store``), pooled with earlier rounds' runs inside the region; runs outside
   the global emulators' training filter (structured tree) are dropped, as
   they were from the global training set;
3. a **local emulator** (PCA-PCE of low degree in the region's box) blended
   with the global one (:class:`~hemolib.identifiability.models.BlendedDesign`)
   and its **error covariance** from out-of-fold residuals: each run predicted
   by a local emulator fitted without its fold;
4. the MLE and profiles again (:func:`~hemolib.identifiability.run_studies`),
   started also from the previous MLE (never from the truth).

Rounds repeat until the MLE moves by less than ``mle_tolerance`` of each range
and every interval end by less than ``end_tolerance`` of the interval's width,
or ``rounds`` are done; :attr:`Refinement.history` records every round.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..emulator import EmulatorSet, filter_applies, in_filter_region
from ..errors import IdentifiabilityError
from ..tasks import executor_scope
from .likelihood import design_outputs
from .local import LocalEmulator, fit_local
from .models import Region
from .noise import ErrorModel
from .study import StudyResult, run_studies


def region_around(results: Sequence[StudyResult], bounds: np.ndarray, margin: float = 2.0,
                  pad: float = 0.05, previous: Region | None = None) -> Region:
    """The box of the MLEs and profile points within ``margin`` of their levels, padded.

    The local emulator's weight ramps down over the padding, so that it is 1
    wherever those profiles were within ``margin`` of their levels. With a
    ``previous`` region the box also covers it: regions only grow from round to
    round, so that no part of the parameter box once refined returns to the
    global emulator (whose own, biased, minimum could reappear there).

    Parameters
    ----------
    results : sequence of StudyResult
        The profiles of one data set and design (every subset).
    bounds : numpy.ndarray
        (P, 2) theta' bounds of the parameters.
    margin : float
        -LL above each profile's level still counted (the next round's
        profiles may move by about that much).
    pad : float
        Added on each side, as a fraction of each parameter's range: the
        region's ramp (:class:`Region`).
    previous : Region, optional
        The last round's region.
    """
    points = [r.fit.theta[None] for r in results]
    for result in results:
        for prof in result.profiles.values():
            keep = np.isfinite(prof.nll) & (prof.nll <= prof.interval.threshold + margin)
            points.append(prof.theta[keep])
    points = np.vstack(points)
    width = bounds[:, 1] - bounds[:, 0]
    lower = np.maximum(points.min(axis=0) - pad * width, bounds[:, 0])
    upper = np.minimum(points.max(axis=0) + pad * width, bounds[:, 1])
    if previous is not None:
        lower, upper = np.minimum(lower, previous.lower), np.maximum(upper, previous.upper)
    return Region(lower, upper, bounds, pad)


@dataclass
class Refinement:
    """The outcome of :func:`refine_studies`.

    Attributes
    ----------
    results : dict
        {key: [StudyResult]}: the given results with those of the refined
        designs replaced by the last round's.
    local : dict
        {(key, design): LocalEmulator} of the last round.
    history : list of dict
        Per data set, design and round: the region, runs, emulator share,
        largest MLE and interval-end moves and whether they met the tolerances.
    """

    results: dict
    local: dict = field(default_factory=dict)
    history: list = field(default_factory=list)

    def converged(self, key, design) -> bool:
        """Whether the refinement of (key, design) met its tolerances."""
        rounds = [h for h in self.history if (h["dataset"], h["design"]) == (key, design)]
        return bool(rounds and rounds[-1]["converged"])


def _moves(old: Sequence[StudyResult], new: Sequence[StudyResult], bounds: np.ndarray
           ) -> tuple[float, float]:
    """(largest MLE move / range, largest interval-end move / width) between two rounds.

    MLE moves count for parameters identifiable in both rounds (along a flat
    direction the MLE is arbitrary); an end that opens or closes counts as
    infinite, and the width of an interval with an open end is the range.
    """
    width = bounds[:, 1] - bounds[:, 0]
    by_key = {(r.subset, r.fixed_at): r for r in old}
    mle, ends = 0.0, 0.0
    for result in new:
        before = by_key[result.subset, result.fixed_at]
        for i, prof in result.profiles.items():
            a, b = before.profiles[i].interval, prof.interval
            if a.classification == b.classification == "identifiable":
                mle = max(mle, abs(result.fit.theta[i] - before.fit.theta[i]) / width[i])
            closed = b.lower is not None and b.upper is not None
            scale = (b.upper - b.lower) if closed and b.upper > b.lower else width[i]
            for x, y in ((a.lower, b.lower), (a.upper, b.upper)):
                if (x is None) != (y is None):
                    ends = np.inf
                elif x is not None:
                    ends = max(ends, abs(y - x) / scale)
    return float(mle), float(ends)


def ensemble_runs(model: str, store, executor=None, progress: bool = False,
                  workers: int | None = None, chain: bool = True):
    """The default simulator of :func:`refine_studies`: ``simulate(params, outputs) -> (ok,
    {qoi: series})`` running :func:`~hemolib.run_ensemble` with the model's preset, cached in
    ``store`` under a name of the parameters' checksum (an interrupted round resumes), on
    ``executor`` or else a pool of ``workers`` processes (default all cores). ``chain``
    as for :func:`~hemolib.run_ensemble`: False runs every sample cold, bit for bit the
    run of the same parameters in a data set of cold starts (cached apart from chained
    runs)."""
    from ..ensemble import run_ensemble

    def simulate(params: np.ndarray, outputs: Sequence[str]):
        digest = hashlib.sha1(np.ascontiguousarray(params).tobytes()
                              + (b"" if chain else b"cold")).hexdigest()[:12]
        done = run_ensemble(model, params, store=Path(store) / digest, executor=executor,
                            progress=progress, workers=workers, chain=chain)
        return done.ok, {q: done.series(q) for q in outputs}

    return simulate


def refine_studies(emulators: EmulatorSet, datasets: dict, studies: dict, errors: ErrorModel,
                   designs: Sequence[str] = ("D3",), *, store=None, runs: int = 300, rounds: int = 2,
                   degree: int = 2, margin: float = 2.0, pad: float = 0.05,
                   mle_tolerance: float = 0.01, end_tolerance: float = 0.05, seed: int = 0,
                   workers: int = 1, progress: bool = True, simulate=None, executor=None,
                   **study_options) -> Refinement:
    """Refine the emulators of some designs around each data set's fit (module docstring).

    Parameters
    ----------
    emulators : EmulatorSet
        The global emulators.
    datasets : dict
        {key: {qoi: (32,) series}}, as for :func:`run_studies`.
    studies : dict
        {key: [StudyResult]} from :func:`run_studies` with the global emulators.
    errors : ErrorModel
        The global error model; its measurement part is kept, the emulator
        part replaced by each local emulator's.
    designs : sequence of str
        The designs refined.
    store : path
        Folder caching the runs of every round (unused with ``simulate``).
    runs : int
        Simulations per data set, design and round.
    rounds : int
        At most this many rounds.
    degree : int
        Degree of the local PCA-PCE.
    margin, pad : float
        Of :func:`region_around`.
    mle_tolerance, end_tolerance : float
        Convergence: MLE moves below ``mle_tolerance`` x each range, interval
        ends below ``end_tolerance`` x the interval's width.
    seed : int
        Seeds the designs and the folds.
    workers : int
        Processes running the simulations and the profiles, without ``executor``.
    progress : bool
        Show progress bars.
    simulate : callable, optional
        ``simulate(params (N, P) natural units, outputs) -> (ok (N,), {qoi: (N, T)})``;
        default :func:`ensemble_runs` of the emulators' model.
    executor : concurrent.futures.Executor, optional
        Where the simulations and the profiles run (e.g.
        :func:`hemolib.tasks.open_executor`; left open).
    **study_options
        Passed to :func:`run_studies` (truths, fixed_at, options, n_starts, ...);
        its ``errors`` and ``local`` are set here.

    Returns
    -------
    Refinement
    """
    from tqdm.auto import tqdm

    space = emulators.space
    bounds = space.theta_bounds
    if simulate is None and store is None:
        raise IdentifiabilityError("refine_studies needs a store for its runs (or simulate=...)")
    current = {key: list(results) for key, results in studies.items()}
    refinement = Refinement(current)
    pending = [(key, design) for key in datasets for design in designs]
    pooled: dict = {k: (np.empty((0, space.dim)), {}) for k in pending}
    filtered = ("P1",) if filter_applies(space.model, emulators.training_filter) else ()
    with executor_scope(executor, workers) as pool:
        simulate = simulate or ensemble_runs(space.model, store, pool)
        for round_ in range(1, rounds + 1):
            local = {}
            for key, design in tqdm(pending, disable=not progress, desc=f"refinement round {round_}",
                                    unit="design"):
                design_seed = (seed + 1000 * round_ + 17 * designs.index(design)
                               + 7919 * _key_number(key))
                local[key, design] = _local_round(emulators, current[key], key, design,
                                                  refinement.local.get((key, design)), pooled,
                                                  simulate, filtered, runs, degree, margin, pad,
                                                  design_seed)
            found = {}
            for design in designs:  # one call per design: only its pending data sets
                keys = [key for key, d in pending if d == design]
                if keys:
                    done = run_studies(emulators, {key: datasets[key] for key in keys}, (design,),
                                       errors=errors, local=local, executor=pool,
                                       progress=progress, **study_options)
                    found.update({(key, design): done[key] for key in keys})
            pending = [(key, design) for key, design in pending
                       if not _adopt(refinement, current, key, design, found[key, design],
                                     local[key, design], datasets[key], errors, round_, runs,
                                     bounds, mle_tolerance, end_tolerance)]
            if not pending:
                break
    return refinement


def _local_round(emulators: EmulatorSet, results: list, key, design: str, previous, pooled: dict,
                 simulate, filtered: tuple, runs: int, degree: int, margin: float, pad: float,
                 seed: int) -> LocalEmulator:
    """One round's local emulator of a data set and design: ``runs`` new simulations in the
    region around its current results (within the previous round's region), pooled with the
    earlier rounds' runs (``pooled`` updated), fitted where the region's weight is positive."""
    space = emulators.space
    old = [r for r in results if r.design == design]
    if not old:
        raise IdentifiabilityError(f"no results of design {design} for data set {key} to refine")
    region = region_around(old, space.theta_bounds, margin, pad,
                           None if previous is None else previous.region)
    outputs = design_outputs(design)
    sample = region.space(space).sample(runs, seed)
    ok, done = simulate(sample, tuple(dict.fromkeys(outputs + filtered)))
    if filtered:  # the local emulators learn where the global ones did
        ok = ok & in_filter_region(done["P1"])
    params, series = pooled[key, design]
    params = np.vstack([params, sample[ok]])
    series = {q: np.vstack([series[q], done[q][ok]]) if q in series else done[q][ok]
              for q in outputs}
    pooled[key, design] = params, series
    inside = region.weight(space.to_theta(params)) > 0
    full = min(old, key=lambda r: len(r.fixed))  # the fit with every parameter free
    return fit_local(emulators, region, params[inside], {q: v[inside] for q, v in series.items()},
                     full.fit.theta, degree, seed=seed)


def _adopt(refinement: Refinement, current: dict, key, design: str, new: list,
           item: LocalEmulator, data: dict, errors: ErrorModel, round_: int, runs: int,
           bounds: np.ndarray, mle_tolerance: float, end_tolerance: float) -> bool:
    """Take a round's results of a data set and design into ``current``, record the round in
    the history; whether it converged (the MLE and the ends moved less than the
    tolerances)."""
    old = [r for r in current[key] if r.design == design]
    mle, ends = _moves(old, new, bounds)
    converged = bool(mle < mle_tolerance and ends < end_tolerance)
    share = item.errors(errors.measurement).emulator_share(
        item.outputs, [np.asarray(data[q], float) for q in item.outputs])
    refinement.history.append(
        {"dataset": key, "design": design, "round": round_, "runs": runs,
         "local_runs": int(item.params.shape[0]), "kind": item.kind,
         "region": item.region.fraction().tolist(), "emulator_share": share,
         "mle_move": mle, "end_move": ends, "converged": converged})
    current[key] = [next((r for r in new if (r.subset, r.fixed_at) == (o.subset, o.fixed_at)), o)
                    if o.design == design else o for o in current[key]]
    refinement.local[key, design] = item
    return converged


def _key_number(key) -> int:
    """A stable small integer of a data-set key (rows are ints; other keys by checksum)."""
    if isinstance(key, (int, np.integer)):
        return int(key)
    return int(hashlib.sha1(str(key).encode()).hexdigest()[:6], 16)


REFINE_MARGIN = 8.0
"""-LL above the level of the noise-free profiles (largest noise level) still inside the
refined region: a replicate's MLE lies about one standard deviation (chi^2_1) from the
noise-free one and its ends 1.96 beyond, so |z| up to 1.96 + 2.5 (-LL 1.92 + 8) covers the
ends of all but about 1 % of the replicates per side."""


def refine_once(emulators: EmulatorSet, references: dict, rows: Sequence[int], designs: Sequence[str],
                subsets: dict, *, runs: int, degree: int = 2, margin: float = REFINE_MARGIN,
                pad: float = 0.05, seed: int = 0, simulate=None) -> dict:
    """One round of local refinement per truth and design around the noise-free fit.

    Parameters
    ----------
    emulators : EmulatorSet
        The global emulators.
    references : dict
        {(design, subset, row): ProblemProfiles} of the noise-free data (every
        subset), whose profile points within ``margin`` of their levels span the
        region (:func:`~hemolib.identifiability.refinement.region_around`).
    rows, designs, subsets
        The truths, designs and {subset: fixed parameter names}.
    runs : int
        Simulations per truth and design, a Latin hypercube in the region.
    degree : int
        Degree of the local PCA-PCE.
    margin, pad : float
        Of the region.
    seed : int
        Seeds the designs (truth and design add their own offsets) and the folds.
    simulate : callable
        ``simulate(params (N, P) natural units, outputs) -> (ok (N,), {qoi: (N, T)})``;
        called once with the runs of every truth and design.

    Returns
    -------
    dict
        {(design, row): LocalEmulator}.
    """
    space = emulators.space
    bounds = space.theta_bounds
    full = min(subsets, key=lambda name: len(subsets[name]))  # the subset with every parameter free
    filtered = ("P1",) if filter_applies(space.model, emulators.training_filter) else ()
    keys = [(d, row) for d in designs for row in rows]
    regions, samples, seeds = {}, {}, {}
    for d, row in keys:
        regions[d, row] = region_around([references[d, s, row] for s in subsets], bounds, margin, pad)
        seeds[d, row] = seed + 7919 * (int(row) + 1) + 17 * designs.index(d)
        samples[d, row] = regions[d, row].space(space).sample(runs, seeds[d, row])
    outputs = tuple(dict.fromkeys([q for d in designs for q in design_outputs(d)] + list(filtered)))
    ok, series = simulate(np.vstack([samples[k] for k in keys]), outputs)
    local, start = {}, 0
    for d, row in keys:
        part = slice(start, start + runs)
        start += runs
        good = np.asarray(ok[part], dtype=bool).copy()
        if filtered:  # the local emulators learn where the global ones did
            good &= in_filter_region(series["P1"][part])
        params = samples[d, row][good]
        inside = regions[d, row].weight(space.to_theta(params)) > 0
        try:
            local[d, row] = fit_local(emulators, regions[d, row], params[inside],
                                      {q: series[q][part][good][inside] for q in design_outputs(d)},
                                      references[d, full, row].fit.theta, degree, seed=seeds[d, row])
        except IdentifiabilityError as exc:
            raise IdentifiabilityError(f"refining design {d} at test row {row}: {exc}") from exc
    return local
