"""Identifiability and calibration from a researcher's own measurements.

:func:`identify` takes a measurements file (:mod:`hemolib.measurements`),
optionally an inflow file, a network file and custom bounds, and answers in
one call:

1. **Which parameters can these measurements identify?** Emulators of the
   measured quantities are fitted to a training ensemble of the same inflow,
   period, network and bounds (the study's shipped ensembles, ones the caller
   names, or ensembles simulated on demand and cached,
   :func:`hemolib.ensemble_cache.cached_ensembles`); every parameter is
   profiled over its whole bounds with the error-aware likelihood of the
   samples at their own times (:mod:`hemolib.observation`): the measurement
   noise, plus the emulators' own error covariance estimated on held-out
   simulations (:mod:`hemolib.identifiability.noise`) mapped to the samples,
   plus the error of that map (the model's series hold 32 instants per cycle),
   estimated from full-resolution simulations.
   **The emulator finds, the simulator decides**: each class and interval end
   is then confirmed with the PDE itself
   (:func:`~hemolib.identifiability.confirm.confirm`), whose likelihood has
   the measurement noise and the map's error alone; the confirmed answer is
   the result's, the emulator screen's beside it.
2. **What are the identifiable ones?** The non-identifiable parameters are
   held at values the caller gives (``fixed``; or ``"full-fit"``, the study's
   choice of the full fit's values), and the others are profiled again: their
   MLE and intervals are conditional on those values. Without values for every
   non-identifiable parameter this step is skipped and the result says which
   values are needed.
3. **Does the estimate reproduce the data, and can the emulators be trusted
   there?** The PDE is simulated at the estimate and compared with the
   measured samples at their own instants, and with the emulators: an
   emulator error beyond its own error model is flagged (:func:`emulator_check`).
   A simulation that fails there (a :class:`~hemolib.errors.HemolibError`) is
   recorded in the result, not raised: the answers of 1 and 2 rest on the
   emulators alone.

:attr:`Identification.outcome` names what was found (:data:`OUTCOMES`).

:func:`hemolib.workflow.report.write_report` writes the result as files a
person opens (``summary.json``, a parameter table, figures, ``report.md``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from scipy.stats import chi2

from ..datasets import load_dataset
from ..errors import HemolibError, MeasurementError, ParameterError
from ..identifiability.intervals import level_delta
from ..measurements import (Measurements, analysis_instants, check_period,
                            read_measurement_files)
from ..observation import Observation
from ..network import Network
from ..parameters import ParameterSpace, check_model, parameter_space
from ..simulator import SimulationResult, preset, simulate
from ..simulator.inflow import resolve_inflow
from ..simulator.result import condensed_slice

STUDY_LEVELS = (0.95, 0.999)
"""Confidence levels of every reported interval: the class is decided at the first."""

FULL_FIT = "full-fit"
"""``fixed=FULL_FIT`` holds the non-identifiable parameters at the full fit's values (the study)."""

OUTCOMES = {
    "none identifiable": "no parameter is identifiable: nothing can be calibrated",
    "all identifiable": "every parameter is identifiable: nothing needs holding",
    "calibrated": "the non-identifiable parameters held, the identifiable ones calibrated",
    "values needed": "the identifiable parameters not calibrated: values for the others missing",
}
"""{outcome: meaning} of an analysis (:attr:`Identification.outcome`)."""


