"""A figure per metric: the estimate of each group of cells with its 95 % interval.

A group is one combination of the cell parameters that vary in the study other than the seed
(:meth:`atm4d.study.spec.Study.varied`); its seeds are the replicates. A proportion
(``column=value``) counts the group's rows and gets a Wilson score interval; a mean pools the
numbers of the group's rows and gets a bootstrap interval that resamples whole cells, as the
rows of one cell (its UAVs) are not independent of each other.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Any, Mapping, Sequence

from atm4d.study.spec import PROPORTION, Metric

LEVEL = 0.95


@dataclass(frozen=True)
class GroupEstimate:
    """One group of one metric: its label, the rows counted, the estimate and its interval."""

    label: str
    n_rows: int
    estimate: float
    low: float
    high: float


def wilson_interval(successes: int, n: int, level: float = LEVEL) -> tuple[float, float]:
    """Wilson score interval of a proportion ``successes / n`` (NaNs for ``n == 0``)."""
    if n == 0:
        return (math.nan, math.nan)
    z = NormalDist().inv_cdf(0.5 + level / 2.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def _number(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def group_label(row: Mapping[str, Any], varied: Sequence[str]) -> str:
    """The values of the ``varied`` columns (with their names when several vary)."""
    if len(varied) == 1:
        return str(row.get(varied[0]))
    return ", ".join(f"{c.removeprefix('set.')}={row.get(c)}" for c in varied) if varied else "all cells"


def estimates(metric: Metric, rows: Sequence[Mapping[str, Any]], varied: Sequence[str]) -> list[GroupEstimate]:
    """The metric's estimate per group, groups in the order they first appear in ``rows``; a group
    whose rows have no value of the column is left out."""
    from atm4d.reproduce.stats import cluster_bootstrap_ci

    groups: dict[str, list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(group_label(r, varied), []).append(r)
    out = []
    for label, members in groups.items():
        if metric.kind == PROPORTION:
            values = [r[metric.column] for r in members if r.get(metric.column) is not None]
            if not values:
                continue
            hits = sum(1 for v in values if str(v) == metric.equals)
            lo, hi = wilson_interval(hits, len(values))
            out.append(GroupEstimate(label, len(values), hits / len(values), lo, hi))
        else:
            by_cell: dict[str, list[float]] = {}
            for r in members:
                x = _number(r.get(metric.column))
                if x is not None:
                    by_cell.setdefault(str(r["cell"]), []).append(x)
            n = sum(len(v) for v in by_cell.values())
            if not n:
                continue
            lo, hi = cluster_bootstrap_ci(list(by_cell.values()), level=LEVEL)
            out.append(GroupEstimate(label, n, sum(sum(v) for v in by_cell.values()) / n, lo, hi))
    return out


def figure_path(out: Path, metric: Metric) -> Path:
    """``OUT/fig_<metric>.png``, the metric's name in characters safe in a file name."""
    return out / f"fig_{re.sub(r'[^A-Za-z0-9_.-]+', '_', metric.name)}.png"


def plot_metric(metric: Metric, groups: Sequence[GroupEstimate], path: Path, *, title: str, xlabel: str) -> Path:
    from atm4d.common.outputs.plots import plot_intervals

    what = f"share of rows with {metric.name}" if metric.kind == PROPORTION else f"mean {metric.column}"
    return plot_intervals([g.label for g in groups], [g.estimate for g in groups], [(g.low, g.high) for g in groups],
                          path, what, xlabel=xlabel, title=title,
                          estimate_label="share" if metric.kind == PROPORTION else "mean",
                          interval_label=f"{LEVEL * 100:g} % {'Wilson' if metric.kind == PROPORTION else 'bootstrap'} interval")
