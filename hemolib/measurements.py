"""Measured midpoint waveforms and the inflow, read from CSV files.

A measurements file has a header naming a time column ``t`` (or ``time``)
and any of P1, A1, P2, Q2, A2, P3, Q3, A3 (P pressure, Q flow, A area at the
midpoint of vessel 1 the MPA, 2 the LPA, 3 the RPA), each with its unit in
brackets, then one row per sample; blank lines and lines starting with ``#``
are skipped::

    t [s], P1 [mmHg], Q2 [mL/s], A2 [cm^2]
    0.000, 12.1, 3.2, 1.41

Q1 is no measurement: it is the imposed inflow, the model's input, given as
the inflow file ``t [s], Q1 [mL/s]`` (:func:`read_inflow`).

Units
-----
:data:`CONVERSIONS` is the one table of accepted units and their factors to
hemolib's units (1 mmHg = 133.322387415 Pa, 1 dyn/cm^2 = 0.1 Pa):

========  =======  ===========================
quantity  hemolib  accepted
========  =======  ===========================
time      s        s, ms
pressure  mmHg     mmHg, kPa, Pa, dyn/cm^2
flow      mL/s     mL/s, cm^3/s, L/min, mL/min
area      cm^2     cm^2, mm^2, m^2
========  =======  ===========================

Units match ignoring case and whitespace, with ``^2``, ``2`` and ``²`` alike
(so for 3): ``cm2``, ``CM^2`` and ``cm²`` are all cm^2.

Samples as they are
-------------------
Time runs from the start of a cardiac cycle, so a sample at t lies at phase
t mod T. Measured samples are kept as they are, at their own times (one or
several beats, any spacing, gaps): the likelihood maps the model to them
(:meth:`Measurements.observation`, :mod:`hemolib.observation`). The inflow,
the model's input, is resampled to the solver's steps: :func:`periodic_fit`
(:func:`periodic_smoother`) fits one truncated Fourier series by least
squares to all (phase, value) pairs and evaluates it at the model's instants:
one cycle is resampled, several are averaged (and noise smoothed). It has K
harmonics, the least of :data:`MAX_HARMONICS`, floor((n_c - 1)/2) and the
largest integer below T/(2 g), for n_c = n T/(t_n - t_1 + median spacing)
samples per cycle (at least :data:`MIN_SAMPLES`) and the longest gap g between
consecutive phases (at most T/8), which keeps the fit of uneven samples
well-conditioned (Groechenig 1992, Math. Comp. 59).
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field, replace
from os import PathLike
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .quantities import parse_qoi
from .errors import MeasurementError
from .observation import Column, Observation
from .simulator.result import condensed_slice
from .simulator.settings import SolverSettings

MMHG = 133.322387415
"""One millimetre of mercury [Pa]."""

CONVERSIONS = {
    "time": {"s": 1.0, "ms": 1e-3},
    "pressure": {"mmHg": 1.0, "kPa": 1e3 / MMHG, "Pa": 1 / MMHG, "dyn/cm^2": 0.1 / MMHG},
    "flow": {"mL/s": 1.0, "cm^3/s": 1.0, "L/min": 1e3 / 60, "mL/min": 1 / 60},
    "area": {"cm^2": 1.0, "mm^2": 1e-2, "m^2": 1e4},
}
"""{quantity: {unit: factor}}: a value in ``unit`` times ``factor`` is in hemolib's (first) unit."""

MEASURABLE = ("P1", "A1", "P2", "Q2", "A2", "P3", "Q3", "A3")
"""Quantities a measurements file may hold."""

MIN_SAMPLES = 16
"""Fewest inflow samples per cardiac cycle accepted."""

MIN_MEASURED = 2
"""Fewest samples of a measured column accepted."""

MAX_HARMONICS = 32
"""Most harmonics of the periodic fit (the study's inflow pulse to 5e-4 of its peak)."""

TOLERANCE = 1e-3
"""Relative tolerance of the inflow's period rules and of :func:`check_period`."""

