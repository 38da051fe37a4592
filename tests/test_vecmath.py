"""The vectorisable sine, cosine and expm1 against the C library, over their stated ranges."""

from __future__ import annotations

import numpy as np
from numba import njit

from hemolib.simulator import vecmath


@njit(cache=True)
def _evaluate(x, y, out):
    for i in range(x.size):
        out[0, i], out[1, i] = vecmath.sincos(x[i])
        out[2, i] = vecmath.expm1(y[i])


def evaluate(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    out = np.empty((3, x.size))
    _evaluate(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(y, dtype=float), out)
    return out


def test_sincos_absolute_error_below_3e_16():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-1e5, 1e5, 200_000), rng.uniform(-10.0, 10.0, 100_000),
                        np.arange(-200, 201) * (np.pi / 2), [0.0, -0.0, 1e-300]])
    sin_x, cos_x, _ = evaluate(x, np.zeros_like(x))
    assert np.max(np.abs(sin_x - np.sin(x))) < 3e-16
    assert np.max(np.abs(cos_x - np.cos(x))) < 3e-16


def relative_expm1_error(y: np.ndarray) -> float:
    _, _, e = evaluate(np.zeros_like(y), y)
    return float(np.max(np.abs(e - np.expm1(y)) / np.abs(np.expm1(y))))


def test_expm1_relative_error():
    rng = np.random.default_rng(1)
    negative = np.concatenate([rng.uniform(-32.0, 0.0, 200_000), -np.logspace(-300, 1.5, 2000)])
    assert relative_expm1_error(negative) < 1e-15
    positive = np.concatenate([rng.uniform(0.0, 32.0, 200_000), np.logspace(-300, 1.5, 2000)])
    assert relative_expm1_error(positive[positive > 0]) < 2e-14
    assert evaluate(np.zeros(1), np.zeros(1))[2, 0] == 0.0
