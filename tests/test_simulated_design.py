"""The simulator as a design's model: warm-started runs agree with cold ones within the
periodic test's tolerance, are reproducible bit for bit (from memory, from a shared disk
cache, after a resume that lost a state), fall back to cold starts, and stay cold when
asked."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pickle

import numpy as np

import hemolib.identifiability.simulated as simulated
from helpers import coarse_windkessel
from hemolib import parameter_space, simulate
from hemolib.datasets import array_sha256
from hemolib.identifiability.simulated import PDE_CYCLE_TOLERANCE, SimulatedDesign
from hemolib.parameters import NOMINAL

OUTPUTS = ("P1", "Q2", "Q3")
SETTINGS = coarse_windkessel()
SPACE = parameter_space("windkessel")
BASE = SPACE.to_theta(np.array([NOMINAL["windkessel"][n] for n in SPACE.names]))
TRIAL = BASE + 0.01 * (SPACE.theta_bounds[:, 1] - SPACE.theta_bounds[:, 0])


def design(**options) -> SimulatedDesign:
    return SimulatedDesign("windkessel", OUTPUTS, settings=SETTINGS, **options)


def fit_like(d: SimulatedDesign, columns=(2, 5, 7)) -> list[np.ndarray]:
    """The calls of a fit's first iterations, in a chain: a value, a Jacobian, a trial, its
    Jacobian."""
    with d.chain():
        return [d.values(BASE), d.jacobian(BASE, columns), d.values(TRIAL),
                d.jacobian(TRIAL, columns)]


def cold_values(theta: np.ndarray) -> np.ndarray:
    tight = dataclasses.replace(SETTINGS, cycle_tolerance=PDE_CYCLE_TOLERANCE)
    result = simulate("windkessel", SPACE.as_dict(SPACE.from_theta(theta)), settings=tight
                      ).condensed()
    return np.concatenate([result.pressure[0], result.flow[1], result.flow[2]])


def test_warm_runs_agree_with_cold_ones_and_start_from_the_jacobians_base():
    warm, cold = design(), design(warm=False)
    w, c = fit_like(warm), fit_like(cold)
    assert cold.warm_simulations == 0 and warm.simulations == cold.simulations == 8
    assert warm.warm_simulations == 7  # all but the first run
    assert 0 < warm.warm_cycles < warm.cycles  # the first run's cycles are the cold ones
    assert warm.warm_cycles / warm.warm_simulations < cold.cycles / cold.simulations
    np.testing.assert_array_equal(c[0], cold_values(BASE))  # cold: simulate itself
    np.testing.assert_array_equal(w[0], c[0])  # the first run of a design is cold
    for a, b in zip(w, c):  # within the 1e-9 mmHg^2 periodicity: far below the 1e-3 steps
        assert np.max(np.abs(a - b)) <= 1e-5 * np.max(np.abs(b))


def test_warm_runs_are_reproducible_from_memory_and_from_a_shared_disk_cache(tmp_path):
    first = design(cache=tmp_path)
    reference = fit_like(first)
    assert list(tmp_path.glob("*.state.npz"))  # the bases' states, for later processes
    again = pickle.loads(pickle.dumps(first))  # a worker: empty memory, no anchor
    assert again.simulations == first.simulations and again._anchor is None
    again.simulations = 0
    for a, b in zip(fit_like(again), reference):
        np.testing.assert_array_equal(a, b)
    assert again.simulations == 0
    fresh = design()  # no cache: simulated again, bit for bit the same
    for a, b in zip(fit_like(fresh), reference):
        np.testing.assert_array_equal(a, b)


def test_a_resume_that_lost_a_bases_state_simulates_the_base_again_identically(tmp_path):
    reference = fit_like(design(cache=tmp_path))
    for state in tmp_path.glob("*.state.npz"):
        state.unlink()
    resumed = design(cache=tmp_path)
    for a, b in zip(fit_like(resumed), reference):
        np.testing.assert_array_equal(a, b)
    assert resumed.simulations == 2  # the two Jacobians' bases, for their states only


def test_a_failed_warm_start_is_repeated_cold(monkeypatch):
    def cold_only(*args, warm_start=None, **kwargs):
        if warm_start is not None:
            raise simulated.HemolibError("no periodic state from the warm start")
        return simulate(*args, **kwargs)

    monkeypatch.setattr(simulated, "simulate", cold_only)
    d = design()
    with d.chain():
        d.jacobian(BASE, [2])
        np.testing.assert_array_equal(d.values(TRIAL), cold_values(TRIAL))
    assert d.warm_simulations == 2


def test_far_points_and_runs_outside_chains_start_cold():
    d = design()
    far = SPACE.theta_bounds[:, 0] + 0.05 * (SPACE.theta_bounds[:, 1] - SPACE.theta_bounds[:, 0])
    with d.chain() as link:
        d.jacobian(BASE, [2])
        d.values(far)
    assert d.warm_simulations == 1  # the Jacobian's step only
    np.testing.assert_array_equal(d.values(far), cold_values(far))
    d.values(TRIAL)  # near the chain's end, but outside the chain
    assert d.warm_simulations == 1
    np.testing.assert_array_equal(d.values(TRIAL), cold_values(TRIAL))
    with d.chain(link.end):  # the next fit: its start cold, its next run from the last end
        d.values(TRIAL)
        d.values(TRIAL + 1e-3)
    assert d.warm_simulations == 2


def test_threads_sharing_a_design_keep_their_own_chains():
    """Two threads run the same fit-like chain at once on one design: both get the values
    of a chain run alone (a Dask worker's threads may share the object)."""
    from concurrent.futures import ThreadPoolExecutor
    reference = fit_like(design())
    shared = design()
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(lambda _: fit_like(shared), range(2)))
    for got in results:
        for a, b in zip(got, reference):
            np.testing.assert_array_equal(a, b)


