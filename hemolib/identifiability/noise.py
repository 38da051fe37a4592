"""Error models of the likelihood: measurement noise plus the emulator's own error.

The residual of an emulator-based fit at the true parameters is the
measurement error plus the emulator's error, so the covariance of a design's
concatenated series is

    Sigma = Sigma_measurement + Sigma_emulator,

and the likelihood whitens residuals by W = L^-1 with Sigma = L L^T.

* :class:`MeasurementNoise`: the study's choice (sigma^2 = the mean of each
  data block, kept by name so that the published analysis stays
  reproducible), or a standard deviation per quantity, absolute in its own
  units or *relative*: a fraction of the measured series' maximum absolute
  value (the one definition of "relative" hemolib uses).
* :class:`EmulatorCovariance`: the second moment of the emulators' errors over
  every pair of instants and quantities, estimated from simulations the
  emulators were not trained on (:func:`held_out_covariance`: a factor model
  calibrated by cross-validation), so that errors that are smooth in time and
  correlated between quantities are not treated as independent instants.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import scipy.linalg

from ..emulator import EmulatorSet, training_mask
from ..errors import IdentifiabilityError
from ..observation import Observation
from .likelihood import design_outputs

NOISE_KINDS = ("study", "absolute", "relative")


@dataclass(frozen=True)
class MeasurementNoise:
    """Standard deviations of the measured series.

    Attributes
    ----------
    kind : {"study", "absolute", "relative"}
        ``"study"``: sigma^2 = the mean of each data block (the published
        weighting; its value depends on the units). ``"absolute"``: ``sd`` in
        each quantity's units (mmHg, mL/s, cm^2). ``"relative"``: ``sd`` x the
        maximum of |y| over the measured series.
    sd : float or mapping
        One value for every quantity, or {qoi: value}; unused for ``"study"``.
    """

    kind: str = "study"
    sd: float | Mapping[str, float] = 0.0

    def __post_init__(self) -> None:
        if self.kind not in NOISE_KINDS:
            raise IdentifiabilityError(f"unknown measurement noise {self.kind!r}; use one of "
                                       f"{NOISE_KINDS}")

    def sd_of(self, qoi: str) -> float:
        """The ``sd`` value given for ``qoi`` (in its units, or relative)."""
        value = self.sd.get(qoi) if isinstance(self.sd, Mapping) else self.sd
        if value is None or not value > 0:
            raise IdentifiabilityError(f"measurement noise {self.kind!r} needs a positive standard "
                                       f"deviation for {qoi}, got {value!r}")
        return float(value)

    def variances(self, outputs: Sequence[str], blocks: Sequence[np.ndarray]) -> np.ndarray:
        """(n,) variances of the concatenated series ``blocks`` of ``outputs``."""
        out = []
        for qoi, block in zip(outputs, blocks):
            block = np.asarray(block, dtype=float)
            if self.kind == "study":
                mean = float(np.mean(block))
                if not mean > 0:
                    raise IdentifiabilityError(
                        f"the study's weights need a positive block mean; {qoi} has mean {mean:g}; "
                        "give the noise as a standard deviation instead")
                variance = mean
            elif self.kind == "absolute":
                variance = self.sd_of(qoi) ** 2
            else:
                variance = (self.sd_of(qoi) * float(np.max(np.abs(block)))) ** 2
            out.append(np.full(block.size, variance))
        return np.concatenate(out)

    def covariance(self, outputs: Sequence[str], blocks: Sequence[np.ndarray]) -> np.ndarray:
        """(n, n) diagonal covariance of the concatenated series ``blocks`` of ``outputs``
        (independent samples)."""
        return np.diag(self.variances(outputs, blocks))

    def describe(self) -> dict:
        """Plain-data description (for summaries)."""
        sd = dict(self.sd) if isinstance(self.sd, Mapping) else self.sd
        return {"kind": self.kind, "sd": None if self.kind == "study" else sd}


@dataclass(frozen=True)
class EmulatorCovariance:
    """Second moment of the emulators' errors, for the concatenated series of some quantities.

    Attributes
    ----------
    outputs : tuple of str
        The quantities, in the order of the matrix's blocks.
    sizes : tuple of int
        Length of each quantity's series.
    matrix : numpy.ndarray
        (n, n) E[e e^T] of the errors e = simulated - emulated series.
    provenance : dict
        How it was estimated (data set, samples, shrinkage).
    """

    outputs: tuple[str, ...]
    sizes: tuple[int, ...]
    matrix: np.ndarray
    provenance: dict = field(default_factory=dict)

    def block(self, outputs: Sequence[str]) -> np.ndarray:
        """The (n, n) covariance of the concatenated series of ``outputs``."""
        missing = [q for q in outputs if q not in self.outputs]
        if missing:
            raise IdentifiabilityError(f"the emulator covariance covers {self.outputs}, not {missing}")
        starts = np.cumsum((0,) + self.sizes)
        index = np.concatenate([np.arange(starts[i], starts[i + 1])
                                for i in (self.outputs.index(q) for q in outputs)])
        return self.matrix[np.ix_(index, index)]


def emulator_residuals(emulators: EmulatorSet, dataset, outputs: Sequence[str]) -> np.ndarray:
    """(N, n) simulated minus emulated series of ``outputs``, concatenated, for the samples of
    ``dataset`` inside the emulators' training region (successful, and passing the training
    filter the emulators were fitted with)."""
    mask = training_mask(dataset, emulators.training_filter)
    predicted = emulators.predict(dataset.params[mask], outputs)
    return np.hstack([dataset.series(q)[mask] - predicted[q] for q in outputs])


def factor_covariance(residuals: np.ndarray, n_factors: int) -> np.ndarray:
    """(n, n) second moment of residual rows (N, n) as a factor model.

    In units of each column's root mean square (so that no quantity's units
    dominate), the ``n_factors`` leading eigenpairs of the second moment (errors
    smooth in time and shared between quantities) plus a diagonal that restores
    each column's own second moment (at least 1e-3 of it): a principal-factor
    estimate, well conditioned whatever the number of samples. The mean (the
    emulators' bias) is part of the second moment.
    """
    moment = residuals.T @ residuals / residuals.shape[0]
    rms = np.sqrt(np.diag(moment))
    if not np.all(rms > 0):
        raise IdentifiabilityError("residuals without variance in some instant cannot give a "
                                   "covariance")
    values, vectors = np.linalg.eigh(moment / np.outer(rms, rms))
    k = max(1, min(int(n_factors), residuals.shape[1]))
    values, vectors = values[::-1][:k], vectors[:, ::-1][:, :k]
    low_rank = (vectors * values) @ vectors.T
    standardised = low_rank + np.diag(np.maximum(1.0 - np.diag(low_rank), 1e-3))
    return standardised * np.outer(rms, rms)


def held_out_covariance(emulators: EmulatorSet, dataset, outputs: Sequence[str] | None = None,
                        samples: slice | None = None, n_factors: int | None = None,
                        folds: int = 5, seed: int = 0) -> EmulatorCovariance:
    """The emulators' error covariance from simulations they were not trained on.

    A factor model of the residuals (simulated minus emulated series,
    :func:`factor_covariance`; by default 5 factors per quantity, as many as
    the emulators' principal components), scaled by a factor calibrated by
    ``folds``-fold cross-validation: the mean squared Mahalanobis norm per
    degree of freedom of each fold's residuals under the model estimated
    from the other folds. The errors are heavy-tailed (largest near the
    bounds) and a fitted covariance describes its own samples better than
    new ones; the scale makes it describe new runs on average (its check on
    runs it never saw is :func:`mahalanobis_per_dof`).

    Parameters
    ----------
    emulators : EmulatorSet
        The emulators.
    dataset : Dataset
        Held-out simulations (e.g. ``data/<model>/validation.npz``), never the
        training set nor the data being analysed.
    outputs : sequence of str, optional
        Quantities covered (default: every emulated one).
    samples : slice, optional
        Which of the data set's samples to use (the rest can check calibration).
    n_factors : int, optional
        Rank of the smooth part (default 5 per quantity).
    folds : int
        Cross-validation folds of the scale.
    seed : int
        Seeds the folds.

    Raises
    ------
    IdentifiabilityError
        With fewer than 10 usable held-out samples.
    """
    outputs = tuple(outputs or emulators)
    subset = dataset if samples is None else dataset.subset(np.arange(len(dataset))[samples])
    sizes = tuple(dataset.series(q).shape[1] for q in outputs)
    return residual_covariance(
        emulator_residuals(emulators, subset, outputs), outputs, sizes, n_factors, folds, seed,
        {"method": "held-out simulations", "data_sha256": dataset.manifest.get("sha256"),
         "selection": None if samples is None else [samples.start, samples.stop]})


def residual_covariance(residuals: np.ndarray, outputs: Sequence[str], sizes: Sequence[int],
                        n_factors: int | None = None, folds: int = 5, seed: int = 0,
                        provenance: dict | None = None) -> EmulatorCovariance:
    """The :class:`EmulatorCovariance` of held-out residual rows (N, n) of ``outputs``: the
    calibrated factor model of :func:`held_out_covariance`, whose ``provenance`` it extends
    (``method``, ``samples``, ``n_factors``, ``scale``)."""
    n = residuals.shape[0]
    if n < 10:
        raise IdentifiabilityError(f"{n} held-out samples cannot estimate an emulator "
                                   "covariance; use a larger validation ensemble")
    n_factors = 5 * len(outputs) if n_factors is None else int(n_factors)
    fold = np.random.default_rng(seed).permutation(n) % folds
    norms = np.concatenate([
        mahalanobis_per_dof(factor_covariance(residuals[fold != f], n_factors),
                            residuals[fold == f]) for f in range(folds)])
    scale = float(np.mean(norms))
    provenance = dict(provenance or {})
    provenance["method"] = (f"{provenance.get('method', 'held-out residuals')}, principal factors "
                            f"({n_factors}) plus diagonal, scale by {folds}-fold cross-validation")
    provenance.update(samples=int(n), n_factors=n_factors, scale=scale)
    return EmulatorCovariance(tuple(outputs), tuple(sizes),
                              scale * factor_covariance(residuals, n_factors), provenance)


def mahalanobis_per_dof(covariance: np.ndarray, residuals: np.ndarray) -> np.ndarray:
    """(N,) r^T Sigma^-1 r / n for residual rows (N, n): 1 on average when Sigma describes them."""
    factor = scipy.linalg.cho_factor(covariance, lower=True)
    solved = scipy.linalg.cho_solve(factor, residuals.T)
    return np.sum(residuals.T * solved, axis=0) / residuals.shape[1]


@dataclass(frozen=True)
class ErrorModel:
    """Covariance of a design's data: measurement noise plus the emulator's error.

    Attributes
    ----------
    measurement : MeasurementNoise
        The measurement part.
    emulator : tuple of EmulatorCovariance
        The emulator part, one estimate per design (or one covering several):
        a design uses the estimate of exactly its quantities, else the block of
        the first one covering them. Empty: the emulator is taken as exact
        (the study; also the simulator's own likelihood).
    """

    measurement: MeasurementNoise = MeasurementNoise()
    emulator: tuple[EmulatorCovariance, ...] = ()

    def emulator_block(self, outputs: Sequence[str]) -> np.ndarray | None:
        """The emulator covariance of ``outputs`` (None when the emulator is taken as exact)."""
        if not self.emulator:
            return None
        outputs = tuple(outputs)
        exact = [c for c in self.emulator if c.outputs == outputs]
        covering = [c for c in self.emulator if set(outputs) <= set(c.outputs)]
        if not exact and not covering:
            raise IdentifiabilityError(f"no emulator covariance covers {outputs}; estimated for "
                                       f"{[c.outputs for c in self.emulator]}")
        return (exact or covering)[0].block(outputs)

    def covariance(self, outputs: Sequence[str], blocks: Sequence[np.ndarray]) -> np.ndarray:
        """(n, n) Sigma for the concatenated series ``blocks`` of ``outputs``."""
        sigma = self.measurement.covariance(outputs, blocks)
        emulator = self.emulator_block(outputs)
        return sigma if emulator is None else sigma + emulator

    def whitening(self, outputs: Sequence[str], blocks: Sequence[np.ndarray]) -> np.ndarray:
        """(n, n) W = L^-1 with Sigma = L L^T, so that |W r|^2 = r^T Sigma^-1 r."""
        lower = np.linalg.cholesky(self.covariance(outputs, blocks))
        return scipy.linalg.solve_triangular(lower, np.eye(lower.shape[0]), lower=True)

    def weighted(self, outputs: Sequence[str], data) -> tuple[np.ndarray, np.ndarray]:
        """(y, W) of a :class:`~hemolib.identifiability.Problem` of ``outputs``.

        ``data`` is {qoi: series at the analysis instants} (y their concatenation,
        W :meth:`whitening`) or an :class:`~hemolib.observation.Observation` of
        samples at their own times: y and W its exact compressed likelihood
        (:meth:`~hemolib.observation.Observation.weighted`) with the measurement
        variances of the raw samples, the emulator covariance mapped to the
        samples and the interpolation error.
        """
        outputs = tuple(outputs)
        if isinstance(data, Observation):
            samples = data.samples(outputs)
            return data.weighted(self.measurement.variances(outputs, samples), outputs,
                                 self.emulator_block(outputs))
        blocks = [np.asarray(data[q], dtype=float) for q in outputs]
        return np.concatenate(blocks), self.whitening(outputs, blocks)

    def emulator_share(self, outputs: Sequence[str], blocks: Sequence[np.ndarray]) -> float:
        """Mean eigenvalue of the emulator covariance whitened by the measurement covariance
        (0: the emulator is exact; 1: its errors are as large as the measurement's)."""
        emulator = self.emulator_block(outputs)
        if emulator is None:
            return 0.0
        scale = 1.0 / np.sqrt(np.diag(self.measurement.covariance(outputs, blocks)))
        return float(np.trace(emulator * np.outer(scale, scale)) / scale.size)

    def without_emulator(self) -> "ErrorModel":
        """The measurement part alone (the simulator's likelihood)."""
        return ErrorModel(self.measurement)

    def describe(self) -> dict:
        """Plain-data description (for summaries)."""
        return {"measurement": self.measurement.describe(),
                "emulator": [dict(c.provenance, outputs=list(c.outputs)) for c in self.emulator]}


def design_errors(emulators: EmulatorSet, validation, designs: Sequence[str],
                  measurement: MeasurementNoise = MeasurementNoise(),
                  samples: slice | None = None) -> ErrorModel:
    """The error model of several designs: ``measurement`` plus the emulators' held-out
    covariance of each design's quantities (:func:`held_out_covariance`)."""
    return ErrorModel(measurement, tuple(held_out_covariance(emulators, validation,
                                                             design_outputs(d), samples)
                                         for d in designs))


STUDY_ERRORS = ErrorModel()
"""The study's error model: sigma^2 = block mean, the emulator taken as exact."""
