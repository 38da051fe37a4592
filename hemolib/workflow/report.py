"""The report of :func:`hemolib.identify`: files a person opens.

:func:`write_report` writes into one folder

* ``summary.json``: everything below as plain data (:func:`summary`);
* ``parameters.csv``: one row per parameter: bounds, class, MLE and intervals
  with every parameter free, the value held, and the calibrated MLE and
  intervals of the reduced step (the PDE's where confirmed, the emulator
  screen's class beside them);
* ``fit.png``: the measured samples against the PDE at the estimate, in the
  file's units;
* ``profiles.png`` (and ``profiles_reduced.png``): the profile likelihoods;
* ``report.md``: a short page with the outcome (:data:`~hemolib.workflow.identify.OUTCOMES`),
  the tables and the figures.

Nothing is written half: every file goes through a temporary file and a rename.
``summary.json`` and ``parameters.csv`` are written before any figure, and a
figure that cannot be drawn is named in ``report.md`` with the reason (its
traceback in :data:`LOG`), so that a figure never loses the analysis.
"""

from __future__ import annotations

import csv
import io
import json
import os
import traceback
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..datasets import atomic_write_text
from ..quantities import parse_qoi
from ..measurements import unit_factor
from ..parameters import unit_text
from ..simulator.result import UNITS

FIGURES = ("fit.png", "profiles.png", "profiles_reduced.png")
"""The figures a report may hold."""

LOG = "identify.log"
"""The file of a report folder with the tracebacks of figures that could not be drawn (the
command line writes a failed ``identify``'s there too)."""


def _level_text(level: float) -> str:
    return f"{100 * level:g} %"


def _step_record(result, step: str, index: int) -> dict:
    """The answer of one step for one parameter: class, MLE and intervals (the PDE's where
    confirmed), and the emulator screen's beside them (``screen``), with ``differs`` where
    the classes differ and the PDE's ends (``pde_ends``: status and -LL at the deciding
    points)."""
    space, name = result.space, result.space.names[index]
    prof = (result.full if step == "full" else result.reduced).profiles[index]
    screen = {"class": prof.interval.classification, "mle": space.natural(index, prof.mle),
              "ci": {str(level): ends for level, ends in result.screen_intervals[step][name].items()}}
    record = {"class": screen["class"], "mle": screen["mle"], "ci": screen["ci"],
              "confirmed": step in result.confirmed}
    if step in result.confirmed:
        confirmation = result.confirmed[step]
        pde = confirmation.profiles[index]
        record.update({
            "class": pde.classification, "mle": space.natural(index, confirmation.theta[index]),
            "ci": {str(level): ends for level, ends in result.intervals[step][name].items()},
            "differs": not pde.agrees,
            "pde_ends": {str(level): [end.describe(lambda v: space.natural(index, v), space.names)
                                      for end in pair] for level, pair in pde.ends.items()},
            "pde_level": {str(level): iv.threshold for level, iv in pde.intervals.items()},
            "pde_min": confirmation.nll})
    return record | {"screen": screen}


def _parameter_rows(result) -> list[dict]:
    """One plain-data record per parameter (natural units)."""
    space, rows = result.space, []
    reduced = result.reduced.profiles if result.reduced is not None else {}
    for index, name in enumerate(space.names):
        row = {"name": name, "unit": unit_text(space.units[index]),
               "bounds": [space.lower[index], space.upper[index]],
               **_step_record(result, "full", index),
               "held_at": result.held.get(name), "estimate": result.estimate[name]}
        if index in reduced:
            row["calibrated"] = _step_record(result, "reduced", index)
        rows.append(row)
    return rows


def _quantities(qois: Sequence[str]) -> str:
    """``["P1", "A2"]`` -> ``"P1, A2 (MPA pressure, LPA area)"``."""
    from ..plotting import qoi_label

    return f"{', '.join(qois)} ({', '.join(qoi_label(q, unit=False) for q in qois)})"


def _noise_text(qoi: str, noise: Mapping) -> str:
    """``"Q2 5 % of its maximum"`` or ``"P1 2 mmHg"`` (hemolib's unit) of one noise level."""
    if noise["kind"] == "relative":
        return f"{qoi} {100 * noise['sd']:g} % of its maximum"
    return f"{qoi} {noise['sd']:.3g} {UNITS[parse_qoi(qoi)[0]]}"


