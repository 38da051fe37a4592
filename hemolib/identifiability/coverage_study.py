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
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..emulator import EmulatorSet
from ..errors import HemolibError
from ..tasks import map_resumable
from .coverage import (Replicate, coverage_summary, generating_noise, noisy_data,
                       replicate_intervals, with_data)
from .likelihood import block_weights, design_outputs, make_problem
from .models import EmulatedDesign
from .noise import ErrorModel, MeasurementNoise, design_errors
from .profiles import CLASSES, ProblemProfiles, ProfileOptions
from .study import SUBSETS, _natural, _problem_task, test_data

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
        Noise level: standard deviation relative to each series' maximum |y|.
    row : int
        Test-set row of the true parameters.
    truth : numpy.ndarray
        (P,) their theta'.
    reference : ProblemProfiles
        Profiles of the noise-free data the replicates start from.
    replicates : list of Replicate
        The analysed replicates (failed ones included).
    """

    weighting: str
    design: str
    subset: str
    noise: float
    row: int
    truth: np.ndarray
    reference: ProblemProfiles
    replicates: list


def _replicates_task(args) -> list[Replicate]:
    """Analyse the replicates of one chunk (single-threaded BLAS: the same result in any
    process)."""
    from threadpoolctl import threadpool_limits

    problem, reference, clean, noise, seeds, study_weights = args
    sizes = [clean[q].size for q in clean]
    out = []
    with threadpool_limits(1, "blas"):
        for seed in seeds:
            data = np.concatenate(list(noisy_data(clean, noise, seed).values()))
            try:
                whitening = np.diag(block_weights(data, sizes)) if study_weights else None
            except HemolibError as exc:  # the study's weights need positive block means
                out.append(Replicate(np.full(problem.theta_fixed.size, np.nan), np.nan,
                                     failed=f"{type(exc).__name__}: {exc}"))
                continue
            out.append(replicate_intervals(with_data(problem, data, whitening), reference))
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

    def _natural(self, index: int):
        return lambda value: _natural(self, index, value)

    def summary(self, confidence: float) -> dict:
        """{weighting: {design: {subset: {noise: {row: {parameter: statistics}}}}}}, the
        statistics of :func:`~hemolib.identifiability.coverage.coverage_summary` with bands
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
                                  "ci": [_natural(self, i, interval.lower),
                                         _natural(self, i, interval.upper)],
                                  "truth": _natural(self, i, c.truth[i])})
        return found

    def reference_classes(self, weighting: str = "error-aware") -> dict:
        """{(design, subset, row): {parameter: class on the noise-free data}} of the
        references (error-aware: at the lowest noise level)."""
        return {(c.design, c.subset, c.row): {self.names[i]: p.interval.classification
                                              for i, p in c.reference.profiles.items()}
                for c in self.cells if c.weighting == weighting}


