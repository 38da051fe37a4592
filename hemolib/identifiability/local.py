"""Local emulators of a design: fitted to simulations in a region, blended with the global
ones, with an error covariance of their own; and their storage in studies files.

Built by :func:`fit_local` (the refinement of
:mod:`~hemolib.identifiability.refinement` chooses the region and the runs);
:func:`local_arrays` and :func:`read_local` store and rebuild them, so that a
refined study's problems can be rebuilt from its file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..emulator import EmulatorSet, fit_emulator_set
from ..errors import DatasetError, IdentifiabilityError
from .models import BlendedDesign, EmulatedDesign, Region
from .noise import EmulatorCovariance, ErrorModel, residual_covariance


@dataclass(frozen=True)
class LocalEmulator:
    """A design's local emulators, their region, training runs and error covariance.

    Attributes
    ----------
    outputs : tuple of str
        The design's quantities.
    region : Region
        Where the local emulators hold.
    params : numpy.ndarray
        (N, P) natural-unit parameters of the successful runs inside the region.
    series : dict
        {qoi: (N, T)} their simulated series.
    emulators : EmulatorSet
        The emulators holding in the region (see ``kind``).
    covariance : EmulatorCovariance
        Error covariance in the region: of the local emulators from their
        out-of-fold residuals, or of the global ones where they were kept (in
        the ramps both take part, but there the profiles that built the region
        were beyond its margin).
    start : numpy.ndarray
        (P,) theta' of the MLE the region was built around (a start of the next fit).
    seed : int
        Seed of the folds.
    kind : {"local", "global"}
        Which emulators hold in the region: the local fit, or the global ones
        where the local fit's out-of-fold errors were no smaller than theirs
        (the covariance is then the global emulators' in the region).
    degree : int
        Degree of the local fit.
    """

    outputs: tuple[str, ...]
    region: Region
    params: np.ndarray
    series: dict
    emulators: EmulatorSet
    covariance: EmulatorCovariance
    start: np.ndarray
    seed: int = 0
    kind: str = "local"
    degree: int = 2

    def design(self, global_emulators: EmulatorSet) -> BlendedDesign:
        """The design's model: these emulators in the region, the global ones outside."""
        return BlendedDesign(EmulatedDesign(global_emulators, self.outputs),
                             EmulatedDesign(self.emulators, self.outputs), self.region)

    def errors(self, measurement) -> ErrorModel:
        """The design's error model: ``measurement`` plus this covariance."""
        return ErrorModel(measurement, (self.covariance,))

    def describe(self) -> dict:
        """Plain-data description (for summaries and files)."""
        return {"outputs": list(self.outputs), "lower": self.region.lower.tolist(),
                "upper": self.region.upper.tolist(), "ramp": self.region.ramp,
                "fraction": self.region.fraction().tolist(), "runs": int(self.params.shape[0]),
                "kind": self.kind, "degree": self.degree,
                "n_components": self.emulators[self.outputs[0]].n_components,
                "start": self.start.tolist(), "seed": self.seed,
                "covariance": self.covariance.provenance}


def fit_local(global_emulators: EmulatorSet, region: Region, params: np.ndarray, series: Mapping,
              start: np.ndarray, degree: int = 2, n_components: int = 5, folds: int = 5,
              seed: int = 0) -> LocalEmulator:
    """Fit local emulators to runs in a region, and their error covariance.

    Parameters
    ----------
    global_emulators : EmulatorSet
        The global emulators (outside the region and in its ramp).
    region : Region
        The region.
    params : numpy.ndarray
        (N, P) natural-unit parameters of successful runs inside the region.
    series : mapping
        {qoi: (N, T)} their series (the design's quantities).
    start : numpy.ndarray
        theta' of the MLE the region was built around.
    degree, n_components : int
        Of the local PCA-PCE (low degree: few runs, a small box).
    folds : int
        Folds of the out-of-fold residuals estimating the covariance.
    seed : int
        Seeds the folds.

    Returns
    -------
    LocalEmulator
        ``kind`` ``"local"``, or ``"global"`` where the runs are too few for the
        local basis or the local fit's out-of-fold errors are no smaller than
        the global emulators' at the same runs.

    Raises
    ------
    IdentifiabilityError
        With fewer than 10 runs (no covariance can be estimated).
    """
    outputs = tuple(series)
    space = region.space(global_emulators.space)
    params = np.asarray(params, dtype=float)
    series = {q: np.asarray(series[q], dtype=float) for q in outputs}
    n = params.shape[0]
    fold = np.random.default_rng(seed).permutation(n) % folds
    thetas = global_emulators.space.to_theta(params)
    truth = np.hstack([series[q] for q in outputs])
    # the global emulators' errors at the same runs: where the local fit cannot be made (too
    # few runs) or is no better (a region spanning most of the box), the global ones stay,
    # with the covariance of their errors in the region
    global_residuals = truth - EmulatedDesign(global_emulators, outputs).values_many(thetas)
    terms = math.comb(space.dim + degree, degree)
    if np.count_nonzero(fold != 0) <= terms:
        return _global_in_region(global_emulators, region, params, series, global_residuals, start,
                                 folds, seed, degree, f"too few runs ({n}) for a local fit of "
                                 f"degree {degree} ({terms} terms)")
    residuals = np.empty_like(truth)
    try:
        for f in range(folds):
            part = fit_emulator_set(space, params[fold != f], {q: series[q][fold != f] for q in outputs},
                                    n_components, degree)
            residuals[fold == f] = truth[fold == f] - EmulatedDesign(part, outputs).values_many(
                thetas[fold == f])
        emulators = fit_emulator_set(space, params, series, n_components, degree)
    except (DatasetError, np.linalg.LinAlgError) as exc:  # a rank-deficient design
        raise IdentifiabilityError(f"cannot fit local emulators of degree {degree} to {n} runs: "
                                   f"{exc}") from exc
    rms = np.sqrt(np.mean(global_residuals**2, axis=0))
    if not np.mean((residuals / rms) ** 2) < 1.0:
        return _global_in_region(global_emulators, region, params, series, global_residuals, start,
                                 folds, seed, degree, f"a local fit of degree {degree} was no better")
    sizes = tuple(series[q].shape[1] for q in outputs)
    covariance = residual_covariance(residuals, outputs, sizes, folds=folds, seed=seed, provenance={
        "method": f"local emulators (degree {degree}) from {n} runs in a region, {folds}-fold "
                  "out-of-fold residuals"})
    return LocalEmulator(outputs, region, params, series, emulators, covariance,
                         np.asarray(start, dtype=float), seed, "local", degree)


def _global_in_region(global_emulators, region, params, series, residuals, start, folds, seed,
                      degree, why: str) -> LocalEmulator:
    """The global emulators kept in a region, with the covariance of their errors there."""
    outputs = tuple(series)
    covariance = residual_covariance(
        residuals, outputs, tuple(series[q].shape[1] for q in outputs), folds=folds, seed=seed,
        provenance={"method": f"the global emulators' residuals at {params.shape[0]} runs in a "
                              f"region ({why})"})
    return LocalEmulator(outputs, region, params, series, global_emulators, covariance,
                         np.asarray(start, dtype=float), seed, "global", degree)


def local_arrays(local: dict) -> tuple[dict, list]:
    """The arrays and JSON entries storing {(row, design): LocalEmulator} in a studies file."""
    arrays, entries = {}, []
    for (row, design), item in local.items():
        key = f"local/{row}/{design}"
        arrays[f"{key}/params"] = item.params
        for q in item.outputs:
            arrays[f"{key}/{q}"] = item.series[q]
        entries.append({"row": int(row), "design": design, **item.describe()})
    return arrays, entries


def read_local(entries: list, data, global_emulators: EmulatorSet) -> dict:
    """Rebuild {(row, design): LocalEmulator} from :func:`local_arrays`' entries and the
    file's arrays ``data`` (the fits are deterministic: the same emulators)."""
    local = {}
    for entry in entries:
        key = f"local/{entry['row']}/{entry['design']}"
        region = Region(np.array(entry["lower"]), np.array(entry["upper"]),
                        global_emulators.space.theta_bounds, entry["ramp"])
        local[entry["row"], entry["design"]] = fit_local(
            global_emulators, region, data[f"{key}/params"],
            {q: data[f"{key}/{q}"] for q in entry["outputs"]}, np.array(entry["start"]),
            entry["degree"], entry["n_components"], seed=entry["seed"])
    return local


