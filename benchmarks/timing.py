"""Timing helper shared by the benchmark scripts."""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path
from typing import Callable, TypeVar

T = TypeVar("T")


def best_time(function: Callable[[], T], repeats: int = 3) -> tuple[float, T]:
    """Shortest wall time [s] of ``repeats`` calls and the result of the last call."""
    best = math.inf
    result = None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return best, result


def reference_arguments(doc: str, repeats: int | None = None, what: str = "timed calls"):
    """Parse ``--reference DIR`` (default ``$HEMOLIB_REFERENCE_DATA``) and optionally ``--repeats``.

    Returns the parsed arguments; exits with a usage message when no folder is given.
    """
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--reference", type=Path, default=os.environ.get("HEMOLIB_REFERENCE_DATA"),
                        help="folder holding the reference data")
    if repeats is not None:
        parser.add_argument("--repeats", type=int, default=repeats, help=what)
    args = parser.parse_args()
    if args.reference is None:
        parser.error("give --reference or set HEMOLIB_REFERENCE_DATA")
    return args