MEASUREMENTS_EXAMPLE = "t [s], P1 [mmHg], Q2 [mL/s], A2 [cm^2]"
INFLOW_EXAMPLE = "t [s], Q1 [mL/s]"


def _spelling(unit: str) -> str:
    """The form in which units are compared: no whitespace, lower case, no ``^``, plain digits."""
    return re.sub(r"\s+", "", unit).lower().replace("^", "").replace("²", "2").replace("³", "3")


_LOOKUP = {quantity: {_spelling(unit): factor for unit, factor in units.items()}
           for quantity, units in CONVERSIONS.items()}


def _factor(quantity: str, unit: str, where: str) -> float:
    """The factor taking ``unit`` (any accepted spelling) to hemolib's unit of ``quantity``."""
    if _spelling(unit) not in _LOOKUP[quantity]:
        raise MeasurementError(f"{where}: unknown {quantity} unit {unit!r}; use one of "
                               f"{', '.join(CONVERSIONS[quantity])}")
    return _LOOKUP[quantity][_spelling(unit)]


def unit_factor(quantity: str, unit: str) -> float:
    """The factor taking a value of ``quantity`` in ``unit`` (any accepted spelling of
    :data:`CONVERSIONS`) to hemolib's unit: ``unit_factor("pressure", "kPa")`` = 7.50062."""
    return _factor(quantity, unit, "unit")


def _period(period: float) -> float:
    """``period`` [s] as a float, checked to be positive."""
    if not (np.isfinite(float(period)) and float(period) > 0):
        raise MeasurementError(f"the period must be a positive number of seconds, got {period!r}")
    return float(period)


def analysis_instants(period: float, outputs_per_period: int = 512) -> np.ndarray:
    """(32,) instants of the condensed series the analysis uses [s].

    Every (outputs/32)-th of the simulator's outputs j T/outputs, j = 1..outputs,
    from the first: t_k = (1 + k outputs/32) T/outputs, for the period T [s] and
    ``outputs_per_period`` 512 (Windkessel model) or 1024 (structured tree).
    """
    step = _period(period) / outputs_per_period
    return np.arange(1, outputs_per_period + 1)[condensed_slice(outputs_per_period)] * step


