"""Summary statistics of per-episode scores: mean, standard error and a Student-t 95 % interval.

Written here rather than imported from scipy because scipy is not a core dependency and the
evaluation summary must be identical wherever it runs. The Student-t distribution function for an
integer number of degrees of freedom has a closed form (Abramowitz & Stegun 26.7.3-26.7.4), which is
inverted by bisection.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def student_t_cdf(t: float, df: int) -> float:
    """P(T <= t) for Student's t with an integer number of degrees of freedom ``df >= 1``."""
    if df < 1 or int(df) != df:
        raise ValueError(f"df must be a positive integer, got {df!r}")
    df = int(df)
    theta = math.atan2(t, math.sqrt(df))
    s, c = math.sin(theta), math.cos(theta)
    # A(t|df) = P(|T| <= |t|) as a finite trigonometric series (odd and even df differ).
    if df % 2 == 1:
        total, term = 0.0, c
        if df > 1:
            total = term
            for k in range(3, df, 2):
                term *= c * c * (k - 1) / k
                total += term
        a = (2.0 / math.pi) * (theta + s * total) if df > 1 else (2.0 / math.pi) * theta
    else:
        total, term = 1.0, 1.0
        for k in range(2, df, 2):
            term *= c * c * (k - 1) / k
            total += term
        a = s * total
    # a is signed with t (theta and s carry the sign), so the cdf is (1 + a) / 2.
    return 0.5 * (1.0 + a)


def student_t_quantile(p: float, df: int) -> float:
    """Inverse of :func:`student_t_cdf` (e.g. ``p=0.975`` gives the two-sided 95 % critical value)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p!r}")
    if p == 0.5:
        return 0.0
    sign = 1.0 if p > 0.5 else -1.0
    q = p if p > 0.5 else 1.0 - p
    lo, hi = 0.0, 1.0
    while student_t_cdf(hi, df) < q:  # bracket: df=1, p=0.9995 needs ~636
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if student_t_cdf(mid, df) < q:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, hi):
            break
    return sign * 0.5 * (lo + hi)


def summarize_scores(scores: Sequence[float] | np.ndarray, confidence: float = 0.95) -> dict[str, float]:
    """Mean, sample standard deviation, standard error and the t-based confidence interval of ``scores``.

    With a single episode the spread is unknown: std, stderr and the interval half-width are NaN
    rather than a misleading zero.
    """
    x = np.asarray(scores, dtype=np.float64).reshape(-1)
    n = int(x.size)
    if n == 0:
        raise ValueError("summarize_scores needs at least one score, got none")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    mean = float(x.mean())
    if n > 1:
        std = float(x.std(ddof=1))
        stderr = std / math.sqrt(n)
        half = student_t_quantile(0.5 + confidence / 2.0, n - 1) * stderr
    else:
        std = stderr = half = float("nan")
    return {
        "mean": mean,
        "std": std,
        "stderr": stderr,
        "ci_low": mean - half,
        "ci_high": mean + half,
        "ci_halfwidth": half,
        "n": float(n),
    }
