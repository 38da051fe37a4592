"""A coverage study: do the intervals contain the truth as often as their level promises?

For each true parameter vector (rows of a test set: simulator outputs), design,
parameter subset (reduced ones held at the true values) and noise level,
:func:`coverage_study` generates replicates of noisy data
(:func:`~hemolib.identifiability.coverage.noisy_data`; the same realisations
for every subset and weighting), analyses each one with
:func:`~hemolib.identifiability.coverage.replicate_intervals`, warm-started
from robust profiles of the noise-free data (no fit starts from the true
parameters), and :meth:`CoverageStudy.summary` summarises each parameter.

Two weightings: ``"error-aware"``, the generated measurement noise plus the
emulators' error covariance; ``"study"``, the published weights (sigma^2 = the
mean of each data block of each replicate), the emulator taken as exact.
References and replicates run as resumable parallel tasks
(:func:`hemolib.tasks.map_resumable`).

With ``refine_runs`` the error-aware arm refines the emulators once per truth and
design (:func:`refine_once`): new simulations in the region where the
noise-free profiles at the largest noise level lie within ``refine_margin`` of
their level, a local emulator there blended into the global one, with an error
covariance of its own; the noise-free references and every replicate of that
truth and design (each noise level and subset) then use the blended model and
the measurement noise plus the local covariance. No refinement per replicate,
and no fit starts from the true parameters. The study's-weights arm keeps the
global emulators.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..emulator import EmulatorSet
from ..errors import HemolibError
from ..parameters import natural_value
from ..tasks import map_resumable
from .coverage_stats import coverage_summary
from .coverage import (Replicate, generating_noise, noisy_data,
                       replicate_intervals, with_data)
from .likelihood import block_weights, design_outputs, make_problem
from .models import EmulatedDesign
from .noise import ErrorModel, MeasurementNoise, design_errors
from .intervals import CLASSES
from .profiles import ProblemProfiles, ProfileOptions
from .refinement import REFINE_MARGIN, ensemble_runs, refine_once
from .study import SUBSETS, _problem_task, test_data

WEIGHTINGS = ("error-aware", "study")
"""The likelihood weightings a coverage study compares."""

REFERENCE_OPTIONS = ProfileOptions(n_points=15, n_probes=2, max_rounds=2, check_every=0)
"""Robust profiles of the noise-free data, the replicates' warm starts."""

@dataclass(frozen=True)
class Cell:
    """One setting of a coverage study and its replicates.

    Attributes
    ----------
    weighting, design, subset : str
        The likelihood weighting (:data:`WEIGHTINGS`), design and subset.
    noise : float
        Noise level: standard deviation relative to each series' maximum abs(y).
    row : int
        Test-set row of the true parameters.
    truth : numpy.ndarray
        (P,) their theta'.
    reference : ProblemProfiles
        Profiles of the noise-free data the replicates start from.
    replicates : list of Replicate
        The analysed replicates (failed ones included).
    emulators : str
        Which emulators the likelihood used: ``"global"``, or ``"refined"`` (the
        global ones blended with the local ones of :func:`refine_once`).
    seeds : tuple
        The noise seed of each replicate (:func:`~hemolib.identifiability.coverage.noisy_data`),
        in order: another analysis of the same noisy data uses them.
    """

    weighting: str
    design: str
    subset: str
    noise: float
    row: int
    truth: np.ndarray
    reference: ProblemProfiles
    replicates: list
    emulators: str = "global"
    seeds: tuple = ()


def _replicates_task(args) -> list[Replicate]:
    """Analyse the replicates of one chunk (single-threaded BLAS: the same result in any
    process)."""
    from threadpoolctl import threadpool_limits

    problem, reference, clean, noise, seeds, study_weights = args
    sizes = [clean[q].size for q in clean]
    out, held = [], {}  # the replicates share the model: one screening cache
    with threadpool_limits(1, "blas"):
        for seed in seeds:
            data = np.concatenate(list(noisy_data(clean, noise, seed).values()))
            try:
                whitening = np.diag(block_weights(data, sizes)) if study_weights else None
            except HemolibError as exc:  # the study's weights need positive block means
                out.append(Replicate(np.full(problem.theta_fixed.size, np.nan), np.nan,
                                     failed=f"{type(exc).__name__}: {exc}"))
                continue
            out.append(replicate_intervals(with_data(problem, data, whitening), reference,
                                           held=held))
    return out


def _reference_task(args) -> ProblemProfiles:
    return _problem_task(args)[1]


