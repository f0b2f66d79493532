"""Matplotlib figures of the paper (Fig. 3-6 style), drawn on the Agg backend.

Each function builds its own :class:`matplotlib.figure.Figure` (no ``pyplot``, so no global
figure state and no GUI backend), saves it to ``path`` and returns the path. The format follows
the file suffix (``.png``, ``.pdf``, ``.svg``: :data:`atm4d.common.choices.FIGURE_FORMATS`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from atm4d.common.choices import figure_format
from atm4d.common.errors import ConfigError
from atm4d.common.outputs.records import UAV_COLORS, PlanRecord

__all__ = [
    "plot_trajectories_3d",
    "plot_min_distance_pdf",
    "plot_cdf",
    "plot_band",
    "band_stats",
    "plot_intervals",
    "cube_axes",
    "save_figure",
]

DPI = 150


def cube_axes(ax, h: float) -> None:
    """A 3-D axes over the airspace cube [-h, h]^3, equal scales, axes labelled in metres."""
    ax.set_xlim(-h, h)
    ax.set_ylim(-h, h)
    ax.set_zlim(-h, h)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")


def _color(i: int) -> tuple[float, float, float]:
    r, g, b = UAV_COLORS[i % len(UAV_COLORS)]
    return (r / 255.0, g / 255.0, b / 255.0)


def _new_figure(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = DPI) -> Path:
    """Write ``fig`` to ``path`` in the format of its suffix (:func:`atm4d.common.choices.figure_format`)."""
    figure_format(str(path))  # a one-line ConfigError, not matplotlib's traceback
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, bbox_inches="tight")
    return out


def _plan_fields(plan: Any) -> tuple[str, np.ndarray, np.ndarray, np.ndarray, int, float | None]:
    """(id, means (T+1,3), start (3,), target (3,), arrival_step, target_edge_m or None)."""
    if isinstance(plan, PlanRecord):
        return plan.uav_id, plan.means_array, np.asarray(plan.start_m), np.asarray(plan.target_m), \
            plan.arrival_step, plan.target_edge_m
    if hasattr(plan, "positions_m") and hasattr(plan, "target_m"):  # atm4d.common.types.UavPlan
        pos = np.asarray(plan.positions_m, dtype=float)
        return plan.uav_id, pos, np.asarray(plan.start_state[:3], dtype=float), \
            np.asarray(plan.target_m, dtype=float), int(plan.arrival_step), None
    raise ConfigError(f"cannot plot a {type(plan).__name__}: need a UavPlan or a PlanRecord")


def _cube_edges(center: np.ndarray, edge: float) -> list[np.ndarray]:
    h = 0.5 * edge
    corners = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)]) + center
    segs = []
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(np.abs(corners[i] - corners[j]) > 1e-12) == 1:
                segs.append(corners[[i, j]])
    return segs


def plot_trajectories_3d(
    plans: Sequence[Any],
    airspace_edge_m: float,
    path: str | os.PathLike,
    title: str = "",
    *,
    target_edge_m: float = 2.0,
    until_arrival: bool = False,
    labels: Sequence[str] | None = None,
    elev: float = 25.0,
    azim: float = -60.0,
) -> Path:
    """Expected positions of each UAV at every step, as in the paper's Fig. 3.

    One colour per UAV; dot size grows with time; the start is a black-edged square, the target
    cube a wireframe. ``plans`` are :class:`~atm4d.common.types.UavPlan` or
    :class:`~atm4d.common.outputs.records.PlanRecord` objects (a record's own ``target_edge_m`` wins over
    the argument). ``until_arrival`` drops the dots after each UAV's arrival step.
    """
    if not math.isfinite(airspace_edge_m) or airspace_edge_m <= 0:
        raise ConfigError(f"airspace_edge_m must be > 0, got {airspace_edge_m!r}")
    fig = _new_figure((6.4, 5.6))
    ax = fig.add_subplot(projection="3d")
    h = 0.5 * airspace_edge_m
    for seg in _cube_edges(np.zeros(3), airspace_edge_m):
        ax.plot(*seg.T, color="0.8", linewidth=0.6, zorder=0)
    horizon = max((_plan_fields(p)[1].shape[0] - 1 for p in plans), default=1) or 1
    handles = []
    for i, plan in enumerate(plans):
        uav, mu, start, target, arrival, edge = _plan_fields(plan)
        name = labels[i] if labels is not None else f"UAV {uav}"
        c = _color(i)
        n = arrival + 1 if until_arrival else mu.shape[0]
        steps = np.arange(n)
        sizes = 4.0 + 40.0 * steps / horizon
        ax.plot(*mu[:n].T, color=c, linewidth=0.7, alpha=0.6)
        ax.scatter(*mu[:n].T, s=sizes, color=c, depthshade=False)
        handles.append(Line2D([], [], color=c, marker="o", linewidth=0.7, markersize=5, label=name))
        ax.scatter(*start, s=60, marker="s", facecolor=c, edgecolor="k", depthshade=False)
        for seg in _cube_edges(target, edge if edge is not None else target_edge_m):
            ax.plot(*seg.T, color=c, linewidth=1.0)
    cube_axes(ax, h)
    ax.view_init(elev=elev, azim=azim)
    if title:
        ax.set_title(title)
    if handles:
        handles.append(Line2D([], [], linestyle="", marker="s", markerfacecolor="w", markeredgecolor="k",
                              markersize=6, label="start"))
        handles.append(Line2D([], [], linestyle="", marker="s", markerfacecolor="none", markeredgecolor="0.3",
                              markersize=9, label="target cube"))
        ax.legend(handles=handles, loc="upper left", fontsize="small")
    return save_figure(fig, path)


def plot_min_distance_pdf(
    min_distances: Sequence[float] | np.ndarray | Mapping[str, Sequence[float]],
    d_min: float | Sequence[float] | np.ndarray,
    path: str | os.PathLike,
    *,
    bins: int | str = 100,
    title: str = "",
    xlabel: str = "minimum inter-UAV distance [m]",
) -> Path:
    """Empirical PDF of the minimum inter-UAV distance, as in the paper's Fig. 4.

    ``min_distances`` is one array (e.g. every pair's minimum over every Monte Carlo run,
    pooled) or a mapping label -> array (one curve per pair). ``d_min`` is drawn as a red
    dashed line; the legend gives the sample minimum and the fraction of samples below d_min.
    Where the pairs' d_min differ (vehicles of different sizes), ``min_distances`` is the
    (runs, pairs) array of a Monte Carlo result and ``d_min`` one value per pair: each sample
    is counted against its own pair's, and each distinct value is drawn.
    """
    d_arr = np.asarray(d_min, dtype=float).ravel()
    if d_arr.size == 0 or not np.all(np.isfinite(d_arr)):
        raise ConfigError(f"plot_min_distance_pdf needs a finite d_min, got {d_min!r}")
    series: dict[str, np.ndarray]
    if d_arr.size > 1:
        raw = None if isinstance(min_distances, Mapping) else np.asarray(min_distances, dtype=float)
        if raw is None or raw.ndim != 2 or raw.shape[1] != d_arr.size:
            raise ConfigError(f"plot_min_distance_pdf: {d_arr.size} values of d_min need a (runs, {d_arr.size}) "
                              "array of distances, one column per pair")
        finite = np.isfinite(raw)
        below = int(np.count_nonzero(finite & (raw < d_arr[None, :])))
        series = {"": raw[finite]}
    else:
        if isinstance(min_distances, Mapping):
            series = {str(k): np.asarray(v, dtype=float).ravel() for k, v in min_distances.items()}
        else:
            series = {"": np.asarray(min_distances, dtype=float).ravel()}
        series = {k: v[np.isfinite(v)] for k, v in series.items()}
    if not series or all(v.size == 0 for v in series.values()):
        raise ConfigError("plot_min_distance_pdf needs at least one finite distance")
    allv = np.concatenate([v for v in series.values() if v.size])
    if d_arr.size == 1:
        below = int(np.count_nonzero(allv < d_arr[0]))
    lo, hi = min(float(allv.min()), float(d_arr.min())), float(allv.max())
    pad = 0.02 * (hi - lo) if hi > lo else 1.0
    edges = np.histogram_bin_edges(allv, bins=bins, range=(lo - pad, hi + pad))
    fig = _new_figure((6.4, 4.0))
    ax = fig.add_subplot()
    single = len(series) == 1
    for i, (label, v) in enumerate(series.items()):
        if v.size == 0:
            continue
        if single:
            ax.hist(v, bins=edges, density=True, color=_color(0), alpha=0.75, label=label or None)
        else:
            ax.hist(v, bins=edges, density=True, histtype="step", color=_color(i), linewidth=1.2, label=label)
    for dm in sorted({float(x) for x in d_arr}):
        ax.axvline(dm, color="red", linestyle="--", linewidth=1.2, label=f"$d_{{min}}$ = {dm:g} m")
    whose = "their pair's $d_{min}$" if d_arr.size > 1 else "$d_{min}$"
    ax.axvline(float(allv.min()), color="k", linestyle=":", linewidth=1.0,
               label=f"sample min = {float(allv.min()):.2f} m ({below}/{allv.size} below {whose})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("empirical PDF")
    if title:
        ax.set_title(title)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_cdf(
    values_by_label: Mapping[str, Sequence[float]],
    path: str | os.PathLike,
    xlabel: str,
    *,
    ylabel: str = "empirical CDF",
    title: str = "",
    log_x: bool = False,
    x_floor: float = 1e-4,
    vlines: Mapping[str, float] | None = None,
    hlines: Mapping[str, float] | None = None,
    legend_below: bool = False,
) -> Path:
    """Empirical CDFs (right-continuous steps), one per label, e.g. admitted UAVs (Table 2).

    With ``log_x`` (times that span milliseconds to the time limit) values below ``x_floor``
    are drawn at ``x_floor``. ``vlines`` / ``hlines`` map a legend label to an x or a y at which
    a dashed reference line is drawn (a deadline, a quantile). ``legend_below`` puts the legend
    under the axes, where long labels cover no curve.
    """
    if not values_by_label:
        raise ConfigError("plot_cdf needs at least one series")
    if log_x and not x_floor > 0:
        raise ConfigError(f"plot_cdf: x_floor must be > 0 on a log axis, got {x_floor!r}")
    fig = _new_figure((6.4, 4.0))
    ax = fig.add_subplot()
    for i, (label, values) in enumerate(values_by_label.items()):
        v = np.sort(np.asarray(values, dtype=float).ravel())
        v = v[np.isfinite(v)]
        if v.size == 0:
            continue
        if log_x:
            v = np.maximum(v, x_floor)
        y = np.arange(1, v.size + 1) / v.size
        ax.step(np.r_[v[0], v], np.r_[0.0, y], where="post", color=_color(i), label=f"{label} (n={v.size})")
    if log_x:
        ax.set_xscale("log")
    for j, (label, x) in enumerate((vlines or {}).items()):
        ax.axvline(float(x), color="0.35", linestyle=("--", ":", "-.")[j % 3], linewidth=1.0, label=label)
    for label, y in (hlines or {}).items():
        ax.axhline(float(y), color="red", linestyle=":", linewidth=1.0, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0.0, 1.02)
    if title:
        ax.set_title(title)
    if legend_below:
        ax.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.16))
    else:
        ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def band_stats(
    samples_by_x: Mapping[float, Sequence[float]], *, lo_pct: float = 20.0, hi_pct: float = 80.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, mean, p_lo, p_hi) of samples grouped by x (sorted by x; empty groups are skipped)."""
    xs, mean, plo, phi = [], [], [], []
    for x in sorted(samples_by_x):
        v = np.asarray(samples_by_x[x], dtype=float).ravel()
        v = v[np.isfinite(v)]
        if v.size == 0:
            continue
        xs.append(float(x))
        mean.append(float(v.mean()))
        plo.append(float(np.percentile(v, lo_pct)))
        phi.append(float(np.percentile(v, hi_pct)))
    return np.array(xs), np.array(mean), np.array(plo), np.array(phi)


