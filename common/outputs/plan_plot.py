"""One picture of a plan file without a GUI: ``atm4d plan|swarm --png`` and ``atm4d show --png``.

Left, the expected 3-D paths of the admitted UAVs with their safety spheres (radius r_t, the
sphere enclosing the position ellipsoid) at a few steps, starts and target cubes, and the start
and target of every rejected UAV (black, marked apart); a legend below says what each marker is.
Right, the distance between the expected positions of every pair over time against the
separation it needs, d_t = r_t^i + r_t^j + d_min (dashed, where it applies), one colour per pair
from :data:`PAIR_COLORS`, none of them a UAV's colour. A pair is safe where its solid line stays
above its dashed one. The static obstacles are drawn as outlines on the left: buildings grey,
geofences red, dashed when they bind only in a window of steps. Matplotlib on the Agg backend only.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from atm4d.common.obstacles import BUILDING, Obstacle
from atm4d.common.outputs.plots import cube_axes, save_figure
from atm4d.common.outputs.records import UAV_COLORS
from atm4d.common.types import RunResult, UavPlan
from atm4d.common.validator import d_min_m, last_in_air_step

DPI = 120
#: one colour per drawn pair, each far from every colour of :data:`UAV_COLORS`, so a pair's curve
#: is never read as one UAV's
PAIR_COLORS: tuple[tuple[int, int, int], ...] = (
    (25, 25, 112), (85, 107, 47), (0, 128, 128), (128, 0, 0), (199, 21, 133), (255, 215, 0),
    (40, 40, 40), (0, 250, 154), (250, 128, 114), (135, 206, 250), (148, 0, 211), (189, 183, 107),
)
MAX_PAIRS = len(PAIR_COLORS)  # more pairs than this: only the closest ones are drawn
REJECTED_COLOR = (0.0, 0.0, 0.0)


def _rgb(color: tuple[int, int, int]) -> tuple[float, float, float]:
    r, g, b = color
    return (r / 255.0, g / 255.0, b / 255.0)


def _color(i: int) -> tuple[float, float, float]:
    return _rgb(UAV_COLORS[i % len(UAV_COLORS)])


def _marker_legend() -> list[Line2D]:
    """What each marker of the 3-D view is."""
    grey = (0.5, 0.5, 0.5)
    return [
        Line2D([], [], color=grey, marker="s", markeredgecolor="k", linestyle="", label="start"),
        Line2D([], [], color=grey, linewidth=1.2, label="expected path"),
        Line2D([], [], color=grey, marker="o", markersize=4, linestyle="", label="expected position at a sphere step"),
        Line2D([], [], color=grey, linewidth=0.5, alpha=0.6, label="safety sphere r_t (wireframe)"),
        Line2D([], [], color=grey, marker="s", fillstyle="none", markersize=9, linestyle="", label="target cube"),
        Line2D([], [], color=REJECTED_COLOR, marker="X", markersize=8, linestyle="", label="rejected UAV: start"),
        Line2D([], [], color=REJECTED_COLOR, marker="s", fillstyle="none", markersize=9, linestyle=":",
               label="rejected UAV: target cube (dotted)"),
    ]


def sphere_steps(horizon: int, n: int = 3) -> list[int]:
    """``n`` steps spread over the horizon (the first at a quarter), where spheres are drawn."""
    return sorted({max(1, round(horizon * (k + 1) / (n + 1))) for k in range(n)})


@dataclass(frozen=True)
class PairCurve:
    """Two plans' distance on the steps of the airspace clock both have a row, against the
    distance they need on the steps both must keep it (``needed_from``..``needed_to``, the
    validator's: from the later departure, or from step 1 after a common one, to the earlier
    end of the two in the air; none when ``needed_to < needed_from``)."""

    label: str
    steps: np.ndarray  # absolute steps
    distance_m: np.ndarray
    needed_m: np.ndarray
    needed_from: int
    needed_to: int

    @property
    def in_scope(self) -> np.ndarray:
        return (self.steps >= self.needed_from) & (self.steps <= self.needed_to)

    @property
    def margin_m(self) -> float:
        """The least distance beyond the needed one (inf when the pair is never in scope)."""
        scope = self.in_scope
        return float(np.min(self.distance_m[scope] - self.needed_m[scope])) if scope.any() else np.inf


def pair_curves(plans: Sequence[UavPlan], run: RunResult) -> list[PairCurve]:
    """One :class:`PairCurve` per pair of plans that share a step, closest first."""
    out = []
    for a in range(len(plans)):
        for b in range(a + 1, len(plans)):
            pi, pj = plans[a], plans[b]
            first = max(pi.start_step, pj.start_step)
            end = min(pi.start_step + pi.horizon_steps, pj.start_step + pj.horizon_steps)
            if end < first:
                continue
            steps = np.arange(first, end + 1)
            ri, rj = steps - pi.start_step, steps - pj.start_step
            dist = np.linalg.norm(pi.positions_m[ri] - pj.positions_m[rj], axis=1)
            need = pi.radii_m[ri] + pj.radii_m[rj] + d_min_m(pi.vehicle, pj.vehicle, run.params)
            last = min(pi.start_step + last_in_air_step(pi, run.params), pj.start_step + last_in_air_step(pj, run.params))
            together = pi.start_step == pj.start_step  # (their given starts)
            out.append(PairCurve(f"{pi.uav_id}-{pj.uav_id}", steps, dist, need, first + int(together), last))
    out.sort(key=lambda c: c.margin_m)
    return out


def _wire_sphere(ax, centre: np.ndarray, radius: float, color, n: int = 14) -> None:
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n // 2 + 1))
    ax.plot_wireframe(centre[0] + radius * np.cos(u) * np.sin(v), centre[1] + radius * np.sin(u) * np.sin(v),
                      centre[2] + radius * np.cos(v), color=color, linewidth=0.3, alpha=0.35)


def _cube(ax, centre: np.ndarray, edge: float, color, linestyle: str = "-") -> None:
    h = 0.5 * edge
    c = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)]) + centre
    for i in range(8):
        for j in range(i + 1, 8):
            if np.count_nonzero(np.abs(c[i] - c[j]) > 1e-12) == 1:
                ax.plot(*c[[i, j]].T, color=color, linewidth=1.0, linestyle=linestyle)


#: buildings grey, geofences red (dashed when they bind only in a window of steps)
BUILDING_COLOR = (0.45, 0.45, 0.5)
ZONE_COLOR = (0.85, 0.2, 0.2)


def _prism(ax, ob: Obstacle) -> None:
    """An obstacle's outline: its footprint at the bottom and the top, and the vertical edges."""
    xy = np.array(ob.polygon_m + ob.polygon_m[:1])
    color = BUILDING_COLOR if ob.source == BUILDING else ZONE_COLOR
    style = "-" if ob.active_steps is None else "--"
    for z in (ob.z_min_m, ob.z_max_m):
        ax.plot(xy[:, 0], xy[:, 1], np.full(len(xy), z), color=color, linewidth=0.8, linestyle=style)
    for x, y in ob.polygon_m:
        ax.plot([x, x], [y, y], [ob.z_min_m, ob.z_max_m], color=color, linewidth=0.8, linestyle=style)