@dataclass(frozen=True)
class Measurements:
    """Measured samples, each column at its own times: of one file or of several.

    Attributes
    ----------
    period : float
        Cardiac period T [s].
    noise : dict
        {qoi: ("absolute", sd in those units) or ("relative", sd / max abs(y))}, or empty.
    sources : dict
        {qoi: the file it was read from}.
    units : dict
        {qoi: unit as written in its file}.
    times : dict
        {qoi: (n_q,) sample times [s]: its file's, times its time scale}.
    samples : dict
        {qoi: (n_q,) values} in mmHg, mL/s or cm^2, in the files' column order.
    time_scales : dict
        {qoi: factor} of the columns whose file's beat was normalised to the period
        (:func:`read_measurements` with ``normalise``).
    windows : dict
        {qoi: frame window [s]} of columns whose samples each average the waveform over
        a window (MRI frames); the others are instantaneous.
    """

    period: float
    noise: dict[str, tuple[str, float]]
    sources: dict[str, Path]
    units: dict[str, str]
    times: dict[str, np.ndarray]
    samples: dict[str, np.ndarray]
    time_scales: dict[str, float] = field(default_factory=dict)
    windows: dict[str, float] = field(default_factory=dict)

    @property
    def outputs(self) -> tuple[str, ...]:
        """The measured quantities, in the files' column order."""
        return tuple(self.samples)

    @property
    def files(self) -> tuple[Path, ...]:
        """The files read, in order."""
        return tuple(dict.fromkeys(self.sources.values()))

    def sd(self, qoi: str) -> float | None:
        """The noise standard deviation of one sample of ``qoi`` in its hemolib unit (a
        relative level times the largest abs(sample)), or None when not given."""
        if qoi not in self.noise:
            return None
        kind, value = self.noise[qoi]
        return value if kind == "absolute" else value * float(np.max(np.abs(self.samples[qoi])))

    def with_noise(self, noise: str | Sequence[str] | Mapping[str, str] | None
                   ) -> "Measurements":
        """These samples with the noise levels ``noise`` (:func:`parse_noise`; None: none).

        Raises :class:`MeasurementError` for noise of a quantity not measured.
        """
        levels = parse_noise(noise) if noise else {}
        unmeasured = [qoi for qoi in levels if qoi not in self.samples]
        if unmeasured:
            files = ", ".join(repr(str(f)) for f in self.files)
            raise MeasurementError(f"noise is given for {', '.join(unmeasured)}, which {files} "
                                   f"do{'es' * (len(self.files) == 1)} not measure; give noise "
                                   f"only for {', '.join(self.outputs)}")
        return replace(self, noise=levels)

    def observation(self, instants: np.ndarray) -> Observation:
        """The :class:`~hemolib.observation.Observation` of these samples from the model's
        series at ``instants`` [s] (evenly spaced over the cycle, e.g. :func:`analysis_instants`)."""
        columns = {q: Column(q, self.times[q], y, self.windows.get(q, 0.0))
                   for q, y in self.samples.items()}
        return Observation(self.period, np.asarray(instants, dtype=float), columns)

    def describe(self) -> dict:
        """Plain data: files, period [s], each column's file, unit, samples and range."""
        series = {qoi: {"file": str(self.sources[qoi]), "file unit": self.units[qoi],
                        "samples": int(y.size), "range": [float(y.min()), float(y.max())],
                        "time scale": self.time_scales.get(qoi, 1.0),
                        "frame window": self.windows.get(qoi, 0.0)}
                  for qoi, y in self.samples.items()}
        noise = {qoi: {"kind": kind, "sd": sd} for qoi, (kind, sd) in self.noise.items()}
        return {"files": [str(f) for f in self.files], "period": self.period,
                "series": series, "noise": noise}


def read_measurements(path: str | PathLike, period: float,
                      noise: str | Sequence[str] | Mapping[str, str] | None = None,
                      normalise: bool = False) -> Measurements:
    """Read measured waveforms from a CSV file (format, units: the module docstring).

    Parameters
    ----------
    path : path
        The measurements file.
    period : float
        Cardiac period T [s], e.g. the inflow's (:func:`read_inflow`).
    noise : str or sequence of str, optional
        Noise standard deviations of measured columns, as :func:`parse_noise` reads them.
    normalise : bool
        The file's beats are of another length than ``period`` (recorded at
        another heart rate): its times are scaled by the factor that makes its
        span (t_n - t_1 plus the median spacing) the nearest whole number of
        periods, instead of refusing a span of other beats.

    Raises :class:`MeasurementError` for a bad file, fewer than :data:`MIN_MEASURED`
    samples, samples that do not span whole periods (unless ``normalise``), or noise
    of a column it lacks.
    """
    period = _period(period)
    columns, units, where = _read_table(path, MEASURABLE, MEASUREMENTS_EXAMPLE)
    names = [name for name in columns if name != "t"]
    t = columns["t"]
    if t.size < MIN_MEASURED:
        raise MeasurementError(f"{where}: {t.size} sample; at least {MIN_MEASURED} are needed")
    scale = 1.0
    if normalise:
        span = float(t[-1] - t[0] + np.median(np.diff(t)))
        scale = max(1, round(span / period)) * period / span
        t = t * scale
    _check_whole_cycles(t, period, where)
    read = Measurements(period, {}, {name: Path(path) for name in names},
                        {name: units[name] for name in names}, {name: t for name in names},
                        {name: columns[name] for name in names},
                        {name: scale for name in names} if normalise else {})
    return read.with_noise(noise)


