"""Identifiability studies: every design and parameter subset of a data set
(:func:`run_studies`), the MLE of each design shared by the subsets held at it and replaced
when their profiles find a lower point. Their tables are in
:mod:`~hemolib.identifiability.study_tables`, their files in
:mod:`~hemolib.identifiability.study_files`."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import numpy as np

from ..emulator import DEFAULT_OUTPUTS, EmulatorSet, training_mask
from ..errors import IdentifiabilityError
from ..tasks import executor_scope
from .likelihood import Problem, design_outputs, make_problem
from .models import EmulatedDesign
from .offsets import with_offsets
from .noise import STUDY_ERRORS, ErrorModel
from .optimize import Fit, fit_mle, jacobian_rank
from .intervals import Interval
from .profiles import ProblemProfiles, ProfileOptions, lowest_point, profile_problem, replace_fit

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
        The MLE of the free parameters (the fixed ones held as ``fixed_at`` says).
    profiles : dict
        {parameter index: Profile}, each with its interval.
    max_rank : int
        The largest rank the design's emulated outputs allow (components x blocks).
    fixed_at : str
        What the fixed parameters are held at: ``"full fit"`` (the design's MLE
        with every parameter free, as in the study), ``"truth"`` (the true
        values of synthetic data) or ``"given"`` (values the user gave).
    replaced : int
        How often the MLE was replaced because a profile found a lower point.
    problem : Problem or None
        The least-squares problem (None when loaded without emulators).
    errors : dict
        The error model of the likelihood (:meth:`ErrorModel.describe`).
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
    errors: dict = field(default_factory=lambda: STUDY_ERRORS.describe())

    @property
    def intervals(self) -> dict[int, Interval]:
        """{parameter index: Interval}."""
        return {i: p.interval for i, p in self.profiles.items()}

    @property
    def key(self) -> str:
        """``"design/subset/fixed_at"``, e.g. ``"D3/c/truth"``: what tells the results of one
        data set apart."""
        return f"{self.design}/{self.subset}/{self.fixed_at}"


def keyed(results: Sequence[StudyResult]) -> dict[str, StudyResult]:
    """{:attr:`StudyResult.key`: result} of the results of one data set.

    Raises
    ------
    IdentifiabilityError
        If two results share a key (results of different studies, e.g. two
        likelihoods, mixed).
    """
    out: dict[str, StudyResult] = {}
    for result in results:
        if result.key in out:
            raise IdentifiabilityError(f"two results are both {result.key!r}; pass the results "
                                       "of one study of one data set")
        out[result.key] = result
    return out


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


FIXED_AT = ("full fit", "truth")
"""What reduced subsets can hold their fixed parameters at, besides user-given values:
the design's fit with every parameter free (the study) or the true values of synthetic data."""


def _problem_task(args, executor=None) -> tuple[Fit, ProblemProfiles]:
    """Profile one problem; fit it first when no fit is given (a subset held at values of
    its own, whose MLE may then be replaced by its profiles). ``executor``: where the
    independent paths of its repair rounds run (``options.share_within_round`` False)."""
    from threadpoolctl import threadpool_limits

    problem, fit, options, n_starts, seed, extra = args
    with threadpool_limits(1, "blas"):  # the same result in any process, whatever its cores
        if fit is None:
            fit = fit_mle(problem, n_starts=n_starts, seed=seed, extra_starts=extra)
            return fit, profile_problem(problem, fit, None, options,
                                        max_replacements=MAX_REPLACEMENTS, executor=executor)
        return fit, profile_problem(problem, fit, None, options, max_replacements=0,
                                    executor=executor)


def _held_values(choice, key, full_fit: Fit, truths, space) -> np.ndarray:
    """theta' holding a reduced subset's fixed parameters as ``choice`` says."""
    if isinstance(choice, Mapping):
        theta = full_fit.theta.copy()
        natural = space.from_theta(theta)
        index = [space.index(name) for name in choice]
        natural[index] = list(choice.values())
        theta[index] = space.to_theta(natural)[index]
        return theta
    return full_fit.theta if choice == "full fit" else np.asarray(truths[key], dtype=float)