def advice(measured: Sequence[str], noise: Mapping) -> list[str]:
    """What could identify parameters that these measurements identify none of.

    Parameters
    ----------
    measured : sequence of str
        The measured quantities, e.g. ``["Q2", "Q3"]``.
    noise : mapping
        {qoi: {"kind", "sd"}} of the noise levels given
        (:meth:`~hemolib.measurements.Measurements.describe`), empty for the
        study's weights.

    Returns
    -------
    list of str
        The quantities that complete the data to each of the study's designs
        (:data:`~hemolib.identifiability.likelihood.DESIGNS`), those every design
        has first; and a noise level lower than the one given, or one at all.
    """
    from ..identifiability.likelihood import DESIGNS

    adds: dict[tuple, list[str]] = {}
    for name, design in DESIGNS.items():
        missing = tuple(q for q in design if q not in measured)
        if missing:
            adds.setdefault(missing, []).append(f"{name} ({'+'.join(design)})")
    lines = []
    everywhere = [q for q in next(iter(DESIGNS.values())) if q not in measured
                  and all(q in design for design in DESIGNS.values())]
    if everywhere:
        lines.append(f"Measure {_quantities(everywhere)}: every design of the study has it, "
                     "these data do not.")
    if adds:
        lines.append("Measurements that complete these data to a design of the study: "
                     + "; ".join(f"{_quantities(list(missing))} for {' and '.join(names)}"
                                 for missing, names in adds.items()) + ".")
    if noise:
        levels = ", ".join(_noise_text(q, level) for q, level in noise.items())
        lines.append(f"A lower noise level than the one given ({levels}): the profiles' "
                     "curvature grows as 1/sd^2.")
    else:
        lines.append("Noise levels, where they are known (`--noise`): an sd estimated from the "
                     "data is less certain than a known one, and the study's weights "
                     "(`--noise study`) depend on the units, not the data's precision.")
    return lines


def summary(result) -> dict:
    """Plain data of an :class:`~hemolib.workflow.identify.Identification` (JSON-able).

    ``outcome`` is the result's (:data:`~hemolib.workflow.identify.OUTCOMES`),
    ``advice`` what could help when nothing is identifiable (:func:`advice`,
    else empty), ``simulation`` the PDE at the estimate: its cycles and
    convergence, or ``error`` {"type", "message"} when it failed (``fit_quality``
    and ``emulator_check`` are then None).
    """
    measurements = result.measurements.describe()
    simulation = result.simulation
    return {
        "model": result.model, "design": result.design, "outcome": result.outcome,
        "levels": list(result.levels), "class_level": result.levels[0],
        "measurements": measurements,
        "setup": result.setup, "errors": result.errors, "noise": result.noise,
        "warnings": warnings_of(result),
        "identifiable": list(result.identifiable),
        "held": result.held, "held_source": result.held_source, "given": list(result.given),
        "needs_values": list(result.needs_values),
        "conditional": bool(result.held),
        "advice": (advice(list(measurements["series"]), measurements["noise"])
                   if result.outcome == "none identifiable" else []),
        "parameters": _parameter_rows(result),
        "confirmation": {"confirmed": sorted(result.confirmed),
                         "screen_identifiable": [n for n, c in result.screen_classes().items()
                                                 if c == "identifiable"],
                         "simulations": sum(c.simulations for c in result.confirmed.values())},
        "offsets": result.offsets,
        "fit_quality": result.fit_quality,
        "emulator_check": result.emulator_check,
        "simulation": {"cycles": None if simulation is None else simulation.cycles,
                       "converged": simulation is not None and bool(simulation.converged),
                       "error": result.simulation_error}}


STUDY_WEIGHTS_WARNING = ("--noise study: the study's weights (sigma^2 = each column's mean) "
                         "were used, which depend on the units, not the data's precision; the "
                         "intervals are not calibrated: give --noise levels, or leave them out "
                         "to have them estimated")
"""What an identification with the study's weights warns of."""


SYNCHRONISED_WARNING = ("{files} measurement files are taken as synchronised (t = 0 at the same "
                        "point of the beat in each, --synchronised); an offset between their "
                        "recordings is not estimated and would bias the phase between their "
                        "quantities")
"""What an identification from several files taken as synchronised warns of."""