@dataclass
class CoverageStudy:
    """The cells of a coverage study of one model; see :func:`coverage_study`."""

    model: str
    names: tuple
    log_scaled: np.ndarray
    cells: list
    local: dict = field(default_factory=dict)
    """{(design, row): LocalEmulator} of the refined error-aware arm (empty: global only)."""
    refinement: list = field(default_factory=list)
    """Per refined truth and design: the region, runs, emulators and covariance used."""

    def emulators_used(self) -> dict:
        """{weighting: {design: {row: "global" or "refined"}}} of the cells."""
        out: dict = {}
        for c in self.cells:
            out.setdefault(c.weighting, {}).setdefault(c.design, {})[str(c.row)] = c.emulators
        return out

    def _natural(self, index: int):
        return lambda value: natural_value(self.log_scaled[index], value)

    def summary(self, confidence: float) -> dict:
        """{weighting: {design: {subset: {noise: {row: {parameter: statistics}}}}}}, the
        statistics of :func:`~hemolib.identifiability.coverage_stats.coverage_summary` with bands
        at ``confidence``; noise levels and rows as strings (JSON keys)."""
        out: dict = {}
        for cell in self.cells:
            level = out.setdefault(cell.weighting, {}).setdefault(cell.design, {}) \
                .setdefault(cell.subset, {}).setdefault(f"{cell.noise:g}", {})
            level[str(cell.row)] = {
                self.names[i]: coverage_summary(cell.replicates, i, cell.truth[i], confidence,
                                                self._natural(i))
                for i in sorted(cell.reference.profiles)}
        return out

    def criterion_cells(self) -> int:
        """Error-aware (cell, parameter) pairs with an identifiable fraction of at least 0.5:
        those the coverage criterion covers (the m of its Bonferroni correction)."""
        count = 0
        for cell in self.cells:
            if cell.weighting != "error-aware":
                continue
            for i in cell.reference.profiles:
                if coverage_summary(cell.replicates, i, cell.truth[i], 0.95)[
                        "identifiable_fraction"] >= 0.5:
                    count += 1
        return count

    def references_missing_truth(self, weighting: str = "error-aware") -> list[dict]:
        """The noise-free intervals (the references) classed identifiable that exclude the
        true value: the emulators' own bias at that truth, which the replicates inherit."""
        found = []
        for c in self.cells:
            if c.weighting != weighting or c.noise != min(x.noise for x in self.cells):
                continue
            for i, prof in c.reference.profiles.items():
                interval = prof.interval
                if interval.classification == CLASSES[0] and not interval.contains(c.truth[i]):
                    found.append({"design": c.design, "subset": c.subset, "row": c.row,
                                  "parameter": self.names[i],
                                  "ci": [self._natural(i)(interval.lower),
                                         self._natural(i)(interval.upper)],
                                  "truth": self._natural(i)(c.truth[i])})
        return found

    def reference_classes(self, weighting: str = "error-aware") -> dict:
        """{(design, subset, row): {parameter: class on the noise-free data}} of the
        references (error-aware: at the lowest noise level)."""
        cells = [c for c in self.cells if c.weighting == weighting]
        lowest = min((c.noise for c in cells), default=None)
        return {(c.design, c.subset, c.row): {self.names[i]: p.interval.classification
                                              for i, p in c.reference.profiles.items()}
                for c in cells if c.noise == lowest}


def noise_free_data(test, row: int, design: str) -> dict:
    """{qoi: (T,) float series} of test row ``row`` for ``design``: a truth's noise-free data."""
    return {q: np.asarray(s, dtype=float)
            for q, s in test_data(test, row, design_outputs(design)).items()}


def relative_noise(clean: dict, level: float) -> MeasurementNoise:
    """The measurement noise of a coverage study: sd ``level`` x each series' maximum abs(y) of
    the noise-free data ``clean``, as absolute standard deviations."""
    return generating_noise(MeasurementNoise("relative", level), clean)


