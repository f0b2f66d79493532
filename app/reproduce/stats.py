"""Statistics of the summaries: bootstrap confidence intervals, empirical CDF, peaks of an
empirical PDF."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from atm4d.reproduce.paper import N_BOOT


def bootstrap_ci(values: Sequence[float], *, n_boot: int = N_BOOT, seed: int = 0,
                 level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean (seeded, so reproducible)."""
    v = np.asarray(list(values), dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (math.nan, math.nan)
    if v.size == 1 or np.all(v == v[0]):
        return (float(v[0]), float(v[0])) if v.size == 1 else (float(v.mean()), float(v.mean()))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n_boot, v.size))].mean(axis=1)
    a = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(means, [a, 100.0 - a])
    return (float(lo), float(hi))


def cluster_bootstrap_ci(groups: Sequence[Sequence[float]], *, n_boot: int = N_BOOT, seed: int = 0,
                         level: float = 0.95) -> tuple[float, float]:
    """Bootstrap CI of the pooled mean, resampling whole groups (one group = one simulation)."""
    groups = [np.asarray(g, dtype=float) for g in groups if len(g)]
    if not groups:
        return (math.nan, math.nan)
    sums = np.array([g.sum() for g in groups])
    counts = np.array([g.size for g in groups], dtype=float)
    if len(groups) == 1:
        m = float(sums[0] / counts[0])
        return (m, m)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(groups), size=(n_boot, len(groups)))
    means = sums[idx].sum(axis=1) / counts[idx].sum(axis=1)
    a = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(means, [a, 100.0 - a])
    return (float(lo), float(hi))


def empirical_cdf(values: Sequence[int], support: Sequence[int]) -> list[float]:
    """P(X <= n) for each n of ``support`` (right-continuous; ends at 1 when max(values) <= max(support))."""
    vals = list(values)
    if not vals:
        return [math.nan for _ in support]
    return [sum(1 for v in vals if v <= n) / len(vals) for n in support]


def pdf_peaks(samples: Sequence[float], *, bin_m: float = 0.25, top: int = 2, min_sep_m: float = 1.5) -> list[float]:
    """Modes of an empirical PDF: local maxima of a 5-bin moving average, highest first, then sorted."""
    v = np.asarray(samples, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size < 10:
        return []
    edges = np.arange(math.floor(v.min()), math.ceil(v.max()) + 2 * bin_m, bin_m)
    hist, _ = np.histogram(v, bins=edges, density=True)
    smooth = np.convolve(hist, np.ones(5) / 5.0, mode="same")
    centres = 0.5 * (edges[:-1] + edges[1:])
    cand = [i for i in range(1, len(smooth) - 1)
            if smooth[i] >= smooth[i - 1] and smooth[i] > smooth[i + 1] and smooth[i] > 0.05 * smooth.max()]
    cand.sort(key=lambda i: -smooth[i])
    chosen: list[float] = []
    for i in cand:
        if all(abs(centres[i] - c) >= min_sep_m for c in chosen):
            chosen.append(float(centres[i]))
        if len(chosen) == top:
            break
    return sorted(chosen)
