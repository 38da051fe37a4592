"""PDE conditional fits with warm-started simulations against cold ones, side by side.

A PDE profile is a sequence of conditional fits of the simulator
(:func:`hemolib.identifiability.pde.pde_profile`: Levenberg-Marquardt on
forward-difference Jacobians with Broyden updates, through the one fit engine).
For each model this profiles one parameter of design D3, subset (c), on
synthetic data (the model's nominal parameters, 2 % noise of each series'
maximum, seed 0) over ``--points`` grid values across +-0.2 of its range, once
with ``SimulatedDesign(warm=False)`` (every run from the lumped model's state)
and once with warm starts (the default), interleaved in one process,
``--repeats`` times. Printed per model: simulator time per fit (median over
the repeats, the ratio cold / warm; a fit is a call of the engine's ``local_fit``),
simulations, the share of them started warm and the time per run, and the agreement of the results: largest difference of the profile's
-LL, the interval ends' difference relative to the PDE interval's width, and
both classes.

Usage::

    python benchmarks/pde_fit_speed.py [--points 5] [--repeats 1]
"""

from __future__ import annotations

import argparse

import numpy as np
from performance_table import NAMES
from timing import record

import hemolib.identifiability.fits as fits
from hemolib import parameter_space, simulate
from hemolib.identifiability import DESIGNS, SUBSETS, ErrorModel
from hemolib.identifiability.noise import MeasurementNoise
from hemolib.identifiability.pde import pde_profile
from hemolib.identifiability.simulated import SimulatedDesign
from hemolib.parameters import NOMINAL

PROFILED = {"windkessel": "Rd2", "structured-tree": "alpha"}
"""The parameter profiled for each model (identifiable under D3, subset (c))."""
NOISE = 0.02
"""Measurement sd, a fraction of each series' maximum."""


def problem(model: str, seed: int = 0):
    """(outputs, data, whitening, free, index, truth) of the benchmark's profile."""
    space = parameter_space(model)
    outputs = DESIGNS["D3"]
    truth = space.to_theta(np.array([NOMINAL[model][n] for n in space.names]))
    exact = SimulatedDesign(model, outputs, warm=False).values(truth)
    blocks = np.split(exact, len(outputs))
    noise = MeasurementNoise("relative", NOISE)
    rng = np.random.default_rng(seed)
    data = np.concatenate([b + NOISE * np.abs(b).max() * rng.normal(size=b.size) for b in blocks])
    whitening = ErrorModel(noise).whitening(outputs, np.split(data, len(outputs)))
    free = [i for i, n in enumerate(space.names) if n not in SUBSETS[model]["c"]]
    return outputs, data, whitening, free, space.index(PROFILED[model]), truth


class CountedFits:
    """Counts the fits of the engine (wraps :func:`hemolib.identifiability.fits.local_fit`)."""

    def __init__(self) -> None:
        self.calls = 0
        self._fit = fits.local_fit

    def __enter__(self) -> "CountedFits":
        def counted(*args, **kwargs):
            self.calls += 1
            return self._fit(*args, **kwargs)

        fits.local_fit = counted
        return self

    def __exit__(self, *exc) -> None:
        fits.local_fit = self._fit