def coverage_study(emulators: EmulatorSet, validation, test, rows: Sequence[int], *,
                   designs: Sequence[str] = ("D1", "D3"), noise_levels: Sequence[float] = (0.02, 0.05),
                   subsets: dict | None = None, replicates: int = 100,
                   weightings: Sequence[str] = WEIGHTINGS, study_subsets: Sequence[str] = ("a",),
                   options: ProfileOptions = REFERENCE_OPTIONS, n_starts: int = 10,
                   n_validation: int | None = None, chunk: int = 25, seed: int = 0, store=None,
                   refine_runs: int = 0, refine_degree: int = 2,
                   refine_margin: float = REFINE_MARGIN, refine_pad: float = 0.05, simulate=None,
                   executor=None, workers: int | None = None, progress: bool = True
                   ) -> CoverageStudy:
    """Replicate noisy experiments and analyse each one.

    Parameters
    ----------
    emulators : EmulatorSet
        The model's (global) emulators.
    validation : Dataset
        Runs the emulators were not trained on: their error covariance per
        design (the first ``n_validation``, default all).
    test : Dataset
        Simulations whose rows ``rows`` are the true parameters and noise-free data.
    rows : sequence of int
        The truths.
    designs : sequence of str
        Designs (keys of :data:`~hemolib.identifiability.DESIGNS`).
    noise_levels : sequence of float
        Measurement noise, sd as a fraction of each series' maximum abs(y).
    subsets : dict, optional
        {name: fixed parameter names}, held at the true values (default the
        model's :data:`~hemolib.identifiability.SUBSETS`).
    replicates : int
        Replicates per truth, design and noise level.
    weightings : sequence of str
        Of :data:`WEIGHTINGS`.
    study_subsets : sequence of str
        The subsets analysed with the study's weights too.
    options : ProfileOptions
        Of the reference profiles (noise-free data; error-aware ones at the
        lowest noise level, also the warm starts of the others).
    n_starts : int
        Latin-hypercube starts of the references' fits.
    n_validation : int, optional
        Validation runs estimating the emulator covariance.
    chunk : int
        Replicates per parallel task.
    seed : int
        Seed of the noise (replicate r of truth, design and noise level gets
        ``(seed, row, design, level, r)``) and of the references' starts.
    store : path
        Folder of the resumable results (``references/`` and ``replicates/``, each
        in a subfolder named by the checksum of its tasks; with refinement also
        ``region_references/`` and the simulations in ``refinement_runs/``).
    refine_runs : int
        Simulations per truth and design refining the error-aware arm's emulators
        once (:func:`refine_once`; 0: the global emulators). The region comes from
        error-aware noise-free profiles with the global emulators and the
        *largest* noise level's measurement noise, whose profiles are the widest,
        so that it spans the replicates' intervals at every level. Those
        profiles only place the region; the references the replicates start
        from are profiled again with the refined model (lowest noise level, the
        global noise-free fit as an extra start).
    refine_degree : int
        Degree of the local PCA-PCE.
    refine_margin, refine_pad : float
        Of the region (:data:`REFINE_MARGIN`;
        :func:`~hemolib.identifiability.refinement.region_around`).
    simulate : callable, optional
        ``simulate(params, outputs) -> (ok, {qoi: series})`` of the refinement;
        default :func:`~hemolib.identifiability.refinement.ensemble_runs` of the
        model, cached in ``store / "refinement_runs"`` (resumable).
    executor, workers
        Where the tasks run (:func:`hemolib.tasks.map_resumable`).
    progress : bool
        Progress bars.

    Returns
    -------
    CoverageStudy
    """
    space = emulators.space
    samples = None if n_validation is None else slice(0, n_validation)
    setup = _Setup(emulators, test, designs, SUBSETS[space.model] if subsets is None else subsets,
                   design_errors(emulators, validation, designs, samples=samples).emulator)
    store = Path(store)
    run = dict(executor=executor, workers=workers, progress=progress, keyed=True)
    refinement = []
    if refine_runs and "error-aware" in weightings:
        simulate = simulate or ensemble_runs(space.model, store / "refinement_runs",
                                             executor=executor, workers=workers, progress=progress)
        refinement = setup.refine(rows, max(noise_levels), noise_levels, options, n_starts, seed,
                                  store, run, simulate=simulate, runs=refine_runs,
                                  degree=refine_degree, margin=refine_margin, pad=refine_pad)
    settings = [(w, d, s, row) for w in weightings for d in designs for s in setup.subsets
                for row in rows if w == "error-aware" or s in study_subsets]
    refined_of = {setting: setting[0] == "error-aware" and (setting[1], setting[3]) in setup.local
                  for setting in settings}
    reference_tasks = [
        (setup.problem(d, row, s, setup.whitening(d, row, min(noise_levels), refined_of[w, d, s, row])
                       if w == "error-aware" else None, refined_of[w, d, s, row]), None, options,
         n_starts, seed, (setup.local[d, row].start,) if refined_of[w, d, s, row] else ())
        for w, d, s, row in settings]
    references = dict(zip(settings, map_resumable(
        _reference_task, reference_tasks, store / "references", name="reference profiles", **run)))
    cells, tasks = [], []
    for (w, d, s, row) in settings:
        refined = refined_of[w, d, s, row]
        clean = noise_free_data(test, row, d)
        for k, level in enumerate(noise_levels):
            whitening = setup.whitening(d, row, level, refined) if w == "error-aware" else None
            seeds = [(seed, row, designs.index(d), k, r) for r in range(replicates)]
            cells.append(Cell(w, d, s, float(level), int(row), space.to_theta(test.params[row]),
                              references[w, d, s, row], [], "refined" if refined else "global",
                              tuple(seeds)))
            for start in range(0, replicates, chunk):
                tasks.append((len(cells) - 1, (setup.problem(d, row, s, whitening, refined),
                                               references[w, d, s, row], clean,
                                               relative_noise(clean, level),
                                               seeds[start:start + chunk], w == "study")))
    results = map_resumable(_replicates_task, [t for _, t in tasks], store / "replicates",
                            name="replicate chunks", **run)
    for (c, _), found in zip(tasks, results):
        cells[c].replicates.extend(found)
    return CoverageStudy(space.model, tuple(space.names), np.asarray(space.log_scaled), cells,
                         setup.local, refinement)