def _named_files(named, paths: Sequence, what: str) -> set[Path]:
    """The resolved paths of ``named``, each one of the measurements files ``paths``."""
    read = {Path(p).resolve() for p in paths}
    stray = [str(p) for p in named if Path(p).resolve() not in read]
    if stray:
        raise MeasurementError(f"{', '.join(stray)} {'is' if len(stray) == 1 else 'are'} {what} "
                               "but not among the measurements files "
                               f"({', '.join(str(p) for p in paths)})")
    return {Path(p).resolve() for p in named}


def read_measurement_files(paths: str | PathLike | Sequence[str | PathLike], period: float,
                           noise: str | Sequence[str] | Mapping[str, str] | None = None,
                           normalise: Sequence[str | PathLike] = (),
                           windows: Mapping[str | PathLike, float] | None = None
                           ) -> Measurements:
    """Read one measurements file or several (each with its own time column, units and
    sampling, read by :func:`read_measurements`) as one set of columns of the same beat.

    t = 0 is the start of the beat in each file: whether at the same point of the
    beat is for the analysis to say (:func:`hemolib.identify` estimates the offsets).
    Those named in ``normalise`` (recorded at another heart rate) have their beats
    scaled to the period; ``windows`` {file: frame window [s]} says that each
    sample of a file averages the waveform over that window (an MRI frame's
    acquisition time, e.g. T / frames).

    Raises
    ------
    MeasurementError
        For a bad file, a quantity measured in two files, noise of a quantity none
        measures, a file to normalise or of a window that is not read, or a window
        outside [0, period).
    """
    paths = [paths] if isinstance(paths, (str, PathLike)) else list(paths)
    if not paths:
        raise MeasurementError("no measurements file given")
    scaled = _named_files(normalise, paths, "to be normalised to the period")
    windows = dict(windows or {})
    windowed = dict(zip(_named_files(list(windows), paths, "given a frame window"),
                        windows.values()))
    for path, window in windows.items():
        if not 0.0 <= float(window) < period:
            raise MeasurementError(f"the frame window of {path} is {window:g} s; it must lie in "
                                   f"[0, {period:g}) s (the period)")
    parts = [read_measurements(path, period, normalise=Path(path).resolve() in scaled)
             for path in paths]
    merged: dict[str, dict] = {"sources": {}, "units": {}, "times": {}, "samples": {},
                               "time_scales": {}}
    windows_of = {}
    for part in parts:
        for qoi in part.outputs:
            if qoi in merged["sources"]:
                raise MeasurementError(
                    f"{qoi} is measured in both {str(merged['sources'][qoi])!r} and "
                    f"{str(part.sources[qoi])!r}; give each quantity in one file")
            for name in merged:
                if qoi in getattr(part, name):
                    merged[name][qoi] = getattr(part, name)[qoi]
            window = windowed.get(Path(part.sources[qoi]).resolve(), 0.0)
            if window:
                windows_of[qoi] = float(window)
    return Measurements(parts[0].period, {}, **merged, windows=windows_of).with_noise(noise)


def _check_whole_cycles(t: np.ndarray, period: float, where: str) -> None:
    """Raise :class:`MeasurementError` unless the samples at times ``t`` [s] span a whole number
    of periods [s] to within one median sample spacing (the span of n samples being
    t_n - t_1 plus that spacing): samples of another heart rate than the inflow's."""
    spacing = float(np.median(np.diff(t)))
    span = float(t[-1] - t[0]) + spacing
    cycles = max(1, round(span / period))
    if abs(span - cycles * period) > spacing:
        raise MeasurementError(f"{where}: the samples span {span:.4g} s, {span / period:.3g} periods "
                               f"of {period:g} s (the inflow's); a measurements file holds whole "
                               "cycles of the inflow's period: check the inflow file and the "
                               "time column, or scale a recording of another heart rate to it "
                               "(--beat-normalise FILE, normalise=)")