@dataclass
class Identification:
    """What :func:`identify` found.

    Attributes
    ----------
    model : str
        The outflow model.
    measurements : Measurements
        The data, samples at their own times.
    observation : Observation
        The samples and the map from the model's series to them, with the
        interpolation errors it was given.
    design : str
        The measured quantities joined by ``+`` (e.g. ``"P1+Q2+Q3"``).
    space : ParameterSpace
        Names, units and the bounds profiled over.
    levels : tuple of float
        Confidence levels of the intervals; the class is decided at the first.
    full : StudyResult
        Every parameter free: MLE, profiles, intervals at ``levels[0]``.
    reduced : StudyResult or None
        The identifiable parameters profiled again with the others held, or
        None (nothing to hold, or values missing).
    held : dict
        {name: natural value} of the held parameters (empty without reduced step).
    held_source : str or None
        ``"given"`` (the caller's values), ``"full fit"`` or None.
    needs_values : tuple of str
        Non-identifiable parameters without a value: give them to calibrate the rest.
    given : tuple of str
        The parameters ``fixed`` gave values for (those of identifiable ones are not used).
    intervals : dict
        {"full" | "reduced": {name: {level: (lower, upper) natural units, None where open}}}.
    estimate : dict
        {name: natural value}: the reduced fit (held values included), else the full fit.
    simulation : SimulationResult or None
        The PDE at the estimate; None when it failed (``simulation_error``).
    fit_quality : dict or None
        {qoi: {"rms", "sd", "ratio"}}: RMS of measured minus simulated samples at
        the measurement instants [hemolib units], the noise sd (None for the
        study's weights) and their ratio (about 1 when the fit explains the data);
        None when the simulation failed.
    emulator_check : dict or None
        The emulators against the PDE at the estimate (:func:`emulator_check`);
        None when the simulation failed.
    errors : dict
        The error model (:meth:`~hemolib.identifiability.ErrorModel.describe`).
    setup : dict
        Inflow, period, network, bounds and the ensembles used (paths, sha256).
    simulation_error : dict or None
        {"type", "message"} of the error the PDE raised at the estimate (e.g. a
        StabilityError), None when it succeeded.
    confirmed : dict
        {"full" | "reduced": Confirmation}: the PDE's answer of each step
        (:func:`~hemolib.identifiability.confirm.confirm`); empty without
        confirmation.
    screen_intervals : dict
        The emulator screen's intervals, as ``intervals`` (which hold the PDE's
        where confirmed).
    noise : dict
        The noise sds used: given and estimated, with the estimates' intervals
        (:meth:`~hemolib.identifiability.noise_estimate.NoiseEstimate.describe`),
        or ``{"kind": "study"}`` for the study's weights.
    offsets : dict
        {file: {"quantities", "estimate" [s], "by": "pde" | "screen", "screen" [s],
        "intervals": {level: [lower, upper] s}}} of the files after the first: the time
        by which each one's clock runs behind the inflow's (:func:`offset_record`); empty
        for one file or files taken as synchronised.
    """

    model: str
    measurements: Measurements
    observation: Observation
    design: str
    space: ParameterSpace
    levels: tuple[float, ...]
    full: object
    reduced: object | None
    held: dict[str, float]
    held_source: str | None
    needs_values: tuple[str, ...]
    given: tuple[str, ...]
    intervals: dict
    estimate: dict[str, float]
    simulation: SimulationResult | None
    fit_quality: dict | None
    emulator_check: dict | None
    errors: dict
    setup: dict = field(default_factory=dict)
    simulation_error: dict | None = None
    confirmed: dict = field(default_factory=dict)
    screen_intervals: dict = field(default_factory=dict)
    noise: dict = field(default_factory=dict)
    offsets: dict = field(default_factory=dict)

    def classes(self, step: str = "full") -> dict[str, str]:
        """{parameter: identifiability class} of the ``"full"`` or ``"reduced"`` step: the
        PDE's where confirmed, else the emulator screen's."""
        if step in self.confirmed:
            return self.confirmed[step].classes(self.space.names)
        return self.screen_classes(step)

    def screen_classes(self, step: str = "full") -> dict[str, str]:
        """{parameter: class} of the emulator screen of the ``"full"`` or ``"reduced"`` step."""
        result = self.full if step == "full" else self.reduced
        if result is None:
            return {}
        return {self.space.names[i]: p.interval.classification for i, p in result.profiles.items()}

    @property
    def identifiable(self) -> tuple[str, ...]:
        """Parameters identifiable with every parameter free."""
        return tuple(n for n, c in self.classes().items() if c == "identifiable")

    @property
    def outcome(self) -> str:
        """What the analysis found, a key of :data:`OUTCOMES`."""
        if not self.identifiable:
            return "none identifiable"
        if len(self.identifiable) == self.space.dim:
            return "all identifiable"
        return "calibrated" if self.reduced is not None else "values needed"


@dataclass(frozen=True)
class Setup:
    """What the simulations of an analysis share: model, solver settings (with the period),
    inflow samples [mL/s], network and parameter space (bounds)."""

    model: str
    settings: object
    samples: np.ndarray
    network: Network
    space: ParameterSpace

    def record(self) -> dict:
        """The setup as manifests record it (:func:`hemolib.datasets.setup_record`)."""
        from ..datasets import setup_record

        return setup_record(self.model, self.settings, self.samples, self.network, self.space)

    def ensembles(self, folder: str | os.PathLike | None, cache: str | os.PathLike,
                  workers: int | None = None, progress: bool = True, executor=None) -> tuple:
        """(train, validation) data sets of this setup.

        From ``folder`` (``train.npz`` and ``validation.npz``) when given;
        else the study's shipped ensembles of the model when they are of this
        setup; else simulated once and cached under ``cache``
        (:func:`hemolib.ensemble_cache.cached_ensembles`, on ``executor`` when given, else
        on ``workers`` local processes).

        Raises
        ------
        DatasetError
            If the data sets are of another setup (naming what differs).
        """
        from ..datasets import check_same_setup
        from ..ensemble_cache import cached_ensembles
        from ..datasets import DATA

        wanted = self.record()
        if folder is None:
            shipped = DATA / self.model
            manifest = shipped / "train.json"
            if manifest.is_file() and _same_setup(json.loads(manifest.read_text()), wanted):
                folder = shipped
        if folder is None:
            return cached_ensembles(self.model, cache, inflow=self.samples, network=self.network,
                                    bounds=self.space, settings=self.settings, workers=workers,
                                    executor=executor, progress=progress)
        datasets = tuple(load_dataset(Path(folder) / f"{split}.npz")
                         for split in ("train", "validation"))
        for split, dataset in zip(("train", "validation"), datasets):
            check_same_setup(wanted, dataset.manifest | {"model": dataset.model},
                             ("the measurements' setup", f"{Path(folder) / split}.npz"))
        return datasets

    def describe(self) -> dict:
        """Plain data: period [s], inflow sha256, network and bounds."""
        record = self.record()
        return {key: record[key] for key in ("period", "inflow_sha256", "network", "bounds")}


