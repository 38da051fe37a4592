"""Identifiability studies: every design and parameter subset of a data set, their
summaries and their files."""

from __future__ import annotations

import concurrent.futures as cf
import json
import warnings
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from ..datasets import atomic_savez
from ..emulator import DEFAULT_OUTPUTS, EmulatorSet, training_mask
from ..errors import IdentifiabilityError
from .likelihood import EmulatedDesign, Problem, design_outputs, make_problem
from .optimize import Fit, fit_mle, jacobian_rank
from .quality import ProfileCheck, check_profile
from .profiles import (Interval, ProblemProfiles, Profile, ProfileOptions, lowest_point,
                       profile_problem, profile_range, replace_fit, restrict_profile)

SUBSETS = {
    "windkessel": {"a": (), "b": ("k1", "k2"), "c": ("k1", "k2", "Rp1", "Rd1", "CT1")},
    "structured-tree": {"a": (), "b": ("k1", "k2"), "c": ("k1", "k2", "rmin"),
                        "d": ("k1", "k2", "rmin", "beta")},
}
"""Fixed parameters of the study's subsets, per model."""

MAX_REPLACEMENTS = 3
"""How often a study replaces the MLE of a design whose profiles found lower points."""


@dataclass
class StudyResult:
    """Profiles of every free parameter of one data set, subset and design.

    Attributes
    ----------
    design, subset : str
        Names of the design and the parameter subset.
    fixed : tuple of int
        Fixed parameter indices.
    fit : Fit
        The MLE of the free parameters (the fixed ones at the values of ``fixed_at``).
    profiles : dict
        {parameter index: Profile}, each with its interval.
    max_rank : int
        The largest rank the design's emulated outputs allow (components x blocks).
    fixed_at : str
        What the fixed parameters are held at: ``"full fit"`` (the design's MLE
        with every parameter free, as in the study).
    replaced : int
        How often the design's MLE was replaced because a profile found a lower point.
    problem : Problem or None
        The least-squares problem (None when loaded without emulators).
    """

    design: str
    subset: str
    fixed: tuple[int, ...]
    fit: Fit
    profiles: dict = field(default_factory=dict)
    max_rank: int = 0
    fixed_at: str = "full fit"
    replaced: int = 0
    problem: Problem | None = field(default=None, repr=False)

    @property
    def intervals(self) -> dict[int, Interval]:
        """{parameter index: Interval}."""
        return {i: p.interval for i, p in self.profiles.items()}


def rank_warning(n_free: int, max_rank: int, design: str) -> str | None:
    """A message when a design cannot constrain all free parameters, else None."""
    if n_free > max_rank:
        return (f"design {design} spans at most {max_rank} output directions but {n_free} "
                "parameters are free: some profiles are flat by construction")
    return None


def warn_rank(n_free: int, max_rank: int, design: str) -> None:
    """Emit :func:`rank_warning` as a UserWarning if it applies."""
    message = rank_warning(n_free, max_rank, design)
    if message:
        warnings.warn(message, stacklevel=2)


def _problem_task(args) -> ProblemProfiles:
    from threadpoolctl import threadpool_limits

    problem, fit, options = args
    with threadpool_limits(1, "blas"):  # the same result in any process, whatever its cores
        return profile_problem(problem, fit, None, options, max_replacements=0)