def coverage_study(emulators: EmulatorSet, validation, test, rows: Sequence[int], *,
                   designs: Sequence[str] = ("D1", "D3"), noise_levels: Sequence[float] = (0.02, 0.05),
                   subsets: dict | None = None, replicates: int = 100,
                   weightings: Sequence[str] = WEIGHTINGS, study_subsets: Sequence[str] = ("a",),
                   options: ProfileOptions = REFERENCE_OPTIONS, n_starts: int = 10,
                   n_validation: int | None = None, chunk: int = 25, seed: int = 0, store=None,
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
        Measurement noise, sd as a fraction of each series' maximum |y|.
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
        in a subfolder named by the checksum of its tasks).
    executor, workers
        Where the tasks run (:func:`hemolib.tasks.map_resumable`).
    progress : bool
        Progress bars.

    Returns
    -------
    CoverageStudy
    """
    space = emulators.space
    subsets = SUBSETS[space.model] if subsets is None else subsets
    samples = None if n_validation is None else slice(0, n_validation)
    emulator_errors = design_errors(emulators, validation, designs, samples=samples).emulator
    lowest = min(noise_levels)
    store = Path(store)

    def problem(design, row, subset, whitening=None):
        model = EmulatedDesign(emulators, design_outputs(design))
        blocks = [test_data(test, row)[q] for q in model.outputs]
        truth = space.to_theta(test.params[row])
        free = np.setdiff1d(np.arange(space.dim), [space.index(n) for n in subsets[subset]])
        return make_problem(model, np.concatenate(blocks), model.block_sizes,
                            whitening=whitening).with_free(free, truth)

    def error_whitening(design, row, level, index):
        outputs = design_outputs(design)
        clean = {q: test_data(test, row)[q] for q in outputs}
        noise = generating_noise(MeasurementNoise("relative", level), clean)
        return ErrorModel(noise, (emulator_errors[index],)).whitening(
            outputs, list(clean.values()))

    settings = [(w, d, s, row) for w in weightings for d in designs for s in subsets
                for row in rows if w == "error-aware" or s in study_subsets]
    reference_tasks = [
        (problem(d, row, s, error_whitening(d, row, lowest, designs.index(d))
                 if w == "error-aware" else None), None, options, n_starts, seed, ())
        for w, d, s, row in settings]
    references = dict(zip(settings, map_resumable(
        _reference_task, reference_tasks, store / "references", executor=executor,
        workers=workers, progress=progress, name="reference profiles", keyed=True)))
    cells, tasks = [], []
    for (w, d, s, row) in settings:
        outputs = design_outputs(d)
        clean = {q: np.asarray(test_data(test, row)[q], dtype=float) for q in outputs}
        for k, level in enumerate(noise_levels):
            index = designs.index(d)
            whitening = error_whitening(d, row, level, index) if w == "error-aware" else None
            noise = generating_noise(MeasurementNoise("relative", level), clean)
            seeds = [(seed, row, index, k, r) for r in range(replicates)]
            cells.append(Cell(w, d, s, float(level), int(row), space.to_theta(test.params[row]),
                              references[w, d, s, row], []))
            for start in range(0, replicates, chunk):
                tasks.append((len(cells) - 1, (problem(d, row, s, whitening),
                                               references[w, d, s, row], clean, noise,
                                               seeds[start:start + chunk], w == "study")))
    results = map_resumable(_replicates_task, [t for _, t in tasks], store / "replicates",
                            executor=executor, workers=workers, progress=progress,
                            name="replicate chunks", keyed=True)
    for (c, _), found in zip(tasks, results):
        cells[c].replicates.extend(found)
    return CoverageStudy(space.model, tuple(space.names), np.asarray(space.log_scaled), cells)


def pooled_coverage(summary: dict, weighting: str = "error-aware") -> dict:
    """{design: {noise: {"coverage", "n"}}}: coverage among the replicates classed
    identifiable, pooled over subsets, truths and parameters (None without any)."""
    out: dict = {}
    for design, by_subset in summary.get(weighting, {}).items():
        for by_noise in by_subset.values():
            for noise, by_row in by_noise.items():
                entry = out.setdefault(design, {}).setdefault(noise, {"covered": 0, "n": 0})
                for stats in by_row.values():
                    for s in stats.values():
                        entry["n"] += s["n_identifiable"]
                        entry["covered"] += s["covered_identifiable"]
    return {d: {k: {"coverage": e["covered"] / e["n"] if e["n"] else None, "n": e["n"]}
                for k, e in by_noise.items()} for d, by_noise in out.items()}


def sharpness(study: CoverageStudy, summary: dict, design: str = "D3") -> list[dict]:
    """Parameters identifiable on the noise-free data under ``design`` (error-aware
    references) with their identifiable fraction at the lowest noise level."""
    levels = sorted({c.noise for c in study.cells})
    rows = []
    for (d, subset, row), classes in sorted(study.reference_classes().items()):
        if d != design:
            continue
        for name, found in classes.items():
            if found == CLASSES[0]:
                stats = summary["error-aware"][d][subset][f"{levels[0]:g}"][str(row)][name]
                rows.append({"subset": subset, "row": row, "parameter": name,
                             "identifiable_fraction": stats["identifiable_fraction"]})
    return rows


def criterion_failures(summary: dict, nominal: float = 0.95) -> list[dict]:
    """Error-aware settings whose parameter is identifiable in at least half the replicates
    but whose coverage band lies below ``nominal``: the coverage criterion's failures."""
    failures = []
    for design, by_subset in summary.get("error-aware", {}).items():
        for subset, by_noise in by_subset.items():
            for noise, by_row in by_noise.items():
                for row, stats in by_row.items():
                    for name, s in stats.items():
                        if s["n"] and s["identifiable_fraction"] >= 0.5 and s["band"][1] < nominal:
                            failures.append({"design": design, "subset": subset, "noise": noise,
                                             "row": row, "parameter": name, **s})
    return failures
