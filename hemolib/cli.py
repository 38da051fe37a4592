"""Command-line interface: ``python -m hemolib <command> ...``.

Commands
--------
simulate
    One simulation to periodic steady state, written to an npz file.
ensemble
    A Latin-hypercube design simulated in parallel (local processes or a Dask
    cluster), resumable, written as a data set (npz + JSON manifest).
run
    Execute the analysis notebooks headlessly (papermill) into results/.
check-profiles
    Check saved profile likelihoods with independent re-fits.
readme
    Print, or write into README.md, the tables README shows from the results.
identify
    Which parameters a patient's measurements identify, their calibrated
    values, and a report (summary.json, tables, figures, report.md).
demo
    Simulate both models at a typical parameter set, print a summary and
    write a figure.

The exit codes, the same for every command, are :data:`EXIT_CODES` (``--help`` prints them).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import sys
import tempfile
import time
import traceback
from pathlib import Path

from .datasets import atomic_write_text
from .errors import BoundsError, HemolibError, MeasurementError, ParameterError
from .parameters import MODELS, NOMINAL, parameter_space, read_bounds, read_params, unit_text
from .simulator import PRESETS, preset, simulate



def _parameter_help() -> str:
    lines = []
    for model in MODELS:
        space = parameter_space(model)
        items = ", ".join(f"{n} [{unit_text(u)}] in [{lo:g}, {hi:g}]"
                          for n, u, lo, hi in zip(space.names, space.units, space.lower, space.upper))
        lines.append(f"{model}: {items}")
    return "; ".join(lines)


def _parse_params(items: list[str], option: str = "--param") -> dict[str, float]:
    """``["k1=1e7", ...]`` -> {"k1": 1e7, ...} (``option`` names the option in messages).

    Raises
    ------
    ParameterError
        For an item without ``=``, a value that is not a number, or a name given twice.
    """
    params = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise ParameterError(f"{option} expects NAME=VALUE, got {item!r}")
        if name in params:
            raise ParameterError(f"{option} {name} is given twice; give each parameter once")
        try:
            params[name] = float(value)
        except ValueError:
            raise ParameterError(f"{option} {name}: {value!r} is not a number") from None
    return params


def _bounds(args: argparse.Namespace) -> dict | None:
    """The sampling bounds of ``--bounds FILE`` (None without it)."""
    return read_bounds(args.bounds) if args.bounds else None


def _add_setup_arguments(parser: argparse.ArgumentParser) -> None:
    """``--network`` and ``--bounds``, shared by ``simulate`` and ``ensemble``."""
    parser.add_argument("--network", metavar="FILE.json",
                        help='vessel network {"vessels": [{"name": ..., "length": cm, "radius": '
                             'cm, "daughters": [...]}, ...]} of the study\'s topology (vessel 0 '
                             'bifurcating into the terminal vessels 1 and 2, whose outlet '
                             'parameters are those of index 1 and 2); default: the built-in '
                             'MPA (4.30 cm, r 1.35 cm), LPA (2.50, 0.90), RPA (5.75, 1.10)')
    parser.add_argument("--bounds", metavar="FILE.json",
                        help='sampling bounds {"NAME": [lower, upper], ...} in natural units for '
                             "any of the parameters (k1, k3 > 0); the others keep the study's")


def _summary(result) -> dict:
    c = result.condensed()
    return {
        "model": result.model,
        "cycles": result.cycles,
        "converged": result.converged,
        "last_sse_mmHg2": result.sse[-1] if result.sse else None,
        "MPA_midpoint_pressure_mmHg": [float(c.pressure[0].min()), float(c.pressure[0].max())],
        "mean_flow_mL_per_s": {n: float(result.flow[i, 1].mean())
                               for i, n in enumerate(result.vessel_names)},
    }


def simulation_parameters(model: str, params_file: str | None, items: list[str]) -> dict:
    """The parameters ``simulate`` runs: the model's nominal set
    (:data:`hemolib.parameters.NOMINAL`), updated
    by the JSON file ``params_file`` and then by the ``NAME=VALUE`` items of ``--param``."""
    given = read_params(params_file) if params_file else {}
    return dict(NOMINAL[model]) | given | _parse_params(items)


def cmd_simulate(args: argparse.Namespace) -> int:
    settings = preset(args.preset or args.model)
    params = simulation_parameters(args.model, args.params, args.param)
    start = time.perf_counter()
    try:
        result = simulate(args.model, params, inflow=args.inflow,
                          settings=settings, check_bounds=not args.no_bounds,
                          network=args.network, bounds=_bounds(args))
    except BoundsError as exc:
        raise exc.spelled("--no-bounds") from None
    elapsed = time.perf_counter() - start
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fmt = args.format or ("csv" if out.suffix.lower() == ".csv" else "npz")
    if fmt == "csv":
        result.to_csv(out)
    else:
        result.to_npz(out)
    summary = _summary(result) | {"seconds": round(elapsed, 3), "out": str(out)}
    print(json.dumps(summary, indent=2))
    return 0


def cmd_ensemble(args: argparse.Namespace) -> int:
    from .ensemble import run_ensemble
    from .tasks import ClusterExecutor

    out = Path(args.out)
    store = Path(args.store) if args.store else out.with_suffix(".store")
    space = parameter_space(args.model, _bounds(args))
    params = space.sample(args.n, seed=args.seed)
    settings = preset(args.preset or args.model)
    executor = ClusterExecutor(args.scheduler) if args.scheduler else None  # else own pool
    try:
        dataset = run_ensemble(args.model, params, store=store, executor=executor,
                               settings=settings, inflow=args.inflow, workers=args.workers,
                               seed=args.seed, out=out, progress=not args.quiet,
                               network=args.network, bounds=space)
    finally:
        if executor is not None:
            executor.shutdown()
    print(f"{out}: {len(dataset)} samples, {dataset.n_failed} failed, "
          f"{dataset.manifest['wall_time_s']:.1f} s")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from .pipeline import RESULTS, run_pipeline

    start = time.perf_counter()
    only = args.only.split(",") if args.only else None
    executed = run_pipeline(only=only, quick=args.quick, results=Path(args.results or RESULTS),
                            full=args.full, scheduler=args.scheduler, prepare=args.prepare,
                            overrides=_parse_overrides(args.parameter))
    print(f"{len(executed)} notebook(s) {'prepared' if args.prepare else 'executed'} in "
          f"{time.perf_counter() - start:.1f} s")
    return 0


def _parse_overrides(items: list[str]) -> dict:
    """``NAME=VALUE`` items of ``run -p``: VALUE as JSON (a number, list, object, true,
    null), else as the string it is."""
    overrides = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip().isidentifier():
            raise ParameterError(f"-p {item!r}: write NAME=VALUE, e.g. -p pde_replicates=50")
        try:
            overrides[name.strip()] = json.loads(text)
        except ValueError:
            overrides[name.strip()] = text
    return overrides


def cmd_check_profiles(args: argparse.Namespace) -> int:
    from .identifiability import check_studies
    from .tasks import open_executor

    files = sorted(Path(args.results).glob("*/profiles*.npz"))
    if not files:
        raise SystemExit(f"no profiles*.npz under {args.results}/*/; run the notebooks first "
                         "(python -m hemolib run)")
    failed = False
    with open_executor(args.scheduler, args.workers) or contextlib.nullcontext() as executor:
        reports = [(path, check_studies(path, every=args.every, tolerance=args.tolerance,
                                        executor=executor, train_path=args.train,
                                        progress=not args.quiet)) for path in files]
    for path, report in reports:
        out = path.with_name(path.stem + "_check.json")
        out.write_text(json.dumps(report, indent=1) + "\n")
        ok = not report["improved"] and not report["jumps"]
        failed |= not ok
        print(f"{path}: {report['profiles']} profiles, {report['checked_points']} points checked; "
              f"largest improvement {report['largest']:.3g}; {report['profiles_improved']} "
              f"profiles improved by more than {args.tolerance:g}, {len(report['jumps'])} with "
              f"jumps -> {'ok' if ok else 'NOT OK'} ({out})")
        for item in report["improved"][:20]:
            held = "" if item["fixed_at"] in ("none", "full fit") else f" held at {item['fixed_at']}"
            print(f"  row {item['dataset']} {item['design']} ({item['subset']}){held} {item['param']} at "
                  f"{item['value']:.6g}: -LL {item['nll']:.4g} ({item['above_level']:+.3g} from the "
                  f"level) lowered by {item['improvement']:.3g}")
    return 1 if failed else 0


def _parse_fixed(items: list[str]):
    """``["full-fit"]`` -> "full-fit"; ``["k1=1e7", ...]`` -> {"k1": 1e7, ...}."""
    from .workflow.identify import FULL_FIT

    if items == [FULL_FIT]:
        return FULL_FIT
    if FULL_FIT in items:
        raise ParameterError(f"--fix {FULL_FIT} holds every non-identifiable parameter at the "
                             "full fit; give it alone, or NAME=VALUE items")
    return _parse_params(items, "--fix") if items else None


def _parse_noise(items: list[str]):
    """``["study"]`` -> "study"; ``["P1=2mmHg", ...]`` -> the list; ``[]`` -> None (estimate)."""
    from .workflow.identify import STUDY_NOISE

    if STUDY_NOISE in items and items != [STUDY_NOISE]:
        raise MeasurementError(f"--noise {STUDY_NOISE} weights every column by the study's "
                               "sigma^2; give it alone, or QOI=SD items")
    return STUDY_NOISE if items == [STUDY_NOISE] else items or None


def _parse_windows(items: list[str]) -> dict[str, float]:
    """``["mri.csv=0.04"]`` -> {"mri.csv": 0.04} (frame windows [s] of measurements files)."""
    out = {}
    for item in items:
        path, _, value = item.rpartition("=")
        try:
            out[path] = float(value)
        except ValueError:
            path = ""
        if not path:
            raise MeasurementError(f"--frame-window {item!r}: give FILE.csv=SECONDS, e.g. "
                                   "mri.csv=0.04")
    return out


def cmd_identify(args: argparse.Namespace) -> int:
    from .workflow.identify import identify
    from .workflow.report import interval_text, warnings_of, write_report
    from .tasks import open_executor

    workers = args.workers or os.cpu_count() or 1
    with open_executor(args.scheduler, workers) or contextlib.nullcontext() as executor:
        result = identify(args.model, args.data, inflow=args.inflow, network=args.network,
                          bounds=args.bounds, noise=_parse_noise(args.noise),
                          fixed=_parse_fixed(args.fix), ensembles=args.ensembles,
                          cache=args.cache, n_points=args.points, n_starts=args.starts,
                          max_rounds=args.rounds, workers=workers, executor=executor,
                          progress=not args.quiet, confirm=not args.no_confirm,
                          beat_normalise=args.beat_normalise, synchronised=args.synchronised,
                          frame_windows=_parse_windows(args.frame_window))
    page = write_report(result, args.out)
    for warning in warnings_of(result):
        print(f"warning: {warning}")
    verdict = "confirmed with the PDE" if result.confirmed else "the emulator screen's"
    print(f"identifiable from {result.design} (every parameter free, {verdict}): "
          f"{', '.join(result.identifiable) or 'none'}")
    screen = [n for n, c in result.screen_classes().items() if c == "identifiable"]
    if result.confirmed and screen != list(result.identifiable):
        print(f"  the emulator screen called identifiable: {', '.join(screen) or 'none'}; "
              "the report shows the PDE's evidence")
    for name, offset in result.offsets.items():
        ends = [None if e is None else 1e3 * e for e in offset["intervals"][str(result.levels[0])]]
        print(f"time offset of {name}: {1e3 * offset['estimate']:.1f} ms behind the inflow's "
              f"clock ({100 * result.levels[0]:g} % interval {interval_text(ends)} ms)")
    if result.outcome == "none identifiable":
        print("nothing to calibrate: the report says which measurements could help")
    elif result.outcome == "calibrated":
        held = ", ".join(f"{k} = {v:.4g}" for k, v in result.held.items())
        print(f"calibrated with {held} held ({result.held_source}):")
        for name, ends in result.intervals["reduced"].items():
            print(f"  {name} = {result.estimate[name]:.4g}  {100 * result.levels[0]:g} % interval "
                  f"{interval_text(ends[result.levels[0]])}")
    elif result.outcome == "values needed":
        print(f"not calibrated: give --fix values for {', '.join(result.needs_values)}")
    failure, check = result.simulation_error, result.emulator_check
    if failure is not None:
        print(f"warning: the PDE failed at the estimate ({failure['type']}: {failure['message']}); "
              "no fit or emulator check there, see the report")
    elif not check["consistent"]:
        print("warning: the emulators are biased at the estimate beyond their error model "
              f"(Mahalanobis^2 per instant {check['mahalanobis_per_dof']:.2f}); see the report")
    print(f"report: {page}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from .plotting import plot_waveforms

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, summaries = [], {}
    for model in MODELS:
        start = time.perf_counter()
        result = simulate(model, NOMINAL[model])
        elapsed = time.perf_counter() - start
        results.append(result)
        summaries[model] = _summary(result) | {"parameters": NOMINAL[model],
                                               "seconds": round(elapsed, 3)}
        low, high = summaries[model]["MPA_midpoint_pressure_mmHg"]
        print(f"{model:16s} {result.cycles:3d} cycles before the output cycle {elapsed:6.2f} s  "
              f"MPA midpoint pressure {low:6.1f}-{high:6.1f} mmHg")
    fig = plot_waveforms(results)
    fig.savefig(out / "demo_waveforms.png", dpi=120)
    (out / "summary.json").write_text(json.dumps(summaries, indent=2) + "\n")
    print(f"wrote {out / 'demo_waveforms.png'} and {out / 'summary.json'}")
    return 0


EXIT_CODES = """exit codes (every command):
  0  done (identify: the report is written, whatever it found)
  1  check-profiles found profiles that re-fits improve, or a command stopped with a
     message naming what it lacks (no profiles to check, dask not installed)
  2  bad input: the command line, or a file or value hemolib refuses, in one line
     (error: <ErrorType>: <message>)
  3  an unexpected failure: one line naming the exception and where it was raised, the
     traceback in <command>.log in the command's output folder"""