def _same_setup(manifest: dict, wanted: dict) -> bool:
    """Whether a manifest records every part of the setup ``wanted`` and all agree."""
    from ..datasets import SETUP_KEYS, setup_of

    return all(setup_of(manifest).get(key) == wanted[key] for key in SETUP_KEYS)


def resolve_setup(model: str, inflow=None, network=None, bounds=None) -> Setup:
    """The :class:`Setup` of an analysis from its inputs (files read and checked here)."""
    from ..network import study_network
    from ..parameters import read_bounds

    settings, samples = resolve_inflow(inflow, preset(model))
    if isinstance(bounds, (str, os.PathLike)):
        bounds = read_bounds(bounds)
    return Setup(model, settings, samples, study_network(network),
                 parameter_space(model, bounds))


STUDY_NOISE = "study"
"""``noise=STUDY_NOISE`` weights by the study's sigma^2 = each column's mean (units-dependent)."""

NOISE_START = 0.05
"""An estimated column's sd starts at this fraction of its largest abs(sample)."""


def _noise_start(observation: Observation) -> dict[str, float]:
    """{qoi: :data:`NOISE_START` x the column's largest abs(sample)}: where estimated sds start."""
    return {q: NOISE_START * float(np.max(np.abs(c.samples)))
            for q, c in observation.columns.items()}


def _interpolation_variance(observation: Observation) -> dict[str, float]:
    """{qoi: mean square of the interpolation errors at the column's samples} (0 when not
    estimated): the variance the model's own error adds to a sample of the simulator."""
    return {q: float(np.mean(observation.errors[q] ** 2)) if q in observation.errors else 0.0
            for q in observation.outputs}


def _residuals(model, observation: Observation):
    """theta' -> {qoi: raw residuals y_q - H_q m_q(theta')} of the model of the columns that
    ``model()`` gives (that of the last fit: time offsets fitted to its data)."""
    def residuals(theta):
        design = model()
        blocks = np.split(design.values(theta), np.cumsum(design.block_sizes)[:-1])
        return {q: observation.columns[q].samples - observation.operator(q) @ block
                for q, block in zip(design.outputs, blocks)}

    return residuals


def estimated_noise(design, observation: Observation, given: Mapping[str, float], fit_mle):
    """The noise sds of ``observation``'s columns: ``given`` ({qoi: sd}, hemolib units) and
    the others estimated jointly with theta' at the MLE of ``design`` (the emulated or the
    simulated model of the columns) with the measurement noise and the interpolation error
    alone (:func:`~hemolib.identifiability.noise_estimate.estimate_noise`).

    ``fit_mle(problem, previous)`` fits a Problem from the previous fit's theta' (None
    for the first). The emulators' error is not in this likelihood: the emulated model's
    residuals hold it, so its estimate is an upper one (the screen's); the simulator's is
    the answer's.

    Returns
    -------
    NoiseEstimate
    """
    from ..identifiability import ErrorModel, MeasurementNoise, make_problem
    from ..identifiability.noise_estimate import estimate_noise

    fits, problems = [], []

    def fit(sd):
        errors = ErrorModel(MeasurementNoise("absolute", dict(sd)))
        values, whitening = errors.weighted(design.outputs, observation)
        problems.append(make_problem(design, values, design.block_sizes, whitening=whitening))
        fits.append(fit_mle(problems[-1], fits[-1] if fits else None))
        return fits[-1]

    samples = {q: c.samples.size for q, c in observation.columns.items()}
    return estimate_noise(fit, _residuals(lambda: problems[-1].model, observation), given,
                          _noise_start(observation), _interpolation_variance(observation),
                          samples, design.dim + getattr(design, "nuisance", 0))


