"""Statistics of per-seed results, on the host in float64 (NumPy and the standard library).

- `summarise`: the mean over seeds and its 95% Student-t half-width, as every job reports it.
- `t_quantile_975`: the quantile `summarise` uses (a table, and a series beyond df 30).
- `t_cdf`, `t_quantile`: Student's t at any level, for `rbmtransfer.compare`'s paired test.

They serve reporting and never enter a compiled program, so no scipy is needed.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["summarise", "t_cdf", "t_quantile", "t_quantile_975"]


# Two-sided 95% Student-t quantiles t_{0.975, df} for df = 1..30 (standard table values,
# checked against scipy.stats.t.ppf in tests/test_stats.py).
_T975 = (12.706204736, 4.302652730, 3.182446305, 2.776445105, 2.570581836, 2.446911851,
         2.364624252, 2.306004135, 2.262157163, 2.228138852, 2.200985160, 2.178812830,
         2.160368656, 2.144786688, 2.131449546, 2.119905299, 2.109815578, 2.100922040,
         2.093024054, 2.085963447, 2.079613845, 2.073873068, 2.068657610, 2.063898562,
         2.059538553, 2.055529439, 2.051830516, 2.048407142, 2.045229642, 2.042272456)
_Z975 = 1.959963984540054


def t_quantile_975(df: int) -> float:
    """The 0.975 quantile of Student's t with `df` degrees of freedom (no scipy needed).

    A table for df <= 30; beyond, the Cornish-Fisher expansion of t in powers of 1/df around
    the normal quantile (four terms; absolute error below 1e-7 for df > 30).

    >>> round(t_quantile_975(9), 4)
    2.2622
    """
    if isinstance(df, bool) or not isinstance(df, (int, np.integer)) or df < 1:
        raise ValueError(f"df must be a positive integer, got {df!r}")
    if df <= len(_T975):
        return _T975[df - 1]
    z, d = _Z975, float(df)
    return (z + (z**3 + z) / (4 * d) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * d**2)
            + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * d**3)
            + (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / (92160 * d**4))


def summarise(x, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds and the half-width of its two-sided 95% Student-t interval.

    `ci95 = t_{0.975, n-1} * std(x, ddof=1) / sqrt(n)` with `n = x.shape[axis]`: the interval
    `mean +- ci95` covers the true mean 95% of the time when the per-seed values are i.i.d.
    normal (a fair approximation for means over seeds). With a single seed the interval is
    undefined and `ci95` is NaN. Computed in float64 on the host (it is for reporting).

    Args:
        x: per-seed values, e.g. `[n_seeds, ...]` from `run`.
        axis: the seed axis.

    Returns:
        `(mean, ci95)`, NumPy arrays of `x`'s shape without `axis` (0-d for a 1-d `x`).

    >>> mean, ci = summarise(np.array([1.0, 2.0, 3.0]))
    >>> float(mean), round(float(ci), 4)
    (2.0, 2.4841)
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0:
        raise ValueError("x must have a seed axis, got a scalar")
    if not -x.ndim <= axis < x.ndim:
        raise ValueError(f"axis must be in [{-x.ndim}, {x.ndim}) for x of shape {x.shape}, "
                         f"got {axis}")
    n = x.shape[axis]
    if n == 0:
        raise ValueError(f"x must hold at least one value along axis {axis}, got shape {x.shape}")
    mean = x.mean(axis=axis)
    if n == 1:
        return mean, np.full_like(mean, np.nan)
    sem = x.std(axis=axis, ddof=1) / math.sqrt(n)
    return mean, t_quantile_975(n - 1) * sem


def _betacf(a: float, b: float, x: float) -> float:
    # Continued fraction of the incomplete beta function (modified Lentz).
    tiny, qab, qap, qam = 1e-300, a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 1000):
        m2 = 2 * m
        for aa in (m * (b - m) * x / ((qam + m2) * (a + m2)),
                   -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))):
            d = 1.0 + aa * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + aa / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < 1e-15:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """The regularized incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                     + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def _check_df(df) -> float:
    if isinstance(df, bool) or not isinstance(df, (int, float, np.integer, np.floating)) \
            or not df > 0 or not math.isfinite(df):
        raise ValueError(f"df must be a positive number, got {df!r}")
    return float(df)


def _t_tail(t: float, df: float) -> float:
    """P(T > t) for t >= 0."""
    return 0.5 * _betainc(df / 2.0, 0.5, df / (df + t * t))


def t_cdf(t: float, df: float) -> float:
    """Student's t CDF P(T <= t) with `df` degrees of freedom.

    >>> round(t_cdf(2.2621571628, 9), 6)
    0.975
    """
    df = _check_df(df)
    tail = _t_tail(abs(float(t)), df)
    return 1.0 - tail if t >= 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The `p` quantile of Student's t with `df` degrees of freedom (bisection on `t_cdf`).

    >>> round(t_quantile(0.975, 9), 4), round(t_quantile(0.9995, 19), 4)
    (2.2622, 3.8834)
    """
    df = _check_df(df)
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must lie in (0, 1), got {p!r}")
    if p == 0.5:
        return 0.0
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    tail = 1.0 - p
    lo, hi = 0.0, 1.0
    while _t_tail(hi, df) > tail:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _t_tail(mid, df) > tail:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * hi:
            break
    return 0.5 * (lo + hi)