def warnings_of(result) -> list[str]:
    """What the command line and summary.json warn of: the study's weights where they were
    asked for (:data:`STUDY_WEIGHTS_WARNING`), several files taken as synchronised
    (:data:`SYNCHRONISED_WARNING`; without offsets estimated)."""
    out = [STUDY_WEIGHTS_WARNING] if result.errors["measurement"]["kind"] == "study" else []
    files = len(result.measurements.files)
    synchronised = files > 1 and not result.offsets
    return out + ([SYNCHRONISED_WARNING.format(files=files)] if synchronised else [])


def _format(value) -> str:
    return "open" if value is None else f"{value:.4g}"


def interval_text(ends) -> str:
    """``[lower, upper]`` with 4 significant digits, ``open`` for an open end."""
    return f"[{_format(ends[0])}, {_format(ends[1])}]"


def parameters_csv(rows: list[dict], levels) -> str:
    """The parameter table as CSV text: natural units, ``open`` for an open interval end,
    empty cells where a step does not apply; the classes and intervals are the PDE's where
    confirmed, the emulator screen's class beside them."""
    def ends(ci) -> list:
        return ["open" if end is None else end for level in levels for end in ci[str(level)]]

    bounds = [f"{_level_text(level)} {side}" for level in levels for side in ("lower", "upper")]
    header = (["parameter", "unit", "lower bound", "upper bound", "class (all free)",
               "MLE (all free)"] + [f"{b} (all free)" for b in bounds]
              + ["emulator screen class (all free)", "held at", "class (calibrated)",
                 "MLE (calibrated)"] + [f"{b} (calibrated)" for b in bounds]
              + ["emulator screen class (calibrated)"])
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(header)
    for row in rows:
        calibrated = row.get("calibrated")
        writer.writerow(
            [row["name"], row["unit"], *row["bounds"], row["class"], row["mle"], *ends(row["ci"]),
             row["screen"]["class"], "" if row["held_at"] is None else row["held_at"]]
            + ([""] * (3 + len(bounds)) if calibrated is None else
               [calibrated["class"], calibrated["mle"], *ends(calibrated["ci"]),
                calibrated["screen"]["class"]]))
    return out.getvalue()


def plot_fit(result):
    """Measured samples (dots) and the PDE at the estimate (line), one panel per measured
    quantity, in the measurements file's units."""
    import matplotlib.pyplot as plt

    from ..plotting import qoi_label

    data, simulation = result.measurements, result.simulation
    names = list(data.samples)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.2), squeeze=False)
    period = simulation.settings.period
    shifts = {q: item["estimate"] for item in result.offsets.values() for q in item["quantities"]}
    for ax, qoi in zip(axes[0], names):
        quantity = parse_qoi(qoi)[0]
        unit = data.units[qoi]
        factor = unit_factor(quantity, unit)  # file unit -> hemolib's
        t_data = np.mod(data.times[qoi] + shifts.get(qoi, 0.0), period)  # on the inflow's clock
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


def _held_text(record: dict) -> tuple[str, str]:
    """(``"k1 = 2e+07, k2 = -22"``, ``"the values given"`` or the full fit's) of the held values."""
    held = ", ".join(f"{k} = {v:.4g}" for k, v in record["held"].items())
    source = ("the values given" if record["held_source"] == "given"
              else "the full fit's values (the study's choice; they are not identified)")
    return held, source


def _outcome_lines(record: dict) -> list[str]:
    """The answer: what is identifiable, and what the analysis could do with it."""
    main, outcome = _level_text(record["class_level"]), record["outcome"]
    held, source = _held_text(record)
    identifiable = record["identifiable"] or ["none"]
    lines = [f"**Identifiable with every parameter free** ({main} profile-likelihood "
             f"intervals over the whole bounds): {', '.join(identifiable)}.", ""]
    if outcome == "none identifiable":
        checked = (f"The PDE is checked at {source}: {held}." if held else
                   "The estimate is the fit with every parameter free, which these data do not "
                   "determine.")
        lines += [f"**Nothing is identifiable** from {record['design']}: no profile rises above "
                  f"the {main} threshold on both sides within the bounds (the flat profiles are "
                  f"in profiles.png), so nothing can be calibrated. {checked}", "",
                  "What could help:", ""] + [f"- {line}" for line in record["advice"]] + [""]
    elif outcome == "all identifiable":
        lines += [f"**Every parameter is identifiable** from {record['design']}: none needs "
                  "holding, and the estimate is the fit with every parameter free.", ""]
    elif outcome == "calibrated":
        lines += [f"**Calibrated** with {held} held at {source}. The calibrated values and "
                  "intervals are conditional on these held values: other values give other "
                  "estimates.", ""]
    else:
        lines += [f"**Not calibrated**: give values for {', '.join(record['needs_values'])} "
                  "(`fixed={...}`, or `--fix NAME=VALUE` on the command line) to hold them and "
                  "calibrate the identifiable parameters.", ""]
    unused = [name for name in record["given"] if name in record["identifiable"]]
    if unused:
        lines += [f"Values given for {', '.join(unused)} are not used: the data identify "
                  f"{'them' if len(unused) > 1 else 'it'}.", ""]
    return lines