def plot_run(run: RunResult, path: str | os.PathLike, title: str = "") -> Path:
    """Draw ``run`` (see the module docstring) into ``path`` (format from its suffix)."""
    return save_figure(run_figure(run, title), path, dpi=DPI)


def run_figure(run: RunResult, title: str = "") -> Figure:
    """The figure of ``run`` (see the module docstring)."""
    plans = [o.plan for o in run.outcomes if o.admitted and o.plan is not None]
    rejected = [o for o in run.outcomes if not (o.admitted and o.plan is not None)]
    params = run.params
    fig = Figure(figsize=(13, 5.6), dpi=DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    h = params.airspace.half_edge_m
    horizon = params.planning.horizon_steps
    steps = sphere_steps(horizon)
    for i, p in enumerate(plans):
        c = _color(i)
        mu = p.positions_m
        ax.plot(*mu.T, color=c, linewidth=1.2, label=f"{p.uav_id} (arrival {p.arrival_step})")
        ax.scatter(*mu[0], s=40, marker="s", color=c, edgecolor="k", depthshade=False)
        _cube(ax, np.asarray(p.target_m), params.airspace.target_edge_m, c)
        for t in steps:
            _wire_sphere(ax, mu[t], float(p.radii_m[t]), c)
            ax.scatter(*mu[t], s=12, color=c, depthshade=False)
    for o in rejected:
        start = np.asarray(o.request.start_state[:3], dtype=float)
        ax.scatter(*start, s=60, marker="X", color=REJECTED_COLOR, depthshade=False,
                   label=f"{o.request.uav_id} rejected" + (f" ({o.reason_code})" if o.reason_code else ""))
        _cube(ax, np.asarray(o.request.target_m, dtype=float), params.airspace.target_edge_m, REJECTED_COLOR, ":")
    for ob in params.airspace.obstacles:
        _prism(ax, ob)
    cube_axes(ax, h)
    ax.set_title(f"expected paths; safety spheres r_t at steps {', '.join(map(str, steps))}", fontsize="small")
    if plans or rejected:
        ax.legend(loc="upper left", fontsize="x-small")
    fig.legend(handles=_marker_legend(), loc="lower left", ncol=4, fontsize="x-small", frameon=False)
    bx = fig.add_subplot(1, 2, 2)
    curves = pair_curves(plans, run)
    for k, curve in enumerate(curves[:MAX_PAIRS]):
        c = _rgb(PAIR_COLORS[k])
        t = curve.steps * params.planning.dt_s
        bx.plot(t, curve.distance_m, color=c, linewidth=1.2, label=curve.label)
        scope = curve.in_scope
        if scope.any():
            bx.plot(t[scope], curve.needed_m[scope], color=c, linewidth=1.0, linestyle="--")
    bx.set_xlabel("time on the airspace clock [s]")
    bx.set_ylabel("distance between expected positions [m]")
    more = f" (the {MAX_PAIRS} closest of {len(curves)} pairs)" if len(curves) > MAX_PAIRS else ""
    bx.set_title("pair distance (solid) against the needed d_t = r_i + r_j + d_min (dashed)" + more,
                 fontsize="small")
    if curves:
        bx.legend(loc="upper right", fontsize="x-small", ncol=2)
    else:
        bx.text(0.5, 0.5, "fewer than two admitted UAVs: no pairs", ha="center", va="center", transform=bx.transAxes)
    bx.grid(alpha=0.3)
    fig.suptitle(title or f"{run.mode} / {run.choice.variant}: {len(plans)} admitted, {len(rejected)} rejected, "
                          f"aggregate flying time {run.aggregate_flying_time_s:g} s")
    return fig
