"""Ensemble throughput: samples per second with 1 and 2 local worker processes.

The same Latin-hypercube design (default 24 Windkessel samples) is simulated
with one and with two workers into fresh stores, after a warm-up that
compiles or loads the numba kernels in the parent; the ratio of the two
throughputs is the parallel scaling (goal on a 2-core machine: >= 1.8).

Usage::

    python benchmarks/ensemble_throughput.py [--model windkessel] [--n 24]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from hemolib import parameter_space, simulate
from hemolib.cli import DEMO_PARAMETERS
from hemolib.ensemble import run_ensemble


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="windkessel", choices=list(DEMO_PARAMETERS))
    parser.add_argument("--n", type=int, default=24, help="samples per run")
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
    print(f"scaling 2 vs 1 workers: {rates[2] / rates[1]:.2f}x")


if __name__ == "__main__":
    main()
