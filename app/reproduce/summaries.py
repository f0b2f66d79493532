"""Aggregation of records into each experiment's summary (pure functions of the records)."""

from __future__ import annotations

from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from atm4d.common.outputs.planfile import run_from_dict
from atm4d.common.planning.motion import top_speed_m_s, travel_bound_m
from atm4d.common.planning.tracking import planning_vehicle
from atm4d.common.validator import pair_last_step
from atm4d.reproduce.paper import APPROACHES, PAPER
from atm4d.reproduce.simulations import _load, nonoptimal
from atm4d.reproduce.stats import bootstrap_ci, cluster_bootstrap_ci, empirical_cdf
from atm4d.reproduce.store import Store, Task
from atm4d.reproduce.tasks import _toy_task_list


def _admission_stats(records: Sequence[dict], approach: str) -> dict[str, Any]:
    """Table 2 numbers of one approach from its records (one per simulation)."""
    recs = sorted(records, key=lambda r: r["spec"]["seed"])
    admitted = [int(r["result"]["admitted"]) for r in recs]
    n_req = max((int(r["result"]["n_requests"]) for r in recs), default=0)
    stops = {"none": 0, "infeasible": 0, "time_limit": 0, "error": 0}
    alone_infeasible = 0
    solves = [s for r in recs for s in r["result"]["solves"] if not s.get("alone_check")]
    for r in recs:
        st = r["result"]["stop"]
        if st is None:
            stops["none"] += 1
            continue
        stops[st["kind"]] += 1
        if st.get("alone_status") in ("infeasible",):
            alone_infeasible += 1
    status_counts: dict[str, int] = {}
    for s in solves:
        status_counts[s["status"]] = status_counts.get(s["status"], 0) + 1
    times = [s["solve_time_s"] for s in solves]
    support = list(range(0, n_req + 1))
    lo, hi = bootstrap_ci(admitted)
    return {
        "approach": approach, "label": APPROACHES[approach][2], "n_sims": len(recs),
        "seeds": [r["spec"]["seed"] for r in recs], "admitted": admitted,
        "mean": sum(admitted) / len(admitted) if admitted else None, "ci95": [lo, hi],
        "cdf_support": support, "cdf": empirical_cdf(admitted, support),
        "stops": stops, "stops_alone_infeasible": alone_infeasible,
        "solve_status_counts": status_counts, "n_solves": len(solves),
        "nonoptimal_solves": sum(1 for s in solves if nonoptimal(s)),
        "solve_time_s": {"mean": sum(times) / len(times) if times else None, "max": max(times) if times else None,
                         "total": sum(times)},
        "violations": sum(len(r["result"]["validation"]["violations"]) for r in recs),
        "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs),
    }


def _paired(records_a: Mapping[int, dict], records_b: Mapping[int, dict]) -> dict[str, Any]:
    """b - a admitted per common seed; 'comparable' excludes seeds where b stopped on a time limit."""
    seeds = sorted(set(records_a) & set(records_b))
    diffs = [records_b[s]["result"]["admitted"] - records_a[s]["result"]["admitted"] for s in seeds]
    comparable = [s for s in seeds if (records_b[s]["result"]["stop"] or {}).get("kind") != "time_limit"]
    cdiffs = [records_b[s]["result"]["admitted"] - records_a[s]["result"]["admitted"] for s in comparable]
    lo, hi = bootstrap_ci(diffs)
    return {"n": len(seeds), "mean_diff": sum(diffs) / len(diffs) if diffs else None, "ci95": [lo, hi],
            "n_ge": sum(1 for d in diffs if d >= 0), "n_comparable": len(comparable),
            "n_ge_comparable": sum(1 for d in cdiffs if d >= 0),
            "mean_diff_comparable": sum(cdiffs) / len(cdiffs) if cdiffs else None}


def _flying_bands(records: Sequence[dict]) -> dict[str, Any]:
    """Flying times after k admissions (the k admitted UAVs' times), pooled over simulations."""
    from atm4d.common.outputs.plots import band_stats  # lazy: the plots module loads matplotlib

    by_k: dict[int, list[float]] = {}
    groups: dict[int, list[list[float]]] = {}
    newcomer: dict[int, list[float]] = {}
    for r in records:
        for k, stage in enumerate(r["result"]["stages"], start=1):
            by_k.setdefault(k, []).extend(stage["flying_times_s"])
            groups.setdefault(k, []).append(stage["flying_times_s"])
            newcomer.setdefault(k, []).append(stage["flying_times_s"][-1] if r["spec"]["mode"] == "distributed"
                                              else max(stage["flying_times_s"]))
    x, mean, p20, p80 = band_stats(by_k)
    rows = []
    for i, k in enumerate(x.astype(int).tolist()):
        lo, hi = cluster_bootstrap_ci(groups[k])
        rows.append({"k": k, "n_sims": len(groups[k]), "n_samples": len(by_k[k]), "mean_s": float(mean[i]),
                     "p20_s": float(p20[i]), "p80_s": float(p80[i]), "ci95": [lo, hi],
                     "last_or_max_mean_s": sum(newcomer[k]) / len(newcomer[k])})
    return {"rows": rows}


