"""The shipped data sets: complete, verified, reproducible by re-simulation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from helpers import relative_error
from hemolib import parameter_space, simulate
from hemolib.datasets import inflow_digest, load_dataset
from hemolib.example import TRUTH, TWO_FILES, write_inflow, write_measurements, write_two_files
from hemolib.simulator.inflow import resolve_inflow
from hemolib.simulator.settings import SolverSettings

DATA = Path(__file__).resolve().parents[1] / "data"
SHIPPED = {("windkessel", "train"): ("windkessel", 2500, 1),
           ("windkessel", "test"): ("windkessel", 100, 2),
           ("structured-tree", "train"): ("structured-tree", 3000, 3),
           ("structured-tree", "test"): ("structured-tree", 100, 4),
           ("windkessel", "validation"): ("windkessel", 600, 5),
           ("structured-tree", "validation"): ("structured-tree", 600, 6),
           ("windkessel", "supplement"): ("windkessel", 5000, 7),
           ("structured-tree", "supplement"): ("structured-tree", 5000, 8),
           ("example", "train"): ("windkessel", 2500, 11),
           ("example", "validation"): ("windkessel", 600, 12)}
"""{(folder, split): (model, samples, seed)}; the example's inflow is its ``inflow.csv``."""


@pytest.mark.parametrize("folder, split", list(SHIPPED))
def test_shipped_dataset(folder, split):
    model, size, seed = SHIPPED[folder, split]
    ds = load_dataset(DATA / folder / f"{split}.npz")  # verifies the sha256
    assert ds.model == model and len(ds) == size and ds.manifest["seed"] == seed
    for key in ("settings", "settings_preset", "hemolib_version", "git_commit", "wall_time_s",
                "n_samples", "sha256", "period", "inflow_sha256", "network", "bounds"):
        assert key in ds.manifest
    # the same design: bit for bit on the machine that drew it; elsewhere the last bit of
    # NumPy's exp (k1, k3 log-uniform) may differ with the processor's vector instructions
    np.testing.assert_allclose(ds.params, parameter_space(model).sample(size, seed=seed),
                               rtol=1e-15, atol=0)
    assert ds.ok.mean() > 0.99 and np.all(ds.error[ds.ok] == "") and np.all(ds.error[~ds.ok] != "")
    # the recorded setup is that of the inflow the folder names (the built-in pulse, or the
    # example's inflow.csv)
    inflow = DATA / folder / "inflow.csv" if folder == "example" else None
    settings, samples = resolve_inflow(inflow, SolverSettings.from_dict(ds.manifest["settings"]))
    assert ds.manifest["inflow_sha256"] == inflow_digest(samples)
    assert ds.manifest["period"] == settings.period
    # spot check: three rows chosen by a seeded draw, re-simulated with the recorded settings
    rows = np.random.default_rng(0).choice(np.flatnonzero(ds.ok), 3, replace=False)
    for row in rows:
        result = simulate(model, ds.space.as_dict(ds.params[row]), settings=settings,
                          inflow=samples).condensed()
        np.testing.assert_allclose(result.t, ds.t, rtol=1e-12)
        for q in ("pressure", "flow", "area"):
            assert relative_error(getattr(result, q), getattr(ds, q)[row]) <= 1e-10, (row, q)


def test_the_example_patient_is_reproduced_by_its_generator(tmp_path):
    """inflow.csv and patient.csv are exactly what :mod:`hemolib.example` writes (seeded)."""
    inflow = write_inflow(tmp_path / "inflow.csv")
    assert inflow.read_text() == (DATA / "example" / "inflow.csv").read_text()
    patient = write_measurements(tmp_path / "patient.csv", DATA / "example" / "inflow.csv")
    assert patient.read_text() == (DATA / "example" / "patient.csv").read_text()
    truth = json.loads((DATA / "example" / "truth.json").read_text())
    assert truth["synthetic"] and truth["truth"] == TRUTH and truth["noise"]["seed"] == 0


def test_the_two_file_patient_is_reproduced_by_its_generator(tmp_path):
    """mri.csv, catheter.csv and two_files.json are exactly what :mod:`hemolib.example` writes;
    the catheter covers 2 beats at 200 Hz, the MRI file 20 frames of one beat."""
    mri, catheter = write_two_files(tmp_path, DATA / "example" / "inflow.csv")
    for path in (mri, catheter, tmp_path / "two_files.json"):
        assert path.read_text() == (DATA / "example" / path.name).read_text(), path.name
    assert json.loads((tmp_path / "two_files.json").read_text())["truth"] == TWO_FILES["truth"]
    rows = [line for line in catheter.read_text().splitlines() if line[0].isdigit()]
    assert len(rows) == 2 * 0.8 * 200 and float(rows[1].split(",")[0]) == pytest.approx(0.005)
    assert sum(line[0].isdigit() for line in mri.read_text().splitlines()) == 20