def _choice_name(choice) -> str:
    """The name a choice of fixed values is recorded under (checked)."""
    if isinstance(choice, Mapping):
        return "given"
    if choice not in FIXED_AT:
        raise IdentifiabilityError(f"fixed_at must be one of {FIXED_AT} or {{parameter: value}}, "
                                   f"got {choice!r}")
    return choice


def run_studies(emulators: EmulatorSet, datasets: dict, designs: Sequence[str] = ("D1", "D2", "D3"),
                subsets: dict | None = None, *, errors: ErrorModel = STUDY_ERRORS,
                truths: dict | None = None, start_at_truth: bool = False,
                fixed_at="full fit", options: ProfileOptions = ProfileOptions(), n_starts: int = 10, seed: int = 0,
                local: Mapping | None = None, offsets=None, executor=None,
                progress: bool = True) -> dict:
    """Profile likelihoods of several data sets for several designs and parameter subsets.

    For each data set and design the full model (all parameters free) is
    fitted first by multistart; every subset then profiles its free parameters
    (:func:`~hemolib.identifiability.profile_problem`) with its fixed ones held
    at ``fixed_at``. When a profile point of a problem held at the full fit
    lies below that fit, the fit was not global: it is re-fitted from the
    point and every such problem of the design is profiled again (at most
    :data:`MAX_REPLACEMENTS` times). Subsets held elsewhere are problems of
    their own, with their own multistart fit.

    Parameters
    ----------
    emulators : EmulatorSet
        Emulators of every output of the designs.
    datasets : dict
        {key: data set}: {qoi: (32,) series at the analysis instants}, or an
        :class:`~hemolib.observation.Observation` of samples at their own times.
    designs : sequence of str
        Keys of :data:`DESIGNS`, or QoI names joined by ``+`` (e.g. ``"P1+A3"``).
    subsets : dict, optional
        {name: fixed parameter names}; default the model's :data:`SUBSETS`.
    errors : ErrorModel
        Measurement noise plus emulator error (default: the study's weights,
        the emulator taken as exact).
    truths : dict, optional
        {key: theta'} of the data's true parameters (synthetic data).
    start_at_truth : bool
        Add the true parameters as a start of every fit (the study's setting).
    fixed_at : {"full fit", "truth"}, mapping, or a tuple of them
        What reduced subsets hold their fixed parameters at: the design's full
        fit (the study), the true values, or {parameter: natural value}; a
        tuple profiles each reduced subset once per choice.
    options : ProfileOptions
        Range, grid, repair and check settings of the profiles.
    n_starts : int
        Latin-hypercube starts of each multistart fit.
    seed : int
        Seed of the starts.
    local : mapping, optional
        {(key, design): LocalEmulator} (:mod:`~hemolib.identifiability.refinement`):
        those designs use the local emulators in their region, the measurement
        part of ``errors`` plus the local error covariance, and the local
        emulators' start as an extra start of the full fit.
    offsets : Offsets, optional
        Time offsets of some measured quantities (files not synchronised with the
        inflow), concentrated out of every fit of a design that holds them
        (:mod:`~hemolib.identifiability.offsets`).
    executor : concurrent.futures.Executor, optional
        Runs the problems in parallel (default: in this process).
    progress : bool
        Show a progress bar over the problems.

    Returns
    -------
    dict
        {key: [StudyResult]}, per data set its designs x subsets x choices of
        ``fixed_at``, in that order (a subset without fixed parameters once,
        ``fixed_at="none"``).
    """
    from tqdm.auto import tqdm

    plan = _StudyPlan(emulators.space, subsets, fixed_at, truths, start_at_truth)
    plan.fit_designs(emulators, datasets, designs, errors, local or {}, n_starts, seed, offsets)
    outcomes: dict = {}
    pending, first = list(plan.bases), True
    mapper = map if executor is None else executor.map
    bar = tqdm(total=0, disable=not progress, desc="profiled problems", unit="problem")
    while pending:
        tasks = plan.tasks(pending, first, options, n_starts, seed)
        bar.total += len(tasks)
        bar.refresh()
        # one problem whose paths are independent: its rounds' paths go to the executor
        alone = len(tasks) == 1 and executor is not None and not options.share_within_round
        outcomes_of = ([_problem_task(tasks[0][1], executor)] if alone
                       else mapper(_problem_task, [t[1] for t in tasks]))
        for (problem_key, _), outcome in zip(tasks, outcomes_of):
            outcomes[problem_key] = outcome
            bar.update()
        pending, first = plan.replace_fits(pending, outcomes, options.tol), False
    bar.close()
    return plan.results(datasets, outcomes)