def _noise_model(estimate) -> tuple:
    """(MeasurementNoise, degrees of freedom of the thresholds) of a NoiseEstimate (None: the
    study's weights, no correction)."""
    from ..identifiability import MeasurementNoise

    if estimate is None:
        return MeasurementNoise(STUDY_NOISE), None
    return MeasurementNoise("absolute", estimate.sd), estimate.threshold_dof


def _noise_record(estimates: Mapping, levels: Sequence[float]) -> dict:
    """Plain data of the noise used: the simulator's estimate where made (the screen's beside
    it), else the screen's, or the study's weights."""
    if not estimates:
        return {"kind": STUDY_NOISE}
    deciding = "pde" if "pde" in estimates else "screen"
    record = estimates[deciding].describe(levels) | {"by": deciding}
    if deciding == "pde":
        record["screen"] = estimates["screen"].describe(levels)
    return record


INTERPOLATION_RUNS = 8
"""Full-resolution simulations that estimate the observation's interpolation error."""


def observation_of(setup: Setup, data: Measurements, validation) -> Observation:
    """The observation of ``data`` from the model's analysis instants, with the interpolation
    error of :data:`INTERPOLATION_RUNS` full-resolution simulations at the first successful
    held-out samples of ``validation`` (those the PDE cannot simulate are skipped)."""
    from ..observation import interpolation_errors

    observation = data.observation(analysis_instants(setup.settings.period,
                                                     setup.settings.outputs_per_period))
    runs = []
    for params in validation.params[validation.ok]:
        if len(runs) == INTERPOLATION_RUNS:
            break
        try:
            runs.append(simulate(setup.model, setup.space.as_dict(params), inflow=setup.samples,
                                 settings=setup.settings, network=setup.network,
                                 bounds=setup.space))
        except HemolibError:
            continue
    return observation.with_errors(interpolation_errors(observation, runs)) if runs else observation


def offsets_of(data: Measurements, observation: Observation, synchronised: bool = False):
    """The time offsets of an analysis (:class:`~hemolib.identifiability.offsets.Offsets`):
    one of each measurements file after the first (whose clock the inflow's is taken to be),
    shifting the quantities it holds; None for one file or files taken as ``synchronised``."""
    from ..identifiability.offsets import Offsets

    files = data.files
    if len(files) < 2 or synchronised:
        return None
    groups = tuple(tuple(q for q in data.outputs if data.sources[q] == f) for f in files[1:])
    return Offsets(data.period, observation.instants, groups, tuple(str(f) for f in files[1:]))


def offset_record(screen, deciding: Mapping[str, float], by: str, levels: Sequence[float],
                  dof: float | None) -> dict:
    """Plain data of the estimated offsets: the deciding fit's (``deciding`` {file: s}, ``by``
    the PDE or the screen), the screen's estimate and its profile-likelihood intervals at
    ``levels`` (every parameter re-fitted at each offset,
    :func:`~hemolib.identifiability.offsets.offset_intervals`) of the screen's full step
    ``screen`` (a StudyResult)."""
    from ..identifiability import local_fit
    from ..identifiability.offsets import offset_intervals

    problem = screen.problem
    found = offset_intervals(problem, screen.fit.theta, levels,
                             [level_delta(level, dof) for level in levels],
                             lambda held, start: local_fit(held, start[held.free]).theta)
    groups = dict(zip(problem.model.design.offsets.names, problem.model.design.offsets.groups))
    return {name: {"quantities": list(groups[name]), "estimate": float(deciding[name]),
                   "by": by, "screen": item["estimate"],
                   "intervals": {str(level): ends for level, ends in item["intervals"].items()}}
            for name, item in found.items()}


def _offsets_at(problem, theta: np.ndarray) -> dict[str, float]:
    """{file: offset [s]} the model of ``problem`` fits at theta' (empty without offsets)."""
    model = problem.model
    if not hasattr(model, "offsets"):
        return {}
    return dict(zip(model.design.offsets.names, map(float, model.offsets(theta))))


def check_fixed(fixed, space: ParameterSpace) -> dict[str, float]:
    """The values given to hold, checked before anything is simulated or fitted.

    Returns
    -------
    dict
        {name: natural value} of a mapping ``fixed`` (empty for None or :data:`FULL_FIT`).

    Raises
    ------
    ParameterError
        For another kind of ``fixed``, unknown names or values that are not numbers; a
        BoundsError for values outside the bounds (the emulators hold only inside).
    """
    if isinstance(fixed, str) and fixed != FULL_FIT or not (
            fixed is None or isinstance(fixed, (str, Mapping))):
        raise ParameterError(f"fixed must be None, {FULL_FIT!r} or {{parameter: value}}, got "
                             f"{fixed!r}")
    if not isinstance(fixed, Mapping):
        return {}
    middle = space.as_dict(space.from_theta(space.theta_bounds.mean(axis=1)))
    values = space.validate({**middle, **fixed})
    return {name: float(values[space.index(name)]) for name in fixed}


