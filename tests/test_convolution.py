"""The partitioned FFT convolution equals the direct sum it replaces."""

from __future__ import annotations

import numpy as np

from hemolib.simulator import convolution as conv


def test_fft_matches_numpy():
    rng = np.random.default_rng(1)
    x = rng.normal(size=64) + 1j * rng.normal(size=64)
    rev, tw = conv.fft_tables(64)
    y = x.copy()
    conv.fft(y, rev, tw)
    np.testing.assert_allclose(y, np.fft.fft(x), rtol=1e-13, atol=1e-12)


def test_partitioned_memory_equals_direct_sum():
    """Feed a random pressure history step by step and compare the memory term
    sum_{m=1}^{M-1} y_m p_{n+1-m} of both algorithms with a brute-force sum."""
    m, block = 1024, 64
    rng = np.random.default_rng(2)
    y = rng.normal(size=m) * np.exp(-np.arange(m) / 200.0)
    yrev = y[::-1].copy()
    hspec = conv.partition_spectra(y, block)
    fdl = np.zeros_like(hspec)
    tail = np.zeros(block)
    acc = np.zeros(2 * block, dtype=complex)
    rev, tw = conv.fft_tables(2 * block)
    p = rng.normal(size=5 * m)
    n0 = 2 * m  # a cycle start with a full period of history
    buf = np.zeros(2 * m)
    for n in range(n0 + 1):
        buf[n % m] = buf[n % m + m] = p[n]
    conv.rebuild_delay_line(buf, n0, fdl, m, rev, tw)
    scale = np.sum(np.abs(y)) * np.max(np.abs(p))
    for n in range(n0, n0 + 2 * m):
        j1 = (n + 1) % m
        if n % block == 0:
            conv.tail_memory(buf, n, fdl, hspec, acc, tail, m, rev, tw)
        brute = np.dot(y[1:], p[n:n - m + 1:-1])
        assert abs(conv.direct_memory(yrev, buf, j1) - brute) <= 1e-13 * scale
        partitioned = conv.head_memory(yrev, buf, j1, block) + tail[n % block]
        assert abs(partitioned - brute) <= 1e-13 * scale
        buf[j1] = buf[j1 + m] = p[n + 1]