class _StudyPlan:
    """The problems of :func:`run_studies`: per data set and design the full problem and its
    MLE, per subset and choice of held values the problem profiled."""

    def __init__(self, space, subsets, fixed_at, truths, start_at_truth) -> None:
        self.space = space
        self.subsets = SUBSETS[space.model] if subsets is None else subsets
        self.fixed_of = {name: tuple(space.index(n) for n in names)
                         for name, names in self.subsets.items()}
        self.free_of = {name: np.setdiff1d(np.arange(space.dim), fixed)
                        for name, fixed in self.fixed_of.items()}
        self.choices = tuple(fixed_at) if isinstance(fixed_at, (tuple, list)) else (fixed_at,)
        names = [_choice_name(choice) for choice in self.choices]  # checked before any fit
        if (start_at_truth or "truth" in names) and truths is None:
            raise IdentifiabilityError("start_at_truth and fixed_at='truth' need the true "
                                       "parameters (truths)")
        self.truths, self.start_at_truth = truths, start_at_truth
        self.bases, self.fits, self.replaced, self.described, self.held = {}, {}, {}, {}, {}

    def fit_designs(self, emulators, datasets, designs, errors, local, n_starts, seed,
                    offsets=None) -> None:
        """The full problem of every data set and design, its multistart MLE, and the held
        problems {(key, design, subset, held at): choice}."""
        for key, data in datasets.items():
            for design in designs:
                refined = local.get((key, design))
                if refined is None:
                    model, error_model = EmulatedDesign(emulators, design_outputs(design)), errors
                    extra = ()
                else:
                    model, error_model = refined.design(emulators), refined.errors(errors.measurement)
                    extra = (refined.start,)
                model = with_offsets(model, offsets)
                values, whitening = error_model.weighted(model.outputs, data)
                self.bases[key, design] = base = make_problem(model, values, model.block_sizes,
                                                              whitening=whitening)
                self.described[key, design] = error_model.describe()
                extra += (self.truths[key],) if self.start_at_truth else ()
                self.fits[key, design] = fit_mle(base, n_starts=n_starts, seed=seed,
                                                 extra_starts=extra)
                self.replaced[key, design] = 0
                for free in self.free_of.values():
                    warn_rank(free.size, model.n_components * len(model.outputs), design)
                for name in self.subsets:
                    fixed = self.fixed_of[name]
                    for choice in (self.choices if fixed else ("full fit",)):
                        label = _choice_name(choice) if fixed else "none"
                        self.held[key, design, name, label] = choice

    def tasks(self, pending, first: bool, options, n_starts, seed) -> list:
        """(problem key, arguments of :func:`_problem_task`) of the problems to profile: those
        held at the full fit of a pending design, and in the first round the others; the
        largest first, so that the workers finish together."""
        tasks = []
        for problem_key, choice in self.held.items():
            key, design, name, _ = problem_key
            on_fit = _choice_name(choice) == "full fit"
            if (key, design) not in pending or (not on_fit and not first):
                continue
            fit = self.fits[key, design] if on_fit else None
            theta = _held_values(choice, key, self.fits[key, design], self.truths, self.space)
            extra = (self.truths[key],) if self.start_at_truth and fit is None else ()
            problem = self.bases[key, design].with_free(self.free_of[name], theta)
            tasks.append((problem_key, (problem, fit, options, n_starts, seed, extra)))
        tasks.sort(key=lambda t: -t[1][0].free.size * t[1][0].data.size)
        return tasks

    def replace_fits(self, pending, outcomes, tol: float) -> list:
        """The designs whose MLE a profile held at it undercut by more than ``tol``, their
        MLE replaced (at most :data:`MAX_REPLACEMENTS` times): to be profiled again."""
        again = []
        for key, design in pending:
            low, theta = lowest_point(p for k, (_, o) in outcomes.items()
                                      if k[:2] == (key, design)
                                      and _choice_name(self.held[k]) == "full fit"
                                      for p in o.profiles.values())
            if (low < self.fits[key, design].nll - tol
                    and self.replaced[key, design] < MAX_REPLACEMENTS):
                self.fits[key, design] = replace_fit(self.bases[key, design],
                                                     self.fits[key, design], theta)
                self.replaced[key, design] += 1
                again.append((key, design))
        return again

    def results(self, datasets, outcomes) -> dict:
        """{key: [StudyResult]} in the order of the held problems."""
        studies = {key: [] for key in datasets}
        for problem_key, choice in self.held.items():
            key, design, name, label = problem_key
            base = self.bases[key, design]
            outcome = outcomes[problem_key][1]
            fit = outcome.fit
            times = (self.replaced[key, design] if _choice_name(choice) == "full fit"
                     else outcome.replaced)
            free = self.free_of[name]
            problem = base.with_free(free, fit.theta)
            result = StudyResult(design, name, self.fixed_of[name],
                                 replace(fit, rank=jacobian_rank(problem, fit.theta[free])),
                                 max_rank=base.model.n_components * len(base.model.outputs),
                                 fixed_at=label, replaced=times, problem=problem,
                                 errors=self.described[key, design])
            for i, prof in outcome.profiles.items():
                result.profiles[i] = replace(prof, mle_replaced=times > 0)
            studies[key].append(result)
        return studies