def held_values(fixed, non_identifiable: Sequence[str], full_theta: np.ndarray,
                space: ParameterSpace) -> tuple[dict[str, float], str | None, tuple[str, ...]]:
    """What the reduced step holds: ({name: natural value}, source, names still needing a value).

    ``fixed`` is None (nothing held: every non-identifiable parameter needs a
    value), :data:`FULL_FIT` (the full fit's values) or {name: natural value}
    of which the non-identifiable parameters are held (values for identifiable
    ones are not used). When no parameter is identifiable there is nothing to
    calibrate, so no value is needed; values given for all are still held (the
    PDE is then checked at them).

    Raises
    ------
    ParameterError
        For unknown names or values that are not numbers; a BoundsError for
        values outside the bounds (the emulators hold only inside).
    """
    given = check_fixed(fixed, space)
    if not non_identifiable:
        return {}, None, ()
    if fixed == FULL_FIT:
        natural = space.from_theta(full_theta)
        return {n: float(natural[space.index(n)]) for n in non_identifiable}, "full fit", ()
    missing = tuple(n for n in non_identifiable if n not in given)
    if missing:
        nothing_to_calibrate = len(non_identifiable) == space.dim
        return {}, None, () if nothing_to_calibrate else missing
    return {n: given[n] for n in non_identifiable}, "given", ()


def fit_quality(data: Measurements, simulation: SimulationResult,
                sd: Mapping[str, float] | None = None,
                shifts: Mapping[str, float] | None = None) -> dict:
    """{qoi: {"rms", "sd", "ratio"}}: RMS of the measured samples minus the simulated
    midpoint series at the samples' instants (moved by the column's time offset,
    ``shifts`` {qoi: s}; the trigonometric interpolant of the full-resolution outputs,
    averaged over the column's frame window), in hemolib's units; the noise sd used
    ({qoi: sd}, given or estimated; None for the study's weights) and rms / sd."""
    from ..observation import periodic_interpolation

    out = {}
    shifts = shifts or {}
    for qoi, measured in data.samples.items():
        operator = periodic_interpolation(simulation.settings.period, simulation.t,
                                          data.times[qoi] + shifts.get(qoi, 0.0),
                                          data.windows.get(qoi, 0.0))
        simulated = operator @ simulation.midpoint(qoi)
        rms = float(np.sqrt(np.mean((measured - simulated) ** 2)))
        level = None if sd is None else float(sd[qoi])
        out[qoi] = {"rms": rms, "sd": level, "ratio": None if level is None else rms / level}
    return out


EMULATOR_CHECK_LEVEL = 1e-3
"""An emulator error at the estimate beyond the upper 0.1 % of its error model is flagged."""


def emulator_check(residual: np.ndarray, covariance: np.ndarray) -> dict:
    """Whether the emulators' error at the estimate (PDE minus emulated series, concatenated
    over the design's quantities at the analysis instants) is one their error model allows.

    Under the model the squared Mahalanobis norm r^T C^-1 r of n instants is
    chi-square with n degrees of freedom; ``consistent`` is false when its upper
    tail probability is below :data:`EMULATOR_CHECK_LEVEL`: the emulators are
    biased there beyond their stated error, and intervals built on them may be
    misplaced (too narrow, or excluding the truth).

    Returns
    -------
    dict
        ``mahalanobis_per_dof`` (about 1 when consistent), ``instants`` n,
        ``p_value`` and ``consistent``.
    """
    from ..identifiability import mahalanobis_per_dof

    residual = np.asarray(residual, dtype=float)
    norm = float(mahalanobis_per_dof(covariance, residual[None])[0])
    p_value = float(chi2.sf(norm * residual.size, residual.size))
    return {"mahalanobis_per_dof": norm, "instants": int(residual.size), "p_value": p_value,
            "consistent": p_value >= EMULATOR_CHECK_LEVEL}


