"""Small statistics for experiment reports: Welch's two-sample t-test, the paired
t-test, Spearman's rank correlation, the Mann-Whitney U test and the temporal drift
of a sequence of skeleton estimates.

NumPy float64 only (no SciPy at run time); the tests check them against
``scipy.stats.ttest_ind(equal_var=False)``, ``ttest_rel``, ``spearmanr`` and
``mannwhitneyu(method="asymptotic")``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class WelchResult(NamedTuple):
    """t statistic, degrees of freedom (Welch-Satterthwaite for `welch_t_test`, n - 1
    for `paired_t_test`) and two-sided p-value."""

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


def _samples(a, b, least: int, paired: bool) -> tuple[np.ndarray, np.ndarray]:
    """a and b as flat float64 arrays, each finite with at least ``least`` values (and
    of one size when ``paired``); ValueError naming the sample otherwise."""
    out = []
    for name, v in (("a", a), ("b", b)):
        s = np.asarray(v, np.float64).ravel()
        if not np.all(np.isfinite(s)):
            raise ValueError(f"sample {name} has non-finite values")
        if s.size < least:
            raise ValueError(f"sample {name} needs at least {least} values, got {s.size}")
        out.append(s)
    if paired and out[0].size != out[1].size:
        raise ValueError(f"paired samples need the same size, got {out[0].size} and {out[1].size}")
    return out[0], out[1]


def _two_sided_t(t: float, df: float) -> float:
    """Two-sided p-value of Student's t with ``df`` degrees of freedom."""
    return min(1.0, regularized_beta(df / 2.0, 0.5, df / (df + t * t)))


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
    x, y = _samples(a, b, 2, paired=False)
    va, vb = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    se2 = va + vb
    if se2 == 0.0:
        return WelchResult(math.nan, math.nan, math.nan)
    t = float((x.mean() - y.mean()) / math.sqrt(se2))
    df = float(se2**2 / (va**2 / (x.size - 1) + vb**2 / (y.size - 1)))
    return WelchResult(t, df, _two_sided_t(t, df))


def paired_t_test(a: np.ndarray, b: np.ndarray) -> WelchResult:
    """Two-sided paired t-test of a zero mean difference a - b, for samples a (n,) and
    b (n,) taken in pairs (e.g. two methods on the same trial starts).

    Raises ValueError on samples of different sizes, fewer than 2 pairs or non-finite
    values. When every difference is the same the test is undefined: t and p are NaN.

    Example:
        >>> r = paired_t_test(np.array([1.0, 2.0, 3.0]), np.array([1.5, 2.1, 3.9]))
        >>> round(r.p, 3)
        0.163
    """
    x, y = _samples(a, b, 2, paired=True)
    d = x - y
    se = math.sqrt(d.var(ddof=1) / d.size)
    if se == 0.0:
        return WelchResult(math.nan, math.nan, math.nan)
    t, df = float(d.mean() / se), float(d.size - 1)
    return WelchResult(t, df, _two_sided_t(t, df))


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties given the mean of the ranks they span."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(x.size)
    ranks[order] = np.arange(1, x.size + 1)
    xs = np.sort(x)
    for v in np.unique(xs[1:][np.diff(xs) == 0]):  # each value that occurs more than once
        ranks[x == v] = ranks[x == v].mean()
    return ranks


def spearman_rho(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Spearman's rank correlation of paired samples a (n,) and b (n,), and its
    two-sided p-value by the t approximation (n - 2 degrees of freedom).

    Raises ValueError on samples of different sizes, fewer than 3 pairs or non-finite
    values. A sample whose values are all equal has no ranks to correlate: NaN, NaN.

    Example:
        >>> rho, p = spearman_rho(np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 1.0, 4.0, 3.0]))
        >>> round(rho, 2)
        0.6
    """
    x, y = _samples(a, b, 3, paired=True)
    rx, ry = _ranks(x) - (x.size + 1) / 2, _ranks(y) - (y.size + 1) / 2
    den = math.sqrt(float(np.sum(rx * rx) * np.sum(ry * ry)))
    if den == 0.0:
        return math.nan, math.nan
    rho = float(np.clip(np.sum(rx * ry) / den, -1.0, 1.0))
    df = x.size - 2.0
    if abs(rho) == 1.0:
        return rho, 0.0
    return rho, _two_sided_t(rho * math.sqrt(df / (1.0 - rho * rho)), df)


def mann_whitney_u(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Mann-Whitney U of sample a (n,) against b (m,) (U counts the pairs where a's
    value is the larger, ties a half) and its two-sided p-value by the normal
    approximation, with the tie and continuity corrections: do the two samples come
    from one distribution? Raises ValueError on an empty or non-finite sample. Samples
    whose values are all equal: U, NaN.

    Example:
        >>> u, p = mann_whitney_u(np.arange(10.0), np.arange(10.0) + 5)
        >>> u, round(p, 3)
        (12.5, 0.005)
    """
    x, y = _samples(a, b, 1, paired=False)
    n, m = x.size, y.size
    ranks = _ranks(np.concatenate([x, y]))
    u = float(np.sum(ranks[:n]) - n * (n + 1) / 2)
    _, counts = np.unique(np.concatenate([x, y]), return_counts=True)
    total = n + m
    var = n * m / 12.0 * ((total + 1) - np.sum(counts**3 - counts) / (total * (total - 1)))
    if var <= 0:
        return u, math.nan
    z = (abs(u - n * m / 2.0) - 0.5) / math.sqrt(var)
    return u, min(1.0, math.erfc(max(z, 0.0) / math.sqrt(2.0)))


def _rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation R (3, 3) and translation t with dst ~ src @ R.T + t."""
    cs, cd = src.mean(0), dst.mean(0)
    u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return R, cd - cs @ R.T


def temporal_drift(skeletons: np.ndarray) -> dict[str, np.ndarray]:
    """Frame-to-frame repeatability of skeleton estimates of a static garment.

    Args:
        skeletons: (F, V, 3) estimates of F frames (m), F >= 2.

    Returns:
        per-frame arrays (F,): ``vertex_rmse`` RMS distance of the frame's vertices to
        the mean skeleton (m); ``rotation`` the angle (rad) and ``translation`` the
        length (m) of the rigid motion (3D Kabsch) from the frame to the mean skeleton,
        measured as the displacement of the frame's centroid.
    """
    x = np.asarray(skeletons, np.float64)
    if x.ndim != 3 or x.shape[2] != 3 or x.shape[0] < 2 or x.shape[1] < 3:
        raise ValueError(f"skeletons must have shape (F>=2, V>=3, 3), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("skeletons have non-finite values")
    mean = x.mean(0)
    rmse = np.sqrt(np.mean(np.sum((x - mean) ** 2, -1), -1))
    rot, trans = np.empty(len(x)), np.empty(len(x))
    for f, frame in enumerate(x):
        R, t = _rigid_fit(frame, mean)
        rot[f] = np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
        trans[f] = np.linalg.norm(t + frame.mean(0) @ R.T - frame.mean(0))
    return {"vertex_rmse": rmse, "rotation": rot, "translation": trans}
