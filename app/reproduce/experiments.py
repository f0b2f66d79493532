"""The experiments: run the tasks, summarise, write summary.json, CSV tables and figures (and
the report)."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping

from atm4d.common.errors import ConfigError
from atm4d.common.params import Vehicle
from atm4d.reproduce.config import Config
from atm4d.reproduce.env import env_info
from atm4d.reproduce.figures import figures_fig5, figures_fig6, figures_sensitivity, figures_table2, figures_toy
from atm4d.reproduce.paper import DEFAULT_DOCS, FIG6_SCENARIOS, SENSITIVITY_APPROACHES, TABLE2_SCENARIO
from atm4d.reproduce.readings import parse_reading
from atm4d.reproduce.report import build_report
from atm4d.reproduce.runner import RunStats, run_tasks
from atm4d.reproduce.store import SCHEMA, Store, Task, _write_csv, _write_json
from atm4d.reproduce.summaries import (
    code_versions,
    reading_score,
    summarize_fig5,
    summarize_fig6,
    summarize_table2,
    summarize_toy,
)
from atm4d.reproduce.tasks import _toy_task_list, admission_tasks, toy_tasks


def _summary_path(cfg: Config, exp: str) -> Path:
    return cfg.out / exp / "summary.json"


def _finish(cfg: Config, exp: str, summary: dict[str, Any], stats: RunStats, figures: list[str]) -> dict:
    summary = dict(summary)
    summary.update({
        "experiment": exp, "schema": SCHEMA, "config": cfg.describe(),
        "run": {"total": stats.total, "resumed": stats.resumed, "ran": stats.ran, "solves": stats.solves,
                "violations": stats.violations, "errors": stats.errors, "elapsed_s": stats.elapsed_s,
                "jobs": cfg.jobs},
        "figures": figures, "written_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "env": env_info(),
    })
    _write_json(_summary_path(cfg, exp), summary)
    return summary


def exp_table2(cfg: Config) -> tuple[dict, RunStats]:
    store = Store(cfg.out)
    tasks = admission_tasks("table2", TABLE2_SCENARIO, cfg, cfg.approaches, uavs=cfg.uavs)
    stats = run_tasks(tasks, store, cfg.jobs, "table2")
    summary = summarize_table2(store, tasks)
    d = cfg.out / "table2"
    rows = []
    for a, s in summary["approaches"].items():
        for seed, n in zip(s["seeds"], s["admitted"]):
            rows.append([a, s["label"], seed, n])
    _write_csv(d / "table2_admitted.csv", ["approach", "label", "seed", "admitted"], rows)
    support = max((len(s["cdf_support"]) for s in summary["approaches"].values()), default=0)
    _write_csv(d / "table2_cdf.csv", ["approach", "label", *[f"P(N<={n})" for n in range(support)], "mean",
                                      "ci95_lo", "ci95_hi"],
               [[a, s["label"], *[round(c, 4) for c in s["cdf"]], s["mean"], *s["ci95"]]
                for a, s in summary["approaches"].items()])
    figs = figures_table2(summary, d / "figures")
    return _finish(cfg, "table2", summary, stats, figs), stats


def exp_fig5(cfg: Config) -> tuple[dict, RunStats]:
    store = Store(cfg.out)
    tasks = admission_tasks("table2", TABLE2_SCENARIO, cfg, cfg.approaches, uavs=cfg.uavs)
    stats = run_tasks(tasks, store, cfg.jobs, "fig5 (table2 simulations)")
    summary = summarize_fig5(store, tasks)
    d = cfg.out / "fig5"
    _write_csv(d / "fig5_bands.csv", ["approach", "k", "n_sims", "n_samples", "mean_s", "p20_s", "p80_s",
                                      "ci95_lo", "ci95_hi"],
               [[a, r["k"], r["n_sims"], r["n_samples"], r["mean_s"], r["p20_s"], r["p80_s"], *r["ci95"]]
                for a, s in summary["approaches"].items() for r in s["rows"]])
    figs = figures_fig5(summary, d / "figures")
    return _finish(cfg, "fig5", summary, stats, figs), stats


def exp_fig6(cfg: Config) -> tuple[dict, RunStats]:
    store = Store(cfg.out)
    tasks = []
    for sc in FIG6_SCENARIOS:
        tasks += admission_tasks("fig6", sc, cfg, ("DD",), stop="continue", uavs=cfg.uavs)
    stats = run_tasks(tasks, store, cfg.jobs, "fig6")
    summary = summarize_fig6(store, tasks)
    d = cfg.out / "fig6"
    _write_csv(d / "fig6_admitted.csv", ["scenario", "seed", "admitted_before_first_failure", "admitted_total"],
               [[sc, seed, a, t] for sc, s in summary["scenarios"].items()
                for seed, a, t in zip(s["seeds"], s["admitted_before_first_failure"], s["admitted_total"])])
    _write_csv(d / "fig6_bands.csv", ["scenario", "k", "n_sims", "n_samples", "mean_s", "p20_s", "p80_s"],
               [[sc, r["k"], r["n_sims"], r["n_samples"], r["mean_s"], r["p20_s"], r["p80_s"]]
                for sc, s in summary["scenarios"].items() for r in s["rows"]])
    figs = figures_fig6(summary, d / "figures")
    return _finish(cfg, "fig6", summary, stats, figs), stats


def _mc_task(home: str, cfg: Config, roles: Mapping[str, Any], store: Store) -> Task | None:
    # the largest toy case with a centralized plan (the paper's Fig. 4 uses all 4 UAVs; under
    # some readings only fewer fit)
    for k in sorted(roles["cent"], reverse=True):
        if k < 2:
            break
        src = roles["cent"][k]
        rec = store.load(src.key)
        if rec is not None and rec["result"]["aggregate_flying_time_s"] is not None:
            return Task(home, {"kind": "montecarlo", "source": src.spec, "runs": cfg.mc_runs, "seed": cfg.seed})
    return None


def exp_toy(cfg: Config) -> tuple[dict, RunStats]:
    store = Store(cfg.out)
    roles = toy_tasks("toy", cfg)
    # the lone flying time under the large-Delta-u reading explains the 62 s total (cheap)
    du_lone = toy_tasks("toy", cfg, parse_reading("du_large", Vehicle()))["lone"]
    stats = run_tasks(_toy_task_list(roles) + [du_lone], store, cfg.jobs, "toy")
    mc = _mc_task("toy", cfg, roles, store)
    if mc is not None:
        stats.add(run_tasks([mc], store, 1, "toy Monte Carlo"))
    summary = summarize_toy(store, roles, mc)
    rec = store.load(du_lone.key)
    summary["lone_du_large"] = rec["result"] if rec else None
    d = cfg.out / "toy"
    rows = []
    for c in summary["cases"]:
        for who in ("dist", "rand", "cent"):
            x = c.get(who)
            if x:
                rows.append([c["k"], who, x["status"], "-".join(x["order"]), x["aggregate_s"],
                             x["aggregate_paper_convention_s"], json.dumps(x["arrival_steps"], sort_keys=True)])
    _write_csv(d / "toy_aggregates.csv", ["k", "approach", "status", "order", "aggregate_s",
                                          "aggregate_paper_convention_s", "arrival_steps"], rows)
    if "table1" in summary:
        _write_csv(d / "toy_table1.csv", ["pair", "min_expected_distance_m", "paper_m"],
                   [["-".join(p["pair"]), p["min_m"], p["paper_m"]] for p in summary["table1"]["pairs"]])
    figs = figures_toy(store, roles, mc, d / "figures")
    return _finish(cfg, "toy", summary, stats, figs), stats


def exp_sensitivity(cfg: Config) -> tuple[dict, RunStats]:
    # --approaches DD (or CD) runs only that half, e.g. the cheap distributed runs first
    approaches = tuple(a for a in SENSITIVITY_APPROACHES if a in cfg.approaches)
    if not approaches:
        raise ConfigError(f"sensitivity runs {' and '.join(SENSITIVITY_APPROACHES)}; --approaches selects none of them")

    store = Store(cfg.out)
    base_vehicle = Vehicle()
    plan = []
    all_tasks: list[Task] = []
    for reading in cfg.readings:
        extra = parse_reading(reading, base_vehicle)
        rcfg = dataclasses.replace(cfg, sims=cfg.reading_sims.get(reading, cfg.sims))
        t2 = admission_tasks("sensitivity", TABLE2_SCENARIO, rcfg, approaches, extra=extra, uavs=cfg.uavs)
        roles = toy_tasks("sensitivity", cfg, extra, random_order=False)
        plan.append((reading, extra, t2, roles))
        all_tasks += t2 + _toy_task_list(roles)
    f6_plan = []
    for reading, n in cfg.fig6_readings.items():
        extra = parse_reading(reading, base_vehicle)
        fcfg = dataclasses.replace(cfg, sims=n)
        f6 = [t for sc in FIG6_SCENARIOS
              for t in admission_tasks("sensitivity", sc, fcfg, ("DD",), extra=extra, stop="continue", uavs=cfg.uavs)]
        f6_plan.append((reading, extra, f6))
        all_tasks += f6
    stats = run_tasks(all_tasks, store, cfg.jobs, "sensitivity")
    rows = []
    for reading, extra, t2, roles in plan:
        s2 = summarize_table2(store, t2)
        st = summarize_toy(store, roles, None)
        lone = st.get("lone") or {}
        rows.append({"reading": reading, "overrides": extra, "table2": s2, "toy": st,
                     "lone_arrival_steps": lone.get("arrival_steps"), "score": reading_score(s2, st)})
    ranked = sorted((r for r in rows if r["score"]["score"] is not None), key=lambda r: r["score"]["score"])
    recs = list(store.records(all_tasks).values())
    fig6_rows = [{"reading": reading, "overrides": extra, "scenarios": summarize_fig6(store, f6)["scenarios"]}
                 for reading, extra, f6 in f6_plan]
    summary = {"readings": rows, "fig6_readings": fig6_rows, "ranking": [r["reading"] for r in ranked],
               "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs), "code_versions": code_versions(recs),
               "n_tasks": len({t.key for t in all_tasks})}
    d = cfg.out / "sensitivity"
    hdr = ["reading", "score", "DD_mean", "CD_mean", "DD_time_limit_stops", "CD_time_limit_stops",
           "toy_saving_2", "toy_saving_3", "toy_saving_4", "toy_total_4_best", "lone_uav1_steps"]
    out_rows = []
    for r in rows:
        a = r["table2"]["approaches"]
        cases = {c["k"]: c for c in r["toy"]["cases"]}
        m = r["score"]["toy_total_match"]
        out_rows.append([r["reading"], r["score"]["score"], (a.get("DD") or {}).get("mean"),
                         (a.get("CD") or {}).get("mean"), (a.get("DD") or {}).get("stops", {}).get("time_limit"),
                         (a.get("CD") or {}).get("stops", {}).get("time_limit"),
                         *[cases.get(k, {}).get("saving_dist_s") for k in (2, 3, 4)],
                         m["value_s"] if m else None, (r["lone_arrival_steps"] or {}).get("uav1")])
    _write_csv(d / "sensitivity.csv", hdr, out_rows)
    figs = figures_sensitivity(summary, d / "figures")
    return _finish(cfg, "sensitivity", summary, stats, figs), stats


#: a file next to reproduction.md appended to it by ``report``: results measured outside the store
BEYOND_FILE = "reproduction-beyond.md"


def exp_report(cfg: Config) -> tuple[dict, RunStats]:
    docs = cfg.docs if cfg.docs is not None else DEFAULT_DOCS  # relative: under the current directory
    text = build_report(cfg.out, docs)
    beyond = docs / BEYOND_FILE  # hand-measured sections the generator does not produce (kept verbatim)
    if beyond.is_file():
        text = text.rstrip("\n") + "\n\n" + beyond.read_text(encoding="utf-8")
    docs.mkdir(parents=True, exist_ok=True)
    path = docs / "reproduction.md"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    print(f"wrote {path}", file=sys.stderr)
    return {"path": str(path)}, RunStats()


EXPERIMENT_FUNCS: dict[str, Callable[[Config], tuple[dict, RunStats]]] = {
    "toy": exp_toy, "table2": exp_table2, "fig5": exp_fig5, "fig6": exp_fig6,
    "sensitivity": exp_sensitivity, "report": exp_report,
}