def check_at_estimate(setup: Setup, estimate: Mapping[str, float], data: Measurements, emulators,
                      covariance: np.ndarray, sd: Mapping[str, float] | None = None,
                      shifts: Mapping[str, float] | None = None) -> tuple:
    """The PDE at the estimate against the measurements and the emulators.

    Parameters
    ----------
    setup : Setup
        Inflow, settings, network and bounds of the simulation.
    estimate : mapping
        {name: value} in natural units.
    data : Measurements
        The measured quantities (the emulators' outputs).
    emulators : EmulatorSet
        Emulators of those quantities.
    covariance : numpy.ndarray
        The emulators' error covariance over the design's instants.
    sd : mapping, optional
        {qoi: noise sd used} (None: the study's weights).
    shifts : mapping, optional
        {qoi: time offset [s]} of columns recorded on another clock.

    Returns
    -------
    tuple
        (simulation, :func:`fit_quality`, :func:`emulator_check`, None); when the
        simulation raises a :class:`~hemolib.errors.HemolibError` (it became
        unstable or did not converge there): (None, None, None, {"type", "message"}).
    """
    try:
        simulation = simulate(setup.model, dict(estimate), inflow=setup.samples,
                              settings=setup.settings, network=setup.network, bounds=setup.space)
    except HemolibError as exc:
        return None, None, None, {"type": type(exc).__name__, "message": str(exc)}
    outputs = data.outputs
    natural = np.array([estimate[name] for name in setup.space.names])
    emulated = emulators.predict(natural[None], outputs)
    instants = condensed_slice(simulation.t.size)  # the emulated series' instants
    residual = np.concatenate([simulation.midpoint(q)[instants] - emulated[q][0] for q in outputs])
    return (simulation, fit_quality(data, simulation, sd, shifts),
            emulator_check(residual, covariance),
            None)


def _intervals(result, space: ParameterSpace, levels: Sequence[float], options,
               dof: float | None = None) -> dict:
    """{name: {level: [lower, upper]}} in natural units (None where open); ``dof`` of
    estimated noise variances (the thresholds' small-sample correction)."""
    from threadpoolctl import threadpool_limits

    from ..identifiability import interval_at

    out = {}
    for index, prof in result.profiles.items():
        per_level = {}
        for level in levels:
            with threadpool_limits(1, "blas"):  # as the profiles were computed
                interval = (prof.interval if level == levels[0] else
                            interval_at(result.problem, prof, level_delta(level, dof), options))
            per_level[level] = [space.natural(index, end)
                                for end in (interval.lower, interval.upper)]
        out[space.names[index]] = per_level
    return out


def _confirmed_intervals(confirmation, space: ParameterSpace) -> dict:
    """{name: {level: [lower, upper]}} of a Confirmation in natural units (None where open)."""
    return {space.names[i]: {level: [space.natural(i, iv.lower), space.natural(i, iv.upper)]
                             for level, iv in prof.intervals.items()}
            for i, prof in confirmation.profiles.items()}


def pde_design(setup: Setup, outputs: Sequence[str], cache: str | os.PathLike | None = None):
    """The simulator of the measured ``outputs`` in this setup (tight periodicity), its runs
    cached under ``cache`` (shared by processes)."""
    from ..identifiability.simulated import SimulatedDesign

    return SimulatedDesign(setup.model, outputs, settings=setup.settings, inflow=setup.samples,
                           network=setup.network, bounds=setup.space, cache=cache)


def confirm_step(result, design, observation: Observation, noise, levels: Sequence[float],
                 **options):
    """The PDE's confirmation of one step's emulator profiles, with the likelihood of the
    measurement ``noise`` (a MeasurementNoise) and the interpolation error alone (no
    emulator error); ``options`` as for :func:`~hemolib.identifiability.confirm.confirm`."""
    from ..identifiability import ErrorModel
    from ..identifiability.confirm import confirm

    data, whitening = ErrorModel(noise).weighted(observation.outputs, observation)
    return confirm(result, design, data, whitening, levels, **options)


