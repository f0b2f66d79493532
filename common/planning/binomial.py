"""Exact (Clopper-Pearson) one-sided binomial bounds and the verdict of a rate against a bound.

A Monte Carlo count ``k`` of ``n`` runs says something about a probability ``p`` only through
such bounds: ``p <= upper(k, n)`` and ``p >= lower(k, n)`` each hold with 95 % confidence.
:func:`verdict` compares them with the bound a theory promises (2 eps per pair and step):

* ``"consistent"``: the 95 % upper bound is at most the promised bound;
* ``"above"``: the 95 % lower bound exceeds it (the rate is above the bound);
* ``"undecided"``: neither -- too few runs to tell.

The regularised incomplete beta function is evaluated by its continued fraction (modified
Lentz), in log space, so that ``n = 10^6`` and more is exact to ~1e-12 relative.
"""

from __future__ import annotations

import math
from functools import lru_cache

VERDICTS = ("consistent", "above", "undecided")
VERDICT_TEXT = {
    "consistent": "consistent with the bound",
    "above": "ABOVE the bound",
    "undecided": "too few runs to tell",
}


def _betacf(a: float, b: float, x: float) -> float:
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 100_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c if abs(1.0 + aa / c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c if abs(1.0 + aa / c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function I_x(a, b), a, b > 0, 0 <= x <= 1."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = (math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(log_front) * _betacf(a, b, x) / a
    return 1.0 - math.exp(log_front) * _betacf(b, a, 1.0 - x) / b


def _solve(f, target: float, lo: float, hi: float) -> float:
    """x in [lo, hi] with f(x) = target, f increasing (bisection to ~1e-15 relative)."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if f(mid) < target:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    return hi


@lru_cache(maxsize=4096)
def upper_bound(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper bound on p from k successes in n trials."""
    _check(k, n)
    if k >= n:
        return 1.0
    if k == 0:
        return -math.expm1(math.log(1.0 - confidence) / n)  # 1 - (1 - c)^(1/n)
    # p_u: P(X <= k; p_u) = 1 - c, i.e. I_{p_u}(k + 1, n - k) = c
    return _solve(lambda p: betainc(k + 1, n - k, p), confidence, k / n, 1.0)


@lru_cache(maxsize=4096)
def lower_bound(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson lower bound on p from k successes in n trials."""
    _check(k, n)
    if k == 0:
        return 0.0
    if k >= n:
        return math.exp(math.log(1.0 - confidence) / n)  # (1 - c)^(1/n)
    # p_l: P(X >= k; p_l) = 1 - c, i.e. I_{p_l}(k, n - k + 1) = 1 - c
    return _solve(lambda p: betainc(k, n - k + 1, p), 1.0 - confidence, 0.0, k / n)


def _check(k: int, n: int) -> None:
    if isinstance(k, bool) or isinstance(n, bool) or not 0 <= int(k) <= int(n) or int(n) < 1:
        raise ValueError(f"binomial bound needs 0 <= k <= n, n >= 1; got k={k!r}, n={n!r}")


def verdict(k: int, n: int, bound: float, confidence: float = 0.95) -> str:
    """``"consistent"``, ``"above"`` or ``"undecided"`` for the rate k/n against ``bound``."""
    if upper_bound(int(k), int(n), confidence) <= bound:
        return "consistent"
    if lower_bound(int(k), int(n), confidence) > bound:
        return "above"
    return "undecided"


def runs_needed(bound: float, confidence: float = 0.95) -> int:
    """Fewest runs whose zero count gives an upper bound <= ``bound``: ceil(log(1-c) / log(1-bound))."""
    return int(math.ceil(math.log(1.0 - confidence) / math.log1p(-bound)))