def parse_noise(spec: str | Sequence[str] | Mapping[str, str]) -> dict[str, tuple[str, float]]:
    """Noise standard deviations from ``"P1=2mmHg, Q2=5%, A2=0.05cm^2"``, a list of such items
    or a mapping ``{"P1": "2mmHg", "Q2": "5%"}``.

    A value with a unit of its quantity (:data:`CONVERSIONS`) is an absolute
    standard deviation, returned as ("absolute", sd in hemolib's unit); a
    percentage is relative to the series' maximum abs(y): ("relative", fraction).
    """
    if isinstance(spec, Mapping):
        spec = [f"{qoi}={value}" for qoi, value in spec.items()]
    items = spec.split(",") if isinstance(spec, str) else [i for s in spec for i in s.split(",")]
    number = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
    levels: dict[str, tuple[str, float]] = {}
    for item in filter(str.strip, items):
        where = f"noise {item.strip()!r}"
        match = re.fullmatch(rf"\s*(\w+)\s*=\s*({number})\s*(.*?)\s*", item)
        if not match:
            raise MeasurementError(f"{where} is not of the form QOI=VALUE UNIT; write e.g. "
                                   "'P1=2mmHg', 'Q2=5%' or 'A2=0.05cm^2'")
        qoi, value, unit = match.group(1).upper(), float(match.group(2)), match.group(3)
        if qoi not in MEASURABLE or qoi in levels:
            raise MeasurementError(f"{where}: {qoi} is not a measured quantity or given twice; "
                                   f"give each of {', '.join(MEASURABLE)} at most once")
        if not value > 0:
            raise MeasurementError(f"{where}: a noise standard deviation must be positive, "
                                   f"got {value:g}")
        quantity = parse_qoi(qoi)[0]
        if not unit:
            raise MeasurementError(f"{where} has no unit; append one of "
                                   f"{', '.join(CONVERSIONS[quantity])} or %")
        levels[qoi] = (("relative", value / 100) if unit == "%" else
                       ("absolute", value * _factor(quantity, unit, where)))
    return levels


def read_inflow(path: str | PathLike, n: int = SolverSettings.steps_per_period,
                period: float | None = None) -> tuple[float, np.ndarray]:
    """Read one period of inflow from a CSV file ``t [s], Q1 [mL/s]`` and resample it.

    Any flow and time unit of :data:`CONVERSIONS`; rows of any spacing, at
    least :data:`MIN_SAMPLES` per period, resampled by :func:`periodic_fit`.
    The period T is ``period`` if given (rows aligned by t mod T, several
    cycles averaged); otherwise, with the tolerances :data:`TOLERANCE`:

    * rows from t = 0 whose last flow equals the first (relative to the
      largest abs(flow)) close the cycle: T is the last row's time, which is dropped;
    * evenly spaced rows from t = 0 or from one spacing dt (the layout j T/n)
      are open samples: T = n dt.

    Evenly spaced rows from t = 0 whose last flow equals the first fit both
    (T = t_n or t_n + dt): such a file, like one fitting neither, is an error
    asking for ``period``.

    Returns
    -------
    period : float
        T [s], to simulate with ``SolverSettings(period=T)``.
    flow : numpy.ndarray
        (n,) flows [mL/s] at t = j T/n, j = 1..n, as
        :func:`~hemolib.simulator.inflow.inflow_samples` expects (and uses
        sample for sample if n is the solver's steps per period).
    """
    columns, _, where = _read_table(path, ("Q1",), INFLOW_EXAMPLE)
    t, q = columns["t"], columns["Q1"]
    if period is not None:
        period = _period(period)
    elif t.size < MIN_SAMPLES:
        raise MeasurementError(f"{where}, column Q1: {t.size} samples; at least {MIN_SAMPLES} per "
                               "period are needed")
    else:
        step = (t[-1] - t[0]) / (t.size - 1)
        even = np.ptp(np.diff(t)) <= TOLERANCE * step
        at_zero = abs(t[0]) <= TOLERANCE * step
        closing = at_zero and abs(q[-1] - q[0]) <= TOLERANCE * np.max(np.abs(q))
        if even and closing:
            raise MeasurementError(f"{where} is ambiguous: its rows are evenly spaced from t = 0 "
                                   f"and the last flow equals the first, so the period is "
                                   f"{t[-1]:g} s (closed cycle) or {t[-1] + step:g} s (open "
                                   "samples); pass period=")
        if even and (at_zero or abs(t[0] - step) <= TOLERANCE * step):
            period = t.size * step
        elif closing:
            period, t, q = t[-1], t[:-1], q[:-1]
        else:
            raise MeasurementError(f"cannot tell the period of {where}: its rows neither close "
                                   "the cycle (first at t = 0, last at t = T with the first flow) "
                                   "nor are evenly spaced from t = 0 or one spacing; pass period=")
    flow = periodic_fit(t, q, period, np.arange(1, n + 1) * (period / n), f"{where}, column Q1")
    return period, flow


