"""Speed of a coverage replicate against the robust profiles it stands in for.

On the shipped Windkessel data (first test row, design D3, all 9 parameters free,
2 % noise, error-aware likelihood), one core: the robust profiles of one noisy
replicate (:func:`hemolib.identifiability.profile_problem`, its multistart fit
included) and the warm-started replicate analysis of the coverage study
(:func:`hemolib.identifiability.replicate_intervals`) on the same data, averaged
over 5 replicates; the ratio, and how many interval ends differ by more than 1e-3
of the parameter's range (and whether they lie closer to the MLE). Goals: >= 20x,
no end differing.

Then a chunk of 25 replicates as the coverage study analyses them, their starts
screened from held values shared by the chunk (``replicate_intervals(held=...)``)
against each screen evaluating its starts afresh: the ratio and whether the
results are the same.

Usage::

    python benchmarks/coverage_speed.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from hemolib.datasets import load_dataset
from hemolib.emulator import fit_emulators
from hemolib.identifiability import (EmulatedDesign, ErrorModel, MeasurementNoise, ProfileOptions,
                                     default_datasets, design_errors, design_outputs, fit_mle,
                                     generating_noise, make_problem, noisy_data, profile_problem,
                                     replicate_intervals, test_data)
from hemolib.identifiability.coverage import with_data

DATA = Path(__file__).resolve().parents[1] / "data" / "windkessel"
REPLICATES = 5
CHUNK = 25


def main() -> None:
    emulators = fit_emulators(load_dataset(DATA / "train.npz"))
    test, validation = load_dataset(DATA / "test.npz"), load_dataset(DATA / "validation.npz")
    outputs = design_outputs("D3")
    clean = {q: test_data(test, default_datasets(test, 1)[0])[q] for q in outputs}
    noise = generating_noise(MeasurementNoise("relative", 0.02), clean)
    covariance = design_errors(emulators, validation, ["D3"], samples=slice(0, 300)).emulator
    model = EmulatedDesign(emulators, outputs)
    base = make_problem(model, np.concatenate(list(clean.values())), model.block_sizes,
                        whitening=ErrorModel(noise, covariance).whitening(outputs,
                                                                          list(clean.values())))
    width = model.upper - model.lower
    with threadpool_limits(1, "blas"):
        reference = profile_problem(base, fit_mle(base, n_starts=10),
                                    options=ProfileOptions(n_points=15, max_rounds=2, check_every=0))
        problems = [with_data(base, np.concatenate(list(noisy_data(clean, noise, (0, r)).values())))
                    for r in range(REPLICATES)]
        replicate_intervals(problems[0], reference)  # compile
        robust_time, cheap_time, ends, differ, narrower = 0.0, 0.0, 0, 0, 0
        for problem in problems:
            start = time.perf_counter()
            robust = profile_problem(problem, fit_mle(problem, n_starts=10),
                                     options=ProfileOptions(check_every=0))
            robust_time += time.perf_counter() - start
            start = time.perf_counter()
            cheap = replicate_intervals(problem, reference)
            cheap_time += time.perf_counter() - start
            for i, prof in robust.profiles.items():
                for side, (a, b) in enumerate(((cheap.intervals[i].lower, prof.interval.lower),
                                               (cheap.intervals[i].upper, prof.interval.upper))):
                    ends += 1
                    if (a is None) != (b is None) or (a is not None and abs(a - b) > 1e-3 * width[i]):
                        differ += 1
                        inward = (b is None) or (a is not None and (a - b) * (1 if side == 0 else -1) > 0)
                        narrower += bool(inward)
    print(f"robust profiles of one replicate : {robust_time / REPLICATES:8.2f} s")
    print(f"warm-started replicate analysis  : {cheap_time / REPLICATES:8.3f} s")
    print(f"ratio                            : {robust_time / cheap_time:8.1f}x (goal >= 20x)")
    print(f"ends differing by > 1e-3 of the range: {differ} of {ends}, {narrower} of them closer "
          "to the MLE than the robust end (goal: 0)")
    chunk = [with_data(base, np.concatenate(list(noisy_data(clean, noise, (1, r)).values())))
             for r in range(CHUNK)]
    with threadpool_limits(1, "blas"):
        start = time.perf_counter()
        fresh = [replicate_intervals(problem, reference) for problem in chunk]
        fresh_time = time.perf_counter() - start
        start = time.perf_counter()
        held = {}
        shared = [replicate_intervals(problem, reference, held=held) for problem in chunk]
        shared_time = time.perf_counter() - start
    same = all(np.array_equal(a.theta, b.theta) and a.intervals == b.intervals
               for a, b in zip(fresh, shared))
    print(f"a chunk of {CHUNK} replicates, starts screened afresh : {fresh_time:8.2f} s")
    print(f"                    from shared held values : {shared_time:8.2f} s "
          f"({fresh_time / shared_time:.2f}x; the same results: {same})")

if __name__ == "__main__":
    main()
