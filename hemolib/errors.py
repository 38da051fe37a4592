"""Exception hierarchy of hemolib.

Every error raised on purpose by hemolib derives from :class:`HemolibError`, so
an ensemble can record any of them as a failed sample and carry on. Messages
name the offending value, the allowed range and, where there is one, the fix.
"""

from __future__ import annotations


class HemolibError(Exception):
    """Base class of all errors raised deliberately by hemolib."""


class ParameterError(HemolibError, ValueError):
    """A model parameter is unknown, missing, non-finite, non-physical or out of bounds."""


class BoundsError(ParameterError):
    """A parameter lies outside the study's sampling bounds.

    The message ends with the way to allow such values, as the caller spells
    it: ``check_bounds=False`` for :func:`hemolib.simulate`, ``--no-bounds`` on
    the command line (:meth:`spelled`).

    Parameters
    ----------
    problem : str
        The parameter, its value and the bounds it violates.
    override : str
        The caller's switch that allows values outside the bounds.
    """

    def __init__(self, problem: str, override: str = "check_bounds=False") -> None:
        super().__init__(problem, override)
        self.problem = problem
        self.override = override

    def __str__(self) -> str:
        return f"{self.problem}; pass {self.override} to simulate outside them"

    def spelled(self, override: str) -> "BoundsError":
        """The same error naming another caller's switch, e.g. ``"--no-bounds"``."""
        return BoundsError(self.problem, override)


class SettingsError(HemolibError, ValueError):
    """A solver setting has an invalid value or an invalid combination of values."""


class InflowError(HemolibError, ValueError):
    """The inflow waveform is unreadable, empty, too short or not finite."""


class MeasurementError(HemolibError):
    """A measurements, inflow or noise file or specification is malformed or inconsistent."""


class StabilityError(HemolibError):
    """The time integration became unstable.

    Raised for a violated CFL condition, for supercritical flow at a boundary
    (where the characteristic boundary treatment is undefined) and for
    non-finite values in the solution.
    """


class ConvergenceError(HemolibError):
    """An iteration failed to converge.

    Raised when the periodic steady state is not reached within the cycle cap,
    and when a Newton iteration at a junction or an outlet does not converge.
    """


class DatasetError(HemolibError):
    """An ensemble store or data set is inconsistent, corrupted or incompatible."""


class IdentifiabilityError(HemolibError):
    """A likelihood, fit or profile cannot be computed (e.g. every fit of a profile failed)."""