class _Setup:
    """The problems and error models of a coverage study's settings: per truth (test row),
    design and subset the noise-free problem, its fixed parameters at the truth; the
    error-aware arm's measurement noise plus emulator covariance, global or (``refined``)
    of the local emulators in :attr:`local`."""

    def __init__(self, emulators: EmulatorSet, test, designs, subsets, emulator_errors) -> None:
        self.emulators, self.test, self.designs, self.subsets = emulators, test, designs, subsets
        self.emulator_errors = emulator_errors
        self.local: dict = {}

    def problem(self, design, row, subset, whitening=None, refined=False):
        space = self.emulators.space
        item = self.local.get((design, row)) if refined else None
        model = (EmulatedDesign(self.emulators, design_outputs(design)) if item is None
                 else item.design(self.emulators))
        clean = noise_free_data(self.test, row, design)
        blocks = [clean[q] for q in model.outputs]
        truth = space.to_theta(self.test.params[row])
        free = np.setdiff1d(np.arange(space.dim),
                            [space.index(n) for n in self.subsets[subset]])
        return make_problem(model, np.concatenate(blocks), model.block_sizes,
                            whitening=whitening).with_free(free, truth)

    def error_model(self, design, row, level, refined=False) -> ErrorModel:
        noise = relative_noise(noise_free_data(self.test, row, design), level)
        item = self.local.get((design, row)) if refined else None
        if item is not None:
            return item.errors(noise)
        return ErrorModel(noise, (self.emulator_errors[self.designs.index(design)],))

    def whitening(self, design, row, level, refined=False) -> np.ndarray:
        clean = noise_free_data(self.test, row, design)
        return self.error_model(design, row, level, refined).whitening(
            design_outputs(design), list(clean.values()))

    def refine(self, rows, highest, noise_levels, options, n_starts, seed, store, run, *,
               simulate, runs, degree, margin, pad) -> list[dict]:
        """Refine the error-aware arm once per truth and design (:func:`refine_once`, the
        region from noise-free profiles at the ``highest`` noise level) into
        :attr:`local`; the record of each refinement."""
        region_settings = [(d, s, row) for d in self.designs for s in self.subsets for row in rows]
        region_tasks = [(self.problem(d, row, s, self.whitening(d, row, highest)), None, options,
                         n_starts, seed, ()) for d, s, row in region_settings]
        region_references = dict(zip(region_settings, map_resumable(
            _reference_task, region_tasks, store / "region_references", name="region profiles",
            **run)))
        self.local.update(refine_once(self.emulators, region_references, rows, self.designs,
                                      self.subsets, runs=runs, degree=degree, margin=margin,
                                      pad=pad, seed=seed, simulate=simulate))
        records = []
        for (d, row), item in self.local.items():
            clean = noise_free_data(self.test, row, d)
            blocks = [clean[q] for q in item.outputs]
            share = {arm: {f"{level:g}": self.error_model(d, row, level, arm == "emulator_share")
                           .emulator_share(item.outputs, blocks) for level in noise_levels}
                     for arm in ("emulator_share", "global_emulator_share")}
            records.append({"design": d, "row": int(row), "simulated": int(runs),
                            **{k: v for k, v in item.describe().items() if k != "start"},
                            "region_noise": float(highest), "margin": float(margin), **share})
        return records
