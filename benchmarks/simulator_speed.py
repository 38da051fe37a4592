"""Speed of the simulator: reference mode against the accelerated default.

For the parameter sets of ``wk_reference_runs.npz`` (the 9 that the reference
completed) and ``st_reference_runs.npz`` (10), every set is simulated with the
reference-mode preset (plain cycles from rest, direct outlet convolution) and
with the default preset (lumped initial state, Anderson mixing, the last
tested cycle as output, partitioned convolution), in the same process, after a
first call that compiles the numba kernels (reported separately). Printed per
model: total and per-run seconds, cycles per run (including the output cycle),
milliseconds per cycle with and without the time spent building the outlet
models (mostly the structured trees' impedances, timed separately), the ratio
of reference-mode to default total time, and the agreement with the reference
runs (the largest max|hemolib - reference| / max|reference| per quantity). For
the structured tree the direct and the partitioned convolution are also
compared on the same reference-mode runs (``convolution_speed.py`` times the
convolution alone).

The compiled reference needs about 0.09 s (Windkessel) and 0.33-0.38 s
(structured tree) per cycle on the same 2-core machine.

Usage::

    python benchmarks/simulator_speed.py [--reference DIR]

``DIR`` defaults to ``$HEMOLIB_REFERENCE_DATA``.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from timing import reference_arguments

from hemolib import simulate
from hemolib.datasets import QUANTITIES
from hemolib.network import pulmonary_network
from hemolib.simulator.run import _tree_outlets, _windkessel_outlets
from hemolib.simulator.settings import preset

CASES = {
    "windkessel": ("wk_reference_runs.npz", "windkessel-reference", "windkessel"),
    "structured-tree": ("st_reference_runs.npz", "structured-tree-reference", "structured-tree"),
}


def run_all(model, rows, reference, settings, inflow):
    """Simulate every row; return per-run seconds, cycles run (output cycle included) and the
    largest max|hemolib - reference| / max|reference| per quantity over the runs."""
    seconds, cycles, errors = [], [], []
    for params, ref in zip(rows, reference):
        start = time.perf_counter()
        result = simulate(model, params, inflow=inflow, settings=settings)
        seconds.append(time.perf_counter() - start)
        cycles.append(result.cycles + 1)
        errors.append([np.max(np.abs(getattr(result, q) - r)) / np.max(np.abs(r))
                       for q, r in zip(QUANTITIES, ref)])
    return np.array(seconds), np.array(cycles), np.max(errors, axis=0)


def outlet_seconds(model, rows, settings):
    """Seconds spent building the outlet models of every row (the structured trees)."""
    network = pulmonary_network()
    build = _tree_outlets if model == "structured-tree" else _windkessel_outlets
    start = time.perf_counter()
    for params in rows:
        build(network, params, settings)
    return time.perf_counter() - start


def report(label, seconds, cycles, errors, setup):
    print(f"  {label:28s} total {seconds.sum():6.2f} s | per run {seconds.mean():5.2f} s "
          f"(max {seconds.max():5.2f}) | cycles per run median {np.median(cycles):4.1f} "
          f"max {cycles.max():3d} | {1e3 * seconds.sum() / cycles.sum():5.1f} ms per cycle, "
          f"{1e3 * (seconds.sum() - setup) / cycles.sum():5.1f} without building the outlets")
    print(f"  {'':28s} agreement with the reference (P, Q, A): "
          + ", ".join(f"{e:.1e}" for e in errors))


def main() -> None:
    args = reference_arguments(__doc__)
    inflow = args.reference / "Qin.dat"
    for model, (name, ref_preset, fast_preset) in CASES.items():
        with np.load(args.reference / name) as data:
            names = [str(n) for n in data["param_names"]]
            ok = data["ok"]
            rows = [dict(zip(names, map(float, p))) for p in data["params"][ok]]
            reference = list(zip(*(data[q][ok] for q in QUANTITIES)))
        start = time.perf_counter()
        simulate(model, rows[0], inflow=inflow, settings=preset(fast_preset))
        simulate(model, rows[0], inflow=inflow, settings=preset(ref_preset))
        print(f"{model}: {len(rows)} parameter sets; first calls (compile or load cached kernels) "
              f"{time.perf_counter() - start:.2f} s")
        setup = outlet_seconds(model, rows, preset(fast_preset))
        print(f"  building the outlet models: {1e3 * setup / len(rows):.1f} ms per run")
        ref_s, ref_c, ref_e = run_all(model, rows, reference, preset(ref_preset), inflow)
        fast_s, fast_c, fast_e = run_all(model, rows, reference, preset(fast_preset), inflow)
        report(f"reference mode ({ref_preset})", ref_s, ref_c, ref_e, setup)
        report(f"default ({fast_preset})", fast_s, fast_c, fast_e, setup)
        print(f"  default is {ref_s.sum() / fast_s.sum():.2f}x faster than reference mode")
        if model == "structured-tree":
            partitioned = dataclasses.replace(preset(ref_preset), convolution="partitioned")
            part_s, part_c, part_e = run_all(model, rows, reference, partitioned, inflow)
            report("reference mode, partitioned", part_s, part_c, part_e, setup)
            print(f"  partitioned convolution: {ref_s.sum() / part_s.sum():.2f}x less total time "
                  "than the direct sum")


if __name__ == "__main__":
    main()