"""The exit-code convention of the module's docstring, as ``--help`` prints it."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m hemolib", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="hemolib: which parameters of the 1D pulmonary blood-flow model "
                    "(Windkessel or structured-tree outlets) measurements identify.",
        epilog=EXIT_CODES)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    _add_ensemble(sub)
    _add_run(sub)
    _add_check_profiles(sub)
    _add_readme(sub)
    _add_identify(sub)
    _add_demo(sub)
    return parser


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    """The ``simulate`` command: one parameter set to periodic steady state."""
    sim = sub.add_parser(
        "simulate", help="simulate one parameter set to periodic steady state",
        description="Simulate the MPA-LPA-RPA network to periodic steady state and write the "
                    "output cycle (t [s]; pressure [mmHg], flow [mL/s], area [cm^2] of shape "
                    "(vessel, location, time); x [cm]) to an npz file, or as a CSV table a "
                    "spreadsheet reads. Parameters not given take the model's nominal values.")
    sim.add_argument("--model", choices=MODELS, required=True, help="outflow boundary condition")
    sim.add_argument("--params", metavar="FILE.json",
                     help='parameters {"NAME": value, ...} in natural units (the others nominal)')
    sim.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                     help="a parameter in natural units, repeated; over --params and the "
                          "nominal set. " + _parameter_help())
    sim.add_argument("--inflow", metavar="FILE",
                     help="MPA inflow over one period: a CSV file 't [s], Q1 [mL/s]' (or "
                          "L/min; its period becomes the simulation's), or a one-column text "
                          "file [mL/s] over the 0.9 s period (sample j at t = j T/n); default: "
                          "the built-in pulse")
    sim.add_argument("--preset", choices=PRESETS,
                     help="solver settings preset (default: the model's fast preset)")
    sim.add_argument("--no-bounds", action="store_true",
                     help="allow parameters outside the sampling bounds (--bounds, else the study's)")
    _add_setup_arguments(sim)
    sim.add_argument("--out", required=True, metavar="FILE", help="output file (.npz or .csv)")
    sim.add_argument("--format", choices=("npz", "csv"),
                     help="npz arrays, or csv: t and one column per vessel, location and "
                          "quantity with units in the header (default: by the suffix of --out)")
    sim.set_defaults(func=cmd_simulate, log_folder=_out_file_folder)


def _add_scheduler(parser: argparse.ArgumentParser,
                   what: str = "run on its workers instead of local processes") -> None:
    """The ``--scheduler`` option of the commands with heavy steps."""
    parser.add_argument("--scheduler", metavar="tcp://HOST:8786",
                        help=f"address of a Dask scheduler: {what} (needs hemolib[cluster]; "
                             "the same results as a local run)")


def _add_ensemble(sub: argparse._SubParsersAction) -> None:
    """The ``ensemble`` command: a Latin-hypercube design, resumably."""
    ens = sub.add_parser(
        "ensemble", help="simulate a Latin-hypercube design in parallel, resumably",
        description="Sample N parameter sets by Latin hypercube over the study's bounds (or "
                    "those of --bounds; k1, k3 log-uniform), simulate them on local processes or a Dask cluster and write "
                    "the condensed midpoint series as OUT (npz) with a JSON manifest beside it. "
                    "Finished chunks are kept in the store folder; rerunning the same command "
                    "resumes.")
    ens.add_argument("--model", choices=MODELS, required=True)
    ens.add_argument("--n", type=int, required=True, help="number of samples")
    ens.add_argument("--seed", type=int, required=True, help="seed of the Latin-hypercube design")
    ens.add_argument("--out", required=True, metavar="FILE.npz", help="data set to write")
    ens.add_argument("--store", metavar="DIR", help="chunk folder (default: OUT with suffix .store)")
    ens.add_argument("--workers", type=int, help="local worker processes (default: all cores)")
    _add_scheduler(ens)
    ens.add_argument("--preset", choices=PRESETS, help="solver settings preset (default: the model's)")
    ens.add_argument("--inflow", metavar="FILE", help="inflow file, as for simulate (default: "
                     "built-in pulse)")
    _add_setup_arguments(ens)
    ens.add_argument("--quiet", action="store_true", help="no progress bar")
    ens.set_defaults(func=cmd_ensemble, log_folder=_out_file_folder)


def _add_run(sub: argparse._SubParsersAction) -> None:
    """The ``run`` command: the notebook pipeline."""
    run = sub.add_parser(
        "run", help="execute the analysis notebooks into results/",
        description="Execute the notebooks in notebooks/ in order with papermill; each writes its "
                    "executed copy, figures and summary.json to results/<notebook>/.")
    run.add_argument("--quick", action="store_true",
                     help="small settings (fewer training samples, lower degree, fewer points)")
    run.add_argument("--full", action="store_true",
                     help="add the opt-in arms: the local refinement of D3 in notebooks 03/04, the PDE "
                          "confirmation and PDE profiles of every parameter free under D3 (03-05), "
                          "PDE-confirmed coverage replicates (06)")
    run.add_argument("--only", metavar="01,02", help="comma-separated notebook numbers or names")
    run.add_argument("--results", metavar="DIR", help="output root (default: results/)")
    run.add_argument("-p", "--parameter", action="append", default=[], metavar="NAME=VALUE",
                     help="set a notebook parameter (VALUE in JSON, e.g. -p pde_replicates=50 or "
                          "-p 'designs=[\"D3\"]'), after --quick/--full; repeatable")
    run.add_argument("--prepare", action="store_true",
                     help="write the notebooks with their parameters, unexecuted, for nbval to "
                          "execute (`pytest --nbval-lax DIR`: make test)")
    _add_scheduler(run, "the heavy steps of notebooks 03-07 run on its workers")
    run.set_defaults(func=cmd_run, log_folder=_results_folder)


def _add_check_profiles(sub: argparse._SubParsersAction) -> None:
    """The ``check-profiles`` command: independent re-fits of saved profiles."""
    check = sub.add_parser(
        "check-profiles", help="check saved profiles: can independent re-fits lower any point?",
        description="Re-fit every EVERY-th point of every profile in RESULTS/*/profiles*.npz with "
                    "scipy least_squares from its neighbours' solutions, the MLE and three "
                    "Latin-hypercube starts, and report improvements of -LL above TOLERANCE and "
                    "jumps; writes <file>_check.json beside each file. Exit code 1 if any.")
    check.add_argument("results", nargs="?", default="results", help="results folder (default results)")
    check.add_argument("--every", type=int, default=5, help="stride of the checked points (default 5)")
    check.add_argument("--tolerance", type=float, default=0.01,
                       help="improvement of -LL that counts (default 0.01)")
    check.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    _add_scheduler(check)
    check.add_argument("--train", metavar="FILE.npz",
                       help="training set of the emulators, if it moved since the profiles were saved "
                            "(their supplements are looked for beside it)")
    check.add_argument("--quiet", action="store_true", help="no progress bar")
    check.set_defaults(func=cmd_check_profiles, log_folder=_results_folder)


def cmd_readme(args: argparse.Namespace) -> int:
    from .datasets import atomic_write_text
    from .pipeline import ROOT
    from .readme_tables import (DATA_MARKERS, DATA_PAGE, RECORDED, complete_sections,
                                format_data_table, replace_marked, tables, with_tables,
                                write_figure, write_recorded)

    if args.write and write_recorded(Path(args.results)):
        print(f"recorded the PDE-confirmed coverage replicates of {args.results} in {RECORDED}")
    found = tables(Path(args.results))
    if not args.write:
        for name, table in found.items():
            print(f"{name}:\n{table}\n")
        return 0
    for name, why in complete_sections(Path(args.results)).items():
        print(f"README's {name} table kept: {args.results} has {why}")
        del found[name]
    readme = Path(args.readme or ROOT / "README.md")
    atomic_write_text(readme, with_tables(readme.read_text(), found))
    print(f"wrote the {' and '.join(found)} tables of {args.results} into {readme}")
    if args.readme is None:  # the repository's: its data page's table of the manifests too
        atomic_write_text(DATA_PAGE, replace_marked(DATA_PAGE.read_text(), *DATA_MARKERS,
                                                    format_data_table(), "data table"))
        print(f"wrote the table of the shipped ensembles into {DATA_PAGE}")
        print(f"drew README's figure into {write_figure()}")
    return 0


def _add_readme(sub: argparse._SubParsersAction) -> None:
    """The ``readme`` command: README's generated tables from the results."""
    readme = sub.add_parser(
        "readme", help="print (or --write into README.md) the answer and timing tables of results/",
        description="Print the tables README.md shows from the pipeline's results: which "
                    "parameters each design identifies (notebooks 03 and 04, every parameter "
                    "free), each notebook's last run time (results/timings.json) and the "
                    "recorded PDE-confirmed coverage replicates (notebook 06 --full); --write "
                    "replaces them in README.md between their marker lines.")
    readme.add_argument("results", nargs="?", default="results", help="results folder (default results)")
    readme.add_argument("--write", action="store_true",
                        help="write the tables into README.md (and record in data/recorded/ the full "
                             "PDE-confirmed coverage replicates the results hold)")
    readme.add_argument("--readme", metavar="FILE", help="the README to write (default the repository's)")
    readme.set_defaults(func=cmd_readme, log_folder=_results_folder)


