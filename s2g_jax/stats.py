"""Small statistics for experiment reports: Welch's two-sample t-test.

NumPy float64 only (no SciPy at run time); the tests check it against
``scipy.stats.ttest_ind(equal_var=False)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class WelchResult(NamedTuple):
    """t statistic, Welch-Satterthwaite degrees of freedom and two-sided p-value."""

    t: float
    df: float
    p: float


def _betacf(a: float, b: float, x: float, max_iter: int = 300, tol: float = 1e-15) -> float:
    # Continued fraction of the incomplete beta function (modified Lentz method).
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, max_iter + 1):
        m2 = 2 * m
        for num in (
            m * (b - m) * x / ((qam + m2) * (a + m2)),
            -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2)),
        ):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < tol:
            break
    return h


def regularized_beta(a: float, b: float, x: float) -> float:
    """I_x(a, b), the regularized incomplete beta function, for a, b > 0 and x in [0, 1]."""
    if not (a > 0 and b > 0) or not 0.0 <= x <= 1.0:
        raise ValueError(f"need a, b > 0 and 0 <= x <= 1, got a={a}, b={b}, x={x}")
    if x in (0.0, 1.0):
        return x
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _betacf(a, b, x) / a
    return 1.0 - math.exp(log_front) * _betacf(b, a, 1.0 - x) / b


def welch_t_test(a: np.ndarray, b: np.ndarray) -> WelchResult:
    """Two-sided Welch t-test of equal means for samples a (n,) and b (m,).

    Raises ValueError if a sample has fewer than 2 finite values; non-finite values
    are an error too (a failed trial must be dealt with before testing). When both
    samples have zero variance the test is undefined: t and p are NaN.

    Example:
        >>> r = welch_t_test(np.array([1.0, 2.0, 3.0]), np.array([2.0, 3.0, 4.5]))
        >>> round(r.p, 3)
        0.28
    """
    x = np.asarray(a, np.float64).ravel()
    y = np.asarray(b, np.float64).ravel()
    for name, s in (("a", x), ("b", y)):
        if not np.all(np.isfinite(s)):
            raise ValueError(f"sample {name} has non-finite values")
        if s.size < 2:
            raise ValueError(f"sample {name} needs at least 2 values, got {s.size}")
    va, vb = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    se2 = va + vb
    if se2 == 0.0:
        return WelchResult(math.nan, math.nan, math.nan)
    t = float((x.mean() - y.mean()) / math.sqrt(se2))
    df = float(se2**2 / (va**2 / (x.size - 1) + vb**2 / (y.size - 1)))
    p = regularized_beta(df / 2.0, 0.5, df / (df + t * t))
    return WelchResult(t, df, min(1.0, p))
