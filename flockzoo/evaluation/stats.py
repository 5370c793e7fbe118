"""Confidence intervals over seeds, without a scipy dependency.

A sweep cell runs a few seeds; each seed's value is the mean over its episodes, and the seeds
are treated as independent draws. The 95% interval of their mean is the Student t-interval
`mean +- t_{0.975, m-1} * s / sqrt(m)` (s the sample standard deviation of the m seed
values). With one seed there is no spread to estimate, so the half-width is NaN, never 0.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

# t_{0.975, df} for df = 1..30 (standard tables, 4 decimals)
_T975 = (
    12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281,
    2.2010, 2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860,
    2.0796, 2.0739, 2.0687, 2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423,
)  # fmt: skip
_Z975 = 1.959963984540054


def t_critical(df: int) -> float:
    """Two-sided 95% Student t critical value t_{0.975, df} (df >= 1).

    Exact table values up to 30 degrees of freedom; beyond, the Cornish-Fisher expansion
    around the normal quantile, accurate to better than 1e-4 there.
    """
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {df}")
    if df <= len(_T975):
        return _T975[df - 1]
    z, v = _Z975, float(df)
    return (
        z
        + (z**3 + z) / (4 * v)
        + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * v**2)
        + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * v**3)
    )


def mean_ci95(values: Iterable[float]) -> tuple[float, float, int]:
    """(mean, 95% half-width, m) over the finite values; NaN mean if none, NaN width if m < 2."""
    finite = [float(x) for x in values if math.isfinite(float(x))]
    m = len(finite)
    if m == 0:
        return math.nan, math.nan, 0
    mean = math.fsum(finite) / m
    if m < 2:
        return mean, math.nan, 1
    var = math.fsum((x - mean) ** 2 for x in finite) / (m - 1)
    return mean, t_critical(m - 1) * math.sqrt(var / m), m