def profile(model: str, warm: bool, points: int, setup: tuple):
    """A PDE profile of ``setup`` (:func:`problem`) with warm or cold runs: (profile, design,
    conditional fits)."""
    outputs, data, whitening, free, index, truth = setup
    design = SimulatedDesign(model, outputs, warm=warm)
    width = design.upper[index] - design.lower[index]
    grid = np.clip(truth[index] + np.linspace(-0.2, 0.2, points) * width,
                   design.lower[index], design.upper[index])
    path = np.tile(truth, (grid.size, 1))
    path[:, index] = grid
    with CountedFits() as counted:
        prof = pde_profile(design, data, whitening, free, index, grid, path)
    return prof, design, counted.calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=5, help="grid values of each profile")
    parser.add_argument("--repeats", type=int, default=1, help="interleaved repeats (median)")
    parser.add_argument("--models", nargs="+", default=list(PROFILED), choices=list(PROFILED))
    args = parser.parse_args()
    found = {}
    for model in args.models:
        simulate(model, NOMINAL[model])  # compile or load the kernels
        setup, runs = problem(model), {False: [], True: []}
        for _ in range(args.repeats):
            for warm in (False, True):
                runs[warm].append(profile(model, warm, args.points, setup))
        per_fit = {w: float(np.median([d.seconds / n for _, d, n in r])) for w, r in runs.items()}
        (cold, cold_design, cold_fits), (warm, warm_design, warm_fits) = runs[False][0], runs[True][0]
        shared = np.intersect1d(cold.grid, warm.grid)
        gap = max(abs(cold.nll[np.searchsorted(cold.grid, g)]
                      - warm.nll[np.searchsorted(warm.grid, g)]) for g in shared)
        ic, iw = cold.interval, warm.interval
        # an end's difference against the interval's width, or the grid's where an end is open
        closed = ic.upper is not None and ic.lower is not None
        width = (ic.upper - ic.lower) if closed else cold.grid[-1] - cold.grid[0]
        ends = [abs(a - b) / width for a, b in ((ic.lower, iw.lower), (ic.upper, iw.upper))
                if a is not None and b is not None]
        cycles = [cold_design.cycles / cold_design.simulations,
                  warm_design.warm_cycles / max(warm_design.warm_simulations, 1)]
        print(f"{model}, profile of {PROFILED[model]} (D3, subset (c), {args.points} grid values; "
              f"{cold_fits} / {warm_fits} conditional fits cold / warm):")
        print(f"  simulator time per fit: cold {per_fit[False]:.2f} s, warm {per_fit[True]:.2f} s, "
              f"ratio {per_fit[False] / per_fit[True]:.2f}x")
        print(f"  simulations: cold {cold_design.simulations}, warm {warm_design.simulations} "
              f"({warm_design.warm_simulations} started warm); simulator time per run: cold "
              f"{1e3 * cold_design.seconds / cold_design.simulations:.0f} ms, warm "
              f"{1e3 * warm_design.seconds / warm_design.simulations:.0f} ms; cycles per run: "
              f"cold {cycles[0]:.1f}, warm-started {cycles[1]:.1f}")
        print(f"  -LL on the shared grid values differs by at most {gap:.2e}; classes "
              f"{ic.classification} / {iw.classification}; ends differ by at most "
              + (f"{max(ends):.2e} of the {'interval' if closed else 'grid'}'s width" if ends
                 else "no end closed in both"))
        found[model] = {
            "parameter": PROFILED[model], "points": args.points, "repeats": args.repeats,
            "fits": [cold_fits, warm_fits], "seconds_per_fit": [per_fit[False], per_fit[True]],
            "ratio": per_fit[False] / per_fit[True],
            "ms_per_run": [1e3 * d.seconds / d.simulations for d in (cold_design, warm_design)],
            "cycles_per_run": cycles,
            "warm_share": warm_design.warm_simulations / warm_design.simulations,
            "nll_difference": float(gap), "classes": [ic.classification, iw.classification],
            "end_difference": float(max(ends)) if ends else None, "end_width":
                "interval" if closed else "grid"}
    record("pde_fit_speed", page_rows(found), found)


def page_rows(found: dict) -> list[tuple[str, str, str]]:
    """The speed page's row of this benchmark, from its figures."""
    parts, agreement = [], []
    for model, f in found.items():
        cold, warm = f["ms_per_run"]
        cycles = (f"; {f['cycles_per_run'][1]:.1f} cycles per warm-started run, "
                  f"{100 * f['warm_share']:.0f} % of the runs, instead of "
                  f"{f['cycles_per_run'][0]:.1f}")
        parts.append(f"{NAMES[model]} ({f['parameter']}, {f['fits'][1]} fits): {f['ratio']:.2f}x "
                     f"less simulator time per fit ({warm:.0f} ms per run instead of {cold:.0f}"
                     f"{cycles})")
        same = "the same class" if f["classes"][0] == f["classes"][1] else "other classes"
        ends = ("" if f["end_difference"] is None else
                f", ends within {f['end_difference']:.1e} of the "
                f"{f['end_width']}'s width")
        agreement.append(f"{NAMES[model]}: {same}{ends}, -LL within {f['nll_difference']:.1e}")
    points = next(iter(found.values()))["points"]
    return [(f"PDE conditional fits (`pde_fit_speed.py`): a PDE profile ({points} grid values, "
             "design D3, subset (c), nominal parameters, 2 % noise), every fit's simulations one "
             "chain of warm starts", "; ".join(parts) + "; " + "; ".join(agreement),
             "`SimulatedDesign(warm=False)`, every run cold, interleaved in one process")]


if __name__ == "__main__":
    main()