def _add_identify(sub: argparse._SubParsersAction) -> None:
    """The ``identify`` command: a user's measurements to a report."""
    ident = sub.add_parser(
        "identify", help="which parameters your measurements identify, and their values",
        description="Profile every parameter over its bounds with the error-aware likelihood "
                    "(measurement noise plus the emulators' error) for the quantities measured "
                    "in DATA, hold the non-identifiable ones at the --fix values, calibrate the "
                    "others (MLE and profile intervals, conditional on the held values), "
                    "simulate the PDE at the estimate and write a report to OUT. Ensembles of a "
                    "new inflow, network or bounds are simulated once and cached.")
    ident.add_argument("--model", choices=MODELS, required=True, help="outflow boundary condition")
    ident.add_argument("--data", required=True, action="append", metavar="FILE.csv",
                       help="measurements: 't [s]' and any of P1, A1, P2, Q2, A2, P3, Q3, A3 with "
                            "units, e.g. 't [s], P1 [mmHg], Q2 [mL/s]'; repeated for several "
                            "files (each quantity in one; the first shares the inflow's clock, each "
                            "further one's time offset is estimated)")
    ident.add_argument("--synchronised", action="store_true",
                       help="take several --data files as synchronised (t = 0 at the same point "
                            "of the beat in each) instead of estimating their time offsets")
    ident.add_argument("--frame-window", action="append", default=[], metavar="FILE.csv=SECONDS",
                       help="each sample of a --data file averages the waveform over this "
                            "window [s] (an MRI frame's acquisition time, e.g. the period / "
                            "frames); repeated per file; default instantaneous samples")
    ident.add_argument("--beat-normalise", action="append", default=[], metavar="FILE.csv",
                       help="a --data file recorded at another heart rate: its beats are scaled "
                            "to the inflow's period (repeated; otherwise refused)")
    ident.add_argument("--inflow", metavar="FILE.csv",
                       help="MPA inflow 't [s], Q1 [mL/s]' over one beat (its period is the "
                            "measurements'); default the built-in 0.9 s pulse")
    _add_setup_arguments(ident)
    ident.add_argument("--noise", action="append", default=[], metavar="QOI=SD",
                       help="noise sd of a measured column, e.g. P1=2mmHg or Q2=5%% (of the "
                            "column's maximum), repeated; the columns without one have their "
                            "sd estimated with the parameters; 'study': the study's weights "
                            "(units-dependent, not calibrated)")
    ident.add_argument("--fix", action="append", default=[], metavar="NAME=VALUE",
                       help="value [natural units] to hold a parameter at if it is not "
                            "identifiable, repeated; or 'full-fit' (the study's choice)")
    ident.add_argument("--ensembles", metavar="DIR",
                       help="folder with train.npz and validation.npz of this setup")
    ident.add_argument("--cache", default="results/ensembles", metavar="DIR",
                       help="folder of ensembles simulated on demand (default results/ensembles)")
    ident.add_argument("--workers", type=int,
                       help="processes for new ensembles, the profiles and the PDE confirmation "
                            "(default all cores)")
    _add_scheduler(ident)
    ident.add_argument("--no-confirm", action="store_true",
                       help="skip the PDE confirmation: the emulator screen's answer (faster)")
    ident.add_argument("--points", type=int, default=31,
                       help="profile grid points per parameter (default 31)")
    ident.add_argument("--starts", type=int, default=10,
                       help="multistart fits of each MLE (default 10)")
    ident.add_argument("--rounds", type=int, default=6,
                       help="at most this many profile repair rounds (default 6)")
    ident.add_argument("--out", required=True, metavar="DIR", help="report folder")
    ident.add_argument("--quiet", action="store_true", help="no progress bars")
    ident.set_defaults(func=cmd_identify, log_folder=_out_folder)


