"""The PNG figures of each experiment, drawn from its summary or records."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from atm4d.reproduce.paper import APPROACHES, PAPER
from atm4d.reproduce.store import Store, Task
from atm4d.reproduce.summaries import _run_of


def _fig(figsize: tuple[float, float] = (6.4, 4.0)) -> Any:
    # matplotlib (also behind atm4d.common.outputs.plots) is imported only when a figure is drawn:
    # it is slow to load, and the simulations, summaries and report do not need it
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=150)
    FigureCanvasAgg(fig)
    return fig


def figures_toy(store: Store, roles: Mapping[str, Any], mc_task: Task | None, fig_dir: Path) -> list[str]:
    """Fig. 3-style trajectory plots per case and the Fig. 4 PDF; returns the file names."""
    from atm4d.common.outputs.plots import plot_min_distance_pdf, plot_trajectories_3d

    names = []
    for role, title in (("dist", "Distributed Dodecahedron (order uav1..uavk)"),
                        ("rand", "Distributed Dodecahedron (random order)"), ("cent", "Centralized Dodecahedron")):
        for k, task in sorted(roles[role].items()):
            if k < 2:
                continue
            rec = store.load(task.key)
            if rec is None:
                continue
            run = _run_of(rec)
            plans = sorted((o.plan for o in run.outcomes if o.admitted), key=lambda p: p.uav_id)
            if not plans:
                continue
            r = rec["result"]
            agg = r["aggregate_flying_time_s"]
            sub = f"{k} UAVs, aggregate {agg:g} s" if agg is not None else f"{k} UAVs, {r['status']}"
            if role == "rand":
                sub += f", order {'-'.join(u[3:] for u in r['order'])}"
            name = f"toy_{role}_k{k}.png"
            plot_trajectories_3d(plans, run.params.airspace.edge_m, fig_dir / name, f"{title}\n{sub}",
                                 target_edge_m=run.params.airspace.target_edge_m,
                                 labels=[f"UAV {p.uav_id[3:]}" for p in plans])
            names.append(name)
    if mc_task is not None:
        rec = store.load(mc_task.key)
        npz = store.root / mc_task.home / f"{mc_task.key}.npz"
        if rec is not None and npz.is_file():
            data = np.load(npz)
            mc = rec["result"]
            samples = {f"{a[3:]}-{b[3:]}": data["min_distance_m"][:, k].astype(float)
                       for k, (a, b) in enumerate(data["pair_ids"].tolist())}
            dmin = min(p["d_min_m"] for p in mc["pairs"])
            plot_min_distance_pdf(np.concatenate(list(samples.values())), dmin, fig_dir / "toy_mc_pdf.png",
                                  title=f"Monte Carlo, {mc['runs']} runs, all pairs pooled")
            plot_min_distance_pdf(samples, dmin, fig_dir / "toy_mc_pdf_pairs.png",
                                  title=f"Monte Carlo, {mc['runs']} runs, per pair")
            names += ["toy_mc_pdf.png", "toy_mc_pdf_pairs.png"]
    return names


def figures_table2(summary: Mapping[str, Any], fig_dir: Path) -> list[str]:
    from atm4d.common.outputs.plots import plot_cdf

    series = {s["label"]: s["admitted"] for s in summary["approaches"].values() if s["admitted"]}
    if not series:
        return []
    plot_cdf(series, fig_dir / "table2_cdf.png", "number of UAVs admitted before the first failure",
             title="Table 2: empirical CDF of admitted UAVs")
    return ["table2_cdf.png"]


def _band_figure(groups: Mapping[str, Mapping[str, Any]], path: Path, title: str) -> bool:
    from atm4d.common.outputs.plots import plot_band

    xs, bands = {}, {}
    for label, g in groups.items():
        rows = g["rows"]
        if not rows:
            continue
        xs[label] = np.array([r["k"] for r in rows], dtype=float)
        bands[label] = (np.array([r["mean_s"] for r in rows]), np.array([r["p20_s"] for r in rows]),
                        np.array([r["p80_s"] for r in rows]))
    if not bands:
        return False
    plot_band(xs, bands, path, "number of UAVs in the airspace", "flying time [s]", title=title)
    return True


def figures_fig5(summary: Mapping[str, Any], fig_dir: Path) -> list[str]:
    groups = {s["label"]: s for s in summary["approaches"].values()}
    ok = _band_figure(groups, fig_dir / "fig5_flying_time.png", "Fig. 5: flying time vs UAVs in the airspace")
    return ["fig5_flying_time.png"] if ok else []


def figures_fig6(summary: Mapping[str, Any], fig_dir: Path) -> list[str]:
    groups = {f"l = {s['edge_m']:g} m": s for s in summary["scenarios"].values()}
    ok = _band_figure(groups, fig_dir / "fig6_flying_time.png",
                      "Fig. 6: Distributed Dodecahedron, larger airspaces")
    return ["fig6_flying_time.png"] if ok else []


def figures_sensitivity(summary: Mapping[str, Any], fig_dir: Path) -> list[str]:
    rows = summary["readings"]
    names = [r["reading"] for r in rows]
    if not names:
        return []
    fig = _fig((max(6.4, 0.7 * len(names) + 2), 4.2))
    ax = fig.add_subplot()
    x = np.arange(len(names))
    for off, a, color in ((-0.12, "DD", "tab:blue"), (0.12, "CD", "tab:orange")):
        m, lo, hi = [], [], []
        for r in rows:
            s = (r.get("table2") or {}).get("approaches", {}).get(a)
            if s and s["mean"] is not None:
                m.append(s["mean"])
                lo.append(s["mean"] - s["ci95"][0])
                hi.append(s["ci95"][1] - s["mean"])
            else:
                m.append(np.nan)
                lo.append(0.0)
                hi.append(0.0)
        ax.errorbar(x + off, m, yerr=[lo, hi], fmt="o", color=color, capsize=3, label=f"{APPROACHES[a][2]} (95% CI)")
        ax.axhline(PAPER["table2_mean"][a], color=color, linestyle="--", linewidth=1,
                   label=f"paper {APPROACHES[a][2]}: {PAPER['table2_mean'][a]}")
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=35, ha="right", fontsize="small")
    ax.set_ylabel("mean admitted UAVs (Table 2)")
    ax.set_title("Sensitivity of Table 2 to the readings of the set-up")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="x-small")
    fig_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(fig_dir / "sensitivity_table2.png", dpi=150, bbox_inches="tight")
    return ["sensitivity_table2.png"]