def run_study(emulators: EmulatorSet, data: dict, designs: Sequence[str] = ("D1", "D2", "D3"),
              subsets: dict | None = None, truth: np.ndarray | None = None,
              **options) -> list[StudyResult]:
    """:func:`run_studies` for one data set ``data`` ({qoi: (32,) series} or an Observation).

    Parameters
    ----------
    truth : numpy.ndarray, optional
        theta' of the data's true parameters (synthetic data).
    **options
        Passed to :func:`run_studies` (errors, fixed_at, options, n_starts, ...).
    """
    truths = None if truth is None else {0: truth}
    return run_studies(emulators, {0: data}, designs, subsets, truths=truths, **options)[0]


def default_datasets(test, n: int = 5) -> list[int]:
    """Test rows profiled by the notebooks: the first ``n`` successful ones inside the
    training filter (the emulators are validated there)."""
    return [int(i) for i in np.flatnonzero(training_mask(test))[:n]]


def test_data(test, row: int, outputs: Sequence[str] = DEFAULT_OUTPUTS) -> dict:
    """{qoi: (32,) series} of one row of a data set."""
    return {q: test.series(q)[row] for q in outputs}


def profile_datasets(emulators: EmulatorSet, test, rows: Sequence[int], workers: int = 1,
                     executor=None, **options) -> dict:
    """:func:`run_studies` for several rows of a test data set, in parallel.

    Parameters
    ----------
    emulators : EmulatorSet
        Emulators of every output of the designs.
    test : Dataset
        Test data set; its rows give the data and the true parameters.
    rows : sequence of int
        Rows to profile.
    workers : int
        Processes running the profiles (1: in this process) without ``executor``.
    executor : concurrent.futures.Executor, optional
        Where the profiles run (e.g. :func:`hemolib.tasks.open_executor`; left open).
    **options
        Passed to :func:`run_studies` (designs, subsets, options, n_starts, ...).

    Returns
    -------
    dict
        {row: [StudyResult]}.
    """
    space = emulators.space
    with executor_scope(executor, workers) as pool:
        return run_studies(emulators, {row: test_data(test, row) for row in rows},
                           truths={row: space.to_theta(test.params[row]) for row in rows},
                           executor=pool, **options)
