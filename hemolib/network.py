"""Vessel network geometry.

A network is data: a tuple of straight vessels, each naming the indices of its
daughter vessels. Vessel 0 receives the prescribed inflow, every vessel with
two daughters ends in a bifurcation, and every vessel without daughters ends in
an outflow boundary condition. The pulmonary MPA -> (LPA, RPA) network of the
study is :func:`pulmonary_network`; the models take any network of its topology
(:func:`check_study_topology`), chosen by :func:`study_network`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

from .errors import ParameterError
from .parameters import read_json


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

    def to_dict(self) -> dict:
        """The network as JSON-able data, read back by :meth:`from_dict`.

        ``{"vessels": [{"name": ..., "length": ..., "radius": ..., "daughters":
        [...]}, ...]}`` with lengths and radii in cm.
        """
        return {"vessels": [{"name": v.name, "length": v.length, "radius": v.radius,
                             "daughters": list(v.daughters)} for v in self.vessels]}

    @classmethod
    def from_dict(cls, data: dict, source: str = "network data") -> "Network":
        """A network from the data of :meth:`to_dict` (``daughters`` may be left out).

        Raises
        ------
        ParameterError
            Naming ``source`` if a key is missing or a value has the wrong type.
        """
        try:
            vessels = tuple(Vessel(str(v["name"]), float(v["length"]), float(v["radius"]),
                                   tuple(int(d) for d in v.get("daughters", ())))
                            for v in data["vessels"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ParameterError(
                f"{source} must be {{\"vessels\": [{{\"name\": str, \"length\": cm, "
                f"\"radius\": cm, \"daughters\": [int, ...]}}, ...]}}; "
                f"{type(exc).__name__}: {exc}") from None
        return cls(vessels)

    @classmethod
    def from_json(cls, path: str | Path) -> "Network":
        """Read a network from a JSON file holding :meth:`to_dict`'s data.

        Raises
        ------
        ParameterError
            Naming the file if it cannot be read, is not JSON or misses a key.
        """
        source = f"the network file {str(path)!r}"
        return cls.from_dict(read_json(path, source), source)

    def to_json(self, path: str | Path) -> None:
        """Write the network to a JSON file readable by :meth:`from_json`."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")


def pulmonary_network() -> Network:
    """The MPA -> (LPA, RPA) network of the study.

    MPA 4.30 cm long, radius 1.35 cm; LPA 2.50 cm, 0.90 cm; RPA 5.75 cm, 1.10 cm.
    """
    return Network((
        Vessel("MPA", 4.30, 1.35, (1, 2)),
        Vessel("LPA", 2.50, 0.90),
        Vessel("RPA", 5.75, 1.10),
    ))


def check_study_topology(network: Network) -> Network:
    """Check that a network has the study's topology and return it.

    The models' parameters and the data sets assume three vessels: vessel 0
    (the MPA's place) bifurcating into the terminal vessels 1 (index 1 of the
    outlet parameters, the LPA's place) and 2 (index 2, the RPA's). Names,
    lengths and radii may differ from :func:`pulmonary_network`.

    Raises
    ------
    ParameterError
        If the network has another topology.
    """
    shape = tuple(v.daughters for v in network.vessels)
    if shape != ((1, 2), (), ()):
        found = ", ".join(f"{v.name} -> {list(v.daughters)}" for v in network.vessels)
        raise ParameterError(
            "the models need the study's topology: 3 vessels, vessel 0 bifurcating into the "
            f"terminal vessels 1 and 2 (daughters [1, 2], [], []); this network has {found}")
    return network


def study_network(network: None | str | PathLike | Network = None) -> Network:
    """The network of a simulation: the built-in one, a :class:`Network` or a JSON file.

    Parameters
    ----------
    network : None, path or Network
        ``None`` for :func:`pulmonary_network`; a path to a file of
        :meth:`Network.from_json`; or a network.

    Raises
    ------
    ParameterError
        For an unreadable file or a network without the study's topology
        (:func:`check_study_topology`).
    """
    if network is None:
        return pulmonary_network()
    if isinstance(network, (str, PathLike)):
        network = Network.from_json(network)
    if not isinstance(network, Network):
        raise ParameterError(f"network must be a Network or the path of a JSON network file, "
                             f"got {type(network).__name__}")
    return check_study_topology(network)
