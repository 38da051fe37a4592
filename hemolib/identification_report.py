"""The report of :func:`hemolib.identify`: files a person opens.

:func:`write_report` writes into one folder

* ``summary.json``: everything below as plain data (:func:`summary`);
* ``parameters.csv``: one row per parameter: bounds, class, MLE and intervals
  with every parameter free, the value held, and the calibrated MLE and
  intervals of the reduced step;
* ``fit.png``: the measured samples against the PDE at the estimate, in the
  file's units;
* ``profiles.png`` (and ``profiles_reduced.png``): the profile likelihoods;
* ``report.md``: a short page with the answer, the tables and the figures.

Nothing is written half: every file goes through a temporary file and a rename.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np

from .datasets import atomic_write_text, parse_qoi
from .measurements import unit_factor
from .parameters import unit_text


def _level_text(level: float) -> str:
    return f"{100 * level:g} %"


def _parameter_rows(result) -> list[dict]:
    """One plain-data record per parameter (natural units)."""
    from .identifiability.study import _natural

    space, rows = result.space, []
    reduced = result.reduced.profiles if result.reduced is not None else {}
    for index, name in enumerate(space.names):
        prof = result.full.profiles[index]
        row = {"name": name, "unit": unit_text(space.units[index]),
               "bounds": [space.lower[index], space.upper[index]],
               "class": prof.interval.classification, "mle": _natural(space, index, prof.mle),
               "ci": {str(level): ends for level, ends in result.intervals["full"][name].items()},
               "held_at": result.held.get(name), "estimate": result.estimate[name]}
        if index in reduced:
            calibrated = reduced[index]
            row["calibrated"] = {
                "class": calibrated.interval.classification,
                "mle": _natural(space, index, calibrated.mle),
                "ci": {str(level): ends
                       for level, ends in result.intervals["reduced"][name].items()}}
        rows.append(row)
    return rows


def summary(result) -> dict:
    """Plain data of an :class:`~hemolib.identification.Identification` (JSON-able)."""
    return {
        "model": result.model, "design": result.design, "levels": list(result.levels),
        "class_level": result.levels[0],
        "measurements": result.measurements.describe(),
        "setup": result.setup, "errors": result.errors,
        "identifiable": list(result.identifiable),
        "held": result.held, "held_source": result.held_source, "given": list(result.given),
        "needs_values": list(result.needs_values),
        "conditional": bool(result.held),
        "parameters": _parameter_rows(result),
        "fit_quality": result.fit_quality,
        "emulator_check": result.emulator_check,
        "simulation": {"cycles": result.simulation.cycles,
                       "converged": bool(result.simulation.converged)}}


def _format(value) -> str:
    return "open" if value is None else f"{value:.4g}"


def interval_text(ends) -> str:
    """``[lower, upper]`` with 4 significant digits, ``open`` for an open end."""
    return f"[{_format(ends[0])}, {_format(ends[1])}]"


def parameters_csv(rows: list[dict], levels) -> str:
    """The parameter table as CSV text: natural units, ``open`` for an open interval end,
    empty cells where a step does not apply."""
    def ends(ci) -> list:
        return ["open" if end is None else end for level in levels for end in ci[str(level)]]

    bounds = [f"{_level_text(level)} {side}" for level in levels for side in ("lower", "upper")]
    header = (["parameter", "unit", "lower bound", "upper bound", "class (all free)",
               "MLE (all free)"] + [f"{b} (all free)" for b in bounds]
              + ["held at", "class (calibrated)", "MLE (calibrated)"]
              + [f"{b} (calibrated)" for b in bounds])
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(header)
    for row in rows:
        calibrated = row.get("calibrated")
        writer.writerow(
            [row["name"], row["unit"], *row["bounds"], row["class"], row["mle"], *ends(row["ci"]),
             "" if row["held_at"] is None else row["held_at"]]
            + ([""] * (2 + len(bounds)) if calibrated is None else
               [calibrated["class"], calibrated["mle"], *ends(calibrated["ci"])]))
    return out.getvalue()


def plot_fit(result):
    """Measured samples (dots) and the PDE at the estimate (line), one panel per measured
    quantity, in the measurements file's units."""
    import matplotlib.pyplot as plt

    from .plotting import qoi_label

    data, simulation = result.measurements, result.simulation
    names = list(data.samples)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.2), squeeze=False)
    period = simulation.settings.period
    for ax, qoi in zip(axes[0], names):
        quantity = parse_qoi(qoi)[0]
        unit = data.units[qoi]
        factor = unit_factor(quantity, unit)  # file unit -> hemolib's
        t_data = np.mod(data.times, period)
        ax.plot(t_data, data.samples[qoi] / factor, ".", ms=3, color="0.3", label="measured")
        ax.plot(simulation.t, simulation.midpoint(qoi) / factor, color="C3",
                lw=1.4, label="PDE at the estimate")
        ax.set_xlabel("time in the cycle [s]")
        ax.set_ylabel(f"{qoi_label(qoi, unit=False)} [{unit}]")
        quality = result.fit_quality[qoi]
        ratio = "" if quality["ratio"] is None else f", RMS/sd {quality['ratio']:.2f}"
        ax.set_title(f"{qoi}: RMS {quality['rms'] / factor:.3g} {unit}{ratio}", fontsize="medium")
    axes[0][0].legend(fontsize="small", frameon=False)
    fig.tight_layout()
    return fig


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