def run_studies(emulators: EmulatorSet, datasets: dict, designs: Sequence[str] = ("D1", "D2", "D3"),
                subsets: dict | None = None, true_thetas: dict | None = None,
                options: ProfileOptions = ProfileOptions(), n_starts: int = 10,
                noise: float = 0.0, seed: int = 0, executor=None, progress: bool = True) -> dict:
    """Profile likelihoods of several data sets for several designs and parameter subsets.

    For each data set and design the full model (all parameters free) is
    fitted first, by multistart (plus the true parameters as a start when
    given); every subset then holds its fixed parameters at that fit's values
    and profiles its free ones (:func:`~hemolib.identifiability.profile_problem`).
    When any profile point of a design lies below the full fit, that fit was
    not global: it is re-fitted from the point and every subset of the design
    is profiled again (at most :data:`MAX_REPLACEMENTS` times).

    Parameters
    ----------
    emulators : EmulatorSet
        Emulators of every output of the designs.
    datasets : dict
        {key: {qoi: (32,) measured series}}, e.g. keyed by test row.
    designs : sequence of str
        Keys of :data:`DESIGNS`, or QoI names joined by ``+`` (e.g. ``"P1+A3"``).
    subsets : dict, optional
        {name: fixed parameter names}; default the model's :data:`SUBSETS`.
    true_thetas : dict, optional
        {key: theta'} of the data's parameters, used as an extra start of the full fit.
    options : ProfileOptions
        Range, grid, repair and check settings of the profiles.
    n_starts : int
        Latin-hypercube starts of the full fit.
    noise, seed : float, int
        Relative Gaussian noise added to the data (see :func:`make_problem`);
        ``seed`` also seeds the starts.
    executor : concurrent.futures.Executor, optional
        Runs the problems in parallel (default: in this process).
    progress : bool
        Show a progress bar over the problems.

    Returns
    -------
    dict
        {key: [StudyResult]}, one result per design and subset.
    """
    from tqdm.auto import tqdm

    space = emulators.space
    subsets = SUBSETS[space.model] if subsets is None else subsets
    fixed_of = {name: tuple(space.index(n) for n in names) for name, names in subsets.items()}
    free_of = {name: np.setdiff1d(np.arange(space.dim), fixed) for name, fixed in fixed_of.items()}
    models = {design: EmulatedDesign(emulators, design_outputs(design)) for design in designs}
    bases, fits, replaced = {}, {}, {}
    for key, data in datasets.items():
        for design, model in models.items():
            y = np.concatenate([np.asarray(data[q], dtype=float) for q in model.outputs])
            bases[key, design] = base = make_problem(model, y, model.block_sizes, noise=noise,
                                                     seed=seed)
            extra = () if true_thetas is None else (true_thetas[key],)
            fits[key, design] = fit_mle(base, n_starts=n_starts, seed=seed, extra_starts=extra)
            replaced[key, design] = 0
    for design, model in models.items():
        for free in free_of.values():
            warn_rank(free.size, model.n_components * len(model.outputs), design)
    outcomes: dict = {}
    pending = list(bases)
    mapper = map if executor is None else executor.map
    bar = tqdm(total=0, disable=not progress, desc="profiled problems", unit="problem")
    while pending:
        tasks = [((key, design, name), (bases[key, design].with_free(free, fits[key, design].theta),
                                        fits[key, design], options))
                 for key, design in pending for name, free in free_of.items()]
        # the largest problems first, so that the workers finish together
        tasks.sort(key=lambda t: -t[1][0].free.size * t[1][0].data.size)
        bar.total += len(tasks)
        bar.refresh()
        for (task_key, _), outcome in zip(tasks, mapper(_problem_task, [t for _, t in tasks])):
            outcomes[task_key] = outcome
            bar.update()
        again = []
        for key, design in pending:
            low, theta = lowest_point(p for (k, d, _), o in outcomes.items() if (k, d) == (key, design)
                                      for p in o.profiles.values())
            if low < fits[key, design].nll - options.tol and replaced[key, design] < MAX_REPLACEMENTS:
                fits[key, design] = replace_fit(bases[key, design], fits[key, design], theta)
                replaced[key, design] += 1
                again.append((key, design))
        pending = again
    bar.close()
    studies = {}
    for key in datasets:
        studies[key] = []
        for design, model in models.items():
            fit = fits[key, design]
            for name, free in free_of.items():
                problem = bases[key, design].with_free(free, fit.theta)
                result = StudyResult(design, name, fixed_of[name],
                                     replace(fit, rank=jacobian_rank(problem, fit.theta[free])),
                                     max_rank=model.n_components * len(model.outputs),
                                     replaced=replaced[key, design], problem=problem)
                for i, prof in outcomes[key, design, name].profiles.items():
                    result.profiles[i] = replace(prof, mle_replaced=replaced[key, design] > 0)
                studies[key].append(result)
    return studies


