"""Min/max envelopes: a long series reduced to one (min, max) pair per pixel column of its plot.

A job of an hour at 1 kHz is millions of samples against some 1400 pixel columns: drawing every
sample costs time and memory and shows nothing more, while plain decimation (every k-th sample)
drops short peaks. An envelope keeps, per column, the smallest and largest value of every sample
that falls in it, so every sample's extreme is drawn. Samples come a block at a time (the report
never holds the whole series) and in any order.
"""

from __future__ import annotations

import numpy as np


class Envelope:
    """Per column of [lo, hi) split into ``columns`` equal bins: min and max of y (k series at
    once); x outside [lo, hi] goes to the first or last column. Columns no sample fell in hold
    NaN (a gap in the plot)."""

    def __init__(self, lo: float, hi: float, columns: int, series: int = 1):
        if not (hi > lo and columns > 0):
            hi = lo + 1.0  # one point in time (or none): every sample in the first column
        self.lo, self.hi, self.columns = float(lo), float(hi), int(columns)
        self.min = np.full((self.columns, series), np.inf)
        self.max = np.full((self.columns, series), -np.inf)

    def column(self, x) -> np.ndarray:
        c = (np.asarray(x, dtype=float) - self.lo) * (self.columns / (self.hi - self.lo))
        return np.clip(c, 0, self.columns - 1).astype(np.intp)

    def add(self, x, y) -> "Envelope":
        """Samples x (n,) with values y (n,) or (n, k)."""
        y = np.asarray(y, dtype=float).reshape(len(x), -1)
        if not len(y):
            return self
        c = self.column(x)
        if np.all(c[1:] >= c[:-1]):  # time order (the usual case): one reduction per run
            starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]])
            cols = c[starts]
            self.min[cols] = np.minimum(self.min[cols], np.minimum.reduceat(y, starts, axis=0))
            self.max[cols] = np.maximum(self.max[cols], np.maximum.reduceat(y, starts, axis=0))
        else:
            for k in range(y.shape[1]):
                np.minimum.at(self.min[:, k], c, y[:, k])
                np.maximum.at(self.max[:, k], c, y[:, k])
        return self

    def centres(self) -> np.ndarray:
        return self.lo + (np.arange(self.columns) + 0.5) * ((self.hi - self.lo) / self.columns)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) per column, NaN where no sample fell."""
        empty = self.min > self.max
        return np.where(empty, np.nan, self.min), np.where(empty, np.nan, self.max)