def check_period(measurements_period: float, inflow_period: float) -> None:
    """Raise :class:`MeasurementError` unless two periods [s] agree to :data:`TOLERANCE`."""
    if not abs(measurements_period - inflow_period) <= TOLERANCE * inflow_period:
        raise MeasurementError(f"the measurements' period {measurements_period:g} s differs from "
                               f"the inflow's {inflow_period:g} s; both must be of one heart beat: "
                               "check the period given with the measurements or the inflow file")


def _read_table(path: str | PathLike, allowed: Sequence[str],
                example: str) -> tuple[dict[str, np.ndarray], dict[str, str], str]:
    """({column: (n,) values in hemolib's units}, {column: unit as written}, the file's name)."""
    where = f"file {str(path)!r}"
    try:
        lines = Path(path).read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise MeasurementError(f"cannot read {where}: {exc}") from exc
    rows = [(number, next(csv.reader([line]))) for number, line in enumerate(lines, 1)
            if line.strip() and not line.lstrip().startswith("#")]
    if len(rows) < 2:
        raise MeasurementError(f"{where} {'has no data rows' if rows else 'is empty'}; it needs "
                               f"a header such as {example!r} and one row per sample")
    units, factors = {}, []
    for cell in rows[0][1]:
        match = re.fullmatch(r"\s*([^\[\]]*?)\s*(?:\[([^\[\]]*)\])?\s*", cell)
        label = match.group(1) if match else cell.strip()
        name = "t" if label.lower() in ("t", "time") else label.upper()
        if name == "Q1" and "Q1" not in allowed:
            raise MeasurementError(f"{where}: column {label!r} is the inflow, the model's input, "
                                   "not a measurement; remove it and give it as the inflow file "
                                   f"({INFLOW_EXAMPLE!r}, read by read_inflow)")
        if name != "t" and name not in allowed or name in units:
            raise MeasurementError(f"{where}: unknown or repeated column {label!r}; use 't' once "
                                   f"and any of {', '.join(allowed)}, as in {example!r}")
        quantity = "time" if name == "t" else parse_qoi(name)[0]
        if not match or match.group(2) is None:
            raise MeasurementError(f"{where}: column {label!r} has no unit; write it as e.g. "
                                   f"'{label} [{next(iter(CONVERSIONS[quantity]))}]'")
        units[name] = match.group(2).strip()
        factors.append(_factor(quantity, units[name], f"{where}, column {label!r}"))
    if "t" not in units or len(units) < 2:
        raise MeasurementError(f"{where} needs a time column and at least one of "
                               f"{', '.join(allowed)}, as in {example!r}")
    names, numbers = list(units), [number for number, _ in rows[1:]]
    data = np.empty((len(numbers), len(names)))
    for i, (number, cells) in enumerate(rows[1:]):
        if len(cells) != len(names):
            raise MeasurementError(f"{where}, line {number}: {len(cells)} values for {len(names)} "
                                   "columns; give one value per column")
        for j, cell in enumerate(cells):
            try:
                data[i, j] = float(cell)
            except ValueError:
                data[i, j] = np.nan
            if not np.isfinite(data[i, j]):
                raise MeasurementError(f"{where}, line {number}, column {names[j]}: "
                                       f"{cell.strip()!r} is not a finite number; fill in the "
                                       "value or remove the row")
    columns = dict(zip(names, (data * factors).T))
    t, back = columns["t"], np.flatnonzero(np.diff(columns["t"]) <= 0) + 1
    if back.size:
        i = back[0]
        raise MeasurementError(f"{where}, line {numbers[i]}: time {t[i]:g} s does not follow "
                               f"{t[i - 1]:g} s; times must increase strictly: sort the rows and "
                               "remove repeated times")
    for name in (name for name in names if name[0] in "PA"):
        bad = np.flatnonzero(columns[name] <= 0)  # a pulmonary pressure or area of 0: a gap
        if bad.size:
            quantity = parse_qoi(name)[0]
            value = columns[name][bad[0]]
            raise MeasurementError(f"{where}, line {numbers[bad[0]]}, column {name}: {quantity} "
                                   f"{value:g} {next(iter(CONVERSIONS[quantity]))} is "
                                   f"{'negative' if value < 0 else 'zero (a missing value?)'}; "
                                   f"correct the value or its unit {units[name]!r}")
    return columns, units, where