def run_study(emulators: EmulatorSet, data: dict, designs: Sequence[str] = ("D1", "D2", "D3"),
              subsets: dict | None = None, true_theta: np.ndarray | None = None,
              **options) -> list[StudyResult]:
    """:func:`run_studies` for one data set ``data`` ({qoi: (32,) series}).

    Parameters
    ----------
    true_theta : numpy.ndarray, optional
        theta' of the data's parameters, an extra start of the full fit.
    **options
        Passed to :func:`run_studies` (options, n_starts, executor, progress, ...).
    """
    thetas = None if true_theta is None else {0: true_theta}
    return run_studies(emulators, {0: data}, designs, subsets, thetas, **options)[0]


def study_window(results: Sequence[StudyResult]) -> list[StudyResult]:
    """The results restricted to the study's window, [0.5, 1.5] x the MLE in theta' clipped
    to the bounds (see :func:`~hemolib.identifiability.restrict_profile`): the published
    analysis's ranges, from profiles computed over the whole bounds."""
    out = []
    for result in results:
        if result.problem is None:
            raise IdentifiabilityError("restricting profiles needs their problems; load the "
                                       "studies with their emulators")
        model = result.problem.model
        profiles = {}
        for i, prof in result.profiles.items():
            lo, hi = profile_range(prof.mle, model.lower[i], model.upper[i], "study")
            profiles[i] = restrict_profile(result.problem, prof, lo, hi)
        out.append(replace(result, profiles=profiles))
    return out


def _natural(space, index: int, value):
    if value is None:
        return None
    return float(np.exp(value) if space.log_scaled[index] else value)


def summary_rows(results: Sequence[StudyResult], space, dataset: int) -> list[dict]:
    """Plain-data rows (natural units) of a study, one per profiled parameter.

    Each row holds the data set, subset, design, parameter, MLE, interval
    (``ci``, None for an open end, with ``open`` giving why), class, the
    profiled range in natural units and by name (``profile_range``), the
    Jacobian rank, what the fixed parameters were held at, and the profile's
    ``quality`` record (:meth:`Profile.quality`).
    """
    rows = []
    for result in results:
        for index, prof in result.profiles.items():
            interval = prof.interval
            rows.append({"dataset": dataset, "subset": result.subset, "design": result.design,
                         "param": space.names[index], "mle": _natural(space, index, prof.mle),
                         "ci": [_natural(space, index, interval.lower),
                                _natural(space, index, interval.upper)],
                         "class": interval.classification,
                         "open": [interval.open_lower, interval.open_upper],
                         "disjoint": interval.disjoint,
                         "range": [_natural(space, index, prof.grid[0]),
                                   _natural(space, index, prof.grid[-1])],
                         "profile_range": prof.range,
                         "rank": result.fit.rank, "max_rank": result.max_rank,
                         "fixed_at": result.fixed_at,
                         "quality": prof.quality(space.names)})
    return rows


def default_datasets(test, n: int = 5) -> list[int]:
    """Test rows profiled by the notebooks: the first ``n`` successful ones inside the
    training filter (the emulators are validated there)."""
    return [int(i) for i in np.flatnonzero(training_mask(test))[:n]]


def test_data(test, row: int, outputs: Sequence[str] = DEFAULT_OUTPUTS) -> dict:
    """{qoi: (32,) series} of one row of a data set."""
    return {q: test.series(q)[row] for q in outputs}


_PROFILE_ARRAYS = ("grid", "nll", "theta", "status", "repaired", "at_bound", "outside", "theta_mle")
_INTERVAL_FIELDS = ("lower", "upper", "classification", "threshold", "open_lower", "open_upper",
                    "disjoint")