def code_versions(records: Iterable[dict]) -> dict[str, int]:
    """How many records each code version (git commit at run time) produced."""
    out: dict[str, int] = {}
    for r in records:
        v = str((r.get("env") or {}).get("git") or "unknown")
        out[v] = out.get(v, 0) + 1
    return out


def _by_seed(records: Iterable[dict]) -> dict[int, dict]:
    return {int(r["spec"]["seed"]): r for r in records}


def _records_of(store: Store, tasks: Sequence[Task]) -> list[dict]:
    recs = store.records(tasks)
    return [recs[t.key] for t in tasks if t.key in recs]


def summarize_table2(store: Store, tasks: Sequence[Task]) -> dict[str, Any]:
    """Per-approach Table 2 statistics and the paired comparisons on the same instances."""
    recs = _records_of(store, tasks)
    by_app: dict[str, list[dict]] = {}
    for r in recs:
        code = next(c for c, (m, v, _) in APPROACHES.items() if m == r["spec"]["mode"] and v == r["spec"]["variant"])
        by_app.setdefault(code, []).append(r)
    stats = {a: _admission_stats(rs, a) for a, rs in by_app.items()}
    paired = {}
    for a, b in (("DD", "CD"), ("CD", "CB"), ("DD", "DB"), ("DD", "DO")):
        if a in by_app and b in by_app:
            paired[f"{b}-{a}"] = _paired(_by_seed(by_app[a]), _by_seed(by_app[b]))
    return {"approaches": stats, "paired": paired, "n_records": len(recs), "n_tasks": len(tasks),
            "params": recs[0]["spec"]["params"] if recs else None,
            "n_requests": recs[0]["result"]["n_requests"] if recs else None,
            "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs), "code_versions": code_versions(recs)}


def summarize_fig5(store: Store, tasks: Sequence[Task]) -> dict[str, Any]:
    recs = _records_of(store, tasks)
    by_app: dict[str, list[dict]] = {}
    for r in recs:
        code = next(c for c, (m, v, _) in APPROACHES.items() if m == r["spec"]["mode"] and v == r["spec"]["variant"])
        by_app.setdefault(code, []).append(r)
    return {"approaches": {a: {"label": APPROACHES[a][2], "n_sims": len(rs), **_flying_bands(rs)}
                           for a, rs in by_app.items()},
            "n_records": len(recs), "n_tasks": len(tasks),
            "params": recs[0]["spec"]["params"] if recs else None,
            "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs), "code_versions": code_versions(recs)}


def reach_analysis(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Which requests of admission records are out of reach even for a lone UAV at full thrust.

    A request is *beyond reach* when the distance from its start to the nearest point of its
    target cube exceeds :func:`atm4d.common.planning.motion.travel_bound_m` at T: no plan exists whatever the
    other UAVs do (the bound ignores rate limits and stopping, so it never excludes a plan).
    """
    n_req = n_beyond = fail_alone = fail_alone_beyond = sims_beyond = 0
    top = bound_rest = trip_max = None
    for r in records:
        sc, reqs = _load(r["spec"])
        before = n_beyond
        p = sc.params
        failed_alone = {f["uav"] for f in r["result"]["failures"] if f.get("alone_status") == "infeasible"}
        for req in reqs:
            veh = planning_vehicle(req.vehicle or p.vehicle, p)  # closed loop: the force the plan may use
            x0 = np.array(req.start_state)
            gap = np.maximum(np.abs(np.array(req.target_m) - x0[:3]) - 0.5 * p.airspace.target_edge_m, 0.0)
            trip = float(np.linalg.norm(gap))
            bound = travel_bound_m(veh, p.planning.dt_s, p.planning.horizon_steps, float(np.linalg.norm(x0[3:])))
            beyond = trip > bound[-1]
            n_req += 1
            n_beyond += beyond
            if req.uav_id in failed_alone:
                fail_alone += 1
                fail_alone_beyond += beyond
            trip_max = trip if trip_max is None else max(trip_max, trip)
        sims_beyond += n_beyond > before
        if top is None:
            veh = planning_vehicle(p.vehicle, p)
            rest = travel_bound_m(veh, p.planning.dt_s, p.planning.horizon_steps, 0.0)
            bound_rest = float(rest[-1])
            top = top_speed_m_s(veh, p.planning.dt_s)
    return {"n_requests": n_req, "beyond_reach": n_beyond, "sims_with_beyond_reach": sims_beyond,
            "n_sims": len(records), "failed_alone": fail_alone,
            "failed_alone_beyond_reach": fail_alone_beyond, "top_speed_m_s": top,
            "travel_bound_from_rest_m": bound_rest, "longest_trip_m": trip_max}


def summarize_fig6(store: Store, tasks: Sequence[Task]) -> dict[str, Any]:
    recs = _records_of(store, tasks)
    by_sc: dict[str, list[dict]] = {}
    for r in recs:
        by_sc.setdefault(r["spec"]["scenario"], []).append(r)
    out = {}
    for sc, rs in by_sc.items():
        rs = sorted(rs, key=lambda r: r["spec"]["seed"])
        first = [int(r["result"]["admitted"]) for r in rs]
        total = [int(r["result"]["admitted_total"]) for r in rs]
        n_req = max(int(r["result"]["n_requests"]) for r in rs)
        fails = [f for r in rs for f in r["result"]["failures"]]
        solves = [s for r in rs for s in r["result"]["solves"]]
        all_ft = [r["result"]["stages"][-1]["flying_times_s"] for r in rs if r["result"]["stages"]]
        lo, hi = cluster_bootstrap_ci(all_ft)
        n_ft = sum(len(g) for g in all_ft)
        out[sc] = {
            "edge_m": rs[0]["spec"]["params"]["airspace"]["edge_m"], "n_sims": len(rs), "n_requests": n_req,
            "seeds": [r["spec"]["seed"] for r in rs], "admitted_before_first_failure": first,
            "admitted_total": total, "n_all_admitted": sum(1 for t in total if t == n_req),
            "mean_admitted_total": sum(total) / len(total), "ci95_admitted_total": list(bootstrap_ci(total)),
            "failures": {k: sum(1 for f in fails if f["kind"] == k) for k in ("infeasible", "time_limit", "error")},
            "failures_alone_infeasible": sum(1 for f in fails if f.get("alone_status") == "infeasible"),
            "n_solves": len(solves), "nonoptimal_solves": sum(1 for s in solves if nonoptimal(s)),
            "mean_flying_time_s": (sum(sum(g) for g in all_ft) / n_ft) if n_ft else None,
            "ci95_mean_flying_time_s": [lo, hi],
            "violations": sum(len(r["result"]["validation"]["violations"]) for r in rs),
            "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in rs),
            "params": rs[0]["spec"]["params"], "reach": reach_analysis(rs),
            **_flying_bands(rs),
        }
    return {"scenarios": out, "n_records": len(recs), "n_tasks": len(tasks),
            "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs), "code_versions": code_versions(recs)}


def _pair_min_distances(plans: Sequence[Any], params: Any) -> dict[tuple[str, str], float]:
    """Table 1: minimum distance between the expected positions of each pair (steps in scope)."""
    plans = sorted(plans, key=lambda p: p.uav_id)
    out = {}
    for i in range(len(plans)):
        for j in range(i + 1, len(plans)):
            last = pair_last_step(plans[i], plans[j], params)
            d = np.linalg.norm(plans[i].positions_m[: last + 1] - plans[j].positions_m[: last + 1], axis=1)
            out[(plans[i].uav_id, plans[j].uav_id)] = float(d.min())
    return out


def _run_of(rec: dict) -> Any:
    return run_from_dict(rec["result"]["plans"])


def summarize_toy(store: Store, roles: Mapping[str, Any], mc_task: Task | None) -> dict[str, Any]:
    """Toy aggregates (per k), savings, lone times, Table 1 and the Monte Carlo summary."""

    def res(task: Task | None) -> dict | None:
        rec = store.load(task.key) if task is not None else None
        return rec["result"] if rec else None

    lone = res(roles["lone"])
    cases = []
    kmax = max(roles["dist"]) if roles["dist"] else 0
    for k in range(1, kmax + 1):
        d, r, c = res(roles["dist"].get(k)), res(roles["rand"].get(k)), res(roles["cent"].get(k))
        row: dict[str, Any] = {"k": k}
        for name, x in (("dist", d), ("rand", r), ("cent", c)):
            if x is None:
                continue
            row[name] = {"status": x["status"], "order": x["order"], "arrival_steps": x["arrival_steps"],
                         "aggregate_s": x["aggregate_flying_time_s"],
                         "aggregate_paper_convention_s": x["aggregate_paper_convention_s"], "gap": x.get("gap"),
                         "solve_time_s": sum(s["solve_time_s"] for s in x["solves"] if not s.get("hint")),
                         "violations": len(x["validation"]["violations"])}
        if k == 1 and d is not None:
            row["cent"] = dict(row["dist"], note="one UAV: the centralized problem is the distributed one")
        for name in ("dist", "rand"):
            if name in row and "cent" in row and row[name]["aggregate_s"] is not None \
                    and row["cent"]["aggregate_s"] is not None:
                row[f"saving_{name}_s"] = row[name]["aggregate_s"] - row["cent"]["aggregate_s"]
        if k in PAPER["toy_savings_s"]:
            row["paper_saving_s"] = PAPER["toy_savings_s"][k]
        cases.append(row)
    out: dict[str, Any] = {"cases": cases, "lone": lone, "kmax": kmax}
    # Table 1 from the largest centralized plan available (the paper: 4 UAVs)
    for k in sorted(roles["cent"], reverse=True):
        rec = store.load(roles["cent"][k].key)
        if rec and rec["result"]["aggregate_flying_time_s"] is not None:
            run = _run_of(rec)
            plans = [o.plan for o in run.outcomes if o.admitted]
            table = _pair_min_distances(plans, run.params)
            out["table1"] = {"k": k, "pairs": [{"pair": list(p), "min_m": v,
                                                "paper_m": PAPER["table1_m"].get(p) if k == 4 else None}
                                               for p, v in table.items()]}
            break
    if mc_task is not None:
        mc = res(mc_task)
        if mc is not None:
            out["montecarlo"] = mc
            out["montecarlo_key"] = mc_task.key
            out["montecarlo_k"] = mc_task.spec["source"].get("uavs")
    recs = list(store.records(_toy_task_list(roles) + ([mc_task] if mc_task is not None else [])).values())
    total = sum(float(r["wall_time_s"]) for r in recs)
    out["code_versions"] = code_versions(recs)
    out["sim_wall_time_s"] = total
    out["n_tasks"] = len(_toy_task_list(roles)) + (1 if mc_task is not None else 0)
    first = store.load(roles["lone"].key)
    out["params"] = first["spec"]["params"] if first else None
    return out


def toy_total_match(cases: Sequence[Mapping[str, Any]]) -> dict[str, Any] | None:
    """The 4-UAV total closest to the paper's 62 s over the four interpretations."""
    row = next((c for c in cases if c["k"] == 4), None)
    if row is None:
        return None
    cands = []
    for who in ("cent", "dist"):
        x = row.get(who)
        if x is None or x["aggregate_s"] is None:
            continue
        cands.append((abs(x["aggregate_s"] - PAPER["toy_total_4_s"]), who, "arrival_step*dt", x["aggregate_s"]))
        cands.append((abs(x["aggregate_paper_convention_s"] - PAPER["toy_total_4_s"]), who,
                      "(arrival_step-1)*dt", x["aggregate_paper_convention_s"]))
    if not cands:
        return None
    err, who, conv, val = min(cands)
    return {"approach": who, "convention": conv, "value_s": val, "abs_error_s": err}


def reading_score(t2: Mapping[str, Any] | None, toy: Mapping[str, Any] | None) -> dict[str, Any]:
    """Relative errors against the paper's numbers and their mean (lower = closer).

    Metrics: mean admitted of DD and CD (relative to 5.91 and 7.79), the 4-UAV toy total closest
    to 62 s (relative), and the toy savings at k = 2, 3, 4 (absolute error / paper saving).
    A metric without data (e.g. a time-limited case) is left out and listed in ``missing``.
    """
    errs: dict[str, float] = {}
    missing = []
    for a in ("DD", "CD"):
        s = (t2 or {}).get("approaches", {}).get(a)
        if s and s["mean"] is not None:
            errs[f"{a}_mean"] = abs(s["mean"] - PAPER["table2_mean"][a]) / PAPER["table2_mean"][a]
        else:
            missing.append(f"{a}_mean")
    cases = (toy or {}).get("cases", [])
    m = toy_total_match(cases)
    if m:
        errs["toy_total_4"] = m["abs_error_s"] / PAPER["toy_total_4_s"]
    else:
        missing.append("toy_total_4")
    for k, paper in PAPER["toy_savings_s"].items():
        row = next((c for c in cases if c["k"] == k), None)
        if row and row.get("saving_dist_s") is not None:
            errs[f"toy_saving_{k}"] = abs(row["saving_dist_s"] - paper) / paper
        else:
            missing.append(f"toy_saving_{k}")
    score = sum(errs.values()) / len(errs) if errs else None
    return {"errors": errs, "missing": missing, "score": score, "toy_total_match": m}