def _add_demo(sub: argparse._SubParsersAction) -> None:
    """The ``demo`` command: both models once, with a figure."""
    demo = sub.add_parser("demo", help="simulate both models once, print a summary, write a figure")
    demo.add_argument("--out", default="results/demo", metavar="DIR",
                      help="output folder (default results/demo)")
    demo.set_defaults(func=cmd_demo, log_folder=_out_folder)


def _out_folder(args: argparse.Namespace) -> Path:
    """The folder of ``--out DIR``."""
    return Path(args.out)


def _out_file_folder(args: argparse.Namespace) -> Path:
    """The folder of ``--out FILE``."""
    return Path(args.out).parent


def _results_folder(args: argparse.Namespace) -> Path:
    """The results folder (``--results``, default results/)."""
    from .pipeline import RESULTS

    return Path(args.results or RESULTS)


def _failure_line(exc: BaseException) -> str:
    """``"ZeroDivisionError: division by zero (hemolib/plotting.py:293, in plot_profiles)"``:
    the exception and the innermost place in hemolib (else anywhere) it passed through."""
    package = Path(__file__).resolve().parent
    frames = traceback.extract_tb(exc.__traceback__)
    inside = [f for f in frames if package in Path(f.filename).resolve().parents]
    where = ""
    if frames:
        frame = (inside or frames)[-1]
        path = Path(frame.filename).resolve()
        name = path.relative_to(package.parent) if inside else path
        where = f" ({name}:{frame.lineno}, in {frame.name})"
    message = " ".join(str(exc).split())
    return f"{type(exc).__name__}{': ' + message if message else ''}{where}"


def _log_failure(args: argparse.Namespace, argv: list[str]) -> Path:
    """Write the command line and the traceback of the exception being handled to
    ``<command>.log`` in the command's output folder, or to a temporary file where that
    cannot be written; return its path."""
    text = f"python -m hemolib {shlex.join(argv)}\n\n{traceback.format_exc()}"
    try:
        folder = args.log_folder(args)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{args.command}.log"
        atomic_write_text(path, text)
    except OSError:
        handle, name = tempfile.mkstemp(prefix=f"hemolib-{args.command}-", suffix=".log")
        with os.fdopen(handle, "w", encoding="utf-8") as file:
            file.write(text)
        path = Path(name)
    return path


def main(argv: list[str] | None = None) -> int:
    """Run a command; return its exit code (:data:`EXIT_CODES`)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except HemolibError as exc:
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # not foreseen: one line here, the traceback in the log
        log = _log_failure(args, argv)
        print(f"error: {args.command} failed: {_failure_line(exc)}; the traceback is in {log}",
              file=sys.stderr)
        return 3


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
