"""The observation model's cost: samples at their own times against the model's 32 instants.

For the shipped synthetic patient (its emulators of P1, Q2 and Q3 and its held-out
error covariance), data of 32, 100 and 400 samples per cycle per column (the
noise-free PDE at the example's truth, 3 % sd given) are weighted by
:meth:`hemolib.observation.Observation.weighted` (the samples' covariance with
the emulators' error mapped to them and its exact compression to at most 32
residuals per quantity) and fitted by the multistart MLE (10 starts). Printed:
the setup and fit times and their ratio to the 32-sample case, run in the same
process; the compression keeps the fit's cost independent of the number of
samples, so that 400 samples per cycle cost about what 32 do.

Usage::

    python benchmarks/observation_speed.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hemolib import example, simulate
from hemolib.datasets import load_dataset
from hemolib.emulator import fit_emulators
from hemolib.identifiability import (EmulatedDesign, ErrorModel, MeasurementNoise, fit_mle,
                                     held_out_covariance, make_problem)
from hemolib.measurements import analysis_instants
from hemolib.observation import Column, Observation
from hemolib.simulator.inflow import resolve_inflow
from hemolib.simulator import preset
from timing import best_time

EXAMPLE = Path(__file__).resolve().parents[1] / "data" / "example"
OUTPUTS = ("P1", "Q2", "Q3")


def main() -> None:
    settings, inflow = resolve_inflow(EXAMPLE / "inflow.csv", preset("windkessel"))
    emulators = fit_emulators(load_dataset(EXAMPLE / "train.npz"), OUTPUTS)
    covariance = held_out_covariance(emulators, load_dataset(EXAMPLE / "validation.npz"),
                                     OUTPUTS)
    design = EmulatedDesign(emulators, OUTPUTS)
    clean = simulate("windkessel", example.TRUTH, inflow=inflow, settings=settings)
    period = settings.period
    errors = ErrorModel(MeasurementNoise("relative", 0.03), (covariance,))
    timings = {}
    for n in (32, 100, 400):
        t = np.arange(n) * period / n
        observation = Observation(period, analysis_instants(period), {
            q: Column(q, t, clean.midpoint(q, t)) for q in OUTPUTS})
        setup, (data, whitening) = best_time(lambda: errors.weighted(OUTPUTS, observation))
        problem = make_problem(design, data, design.block_sizes, whitening=whitening)
        fit_mle(problem, n_starts=1)  # compiled kernels
        fit, _ = best_time(lambda: fit_mle(problem, n_starts=10, seed=0))
        timings[n] = (setup, fit, whitening.shape[0])
    base = timings[32]
    for n, (setup, fit, rows) in timings.items():
        print(f"{n:3d} samples per cycle and column: weighting {setup * 1e3:6.1f} ms, "
              f"MLE (10 starts) {fit:.3f} s ({fit / base[1]:.2f}x the 32-sample fit), "
              f"{rows} whitened residuals")


if __name__ == "__main__":
    main()