def save_studies(path, studies: dict, space, config: dict | None = None) -> None:
    """Write {dataset row: [StudyResult]} to an npz file, every field of the results.

    Parameters
    ----------
    path : path
        The npz file (written atomically).
    studies : dict
        {row: [StudyResult]}.
    space : ParameterSpace
        Names the parameters.
    config : dict, optional
        JSON-serialisable description of how the emulators were built (data
        set, training size, degree, ...), so that the problems can be rebuilt
        (``python -m hemolib check-profiles``).
    """
    arrays, entries = {}, []
    for row, results in studies.items():
        for result in results:
            key = f"{row}/{result.design}/{result.subset}"
            arrays[f"{key}/fit/theta"] = result.fit.theta
            arrays[f"{key}/fit/starts"] = result.fit.starts
            if result.problem is not None:
                arrays[f"{key}/problem/data"] = result.problem.data
                arrays[f"{key}/problem/weights"] = result.problem.weights
                arrays[f"{key}/problem/theta_fixed"] = result.problem.theta_fixed
            profiles = {}
            for i, prof in result.profiles.items():
                name = space.names[i]
                for a in _PROFILE_ARRAYS:
                    arrays[f"{key}/{name}/{a}"] = getattr(prof, a)
                profiles[name] = {"mle": prof.mle, "nll_mle": prof.nll_mle, "range": prof.range,
                                  "check": None if np.isnan(prof.check) else prof.check,
                                  "mle_replaced": prof.mle_replaced,
                                  "interval": {f: getattr(prof.interval, f) for f in _INTERVAL_FIELDS}}
            entries.append({"row": int(row), "design": result.design, "subset": result.subset,
                            "fixed": [space.names[i] for i in result.fixed],
                            "fit": {"nll": result.fit.nll, "success": result.fit.success,
                                    "status": result.fit.status, "rank": result.fit.rank},
                            "max_rank": result.max_rank, "fixed_at": result.fixed_at,
                            "replaced": result.replaced, "profiles": profiles})
    meta = {"model": space.model, "param_names": list(space.names), "results": entries,
            "config": config or {}}
    arrays["meta"] = np.array(json.dumps(meta))
    atomic_savez(path, **arrays)


def read_meta(path) -> dict:
    """The JSON description stored by :func:`save_studies` (model, names, config, results)."""
    with np.load(path) as data:
        if "meta" not in data.files:
            raise IdentifiabilityError(f"{str(path)!r} is not a studies file of this hemolib "
                                       "version; rerun the notebook that wrote it")
        return json.loads(str(data["meta"]))


def load_studies(path, emulators: EmulatorSet | None = None) -> dict:
    """Inverse of :func:`save_studies`: {dataset row: [StudyResult]}.

    With ``emulators`` (built as the file's ``config`` describes) each result's
    ``problem`` is rebuilt, so that its profiles can be checked or extended.
    """
    meta = read_meta(path)
    names = meta["param_names"]
    studies: dict[int, list[StudyResult]] = {}
    with np.load(path) as data:
        for entry in meta["results"]:
            key = f"{entry['row']}/{entry['design']}/{entry['subset']}"
            fixed = tuple(names.index(n) for n in entry["fixed"])
            f = entry["fit"]
            fit = Fit(data[f"{key}/fit/theta"], float(f["nll"]), bool(f["success"]),
                      int(f["status"]), data[f"{key}/fit/starts"], int(f["rank"]))
            problem = None
            if emulators is not None and f"{key}/problem/data" in data.files:
                model = EmulatedDesign(emulators, design_outputs(entry["design"]))
                problem = Problem(model, data[f"{key}/problem/data"], data[f"{key}/problem/weights"],
                                  np.setdiff1d(np.arange(len(names)), fixed),
                                  data[f"{key}/problem/theta_fixed"])
            result = StudyResult(entry["design"], entry["subset"], fixed, fit,
                                 max_rank=int(entry["max_rank"]), fixed_at=entry["fixed_at"],
                                 replaced=int(entry["replaced"]), problem=problem)
            for name, p in entry["profiles"].items():
                i = names.index(name)
                arrays = {a: data[f"{key}/{name}/{a}"] for a in _PROFILE_ARRAYS}
                result.profiles[i] = Profile(
                    i, mle=float(p["mle"]), nll_mle=float(p["nll_mle"]), range=p["range"],
                    check=float("nan") if p["check"] is None else float(p["check"]),
                    mle_replaced=bool(p["mle_replaced"]), interval=Interval(**p["interval"]),
                    **arrays)
            studies.setdefault(int(entry["row"]), []).append(result)
    return studies