def _screen_text(entry: dict, level) -> str:
    """The emulator screen's class and interval at the class level, flagged where its class
    is not the PDE's."""
    screen = entry["screen"]
    flag = " **(differs)**" if entry.get("differs") else ""
    return f"{screen['class']} {interval_text(screen['ci'][str(level)])}{flag}"


def _table_lines(record: dict) -> list[str]:
    """The parameter tables: every parameter free, and calibrated where there is a step; the
    emulator screen's answer beside the PDE's where it was confirmed."""
    levels, rows = record["levels"], record["parameters"]
    confirmed = bool(record["confirmation"]["confirmed"])
    header = ["parameter", "unit", "bounds", "class", "MLE"] + [
        f"{_level_text(level)} interval" for level in levels]
    header += ["emulator screen"] if confirmed else []

    def cells(entry: dict) -> list[str]:
        return ([entry["class"], _format(entry["mle"])]
                + [interval_text(entry["ci"][str(level)]) for level in levels]
                + ([_screen_text(entry, levels[0])] if confirmed else []))

    table = [[r["name"], r["unit"], interval_text(r["bounds"])] + cells(r) for r in rows]
    lines = ["## Every parameter free", "", _markdown_table(header, table), ""]
    calibrated = [r for r in rows if "calibrated" in r]
    if calibrated:
        table = [[r["name"], r["unit"]] + cells(r["calibrated"]) for r in calibrated]
        lines += ["## Calibrated (conditional on the held values)", "",
                  _markdown_table(header[:2] + header[3:], table), ""]
    return lines


def _end_text(end: dict, minimum: float) -> str:
    """``"closed at 1.2e+05 (-LL - min 1.7 / 2.1)"`` of a decided end."""
    def above(point) -> str:
        return "-" if point is None else f"{point['nll'] - minimum:.3g}"

    where = "" if end["value"] is None else f" at {end['value']:.4g}"
    bounds = f"; at a bound: {', '.join(end['at_bounds'])}" if end["at_bounds"] else ""
    return (f"{end['status']}{where} (-LL - min inside {above(end['inside'])}, beyond "
            f"{above(end['outside'])}{bounds})")


def _verdict_lines(record: dict) -> list[str]:
    """How the simulator decided: its simulations, where it differs from the emulator screen,
    and the PDE's -LL at the deciding points of every end it did not close as the screen
    did."""
    confirmation = record["confirmation"]
    if not confirmation["confirmed"]:
        return ["## The simulator's verdict", "", "**Not confirmed with the PDE**: not asked for "
                "(`confirm=False`). "
                "The classes and intervals are the emulator screen's.", ""]
    lines = ["## The simulator's verdict", "",
             f"The classes and interval ends above are the PDE's: each end bracketed from the "
             f"emulator screen's, solved on conditional fits of the simulator and verified "
             f"({confirmation['simulations']} simulations); the emulator screen's answer is "
             "beside them.", ""]
    level, minimum_key = str(record["class_level"]), "pde_min"
    differing = [(r["name"], entry) for r in record["parameters"]
                 for entry in [r] + ([r["calibrated"]] if "calibrated" in r else [])
                 if entry.get("differs")]
    if not differing:
        return lines + ["The PDE confirms the emulator screen's class of every parameter.", ""]
    threshold = next(e for _, e in differing)["pde_level"][level]
    lines += [f"Where they differ, the PDE's evidence ({_level_text(record['class_level'])} "
              f"level: -LL - min = {threshold - next(e for _, e in differing)[minimum_key]:.3g}):",
              ""]
    for name, entry in differing:
        lower, upper = entry["pde_ends"][level]
        lines.append(f"- {name}: the screen says {entry['screen']['class']}, the PDE "
                     f"{entry['class']}; lower end {_end_text(lower, entry[minimum_key])}; upper "
                     f"end {_end_text(upper, entry[minimum_key])}.")
    return lines + [""]


