"""Anderson mixing of the cycle map, to reach the periodic state in fewer cycles.

The cycle map G takes the solver state at the start of a period to the state
one period later; the periodic state is its fixed point. Plain iteration
converges linearly, often slowly (tens of cycles). Anderson mixing (type II,
Walker & Ni 2011) combines the last few iterates so as to minimise the
linearised residual, which typically cuts the number of cycles by a factor of
three. The residual is weighted so that every entry is a pressure.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class AndersonMixer:
    """Anderson mixing with a bounded memory.

    Parameters
    ----------
    memory : int
        Number of previous residual differences kept.
    weights : numpy.ndarray
        Positive weights turning the state residual into pressure units.
    valid : callable
        ``valid(x) -> bool``; a mixed state failing it is discarded (the plain
        iterate is used and the memory cleared).
    """

    def __init__(self, memory: int, weights: np.ndarray, valid) -> None:
        self.memory = memory
        self.weights = weights
        self.valid = valid
        self._d_res: deque[np.ndarray] = deque(maxlen=memory)
        self._d_g: deque[np.ndarray] = deque(maxlen=memory)
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def step(self, x: np.ndarray, gx: np.ndarray) -> tuple[np.ndarray, bool]:
        """Next start state from state ``x`` and its image ``gx`` = G(x).

        Returns
        -------
        x_next : numpy.ndarray
            The mixed state, or ``gx`` when there is no usable history.
        plain : bool
            True when ``x_next`` is ``gx`` itself.
        """
        res = self.weights * (gx - x)
        if self._last is not None:
            self._d_res.append(res - self._last[0])
            self._d_g.append(gx - self._last[1])
        self._last = (res, gx)
        if not self._d_res:
            return gx, True
        d_res = np.column_stack(self._d_res)
        gamma, *_ = np.linalg.lstsq(d_res, res, rcond=None)
        x_next = gx - np.column_stack(self._d_g) @ gamma
        if not self.valid(x_next):
            self.reset()
            return gx, True
        return x_next, False

    def reset(self) -> None:
        """Forget the history."""
        self._d_res.clear()
        self._d_g.clear()
        self._last = None