def periodic_smoother(t: np.ndarray, period: float, instants: np.ndarray,
                      source: str = "samples") -> np.ndarray:
    """(m, n) matrix S of the least-squares truncated Fourier series of period T [s]:
    ``S @ y`` are the series' values at the m ``instants`` [s] for samples y at the n
    increasing times ``t`` [s] from the start of a cycle.

    The harmonics follow the module docstring's rule; ``source`` names the
    samples in messages. Independent sample errors of standard deviation sd
    give the values the covariance sd^2 S S^T. Fewer than :data:`MIN_SAMPLES`
    samples per cycle or a gap of more than T/8 between consecutive phases
    raise :class:`MeasurementError`.
    """
    t = np.asarray(t, dtype=float)
    count = t.size if t.size < MIN_SAMPLES else int(
        np.floor(t.size * period / (t[-1] - t[0] + np.median(np.diff(t))) + 1e-6))
    if count < MIN_SAMPLES:
        raise MeasurementError(f"{source}: {count} samples per cycle of T = {period:g} s; at least "
                               f"{MIN_SAMPLES} are needed: sample more densely or check the period")
    phases = np.sort(np.mod(t, period))
    gaps = np.diff(phases, append=phases[0] + period)
    gap, start = gaps.max(), phases[np.argmax(gaps)]
    if gap > period / 8:
        raise MeasurementError(f"{source}: no samples from {start:.4g} s to {start + gap:.4g} s "
                               f"into the cycle of T = {period:g} s, a gap of more than T/8; "
                               "measure the whole cycle or check the period")
    harmonics = min(MAX_HARMONICS, (count - 1) // 2, int(np.ceil(period / (2 * gap) - 1e-9)) - 1)

    def basis(s: np.ndarray) -> np.ndarray:
        angles = 2 * np.pi * np.outer(s / period, np.arange(1, harmonics + 1))
        return np.hstack([np.ones((angles.shape[0], 1)), np.cos(angles), np.sin(angles)])

    return basis(np.asarray(instants, dtype=float)) @ np.linalg.pinv(basis(t))


def periodic_fit(t: np.ndarray, y: np.ndarray, period: float, instants: np.ndarray,
                 source: str = "samples") -> np.ndarray:
    """Least-squares truncated Fourier series of period T [s] through samples, at instants.

    ``t`` (n,) are increasing times [s] from the start of a cycle, ``y`` (n,)
    or (n, k) values (every column fitted alike, in any unit), ``instants``
    (m,) the times [s] to evaluate at. Returns (m,) or (m, k) values
    (:func:`periodic_smoother` applied to ``y``).
    """
    return periodic_smoother(t, period, instants, source) @ np.asarray(y, dtype=float)