def _check_lines(record: dict) -> list[str]:
    """The PDE at the estimate against the measurements and the emulators, or its failure."""
    lines = ["## The PDE at the estimate against the measurements", ""]
    failure = record["simulation"]["error"]
    if failure is not None:
        return lines + [
            f"**The PDE failed at the estimate**: {failure['type']}: {failure['message']}", "",
            "Its fit to the measurements and the emulators' check there are not available. "
            "The results above rest on the emulators alone, trained on runs that succeeded: "
            "confirm the estimate's region with the simulator before relying on them.", ""]
    fit = record["fit_quality"]
    table = [[q, f"{v['rms']:.4g}", _format(v["sd"]), _format(v["ratio"])] for q, v in fit.items()]
    lines += ["RMS of measured minus simulated samples at the measurement instants (mmHg, mL/s, "
              "cm^2) and its ratio to the noise sd: about 1 when the model explains the data up "
              "to the noise.", "", _markdown_table(["series", "RMS", "noise sd", "RMS / sd"],
                                                    table), ""]
    check = record["emulator_check"]
    if check["consistent"]:
        return lines + [
            f"The emulators' error at the estimate is within their error model (squared "
            f"Mahalanobis norm per instant {check['mahalanobis_per_dof']:.2f}, p = "
            f"{check['p_value']:.2g}). This checks the error's size, not whether it lies "
            "in the directions the data constrain, where it moves the intervals.", ""]
    return lines + [
        f"**Warning: the emulators are biased at the estimate** beyond their error "
        f"model (squared Mahalanobis norm per instant {check['mahalanobis_per_dof']:.2f} "
        f"over {check['instants']} instants, p = {check['p_value']:.2g}): the intervals "
        "may be misplaced or too narrow, and a parameter called identifiable may not "
        "be. Refine the emulators locally (more training runs near the estimate) "
        "before relying on them.", ""]


def _noise_lines(record: dict) -> list[str]:
    """The noise sds the likelihood used: given, or estimated with their intervals."""
    noise = record["noise"]
    if noise.get("kind") == "study":
        return []
    levels = [str(level) for level in record["levels"]]
    rows = []
    for qoi, entry in noise["columns"].items():
        unit = UNITS[parse_qoi(qoi)[0]]
        ends = ["" if "interval" not in entry else interval_text(entry["interval"][level])
                for level in levels]
        rows.append([qoi, f"{entry['sd']:.4g} {unit}", entry["source"], str(entry["samples"]),
                     *ends])
    where = ("the PDE's joint MLE" if noise["by"] == "pde" else "the emulator screen's joint "
             "MLE (an upper estimate: its residuals hold the emulators' error)")
    lines = ["## Noise", "", f"The sd of one sample of each column: given, or estimated with the "
             f"parameters at {where}, held there by the profiles, with chi-square intervals."]
    if noise["threshold_dof"] is not None:
        lines[-1] += (f" The interval thresholds take the small-sample correction of the "
                      f"estimated variances' {noise['threshold_dof']:.1f} degrees of freedom "
                      f"(F instead of chi-square; {noise['rounds']} alternations of fit and "
                      "estimate).")
    header = ["series", "sd", "source", "samples"] + [f"{_level_text(float(level))} interval"
                                                     for level in levels]
    return lines + ["", _markdown_table(header, rows), ""]


def _offset_lines(record: dict) -> list[str]:
    """The time offsets of the files after the first, with their intervals."""
    offsets = record.get("offsets") or {}
    if not offsets:
        return []
    levels = [str(level) for level in record["levels"]]
    rows = []
    for name, entry in offsets.items():
        ms = [None if e is None else 1e3 * e for level in levels
              for e in entry["intervals"][level]]
        rows.append([Path(name).name, ", ".join(entry["quantities"]),
                     f"{1e3 * entry['estimate']:.4g} ms", f"{1e3 * entry['screen']:.4g} ms",
                     *(interval_text(ms[2 * i:2 * i + 2]) + " ms" for i in range(len(levels)))])
    by = "the PDE's" if next(iter(offsets.values()))["by"] == "pde" else "the emulator screen's"
    header = ["file", "series", "offset", "screen's", *(f"{_level_text(float(level))} interval"
                                                       for level in levels)]
    return ["## Time offsets", "",
            "The time by which each file's clock runs behind the inflow's (the first file's): "
            "its sample stamped t was taken at the model's t + offset. Each offset is a nuisance "
            "parameter, fitted again with every fit and profile point; the offset is "
            f"{by} estimate, the intervals the emulator screen's profile likelihood.", "",
            _markdown_table(header, rows), ""]


