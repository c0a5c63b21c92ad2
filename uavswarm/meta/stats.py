"""Statistics of the comparison over seeds: Student-t confidence intervals and t-tests.

Plain Python (no SciPy needed at run time): the Student-t CDF through the regularized
incomplete beta function (Lentz's continued fraction, as in *Numerical Recipes* §6.4), its
quantile by bisection on the CDF, the mean with its 95 % confidence interval over seeds, and
Welch's and the paired two-sided t-tests. The tests hold every function to hand-computed values
and to SciPy where it is installed.
"""

from __future__ import annotations

import math
from typing import Sequence

__all__ = ["t_cdf", "t_ppf", "mean_ci", "welch_t_test", "paired_t_test"]


def _check_df(df: float) -> float:
    if isinstance(df, bool) or not isinstance(df, (int, float)) or not df > 0 or math.isinf(df):
        raise ValueError(f"df={df!r} must be a finite number > 0")
    return float(df)


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 1000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """Regularized incomplete beta ``I_x(a, b)``."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """``P(T <= t)`` for Student's t with ``df`` degrees of freedom (non-integer ``df`` allowed).

    Args:
        t: the value.
        df: degrees of freedom, ``> 0`` (Welch's test gives fractional ones).

    Examples:
        >>> round(t_cdf(2.0, 5), 6)
        0.94903
        >>> t_cdf(0.0, 3)
        0.5
    """
    df = _check_df(df)
    if math.isnan(t):
        raise ValueError("t=nan has no CDF")
    if math.isinf(t):
        return 1.0 if t > 0 else 0.0
    x = df / (df + t * t)
    tail = 0.5 * _betainc(df / 2.0, 0.5, x)  # P(T > |t|)
    return 1.0 - tail if t > 0 else tail


def t_ppf(q: float, df: float) -> float:
    """The ``q`` quantile of Student's t with ``df`` degrees of freedom (inverse of :func:`t_cdf`).

    Args:
        q: probability in ``(0, 1)``.
        df: degrees of freedom, ``> 0``.

    Examples:
        >>> round(t_ppf(0.975, 4), 4)     # the 95 % two-sided quantile for five seeds
        2.7764
        >>> round(t_ppf(0.025, 4), 4)
        -2.7764
    """
    df = _check_df(df)
    if not 0.0 < q < 1.0:
        raise ValueError(f"q={q!r} must lie in (0, 1)")
    if q == 0.5:
        return 0.0
    if q < 0.5:
        return -t_ppf(1.0 - q, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < q:
        lo, hi = hi, hi * 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < q:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def _values(name: str, values: Sequence[float]) -> list[float]:
    out = [float(v) for v in values]
    if any(math.isnan(v) for v in out):
        raise ValueError(f"{name} holds NaN")
    return out


def _mean_var(x: list[float]) -> tuple[float, float]:
    n = len(x)
    mean = sum(x) / n
    var = sum((v - mean) ** 2 for v in x) / (n - 1) if n > 1 else 0.0
    return mean, var


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Mean over seeds and the half-width of its Student-t confidence interval.

    ``half = t_{(1+level)/2, n-1} · s / √n`` with the sample standard deviation ``s``
    (``n - 1`` in the denominator). One value has no interval: ``half`` is NaN.

    Args:
        values: one number per seed.
        level: confidence level in ``(0, 1)``.

    Returns:
        ``(mean, half)``: the interval is ``mean ± half``.

    Examples:
        >>> m, h = mean_ci([70.0, 80.0, 90.0, 60.0, 100.0])
        >>> m, round(h, 3)                 # 2.776 * 15.811 / sqrt(5)
        (80.0, 19.632)
    """
    x = _values("values", values)
    if not x:
        raise ValueError("values is empty: no mean")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level={level!r} must lie in (0, 1)")
    mean, var = _mean_var(x)
    if len(x) < 2:
        return mean, float("nan")
    return mean, t_ppf(0.5 + level / 2.0, len(x) - 1) * math.sqrt(var / len(x))


def _two_sided(t: float, df: float) -> float:
    return min(1.0, 2.0 * t_cdf(-abs(t), df))


def welch_t_test(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Welch's two-sided t-test of ``mean(a) == mean(b)`` (unequal variances).

    ``t = (ā − b̄) / √(s_a²/n_a + s_b²/n_b)`` with the Welch–Satterthwaite degrees of freedom.
    Both samples without spread (e.g. every seed at 0 % success in both arms) give ``t = 0``,
    ``p = 1`` for equal means and ``t = ±inf``, ``p = 0`` otherwise.

    Args:
        a, b: one number per seed of each arm (at least two each).

    Returns:
        ``(t, df, p)``.

    Examples:
        >>> t, df, p = welch_t_test([1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 8.0, 10.0])
        >>> round(t, 4), round(df, 3), round(p, 4)
        (-2.2514, 5.521, 0.0691)
    """
    x, y = _values("a", a), _values("b", b)
    if len(x) < 2 or len(y) < 2:
        raise ValueError(f"Welch's test needs at least two values per arm, got {len(x)} and {len(y)}")
    mx, vx = _mean_var(x)
    my, vy = _mean_var(y)
    se2 = vx / len(x) + vy / len(y)
    if se2 == 0.0:
        if mx == my:
            return 0.0, float(len(x) + len(y) - 2), 1.0
        return math.copysign(math.inf, mx - my), float(len(x) + len(y) - 2), 0.0
    t = (mx - my) / math.sqrt(se2)
    den = (vx / len(x)) ** 2 / (len(x) - 1) + (vy / len(y)) ** 2 / (len(y) - 1)
    df = se2 * se2 / den
    return t, df, _two_sided(t, df)


def paired_t_test(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Two-sided paired t-test of ``mean(a - b) == 0`` (seed i of ``a`` paired with seed i of ``b``).

    Differences without spread give ``p = 1`` when they are all zero and ``p = 0`` otherwise.

    Args:
        a, b: one number per seed, in the same seed order, at least two pairs.

    Returns:
        ``(t, df, p)`` with ``df = n - 1``.

    Examples:
        >>> t, df, p = paired_t_test([3.0, 5.0, 4.0, 6.0], [1.0, 2.0, 3.0, 3.0])
        >>> round(t, 4), df, round(p, 4)
        (4.7001, 3.0, 0.0182)
    """
    x, y = _values("a", a), _values("b", b)
    if len(x) != len(y):
        raise ValueError(f"a paired test needs as many values in a as in b, got {len(x)} and {len(y)}")
    if len(x) < 2:
        raise ValueError(f"a paired test needs at least two pairs, got {len(x)}")
    d = [u - v for u, v in zip(x, y)]
    md, vd = _mean_var(d)
    df = float(len(d) - 1)
    if vd == 0.0:
        return (0.0, df, 1.0) if md == 0.0 else (math.copysign(math.inf, md), df, 0.0)
    t = md / math.sqrt(vd / len(d))
    return t, df, _two_sided(t, df)
