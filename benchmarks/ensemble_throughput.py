"""Ensemble throughput: samples per second with 1 and 2 local worker processes.

The same Latin-hypercube design (default 200 Windkessel samples) is simulated
with one and with two workers into fresh stores, after a warm-up that
compiles or loads the numba kernels in the parent; the ratio of the two
throughputs is the parallel scaling (goal on a 2-core machine: >= 1.8).

The machine's own ceiling is measured beside it: the same simulations run as
a plain loop in one process, and as two such loops in two processes at the
same time, without the ensemble engine. On virtual machines whose two vCPUs
do not deliver two cores' worth of compute this ceiling is well below 2, and
the engine's scaling is best read as a fraction of it.

Usage::

    python benchmarks/ensemble_throughput.py [--model windkessel] [--n 200]
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import time
from pathlib import Path

import numpy as np

from hemolib import parameter_space, simulate
from hemolib.cli import DEMO_PARAMETERS
from hemolib.ensemble import run_ensemble


def plain_loop(model: str, params: np.ndarray) -> float:
    """Seconds to simulate every row of ``params`` in this process."""
    space = parameter_space(model)
    start = time.perf_counter()
    for row in params:
        simulate(model, space.as_dict(row))
    return time.perf_counter() - start


def machine_ceiling(model: str, params: np.ndarray) -> float:
    """Throughput ratio of two simultaneous plain loops (two processes) to one."""
    one = plain_loop(model, params)
    with multiprocessing.Pool(2) as pool:
        start = time.perf_counter()
        pool.starmap(plain_loop, [(model, params), (model, params)])
        two = time.perf_counter() - start
    return 2.0 * one / two


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="windkessel", choices=list(DEMO_PARAMETERS))
    parser.add_argument("--n", type=int, default=200, help="samples per run")
    args = parser.parse_args()
    simulate(args.model, DEMO_PARAMETERS[args.model])  # compile or load the kernels
    params = parameter_space(args.model).sample(args.n, seed=0)
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            start = time.perf_counter()
            ds = run_ensemble(args.model, params, store=Path(tmp) / f"w{workers}", workers=workers,
                              progress=False)
            elapsed = time.perf_counter() - start
            rates[workers] = len(ds) / elapsed
            print(f"{workers} worker(s): {len(ds)} samples ({ds.n_failed} failed) in {elapsed:6.2f} s"
                  f" = {rates[workers]:5.2f} samples/s")
    scaling = rates[2] / rates[1]
    ceiling = machine_ceiling(args.model, params[: max(1, args.n // 4)])
    print(f"scaling 2 vs 1 workers: {scaling:.2f}x; this machine's ceiling (two plain loops in "
          f"two processes vs one): {ceiling:.2f}x, so the engine reaches {scaling / ceiling:.0%} "
          "of it")


if __name__ == "__main__":
    main()
