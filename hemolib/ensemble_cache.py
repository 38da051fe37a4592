"""Training and validation ensembles on demand, cached by the checksum of their setup.

:func:`cached_ensembles` simulates the two ensembles of a setup (model,
settings, inflow, network, bounds, sizes and seeds) once and keeps them in a
folder named by the sha256 of that setup; a later call with the same setup
loads them without simulating. Layout::

    cache/<model>-<first 12 hex digits of the key>/
        setup.json                     the full setup record
        train.npz, train.json          the training set and its manifest
        validation.npz, validation.json
        train.store/, validation.store/  resumable chunk stores (:func:`run_ensemble`)

An interrupted call resumes from the stores when called again.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .datasets import Dataset, atomic_write_text, load_dataset, setup_record
from .ensemble import run_ensemble
from .errors import DatasetError
from .network import Network, study_network
from .parameters import Bounds, ParameterSpace, check_model, parameter_space
from .simulator import SolverSettings, preset
from .simulator.inflow import resolve_inflow

TRAINING_SIZES = {"windkessel": 2500, "structured-tree": 3000}
"""Training-set sizes of the study (``data/README.md``)."""
VALIDATION_SIZE = 600
"""Validation-set size of the study."""


def cache_key(record: dict[str, Any]) -> str:
    """Hex sha256 of the canonical JSON (sorted keys, no spaces) of a setup record."""
    text = json.dumps(record, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def cached_ensembles(model: str, cache: str | os.PathLike, *,
                     inflow: None | str | os.PathLike | np.ndarray = None,
                     network: None | str | os.PathLike | Network = None,
                     bounds: None | Bounds | ParameterSpace = None,
                     settings: SolverSettings | None = None, n_train: int | None = None,
                     n_validation: int | None = None, seeds: tuple[int, int] = (1, 5),
                     workers: int | None = None, executor: cf.Executor | None = None,
                     progress: bool = True) -> tuple[Dataset, Dataset]:
    """The training and validation ensembles of a setup, simulated once and cached.

    Parameters
    ----------
    model : {"windkessel", "structured-tree"}
        The model.
    cache : path
        Root folder of the cache; each setup has a folder of its own in it.
    inflow : None, path or array, optional
        MPA inflow [mL/s], as for :func:`hemolib.simulate`.
    network : None, path or Network, optional
        The vessels, as for :func:`hemolib.simulate` (default the built-in).
    bounds : mapping or ParameterSpace, optional
        Sampling bounds of the designs ({name: (lower, upper)} in natural
        units for some parameters; default the study's).
    settings : SolverSettings, optional
        Solver settings (default the model's preset).
    n_train : int, optional
        Training samples (default the study's: 2500 Windkessel, 3000
        structured tree). A PCE of degree d in P parameters needs more samples
        than its terms (2002 for the Windkessel's 9 at degree 5); the emulator
        checks that when fitted.
    n_validation : int, optional
        Validation samples (default 600).
    seeds : pair of int
        Seeds of the Latin-hypercube designs of the training and validation sets.
    workers, executor, progress
        Passed to :func:`hemolib.run_ensemble`.

    Returns
    -------
    train, validation : Dataset
        The two ensembles; their manifests record the setup.

    Raises
    ------
    DatasetError
        If the cache folder of this setup holds a different ``setup.json``, a
        data set fails its checksum, or an ensemble cannot be completed.
    """
    model = check_model(model)
    settings, samples = resolve_inflow(inflow, preset(model) if settings is None else settings)
    network = study_network(network)
    space = parameter_space(model, bounds)
    sizes = (TRAINING_SIZES[model] if n_train is None else int(n_train),
             VALIDATION_SIZE if n_validation is None else int(n_validation))
    seeds = tuple(int(seed) for seed in seeds)
    if len(seeds) != 2:
        raise DatasetError(f"seeds must be a pair (training seed, validation seed), got {seeds}")
    record = setup_record(model, settings, samples, network, space) | {
        "n_train": sizes[0], "n_validation": sizes[1], "seeds": list(seeds)}
    folder = Path(cache) / f"{model}-{cache_key(record)[:12]}"
    _open_folder(folder, record)
    return tuple(
        _ensemble(folder, split, space.sample(n, seed), seed, settings, samples, network, space,
                  workers, executor, progress)
        for split, n, seed in zip(("train", "validation"), sizes, seeds))


def _open_folder(folder: Path, record: dict[str, Any]) -> None:
    """Create the folder of a setup with its ``setup.json``, or check an existing one's."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "setup.json"
    if path.exists():
        if json.loads(path.read_text()) != json.loads(json.dumps(record)):
            raise DatasetError(f"{str(path)!r} records another setup than its folder's name says; "
                               "delete the folder to simulate this setup afresh")
        return
    atomic_write_text(path, json.dumps(record, indent=2, sort_keys=True) + "\n")


def _ensemble(folder: Path, split: str, params: np.ndarray, seed: int, settings: SolverSettings,
              samples: np.ndarray, network: Network, space: ParameterSpace,
              workers: int | None, executor: cf.Executor | None, progress: bool) -> Dataset:
    """The saved data set ``folder/split.npz``, simulated first if it is missing."""
    path = folder / f"{split}.npz"
    if path.is_file():
        return load_dataset(path)
    return run_ensemble(space.model, params, store=folder / f"{split}.store", settings=settings,
                        inflow=samples, network=network, bounds=space, workers=workers,
                        executor=executor, seed=seed, out=path, progress=progress)
