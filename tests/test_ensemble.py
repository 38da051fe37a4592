"""Ensembles: parallel, resumable after interruption, failures recorded, data sets verified."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers import coarse_windkessel
from hemolib import DatasetError, parameter_space
from hemolib.datasets import SAMPLE_FIELDS, Dataset, load_dataset
from hemolib.ensemble import run_ensemble

COARSE = coarse_windkessel()
ARRAYS = ("params", "pressure", "flow", "area", "ok", "error", "cycles", "t")


def design(n: int, seed: int = 11) -> np.ndarray:
    return parameter_space("windkessel").sample(n, seed=seed)


def assert_same(a, b):
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    store = tmp_path_factory.mktemp("full") / "store"
    return run_ensemble("windkessel", design(16), store=store, settings=COARSE, workers=2,
                        chunk_size=2, progress=False)


def test_dataset_content(uninterrupted):
    ds = uninterrupted
    assert len(ds) == 16 and ds.pressure.shape == (16, 3, 32) and ds.t.shape == (32,)
    assert ds.ok.all() and ds.n_failed == 0 and np.all(ds.error == "")
    np.testing.assert_array_equal(ds.params, design(16))


def test_resume_after_killing_the_run(tmp_path, uninterrupted):
    """SIGKILL the whole run after a few chunks; the second call completes only what is missing."""
    store = tmp_path / "store"
    script = (
        "from hemolib import parameter_space\n"
        "from hemolib.ensemble import run_ensemble\n"
        "from hemolib.simulator.settings import SolverSettings\n"
        f"s = SolverSettings.from_dict({COARSE.to_dict()!r})\n"
        "p = parameter_space('windkessel').sample(16, seed=11)\n"
        f"run_ensemble('windkessel', p, store={str(store)!r}, settings=s, workers=1, chunk_size=2,"
        " progress=False)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], start_new_session=True)
    try:
        deadline = time.time() + 120
        while len(list(store.glob("chunk-*.npz"))) < 2 and time.time() < deadline:
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    done = sorted(store.glob("chunk-*.npz"))
    assert 2 <= len(done) < 8, "the run must be interrupted part-way"
    before = {p.name: p.stat().st_mtime_ns for p in done}
    # another worker count, chunk size not given: the store's chunk size (2, not the default 4)
    resumed = run_ensemble("windkessel", design(16), store=store, settings=COARSE, workers=1,
                           progress=False)
    assert resumed.manifest["chunk_size"] == 2
    assert {p.name: p.stat().st_mtime_ns for p in done} == before  # finished chunks not redone
    assert not list(store.glob("*.tmp"))
    assert_same(resumed, uninterrupted)


def test_worker_killed_mid_run(tmp_path, uninterrupted):
    """SIGKILL one worker process: the pool is restarted and no sample is lost or repeated."""
    import psutil

    store = tmp_path / "store"
    result = {}

    def run():
        result["ds"] = run_ensemble("windkessel", design(16), store=store, settings=COARSE,
                                    workers=2, chunk_size=2, progress=False)

    thread = threading.Thread(target=run)
    thread.start()
    deadline = time.time() + 120
    killed = False
    while not killed and time.time() < deadline:
        children = psutil.Process().children(recursive=True)
        if children and list(store.glob("chunk-*.npz")):
            children[0].kill()
            killed = True
        time.sleep(0.02)
    thread.join(timeout=300)
    assert killed and "ds" in result
    assert_same(result["ds"], uninterrupted)


def test_dask_cluster_gives_identical_results(tmp_path, uninterrupted):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        ds = run_ensemble("windkessel", design(16), store=tmp_path / "store", settings=COARSE,
                          executor=client.get_executor(), chunk_size=2, progress=False)
    assert_same(ds, uninterrupted)


def test_failures_are_recorded(tmp_path):
    params = design(4)
    params[1, 0] = 5e9  # k1 outside the bounds
    params[2, 4] = -1.0  # Rp2 negative
    ds = run_ensemble("windkessel", params, store=tmp_path / "store", settings=COARSE, workers=1,
                      progress=False)
    np.testing.assert_array_equal(ds.ok, [True, False, False, True])
    assert ds.n_failed == 2
    assert ds.error[1].startswith("BoundsError: parameter k1 = 5e+09 g cm^-1 s^-2 is outside")
    assert ds.error[2].startswith("BoundsError: parameter Rp2 = -1 (non-dimensional, x 103.5 dyn s "
                                  "cm^-5) is outside")
    assert np.all(np.isnan(ds.pressure[1])) and ds.cycles[1] == -1
    assert np.all(np.isfinite(ds.pressure[[0, 3]]))


def test_all_failed_ensemble_still_has_its_instants(tmp_path, uninterrupted):
    params = design(2)
    params[:, 0] = 5e9  # k1 outside the bounds: every sample fails
    ds = run_ensemble("windkessel", params, store=tmp_path / "store", settings=COARSE, workers=1,
                      progress=False)
    assert ds.n_failed == 2
    np.testing.assert_allclose(ds.t, uninterrupted.t, rtol=1e-15)
    np.testing.assert_allclose(ds.t, (1 + 16 * np.arange(32)) * 0.9 / 512, rtol=1e-12)


def test_changed_design_or_settings_refused(tmp_path):
    store = tmp_path / "store"
    run_ensemble("windkessel", design(2), store=store, settings=COARSE, workers=1, progress=False)
    with pytest.raises(DatasetError, match="design_sha256 changed"):
        run_ensemble("windkessel", design(2, seed=12), store=store, settings=COARSE, workers=1,
                     progress=False)
    with pytest.raises(DatasetError, match="settings changed"):
        run_ensemble("windkessel", design(2), store=store, workers=1, progress=False,
                     settings=dataclasses.replace(COARSE, cycle_tolerance=1e-6))


def test_saved_dataset_round_trip_and_corruption(tmp_path, uninterrupted):
    path = uninterrupted.save(tmp_path / "train.npz")
    loaded = load_dataset(path)
    assert_same(loaded, uninterrupted)
    np.testing.assert_array_equal(loaded.seconds, uninterrupted.seconds)
    assert loaded.manifest["n_samples"] == 16
    np.testing.assert_array_equal(loaded.series("Q3"), uninterrupted.flow[:, 2])
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="corrupted"):
        load_dataset(path)
    with pytest.raises(DatasetError, match="no data set"):
        load_dataset(tmp_path / "missing.npz")


def test_sample_fields_are_the_rows_of_a_dataset(uninterrupted):
    fields = {f.name for f in dataclasses.fields(Dataset)}
    assert set(SAMPLE_FIELDS) == fields - {"model", "param_names", "t", "manifest"}
    part = uninterrupted.subset(np.arange(3, 7))
    for name in SAMPLE_FIELDS:
        np.testing.assert_array_equal(getattr(part, name), getattr(uninterrupted, name)[3:7])


def test_bad_table_shape(tmp_path):
    with pytest.raises(DatasetError, match=r"shape \(N, 9\)"):
        run_ensemble("windkessel", np.zeros((3, 7)), store=tmp_path / "s", progress=False)


def test_cli_ensemble(tmp_path):
    out = tmp_path / "d.npz"
    from hemolib.cli import main

    assert main(["ensemble", "--model", "structured-tree", "--n", "2", "--seed", "5",
                 "--out", str(out), "--workers", "1", "--quiet"]) == 0
    ds = load_dataset(out)
    assert len(ds) == 2 and ds.manifest["seed"] == 5 and ds.model == "structured-tree"
    np.testing.assert_array_equal(ds.params, parameter_space("structured-tree").sample(2, seed=5))
    assert Path(str(out.with_suffix(".store"))).is_dir()
