"""Outlet convolution of the structured tree: direct and uniformly partitioned.

The structured-tree outlet needs, at every step n -> n+1, the memory term

    P_hist(n) = k * sum_{m=1}^{M-1} y_m p_{n+1-m},

a causal convolution of the outlet pressure history with the admittance
kernel y over one period (M samples). The history of one outlet is kept in a
doubled buffer ``buf`` of length 2M: p_n sits at ``n % M`` and ``n % M + M``,
so the sum above is one contiguous dot product.

The direct sum costs M multiply-adds per step. The partitioned form splits the
taps into a head of B taps, summed directly, and M/B - 1 tail partitions of B
taps, whose contributions to a whole block of B outputs are computed at the
start of the block by overlap-save FFT products accumulated over a delay line
of block spectra. The cost per step is about B + 8 M/B real operations instead
of 2 M, and the result differs from the direct sum only by round-off.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

BLOCK = 256
"""Partition length B of the partitioned convolution [steps]."""


def fft_tables(length: int) -> tuple[np.ndarray, np.ndarray]:
    """Bit-reversal permutation and twiddle factors of a radix-2 FFT of ``length``."""
    bits = int(round(math.log2(length)))
    if 1 << bits != length:
        raise ValueError(f"FFT length {length} is not a power of two")
    rev = np.zeros(length, dtype=np.int64)
    for i in range(length):
        rev[i] = int(format(i, f"0{bits}b")[::-1], 2) if bits else 0
    twiddle = np.exp(-2j * np.pi * np.arange(length // 2) / length)
    return rev, twiddle


@njit(cache=True, error_model="numpy")
def fft(x, rev, twiddle):
    """In-place forward radix-2 FFT, same sign convention as :func:`numpy.fft.fft`."""
    n = x.size
    for i in range(n):
        j = rev[i]
        if j > i:
            x[i], x[j] = x[j], x[i]
    size = 2
    while size <= n:
        half = size // 2
        stride = n // size
        for start in range(0, n, size):
            for t in range(half):
                w = twiddle[t * stride]
                u = x[start + t]
                v = x[start + t + half] * w
                x[start + t] = u + v
                x[start + t + half] = u - v
        size *= 2


@njit(cache=True, error_model="numpy")
def block_spectrum(buf, start, out, rev, twiddle):
    """Spectrum of the 2B samples ``buf[start:start+2B]`` (B = out.size/2) into ``out``."""
    for i in range(out.size):
        out[i] = buf[start + i]
    fft(out, rev, twiddle)


_DOT = dict(cache=True, error_model="numpy", fastmath={"reassoc", "contract"})
"""Dot products may be reassociated so that they vectorise (a different but fixed order)."""


@njit(**_DOT)
def direct_memory(yrev, buf, j1):
    """sum_{m=1}^{M-1} y_m p_{n+1-m} with j1 = (n+1) % M, by a direct dot product."""
    m = yrev.size
    s = 0.0
    if j1 < 0:  # never: lets the compiler drop negative-index wraparound and vectorise
        return s
    for r in range(m - 1):
        s += yrev[r] * buf[j1 + 1 + r]
    return s


@njit(**_DOT)
def head_memory(yrev, buf, j1, block):
    """The head taps m = 1..B of :func:`direct_memory` (all M - 1 taps if B >= M)."""
    m = yrev.size
    s = 0.0
    taps = min(block, m - 1)
    first = m - 1 - taps
    if j1 < 0 or first < 0:  # never: see direct_memory (otherwise the loads become gathers)
        return s
    for t in range(taps):
        s += yrev[first + t] * buf[j1 + 1 + first + t]
    return s


@njit(cache=True, error_model="numpy")
def rebuild_delay_line(buf, n0, fdl, m, rev, twiddle):
    """Spectra of the input blocks preceding step ``n0`` (a multiple of B and M).

    Entry ``i % P`` of the delay line holds the spectrum of samples
    ``(i-1)B .. iB+B-1``; the oldest sample of the oldest window is not needed
    and wraps to an arbitrary buffer value.
    """
    n_part, length = fdl.shape
    block = length // 2
    j0 = n0 // block
    for i in range(j0 - n_part + 1, j0):
        start = ((i - 1) * block) % m
        block_spectrum(buf, start, fdl[i % n_part], rev, twiddle)


@njit(cache=True, error_model="numpy")
def tail_memory(buf, n, fdl, hspec, acc, tail, m, rev, twiddle):
    """Tail contributions (taps m > B) to the outputs n .. n+B-1 of a new block.

    Called at the first step ``n`` of block j = n/B: computes the spectrum of the
    just-completed block into the delay line, then writes the tail sums of the
    block's B outputs into ``tail``.
    """
    n_part, length = fdl.shape
    block = length // 2
    j = n // block
    block_spectrum(buf, ((j - 2) * block) % m, fdl[(j - 1) % n_part], rev, twiddle)
    for i in range(length):
        acc[i] = 0.0
    for b in range(1, n_part):
        spec = fdl[(j - b) % n_part]
        h = hspec[b]
        for i in range(length):
            acc[i] += spec[i] * h[i]
    # inverse FFT by conjugation
    for i in range(length):
        acc[i] = acc[i].conjugate()
    fft(acc, rev, twiddle)
    scale = 1.0 / length
    for r in range(block):
        tail[r] = acc[block + r].real * scale


def partition_spectra(y: np.ndarray, block: int = BLOCK) -> np.ndarray:
    """Spectra of the tail partitions of kernel ``y`` (length M).

    Partition b holds taps y_{bB+1} .. y_{bB+B} (with y_M = 0), zero padded to
    2B samples. Row 0 (the head) is unused and left zero.
    """
    m = y.size
    taps = np.zeros(m)
    taps[: m - 1] = y[1:]
    parts = taps.reshape(m // block, block)
    padded = np.zeros((m // block, 2 * block))
    padded[:, :block] = parts
    spectra = np.fft.fft(padded, axis=1)
    spectra[0] = 0.0
    return spectra