def _note_lines(record: dict) -> list[str]:
    """Caveats of the model and of the study's weights."""
    lines = []
    if record["model"] == "structured-tree" and not record["confirmation"]["confirmed"]:
        lines += ["**Structured tree**: its outputs change steeply with alpha and beta where the "
                  "trees are deep (small rmin) and in steps where a branch gains or loses a "
                  "generation, which smooth emulators average. In the coverage study (notebook "
                  "06) its emulator-based intervals were off-centre at one of three truths "
                  "although the emulators' error there was within their error model. These "
                  "classes were not confirmed with the PDE: confirm them (the default of "
                  "identify) before relying on them.", ""]
    if record["errors"]["measurement"]["kind"] == "study":
        lines += ["Weights: the study's (sigma^2 = each column's mean), which depend on the "
                  "units: give noise levels (`--noise P1=2mmHg`) or leave them to be estimated "
                  "for calibrated intervals.", ""]
    return lines


def report_markdown(record: dict, figures: list[str], comments: list[str],
                    not_drawn: Mapping[str, str] | None = None) -> str:
    """The report page: the outcome, the parameter tables, the fit and the figures.

    Parameters
    ----------
    record : dict
        :func:`summary` of the result.
    figures : list of str
        The figure files drawn, shown on the page.
    comments : list of str
        Lines quoted at the top (the measurements file's comments).
    not_drawn : mapping, optional
        {figure file: why it is not drawn}, said on the page.
    """
    lines = [f"# Identifiability of the {record['model']} model from {record['design']}", ""]
    lines += [f"> {c}" for c in comments] + ([""] if comments else [])
    lines += (_outcome_lines(record) + _table_lines(record) + _verdict_lines(record)
              + _check_lines(record) + _noise_lines(record) + _offset_lines(record))
    lines += _note_lines(record)
    lines += [f"*{name} is not drawn: {why}.*" for name, why in (not_drawn or {}).items()]
    lines += [""] if not_drawn else []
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
    """Write ``fig`` to ``path`` through a temporary file and a rename, and close it."""
    import matplotlib.pyplot as plt

    temporary = path.with_name(f".{path.name}.tmp.png")
    try:
        fig.savefig(temporary, dpi=120)
        os.replace(temporary, path)
    finally:
        plt.close(fig)
        temporary.unlink(missing_ok=True)


def _figure_plan(result) -> list[tuple[str, object]]:
    """(file, draw) of each figure of the report: ``draw`` a function of no arguments returning
    the figure, or the reason (str) why there is none."""
    from ..identifiability.intervals import level_delta
    from ..plotting import plot_profiles

    levels = dict(zip(result.levels[1:], map(level_delta, result.levels[1:])))

    def profiles(step, title: str):
        return lambda: plot_profiles([step], result.space, f"{result.design}, {title}",
                                     levels=levels)

    plan = [("fit.png", "the PDE failed at the estimate" if result.simulation is None
             else lambda: plot_fit(result)),
            ("profiles.png", profiles(result.full, "every parameter free"))]
    if result.reduced is not None:
        plan.append(("profiles_reduced.png",
                     profiles(result.reduced, f"calibrated with {', '.join(result.held)} held")
                     if result.reduced.profiles else
                     "every parameter is held, so the calibrated step has no profile"))
    return plan


def _draw_figures(plan: list[tuple[str, object]], out: Path) -> tuple[list[str], dict, list]:
    """Draw the figures of ``plan`` into ``out``: (files drawn, {file: why not drawn},
    tracebacks of those that failed)."""
    drawn, not_drawn, tracebacks = [], {}, []
    for name, draw in plan:
        if isinstance(draw, str):
            not_drawn[name] = draw
            continue
        try:
            _save_figure(draw(), out / name)
        except Exception as exc:  # a figure that fails must not lose the report
            not_drawn[name] = f"{type(exc).__name__}: {exc} (the traceback is in {LOG})"
            tracebacks.append(f"{name}:\n{traceback.format_exc()}")
        else:
            drawn.append(name)
    return drawn, not_drawn, tracebacks


