"""The shipped data sets: complete, verified, reproducible by re-simulation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import relative_error
from hemolib import parameter_space, simulate
from hemolib.datasets import load_dataset
from hemolib.simulator.settings import SolverSettings

DATA = Path(__file__).resolve().parents[1] / "data"
SHIPPED = {("windkessel", "train"): (2500, 1), ("windkessel", "test"): (100, 2),
           ("structured-tree", "train"): (3000, 3), ("structured-tree", "test"): (100, 4),
           ("windkessel", "validation"): (600, 5), ("structured-tree", "validation"): (600, 6)}


@pytest.mark.parametrize("model, split", list(SHIPPED))
def test_shipped_dataset(model, split):
    size, seed = SHIPPED[model, split]
    ds = load_dataset(DATA / model / f"{split}.npz")  # verifies the sha256
    assert ds.model == model and len(ds) == size and ds.manifest["seed"] == seed
    for key in ("settings", "settings_preset", "hemolib_version", "git_commit", "wall_time_s",
                "n_samples", "sha256"):
        assert key in ds.manifest
    np.testing.assert_array_equal(ds.params, parameter_space(model).sample(size, seed=seed))
    assert ds.ok.mean() > 0.99 and np.all(ds.error[ds.ok] == "") and np.all(ds.error[~ds.ok] != "")
    # spot check: three rows chosen by a seeded draw, re-simulated with the recorded settings
    settings = SolverSettings.from_dict(ds.manifest["settings"])
    rows = np.random.default_rng(0).choice(np.flatnonzero(ds.ok), 3, replace=False)
    for row in rows:
        result = simulate(model, ds.space.as_dict(ds.params[row]), settings=settings).condensed()
        np.testing.assert_allclose(result.t, ds.t, rtol=1e-12)
        for q in ("pressure", "flow", "area"):
            assert relative_error(getattr(result, q), getattr(ds, q)[row]) <= 1e-10, (row, q)