def test_a_chains_cold_first_run_whose_state_was_lost_is_simulated_again_cold(tmp_path):
    """A chain started from another's end begins cold (its fit's start); when that run
    becomes a Jacobian's base after a resume lost its state, it is simulated again from its
    own start (cold), not from the chain's start: the resumed chain is the same, bit for
    bit."""
    def calls(d):
        with d.chain() as link:
            d.jacobian(BASE, [2])
        with d.chain(link.end):
            return [d.values(TRIAL), d.jacobian(TRIAL, [2, 5]), d.values(TRIAL + 1e-3)]

    first = design(cache=tmp_path)
    reference = calls(first)
    np.testing.assert_array_equal(reference[0], cold_values(TRIAL))
    cold = {f"{first.digest(theta)}.npy" for theta in (BASE, TRIAL)}
    for stored in tmp_path.iterdir():  # interrupted after the two cold runs
        if stored.name not in cold:
            stored.unlink()
    for a, b in zip(calls(design(cache=tmp_path)), reference):
        np.testing.assert_array_equal(a, b)


def test_cold_runs_keep_the_cache_names_of_earlier_versions(tmp_path):
    """A cold run's file is named by the sha256 of the setup's JSON and theta' alone, as
    before warm starts, so that caches of cold runs stay valid."""
    d = design(cache=tmp_path)
    d.values(BASE)
    setup = {"model": "windkessel", "settings": d.settings.to_dict(),
             "inflow_sha256": array_sha256(d.inflow), "network": d.network.to_dict()}
    name = hashlib.sha256(json.dumps(setup, sort_keys=True).encode() + BASE.tobytes()).hexdigest()
    assert (tmp_path / f"{name}.npy").is_file()


def test_prefetched_runs_are_the_ones_this_process_would_simulate(tmp_path):
    import concurrent.futures as cf

    rows = BASE + np.outer(np.arange(4) - 1.5, 0.02 * (SPACE.theta_bounds[:, 1]
                                                     - SPACE.theta_bounds[:, 0]))
    serial = design()
    expected = serial.values_many(rows)
    d = design(cache=tmp_path)
    d.values(rows[0])  # held already: not simulated again
    with cf.ProcessPoolExecutor(2) as pool:
        with d.chain():
            d.prefetch(rows, pool)  # a chain's runs start warm: nothing to prefetch
        assert d.simulations == 1
        d.prefetch(rows, pool)
    assert d.simulations == 4 and d.cycles == serial.cycles
    assert all(d._disk.holds(d.digest(np.clip(r, d.lower, d.upper))) for r in rows)
    np.testing.assert_array_equal(d.values_many(rows), expected)  # from memory, bit for bit
    assert d.simulations == 4
    assert list(d._states()) == list(serial._states())  # the same periodic states kept


def test_mle_fits_on_workers_are_the_ones_this_process_would_make(tmp_path):
    """pde_mle given an executor fits its best-screened starts side by side on the workers:
    the same MLE, bit for bit, as in this process, and their runs counted here."""
    import concurrent.futures as cf

    from hemolib.identifiability import Problem
    from hemolib.identifiability.pde import pde_mle

    data = design().values(TRIAL)
    width = SPACE.theta_bounds[:, 1] - SPACE.theta_bounds[:, 0]
    starts = [BASE, BASE - 0.02 * width, BASE + 0.03 * width]

    def problem(d):
        return Problem(d, data, np.eye(data.size) / (0.02 * np.abs(data).max()),
                       np.array([2, 3, 5]), BASE.copy())

    serial_design, pooled_design = design(), design(cache=tmp_path)
    serial = pde_mle(problem(serial_design), starts, n_fits=2)
    with cf.ProcessPoolExecutor(2) as pool:
        pooled = pde_mle(problem(pooled_design), starts, n_fits=2, executor=pool)
    assert pooled.nll == serial.nll and np.array_equal(pooled.theta, serial.theta)
    assert pooled.status == serial.status
    # fitted on the workers: this process holds the screen's runs alone
    assert len(pooled_design._memory) == len(starts) < len(serial_design._memory)
    assert pooled_design.simulations >= serial_design.simulations > 3  # re-simulated states
    assert pooled_design.cycles >= serial_design.cycles