def identify(model: str,
             measurements: str | os.PathLike | Sequence[str | os.PathLike] | Measurements, *,
             inflow: None | str | os.PathLike | np.ndarray = None,
             network: None | str | os.PathLike | Network = None,
             bounds: None | str | os.PathLike | Mapping = None,
             noise: str | Sequence[str] | Mapping[str, str] | None = None, fixed=None,
             levels: Sequence[float] = STUDY_LEVELS, ensembles: str | os.PathLike | None = None,
             cache: str | os.PathLike = "results/ensembles", n_points: int = 31,
             n_starts: int = 10, max_rounds: int = 6, workers: int | None = None,
             executor=None, progress: bool = True, seed: int = 0,
             confirm: bool = True, beat_normalise: Sequence[str | os.PathLike] = (),
             synchronised: bool = False,
             frame_windows: Mapping[str | os.PathLike, float] | None = None) -> Identification:
    """Which parameters a patient's measurements identify, and their calibrated values.

    Parameters
    ----------
    model : {"windkessel", "structured-tree"}
        Outflow boundary condition.
    measurements : path, sequence of paths or Measurements
        A measurements CSV or several (each with its own time column, units and
        sampling, a quantity in one of them:
        :func:`hemolib.measurements.read_measurement_files`; their period is the
        inflow's) or data already read. The first file's clock is the inflow's;
        each further file's offset is estimated (see ``synchronised``).
    inflow : None, path or array, optional
        MPA inflow as for :func:`hemolib.simulate`; a CSV ``t [s], Q1 [mL/s]``
        sets the period. Default the built-in pulse (period 0.9 s).
    network : None, path or Network, optional
        Vessel lengths and radii (JSON, :meth:`hemolib.network.Network.from_json`);
        default the study's.
    bounds : None, path or mapping, optional
        {name: (lower, upper)} in natural units replacing the study's bounds
        (a JSON file of that mapping); the prior range profiled over.
    noise : str, sequence of str or mapping, optional
        Noise sds of measured columns, e.g. ``["P1=0.4kPa", "Q2=3%"]`` or
        ``{"P1": "0.4kPa", "Q2": "3%"}``
        (:func:`hemolib.measurements.parse_noise`; a percentage is relative to
        the column's largest abs(sample)); the sds of the other columns are
        estimated with the parameters (:func:`estimated_noise`; the intervals'
        thresholds then take the small-sample correction). :data:`STUDY_NOISE`:
        the study's weights, sigma^2 = each column's mean (units-dependent, not
        calibrated).
    fixed : None, "full-fit" or mapping, optional
        Values [natural units] to hold the non-identifiable parameters at
        before calibrating the others (see :func:`held_values`).
    levels : sequence of float
        Confidence levels of the intervals; the class is decided at the first.
    ensembles : path, optional
        A folder holding ``train.npz`` and ``validation.npz`` of this setup
        (checked). Default: the study's shipped ensembles when the setup is the
        study's, else ensembles simulated on demand and cached under ``cache``.
    cache : path
        Folder of the on-demand ensembles (by checksum of the setup).
    n_points, n_starts, max_rounds : int
        Profile grid points, multistart fits, repair rounds
        (:class:`~hemolib.identifiability.ProfileOptions`).
    workers : int, optional
        Processes for on-demand ensembles without ``executor`` (default all cores).
    executor : concurrent.futures.Executor, optional
        Runs the on-demand ensembles, the profiles and the PDE confirmation in parallel
        (e.g. :func:`hemolib.tasks.open_executor`; default: the profiles and the
        confirmation in this process).
    progress : bool
        Show progress bars.
    seed : int
        Seed of the fits' random starts.
    beat_normalise : sequence of paths
        Measurements files recorded at another heart rate: their beats are scaled
        to the inflow's period (otherwise a file of other beats is refused).
    confirm : bool
        Confirm the classes and interval ends with the PDE (the simulator's runs
        cached under ``cache/pde_runs``); False: the emulator screen's answer.
    synchronised : bool
        Take several files as synchronised (t = 0 at the same point of the beat
        in each). Default: the time offset of every file after the first is a
        nuisance parameter, fitted again with every fit and profile point
        (:mod:`hemolib.identifiability.offsets`), reported with its intervals.
    frame_windows : mapping, optional
        {measurements file: frame window [s]}: each sample of that file averages the
        waveform over the window (an MRI frame's acquisition time), which the
        observation model does too (:func:`hemolib.observation.periodic_interpolation`).

    Returns
    -------
    Identification
        Its ``outcome`` names what was found; a PDE that fails at the estimate
        is recorded in ``simulation_error``, not raised.

    Raises
    ------
    MeasurementError, InflowError, ParameterError, DatasetError
        For bad files, a period that disagrees with the inflow's, unknown
        parameters, or ensembles of another setup.
    """
    from ..emulator import fit_emulators
    from ..emulator_files import reuse_emulators
    from ..identifiability import (EmulatedDesign, ErrorModel, ProfileOptions, fit_mle,
                                   held_out_covariance, make_problem, run_study)
    from ..identifiability.offsets import with_offsets
    from ..identifiability.pde import mle_candidates, pde_mle
    model = check_model(model)
    levels = tuple(float(level) for level in levels)
    setup = resolve_setup(model, inflow=inflow, network=network, bounds=bounds)
    check_fixed(fixed, setup.space)  # a misspelt or out-of-bounds value: now, not after the profiles
    study_noise = noise == STUDY_NOISE
    if isinstance(measurements, Measurements):
        check_period(measurements.period, setup.settings.period)
        data = measurements
    else:
        data = read_measurement_files(measurements, setup.settings.period,
                                      None if study_noise else noise, beat_normalise,
                                      frame_windows)
    outputs = data.outputs
    train, validation = setup.ensembles(ensembles, cache, workers=workers, progress=progress,
                                        executor=executor)
    digest = train.manifest.get("sha256")
    emulators = (fit_emulators(train, outputs) if digest is None else reuse_emulators(
        Path(cache) / "emulators", {"train_sha256": digest, "n_train": len(train),
                                    "outputs": list(outputs)},  # fitted once, then loaded
        lambda: fit_emulators(train, outputs)))
    covariance = held_out_covariance(emulators, validation, outputs)
    observation = observation_of(setup, data, validation)
    offsets = offsets_of(data, observation, synchronised)
    given_sd = {q: data.sd(q) for q in data.noise}

    def screen_fit(problem, previous):
        return fit_mle(problem, n_starts=n_starts if previous is None else 2, seed=seed,
                       extra_starts=() if previous is None else (previous,)).theta

    noise_fits = {} if study_noise else {"screen": estimated_noise(
        with_offsets(EmulatedDesign(emulators, outputs), offsets), observation, given_sd,
        screen_fit)}
    measurement, screen_dof = _noise_model(noise_fits.get("screen"))
    # one problem per step: its paths' rounds independent, so that they run on every worker
    options = ProfileOptions(n_points=n_points, delta=level_delta(levels[0], screen_dof),
                             max_rounds=max_rounds, seed=seed, share_within_round=False)
    errors = ErrorModel(measurement, (covariance,))
    design = "+".join(outputs)
    common = dict(designs=(design,), errors=errors, options=options, n_starts=n_starts, seed=seed,
                  offsets=offsets, executor=executor, progress=progress)
    (full,) = run_study(emulators, observation, subsets={"all free": ()}, **common)
    space = emulators.space
    screen = {"full": _intervals(full, space, levels, options, screen_dof)}
    confirmed = {}
    design_pde = (with_offsets(pde_design(setup, outputs, Path(cache) / "pde_runs"), offsets)
                  if confirm else None)
    if confirm:
        if not study_noise:  # the simulator's own estimate, at its MLE
            def pde_fit(problem, previous):
                starts = mle_candidates(full) if previous is None else [previous]
                return pde_mle(problem, starts, n_fits=1, executor=executor).theta

            noise_fits["pde"] = estimated_noise(design_pde, observation, given_sd, pde_fit)
            measurement, pde_dof = _noise_model(noise_fits["pde"])
        else:
            pde_dof = None
        checks = dict(dof=pde_dof, seed=seed, executor=executor, progress=progress)
        confirmed["full"] = confirm_step(full, design_pde, observation, measurement, levels,
                                         **checks)
    classes = (confirmed["full"].classes(space.names) if "full" in confirmed else
               {space.names[i]: p.interval.classification for i, p in full.profiles.items()})
    non_identifiable = [name for name, c in classes.items() if c != "identifiable"]
    full_theta = confirmed["full"].theta if "full" in confirmed else full.fit.theta
    held, source, needs = held_values(fixed, non_identifiable, full_theta, space)
    reduced = None
    if held:
        (reduced,) = run_study(emulators, observation, subsets={"reduced": tuple(held)},
                               fixed_at=held, **common)
        screen["reduced"] = _intervals(reduced, space, levels, options, screen_dof)
        if "full" in confirmed:
            confirmed["reduced"] = confirm_step(reduced, design_pde, observation, measurement,
                                                levels, **checks)
    last = "reduced" if reduced is not None else "full"
    theta = confirmed[last].theta if last in confirmed else (reduced or full).fit.theta
    estimate = space.as_dict(space.from_theta(theta))
    deciding = noise_fits.get("pde", noise_fits.get("screen"))
    shifted = {}
    if offsets is not None:
        if last in confirmed:
            values, whitening = ErrorModel(measurement).weighted(outputs, observation)
            at = _offsets_at(make_problem(design_pde, values, design_pde.block_sizes,
                                          whitening=whitening), theta)
        else:
            at = _offsets_at((reduced or full).problem, theta)
        shifted = offset_record(full, at, "pde" if last in confirmed else "screen", levels,
                                screen_dof)
    shifts = {q: item["estimate"] for item in shifted.values() for q in item["quantities"]}
    simulation, quality, check, failure = check_at_estimate(
        setup, estimate, data, emulators, covariance.matrix,
        None if deciding is None else deciding.sd, shifts)
    intervals = {step: (_confirmed_intervals(confirmed[step], space) if step in confirmed
                        else found) for step, found in screen.items()}
    given = tuple(fixed) if isinstance(fixed, Mapping) else ()
    return Identification(
        model, data, observation, design, space, levels, full, reduced, held, source, needs,
        given, intervals, estimate, simulation, quality, check, errors.describe(),
        setup.describe() | {"train_sha256": train.manifest.get("sha256"),
                            "validation_sha256": validation.manifest.get("sha256")},
        simulation_error=failure, confirmed=confirmed, screen_intervals=screen,
        noise=_noise_record(noise_fits, levels), offsets=shifted)
