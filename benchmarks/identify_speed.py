"""Wall time of ``hemolib.identify`` on the shipped synthetic patient.

Two runs with the default profile settings on all cores: with the example's
shipped ensembles (``data/example``), and with a new inflow (the example's
scaled by 1.05, written as a CSV file), whose training and validation ensembles
are simulated and cached in a temporary folder first. Each is printed in
seconds, against its budget (3 and 20 minutes on 2 cores) and in units of one
simulation of the example's truth with the new inflow run first in the same
process (the unit of work of the ensembles).

Usage::

    python benchmarks/identify_speed.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path


from hemolib import identify, simulate
from hemolib.example import TRUTH

EXAMPLE = Path(__file__).resolve().parents[1] / "data" / "example"
NOISE = {"P1": "3%", "Q2": "3%", "Q3": "3%"}
FIXED = {name: TRUTH[name] for name in ("k1", "k2")}


def _scaled_inflow(path: Path, factor: float) -> Path:
    lines = (EXAMPLE / "inflow.csv").read_text().splitlines()
    rows = [line for line in lines if line and not line.startswith("#")]
    body = [", ".join([t, f"{factor * float(q):.6g}"]) for t, q in
            (row.split(",") for row in rows[1:])]
    path.write_text("\n".join([rows[0]] + body) + "\n")
    return path


def _timed(label: str, budget: float, unit: float, **kwargs) -> None:
    start = time.perf_counter()
    result = identify("windkessel", EXAMPLE / "patient.csv", noise=NOISE, fixed=FIXED,
                      progress=False, **kwargs)
    seconds = time.perf_counter() - start
    print(f"{label:<44} {seconds:7.1f} s  ({seconds / budget:.0%} of its {budget / 60:.0f} min "
          f"budget, {seconds / unit:,.0f} simulations' time); identifiable: "
          f"{', '.join(result.identifiable)}")


def main() -> None:
    with tempfile.TemporaryDirectory() as folder:
        inflow = _scaled_inflow(Path(folder) / "inflow.csv", 1.05)
        simulate("windkessel", TRUTH, inflow=inflow)  # compile
        start = time.perf_counter()
        simulate("windkessel", TRUTH, inflow=inflow)
        unit = time.perf_counter() - start
        print(f"one simulation of the example's truth: {unit:.3f} s")
        _timed("shipped ensembles", 180.0, unit, inflow=EXAMPLE / "inflow.csv",
               ensembles=EXAMPLE)
        _timed("new inflow: 3100 simulations, then identify", 1200.0, unit, inflow=inflow,
               cache=Path(folder) / "cache")
        cached = sorted((Path(folder) / "cache").glob("windkessel-*/*.npz"))
        print(f"cached: {', '.join(p.name for p in cached)}; a second call loads them")


if __name__ == "__main__":
    main()