def _check_task(args) -> ProfileCheck:
    from threadpoolctl import threadpool_limits

    problem, prof, every, seed = args
    with threadpool_limits(1, "blas"):
        return check_profile(problem, prof, every, seed=seed)


def check_studies(path, every: int = 5, tolerance: float = 0.01, workers: int = 1,
                  train_path=None, seed: int = 1, progress: bool = True) -> dict:
    """:func:`~hemolib.identifiability.check_profile` over every profile of a studies file.

    The emulators are fitted again as the file's ``config`` describes and the
    problems rebuilt from the stored data and weights.

    Parameters
    ----------
    path : path
        A file written by :func:`save_studies` with a ``config``.
    every : int
        Stride of the checked points.
    tolerance : float
        Improvements of -LL above this are reported individually.
    workers : int
        Processes running the checks.
    train_path : path, optional
        The training set, if it moved since the file was written.
    seed : int
        Seed of the checks' Latin-hypercube starts.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        ``file``, ``every``, ``profiles``, ``checked_points``, ``largest``
        (improvement), ``improved`` (checked points and profiles improved by
        more than ``tolerance``, with their keys and values) and ``jumps``
        (profiles with jumps).
    """
    from tqdm.auto import tqdm

    from ..emulator import emulators_from_config

    meta = read_meta(path)
    if not meta.get("config"):
        raise IdentifiabilityError(f"{str(path)!r} records no emulator config; it cannot be checked")
    emulators = emulators_from_config(meta["config"], train_path)
    studies = load_studies(path, emulators)
    names = meta["param_names"]
    items = [(row, result, i, prof) for row, results in studies.items() for result in results
             for i, prof in result.profiles.items()]
    tasks = [(result.problem, prof, every, seed) for _, result, _, prof in items]
    pool = cf.ProcessPoolExecutor(max_workers=workers) if workers > 1 else None
    try:
        mapper = map if pool is None else pool.map
        checks = list(tqdm(mapper(_check_task, tasks), total=len(tasks), disable=not progress,
                           desc=f"checking {path}", unit="profile"))
    finally:
        if pool is not None:
            pool.shutdown()
    improved, jumps = [], []
    for (row, result, i, prof), check in zip(items, checks):
        key = {"dataset": row, "design": result.design, "subset": result.subset, "param": names[i]}
        for k, gain in zip(check.points, check.improvement):
            if gain > tolerance:
                improved.append(key | {"value": float(prof.grid[k]), "nll": float(prof.nll[k]),
                                       "above_level": float(prof.nll[k] - prof.interval.threshold),
                                       "improvement": float(gain)})
        if prof.jumps().size:
            jumps.append(key | {"values": prof.grid[prof.jumps()].tolist()})
    return {"file": str(path), "every": every, "tolerance": tolerance, "profiles": len(items),
            "checked_points": int(sum(c.points.size for c in checks)),
            "largest": max((c.largest for c in checks), default=0.0), "improved": improved,
            "profiles_improved": len({(d["dataset"], d["design"], d["subset"], d["param"])
                                      for d in improved}),
            "jumps": jumps}


def profile_datasets(emulators: EmulatorSet, test, rows: Sequence[int], workers: int = 1,
                     **options) -> dict:
    """:func:`run_studies` for several rows of a test data set, in parallel.

    Parameters
    ----------
    emulators : EmulatorSet
        Emulators of every output of the designs.
    test : Dataset
        Test data set; its rows give the data and the true parameters (an extra start).
    rows : sequence of int
        Rows to profile.
    workers : int
        Processes running the profiles (1: in this process).
    **options
        Passed to :func:`run_studies` (designs, subsets, options, n_starts, ...).

    Returns
    -------
    dict
        {row: [StudyResult]}.
    """
    space = emulators.space
    pool = cf.ProcessPoolExecutor(max_workers=workers) if workers > 1 else None
    try:
        return run_studies(emulators, {row: test_data(test, row) for row in rows},
                           true_thetas={row: space.to_theta(test.params[row]) for row in rows},
                           executor=pool, **options)
    finally:
        if pool is not None:
            pool.shutdown()