def report_markdown(record: dict, figures: list[str], comments: list[str]) -> str:
    """The report page: the answer, the parameter tables, the fit and the figures."""
    levels, main = record["levels"], record["class_level"]
    rows = record["parameters"]
    lines = [f"# Identifiability of the {record['model']} model from {record['design']}", ""]
    lines += [f"> {c}" for c in comments] + ([""] if comments else [])
    identifiable = record["identifiable"] or ["none"]
    lines += [f"**Identifiable with every parameter free** ({_level_text(main)} profile-likelihood "
              f"intervals over the whole bounds): {', '.join(identifiable)}.", ""]
    if record["held"]:
        held = ", ".join(f"{k} = {v:.4g}" for k, v in record["held"].items())
        source = ("the values given" if record["held_source"] == "given"
                  else "the full fit's values (the study's choice; they are not identified)")
        lines += [f"**Calibrated** with {held} held at {source}. The calibrated values and "
                  "intervals are conditional on these held values: other values give other "
                  "estimates.", ""]
    unused = [name for name in record["given"] if name in record["identifiable"]]
    if unused:
        lines += [f"Values given for {', '.join(unused)} are not used: the data identify "
                  f"{'them' if len(unused) > 1 else 'it'}.", ""]
    if not record["held"] and record["needs_values"]:
        lines += [f"**Not calibrated**: give values for {', '.join(record['needs_values'])} "
                  "(`fixed={...}`, or `--fix NAME=VALUE` on the command line) to hold them and "
                  "calibrate the identifiable parameters.", ""]
    header = ["parameter", "unit", "bounds", "class", "MLE"] + [
        f"{_level_text(level)} interval" for level in levels]
    table = [[r["name"], r["unit"], interval_text(r["bounds"]), r["class"], _format(r["mle"])]
             + [interval_text(r["ci"][str(level)]) for level in levels] for r in rows]
    lines += ["## Every parameter free", "", _markdown_table(header, table), ""]
    calibrated = [r for r in rows if "calibrated" in r]
    if calibrated:
        table = [[r["name"], r["unit"], r["calibrated"]["class"], _format(r["calibrated"]["mle"])]
                 + [interval_text(r["calibrated"]["ci"][str(level)]) for level in levels]
                 for r in calibrated]
        lines += ["## Calibrated (conditional on the held values)", "",
                  _markdown_table(header[:2] + header[3:], table), ""]
    fit = record["fit_quality"]
    table = [[q, f"{v['rms']:.4g}", _format(v["sd"]), _format(v["ratio"])] for q, v in fit.items()]
    lines += ["## The PDE at the estimate against the measurements", "",
              "RMS of measured minus simulated samples at the measurement instants (mmHg, mL/s, "
              "cm^2) and its ratio to the noise sd: about 1 when the model explains the data up "
              "to the noise.", "", _markdown_table(["series", "RMS", "noise sd", "RMS / sd"],
                                                    table), ""]
    check = record["emulator_check"]
    if check["consistent"]:
        lines += [f"The emulators' error at the estimate is within their error model (squared "
                  f"Mahalanobis norm per instant {check['mahalanobis_per_dof']:.2f}, p = "
                  f"{check['p_value']:.2g}). This checks the error's size, not whether it lies "
                  "in the directions the data constrain, where it moves the intervals.", ""]
    else:
        lines += [f"**Warning: the emulators are biased at the estimate** beyond their error "
                  f"model (squared Mahalanobis norm per instant {check['mahalanobis_per_dof']:.2f} "
                  f"over {check['instants']} instants, p = {check['p_value']:.2g}): the intervals "
                  "may be misplaced or too narrow, and a parameter called identifiable may not "
                  "be. Refine the emulators locally (more training runs near the estimate) "
                  "before relying on them.", ""]
    if record["model"] == "structured-tree":
        lines += ["**Structured tree**: its outputs change steeply with alpha and beta where the "
                  "trees are deep (small rmin) and in steps where a branch gains or loses a "
                  "generation, which smooth emulators average. In the coverage study (notebook "
                  "06) its emulator-based intervals were off-centre at one of three truths "
                  "although the emulators' error there was within their error model. Confirm an "
                  "identifiable parameter with the simulator's own profile likelihood (notebook "
                  "05) before relying on it.", ""]
    noise = record["errors"]["measurement"]
    if noise["kind"] == "study":
        lines += ["Weights: the study's (sigma^2 = each series' mean), which depend on the units: "
                  "give noise levels (`--noise P1=2mmHg`) for calibrated intervals.", ""]
    lines += [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def _comments(source: Path) -> list[str]:
    """The leading ``#`` lines of the measurements file (e.g. where the data come from)."""
    try:
        lines = source.read_text(encoding="utf-8-sig").splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        if not line.lstrip().startswith("#"):
            break
        out.append(line.lstrip()[1:].strip())
    return out


def _save_figure(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    temporary = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(temporary, dpi=120)
    plt.close(fig)
    os.replace(temporary, path)


def write_report(result, out: str | os.PathLike) -> Path:
    """Write the report of an :class:`~hemolib.identification.Identification` into folder ``out``
    (created); return the path of ``report.md``."""
    from .identification import level_delta
    from .plotting import plot_profiles

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record = summary(result)
    figures = ["fit.png", "profiles.png"]
    _save_figure(plot_fit(result), out / "fit.png")
    levels = dict(zip(result.levels[1:], map(level_delta, result.levels[1:])))
    _save_figure(plot_profiles([result.full], result.space,
                               f"{result.design}, every parameter free", levels=levels),
                 out / "profiles.png")
    if result.reduced is not None:
        _save_figure(plot_profiles([result.reduced], result.space,
                                   f"{result.design}, calibrated with "
                                   f"{', '.join(result.held)} held", levels=levels),
                     out / "profiles_reduced.png")
        figures.append("profiles_reduced.png")
    atomic_write_text(out / "summary.json", json.dumps(record, indent=2) + "\n")
    atomic_write_text(out / "parameters.csv", parameters_csv(record["parameters"], result.levels))
    page = out / "report.md"
    atomic_write_text(page, report_markdown(record, figures,
                                            _comments(Path(result.measurements.source))))
    return page
