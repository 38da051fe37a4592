"""Speed of the simulator: reference mode against the accelerated default.

For the parameter sets of ``wk_reference_runs.npz`` (the 9 that the reference
completed) and ``st_reference_runs.npz`` (10), every set is simulated with the
reference-mode preset (plain cycles from rest, direct outlet convolution) and
with the default preset (lumped initial state, Anderson mixing, partitioned
convolution), in the same process, after a first call that compiles the numba
kernels (reported separately). Printed per model: total and per-run seconds,
cycles per run (including the output cycle), seconds per cycle, and the ratio
of reference-mode to default total time. For the structured tree the direct
and the partitioned convolution are also compared on the same reference-mode
runs.

The compiled reference needs about 0.09 s (Windkessel) and 0.33-0.38 s
(structured tree) per cycle on the same 2-core machine.

Usage::

    python benchmarks/simulator_speed.py [--reference DIR]

``DIR`` defaults to ``$HEMOLIB_REFERENCE_DATA``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from hemolib import simulate
from hemolib.simulator.settings import preset

CASES = {
    "windkessel": ("wk_reference_runs.npz", "windkessel-reference", "windkessel"),
    "structured-tree": ("st_reference_runs.npz", "structured-tree-reference", "structured-tree"),
}


def run_all(model, rows, settings, inflow):
    """Simulate every row; return per-run seconds and cycles (output cycle included)."""
    seconds, cycles = [], []
    for params in rows:
        start = time.perf_counter()
        result = simulate(model, params, inflow=inflow, settings=settings)
        seconds.append(time.perf_counter() - start)
        cycles.append(result.cycles + 1)
    return np.array(seconds), np.array(cycles)


def report(label, seconds, cycles):
    print(f"  {label:28s} total {seconds.sum():6.2f} s | per run {seconds.mean():5.2f} s "
          f"(max {seconds.max():5.2f}) | cycles per run median {np.median(cycles):4.1f} "
          f"max {cycles.max():3d} | {1e3 * seconds.sum() / cycles.sum():5.1f} ms per cycle")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", type=Path, default=os.environ.get("HEMOLIB_REFERENCE_DATA"),
                        help="folder holding the reference runs")
    args = parser.parse_args()
    if args.reference is None:
        parser.error("give --reference or set HEMOLIB_REFERENCE_DATA")
    inflow = args.reference / "Qin.dat"
    for model, (name, ref_preset, fast_preset) in CASES.items():
        with np.load(args.reference / name) as data:
            names = [str(n) for n in data["param_names"]]
            rows = [dict(zip(names, map(float, p))) for p, ok in zip(data["params"], data["ok"]) if ok]
        start = time.perf_counter()
        simulate(model, rows[0], inflow=inflow, settings=preset(fast_preset))
        simulate(model, rows[0], inflow=inflow, settings=preset(ref_preset))
        print(f"{model}: {len(rows)} parameter sets; first calls (compile or load cached kernels) "
              f"{time.perf_counter() - start:.2f} s")
        ref_s, ref_c = run_all(model, rows, preset(ref_preset), inflow)
        fast_s, fast_c = run_all(model, rows, preset(fast_preset), inflow)
        report(f"reference mode ({ref_preset})", ref_s, ref_c)
        report(f"default ({fast_preset})", fast_s, fast_c)
        print(f"  default is {ref_s.sum() / fast_s.sum():.2f}x faster than reference mode")
        if model == "structured-tree":
            partitioned = dataclasses.replace(preset(ref_preset), convolution="partitioned")
            part_s, part_c = run_all(model, rows, partitioned, inflow)
            report("reference mode, partitioned", part_s, part_c)
            print(f"  partitioned convolution: {ref_s.sum() / part_s.sum():.2f}x less total time "
                  "than the direct sum")


if __name__ == "__main__":
    main()
