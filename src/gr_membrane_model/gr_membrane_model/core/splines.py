"""Fast scalar evaluation of scipy piecewise polynomials, for the integrators' inner loops."""
from __future__ import annotations

from bisect import bisect_right
from typing import Callable


def scalar_ppoly(pp) -> Callable[[float], float]:
    """Pure-float evaluation of a scipy PPoly/CubicSpline (no numpy overhead per call)."""
    x = pp.x.tolist()
    c = pp.c.T.tolist()                      # per interval: highest power first
    last = len(x) - 2

    def f(r: float) -> float:
        i = min(max(bisect_right(x, r) - 1, 0), last)
        h = r - x[i]
        acc = 0.0
        for ci in c[i]:
            acc = acc * h + ci
        return acc
    return f
