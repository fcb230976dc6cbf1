"""Binomial intervals shared by the report's tables and its figures (its own module so that
`plots` needs nothing from `report`: the report imports the plots, never the reverse)."""

from __future__ import annotations

import math

Z95 = 1.959963984540054  # standard normal 97.5% quantile


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials, as fractions in [0, 1]."""
    if n <= 0:
        return math.nan, math.nan
    p = k / n
    denom = 1.0 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, center - half)  # exact ends: no 1 - 1e-16
    hi = 1.0 if k == n else min(1.0, center + half)
    return lo, hi
