"""Vessel network geometry.

A network is data: a tuple of straight vessels, each naming the indices of its
daughter vessels. Vessel 0 receives the prescribed inflow, every vessel with
two daughters ends in a bifurcation, and every vessel without daughters ends in
an outflow boundary condition. The pulmonary MPA -> (LPA, RPA) network of the
study is :func:`pulmonary_network`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from .errors import ParameterError


@dataclass(frozen=True)
class Vessel:
    """One straight vessel.

    Attributes
    ----------
    name : str
        Short name used in outputs (e.g. ``"MPA"``).
    length : float
        Vessel length [cm].
    radius : float
        Unstressed lumen radius r0 [cm].
    daughters : tuple of int
        Indices of the two daughter vessels, or ``()`` for a terminal vessel.
    """

    name: str
    length: float
    radius: float
    daughters: tuple[int, ...] = ()

    @property
    def area(self) -> float:
        """Unstressed cross-sectional area A0 = pi r0^2 [cm^2]."""
        return math.pi * self.radius**2


@dataclass(frozen=True)
class Network:
    """A binary tree of vessels rooted at vessel 0.

    Raises
    ------
    ParameterError
        If a vessel has a non-positive size, a number of daughters other than 0
        or 2, or the connectivity is not a tree rooted at vessel 0.
    """

    vessels: tuple[Vessel, ...]

    def __post_init__(self) -> None:
        n = len(self.vessels)
        if n == 0:
            raise ParameterError("a network needs at least one vessel")
        parents = [0] * n
        for i, v in enumerate(self.vessels):
            if not (v.length > 0 and v.radius > 0):
                raise ParameterError(f"vessel {v.name!r}: length {v.length} cm and radius "
                                     f"{v.radius} cm must be positive")
            if len(v.daughters) not in (0, 2):
                raise ParameterError(f"vessel {v.name!r} has {len(v.daughters)} daughters; "
                                     "only bifurcations (2) and terminal vessels (0) are supported")
            for d in v.daughters:
                if not 0 < d < n or d <= i:
                    raise ParameterError(f"vessel {v.name!r}: daughter index {d} must refer to a "
                                         f"later vessel (1..{n - 1})")
                parents[d] += 1
        orphans = [self.vessels[i].name for i in range(1, n) if parents[i] != 1]
        if orphans:
            raise ParameterError(f"vessels {orphans} must each be the daughter of exactly one vessel")

    @property
    def names(self) -> tuple[str, ...]:
        """Vessel names in index order."""
        return tuple(v.name for v in self.vessels)

    @property
    def terminals(self) -> tuple[int, ...]:
        """Indices of the terminal (outflow) vessels."""
        return tuple(i for i, v in enumerate(self.vessels) if not v.daughters)

    def index(self, name: str) -> int:
        """Index of the vessel called ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ParameterError(f"no vessel named {name!r}; vessels are {self.names}") from None

    @classmethod
    def from_json(cls, path: str | Path) -> "Network":
        """Read a network from a JSON file.

        The file holds ``{"vessels": [{"name": ..., "length": ..., "radius": ...,
        "daughters": [...]}, ...]}`` with lengths and radii in cm.
        """
        data = json.loads(Path(path).read_text())
        return cls(tuple(Vessel(v["name"], float(v["length"]), float(v["radius"]),
                                tuple(v.get("daughters", ()))) for v in data["vessels"]))

    def to_json(self, path: str | Path) -> None:
        """Write the network to a JSON file readable by :meth:`from_json`."""
        vessels = [{"name": v.name, "length": v.length, "radius": v.radius,
                    "daughters": list(v.daughters)} for v in self.vessels]
        Path(path).write_text(json.dumps({"vessels": vessels}, indent=2) + "\n")


def pulmonary_network() -> Network:
    """The MPA -> (LPA, RPA) network of the study.

    MPA 4.30 cm long, radius 1.35 cm; LPA 2.50 cm, 0.90 cm; RPA 5.75 cm, 1.10 cm.
    """
    return Network((
        Vessel("MPA", 4.30, 1.35, (1, 2)),
        Vessel("LPA", 2.50, 0.90),
        Vessel("RPA", 5.75, 1.10),
    ))