def write_report(result, out: str | os.PathLike) -> Path:
    """Write the report of an :class:`~hemolib.workflow.identify.Identification` into folder ``out``
    (created); return the path of ``report.md``.

    ``summary.json`` and ``parameters.csv`` come first; then the figures, each
    of which that fails is named in ``report.md`` with its error (tracebacks in
    :data:`LOG`) instead of raising. Figures and a log of an earlier report in
    ``out`` that this one does not have are removed.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    record = summary(result)
    atomic_write_text(out / "summary.json", json.dumps(record, indent=2) + "\n")
    atomic_write_text(out / "parameters.csv", parameters_csv(record["parameters"], result.levels))
    drawn, not_drawn, tracebacks = _draw_figures(_figure_plan(result), out)
    for name in set(FIGURES) - set(drawn):
        (out / name).unlink(missing_ok=True)
    if tracebacks:
        atomic_write_text(out / LOG, "\n".join(tracebacks))
    else:
        (out / LOG).unlink(missing_ok=True)
    page = out / "report.md"
    atomic_write_text(page, report_markdown(record, drawn,
                                            [line for f in result.measurements.files
                                             for line in _comments(Path(f))],
                                            not_drawn))
    return page


def format_findings(record: dict, truth_check: dict | None = None) -> str:
    """What an identification found, as markdown, from its :func:`summary` (and, for
    synthetic data, the check against the truth: ``contains_truth`` {"step/name": bool} and
    ``rms_over_generating_sd`` {qoi: ratio})."""
    rows = record["parameters"]
    decided = ("confirmed with the PDE" if record["confirmation"]["confirmed"] else
               "the emulator screen's, not confirmed")
    free = [r["name"] for r in rows if r["class"] == "identifiable"]
    lines = [f"* **{record['design']}**, every parameter free ({decided}): identifiable "
             f"{', '.join(free) or 'none'} of {len(rows)}; outcome: {record['outcome']}."]
    differ = [r["name"] for r in rows if r.get("differs")]
    if differ:
        lines.append(f"* The PDE changed the emulator screen's class of {', '.join(differ)}.")
    calibrated = [r for r in rows if "calibrated" in r]
    if calibrated:
        held = ", ".join(f"{k} = {v:.4g}" for k, v in record["held"].items())
        found = [r["name"] for r in calibrated if r["calibrated"]["class"] == "identifiable"]
        lines.append(f"* Calibrated with {held} held ({record['held_source']}): identifiable "
                     f"{', '.join(found) or 'none'} of {len(calibrated)}; these intervals are "
                     "conditional on the held values.")
    if record["fit_quality"]:
        ratios = {q: f["ratio"] for q, f in record["fit_quality"].items() if f["ratio"] is not None}
        if ratios:
            lines.append("* The PDE at the estimate: RMS / noise sd "
                         + ", ".join(f"{q} {r:.2f}" for q, r in ratios.items()) + ".")
    for name, offset in (record.get("offsets") or {}).items():
        low, high = (None if e is None else 1e3 * e for e in offset["intervals"]["0.999"])
        lines.append(f"* {Path(name).name} ({', '.join(offset['quantities'])}): its clock "
                     f"{1e3 * offset['estimate']:.1f} ms behind the inflow's, 99.9 % interval "
                     f"{interval_text([low, high])} ms (a nuisance fitted with every fit).")
    estimated = {q: c for q, c in (record.get("noise") or {}).get("columns", {}).items()
                 if c.get("source") == "estimated"}
    if estimated:
        lines.append("* Noise sds estimated with the parameters: " + ", ".join(
            f"{q} {c['sd']:.3g} {UNITS[parse_qoi(q)[0]]}" for q, c in estimated.items()) + ".")
    if truth_check:
        inside = truth_check["contains_truth"]
        missed = [k for k, ok in inside.items() if not ok]
        lines.append(f"* Against the truth (synthetic data): {len(inside) - len(missed)} of "
                     f"{len(inside)} identifiable intervals contain the true value"
                     + (f"; **missed: {', '.join(missed)}**" if missed else "")
                     + "; RMS / generating sd " + ", ".join(
                         f"{q} {r:.2f}" for q, r in truth_check["rms_over_generating_sd"].items())
                     + ".")
        for name, offset in truth_check.get("offsets", {}).items():
            lines.append(f"* {name}'s true offset {1e3 * offset['true']:.1f} ms is "
                         + ("inside" if offset["inside"] else "**outside**")
                         + " its 99.9 % interval.")
    return "\n".join(lines)
