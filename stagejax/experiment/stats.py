"""Binomial intervals shared by the report's tables and its figures (its own module so that
`plots` needs nothing from `report`: the report imports the plots, never the reverse), and
Student's t for the paired t interval over runs (pure Python: the report needs no scipy)."""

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


def student_t_cdf(t: float, df: int) -> float:
    """P(T <= t) for Student's t with integer df >= 1, from the closed forms for integer df
    (Abramowitz & Stegun 26.7.3-4): with theta = atan(t / sqrt(df)), P(|T| < t) is
    (2/pi) (theta + sin theta (cos theta + 2/3 cos^3 theta + ...)) for odd df and
    sin theta (1 + 1/2 cos^2 theta + 3/8 cos^4 theta + ...) for even df."""
    if int(df) != df or df < 1:
        raise ValueError(f"student_t_cdf: df must be a positive integer, got {df}")
    df = int(df)
    if math.isinf(t):
        return 1.0 if t > 0 else 0.0
    theta = math.atan(t / math.sqrt(df))
    s, c = math.sin(theta), math.cos(theta)
    c2 = c * c
    if df % 2:
        term = total = c
        for k in range(1, (df - 1) // 2):
            term *= 2 * k / (2 * k + 1) * c2
            total += term
        a = 2 / math.pi * (theta + (s * total if df > 1 else 0.0))
    else:
        term = total = 1.0
        for k in range(1, df // 2):
            term *= (2 * k - 1) / (2 * k) * c2
            total += term
        a = s * total
    return 0.5 + 0.5 * a  # a = P(|T| < t), odd in t


def student_t_quantile(p: float, df: int) -> float:
    """The p quantile of Student's t with integer df >= 1 (bisection on `student_t_cdf` to
    float precision): t_{0.975, 2} = 4.303, the two-sided 95% value for three paired runs."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"student_t_quantile: p must be in (0, 1), got {p}")
    if p < 0.5:
        return -student_t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while student_t_cdf(hi, df) < p:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if student_t_cdf(mid, df) < p else (lo, mid)
    return 0.5 * (lo + hi)


def paired_t_interval(diffs, level: float = 0.95) -> tuple[float, float]:
    """The paired t interval of the mean of R per-run differences: mean -+ t_{(1+level)/2,
    R-1} * sd / sqrt(R) (sample sd, ddof 1); (nan, nan) for fewer than two. It assumes the
    per-run differences are normal; with R = 3 (the study's) t is 4.30, not 1.96."""
    x = [float(v) for v in diffs]
    n = len(x)
    if n < 2 or not all(math.isfinite(v) for v in x):
        return math.nan, math.nan
    mean = sum(x) / n
    sd = math.sqrt(sum((v - mean) ** 2 for v in x) / (n - 1))
    half = student_t_quantile(0.5 + level / 2, n - 1) * sd / math.sqrt(n)
    return mean - half, mean + half
