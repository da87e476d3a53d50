"""Paired comparisons over piles: the mean gain of one search over another, with its
uncertainty (docs/study/).

Two searches run on the same piles are compared pile by pile: the gain of X over Y
on a pile is ``(objective_Y − objective_X) / objective_Y`` (positive when X is
better; the objective is Σ wᵀP, lower is better). Over the piles: the mean gain,
its 95 % confidence interval from the paired t distribution (n − 1 degrees of
freedom), and on how many piles each side wins. Pure functions of arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

LEVEL = 0.95  # confidence level of the intervals


@dataclass(frozen=True)
class Paired:
    """The paired gain of X over Y over n piles."""

    n: int  # piles in both
    mean: float  # mean relative gain (fraction; > 0: X better)
    low: float  # 95 % confidence interval of the mean, paired t
    high: float
    x_wins: int  # piles on which X's objective is lower
    y_wins: int  # piles on which Y's is lower

    @property
    def significant(self) -> bool:
        """Whether the interval excludes zero."""
        return self.low > 0 or self.high < 0

    def text(self) -> str:
        """``+2.31 % [+1.02, +3.60]`` (percent), or ``—`` without pairs."""
        if self.n == 0:
            return "—"
        ci = "" if math.isnan(self.low) else f" [{100 * self.low:+.2f}, {100 * self.high:+.2f}]"
        return f"{100 * self.mean:+.2f} %{ci}"


def paired_gain(x: np.ndarray, y: np.ndarray, *, level: float = LEVEL) -> Paired:
    """Paired gain of X over Y from objectives x [n] and y [n] of the same n piles."""
    from scipy import stats

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"paired objectives must be two [n] arrays, got {x.shape} and {y.shape}")
    n = len(x)
    if n == 0:
        return Paired(0, math.nan, math.nan, math.nan, 0, 0)
    g = (y - x) / y
    mean = float(g.mean())
    if n < 2:
        low = high = math.nan
    else:
        half = float(stats.t.ppf(0.5 + level / 2, n - 1) * g.std(ddof=1) / math.sqrt(n))
        low, high = mean - half, mean + half
    return Paired(n, mean, low, high, int((x < y).sum()), int((y < x).sum()))


def pair_up(xs: dict, ys: dict) -> tuple[np.ndarray, np.ndarray]:
    """The objectives of the piles both {pile: objective} maps hold, in pile order."""
    piles = sorted(set(xs) & set(ys), key=lambda p: (isinstance(p, str), p))
    return (np.array([xs[p] for p in piles], dtype=float),
            np.array([ys[p] for p in piles], dtype=float))