def plot_band(
    x: Sequence[float] | Mapping[str, Sequence[float]],
    bands_by_label: Mapping[str, tuple[Sequence[float], Sequence[float], Sequence[float]]],
    path: str | os.PathLike,
    xlabel: str,
    ylabel: str,
    *,
    title: str = "",
    band_label: str = "20-80th pct",
) -> Path:
    """Mean line with a shaded percentile band per label, as in the paper's Fig. 5-6.

    ``bands_by_label[label] = (mean, p20, p80)``, each aligned with ``x``; ``x`` is shared or a
    mapping label -> x (approaches that admit fewer UAVs have shorter series). NaNs leave gaps.
    """
    if not bands_by_label:
        raise ConfigError("plot_band needs at least one series")
    fig = _new_figure((6.4, 4.0))
    ax = fig.add_subplot()
    for i, (label, band) in enumerate(bands_by_label.items()):
        xs = np.asarray(x[label] if isinstance(x, Mapping) else x, dtype=float)
        if len(band) != 3:
            raise ConfigError(f"plot_band: series {label!r} must be (mean, p20, p80)")
        mean, lo, hi = (np.asarray(b, dtype=float) for b in band)
        if not (xs.shape == mean.shape == lo.shape == hi.shape) or xs.ndim != 1:
            raise ConfigError(
                f"plot_band: series {label!r} has shapes x {xs.shape}, mean {mean.shape}, "
                f"p20 {lo.shape}, p80 {hi.shape}"
            )
        c = _color(i)
        ax.plot(xs, mean, color=c, marker="o", markersize=3, label=f"{label} (mean)")
        ax.fill_between(xs, lo, hi, color=c, alpha=0.2, linewidth=0, label=f"{label} ({band_label})")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_intervals(
    labels: Sequence[str],
    estimates: Sequence[float],
    intervals: Sequence[tuple[float, float]],
    path: str | os.PathLike,
    ylabel: str,
    *,
    xlabel: str = "",
    title: str = "",
    estimate_label: str = "mean",
    interval_label: str = "95 % interval",
) -> Path:
    """One point per group (``labels``) at its estimate, with its interval as an error bar; NaN
    estimates are left out, NaN interval ends drawn as no bar."""
    if not (len(labels) == len(estimates) == len(intervals)) or not labels:
        raise ConfigError(f"plot_intervals: {len(labels)} labels, {len(estimates)} estimates and "
                          f"{len(intervals)} intervals (at least one each, as many of each)")
    est = np.asarray(estimates, dtype=float)
    lo = np.array([iv[0] for iv in intervals], dtype=float)
    hi = np.array([iv[1] for iv in intervals], dtype=float)
    below = np.where(np.isfinite(lo), est - lo, 0.0)
    above = np.where(np.isfinite(hi), hi - est, 0.0)
    fig = _new_figure((max(4.0, 1.0 + 0.9 * len(labels)), 4.0))
    ax = fig.add_subplot()
    xs = np.arange(len(labels))
    ax.errorbar(xs, est, yerr=np.vstack([below, above]), fmt="o", color=_color(0), capsize=4,
                label=f"{estimate_label} ({interval_label})")
    long = max(len(t) for t in labels) > 12  # long labels slant so they do not overlap
    ax.set_xticks(xs, list(labels), rotation=30 if long else 0, ha="right" if long else "center", fontsize="small")
    ax.set_xlim(-0.5, len(labels) - 0.5)
    ax.set_ylabel(ylabel)
    if xlabel:
        ax.set_xlabel(xlabel)
    if title:
        ax.set_title(title)
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3, axis="y")
    return save_figure(fig, path)
