"""Timing helper shared by the benchmark scripts."""

from __future__ import annotations

import math
import time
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
