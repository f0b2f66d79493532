"""The report's summary table and one section per experiment."""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

from atm4d.reproduce.formatting import _ci_text, _fmt_hms, _md_table, _num
from atm4d.reproduce.paper import APPROACHES, PAPER
from atm4d.reproduce.summaries import toy_total_match


def _verdict(paper: float, measured: float | None, ci: Sequence[float] | None = None) -> str:
    if measured is None:
        return "no data"
    if ci is not None and all(c is not None and math.isfinite(c) for c in ci):
        if ci[0] <= paper <= ci[1]:
            return "within 95% CI"
        return f"**deviation** ({measured - paper:+.2f})"
    return "match" if abs(measured - paper) < 1e-9 else f"**deviation** ({measured - paper:+.2f})"


def budget_text(p: Mapping[str, Any]) -> str:
    """What bounded each solve, from the planning parameters of the records."""
    if p.get("budget") == "work":
        return (f"work budget {p['work_lp_iterations']} LP iterations per planning call, {p['work_nodes']} nodes per "
                f"solve, {p['work_nlp_iterations']} IPOPT iterations per NLP (the same on any machine)")
    return f"time limit {p['time_limit_s']:g} s per solve"


def _except_readings(c: Mapping[str, Any], first: int) -> str:
    """`` (0..9 for `a`, `b`)``: the seeds of the readings run with fewer simulations, by count."""
    by_n: dict[int, list[str]] = {}
    for r, n in sorted((c.get("reading_sims") or {}).items()):
        by_n.setdefault(n, []).append(f"`{r}`")
    return "".join(f" ({first}..{first + n - 1} for {', '.join(rs)})" for n, rs in sorted(by_n.items()))


def budgets_line(S: Mapping[str, Mapping[str, Any]]) -> str:
    """The header's line: the budget and the seeds of each experiment present."""
    if not S:
        return "Budget and seeds: no experiments."
    budgets: dict[str, list[str]] = {}
    seeds = []
    for exp, s in S.items():
        c = s.get("config", {})
        planning = _planning_of(s)
        budgets.setdefault(budget_text(planning) if planning else "no records", []).append(f"`{exp}`")
        first = c.get("seed", 0)
        seeds.append(f"`{exp}` {first}" if exp == "toy" else
                     f"`{exp}` {first}..{first + (c.get('sims') or 1) - 1}"
                     + _except_readings(c, first))
    if len(budgets) == 1:
        budget = f"Budget of every solve: {next(iter(budgets))}."
    else:
        budget = "Budgets: " + "; ".join(f"{', '.join(e)}: {b}" for b, e in budgets.items()) + "."
    return f"{budget} Seeds: {', '.join(seeds)}."


def _param_lines(params: Mapping[str, Any] | None) -> list[str]:
    if not params:
        return ["(no data)"]
    a, v, s, p = params["airspace"], params["vehicle"], params["safety"], params["planning"]
    return [
        f"l = {a['edge_m']:g} m, target cube {a['target_edge_m']:g} m, dt = {p['dt_s']:g} s, T = {p['horizon_steps']}, "
        f"m = {v['mass_kg']:g} kg, eta = {v['air_resistance']:g}, u_max = {v['u_max_n']:g} N, "
        f"Delta-u = {v['du_max_n']:g} N, v_max = {v['v_max_m_s']:g} m/s, "
        f"Sigma_alpha = {v['sigma_alpha_m_s2']} read as **{v['noise_reading']}**, "
        f"1-eps = {s['confidence']}, s = {s['separation_m']:g} m, separation scope **{s['scope']}**, "
        f"first control {p['first_control']}, arrival rule {p['arrival']}, "
        + budget_text(p)
    ]


def _planning_of(s: Mapping[str, Any]) -> Mapping[str, Any]:
    """The planning parameters of an experiment's records: the summary's own, or its first
    airspace's (fig6), or its first reading's Table 2 (sensitivity)."""
    found = [s.get("params")] + [x.get("params") for x in (s.get("scenarios") or {}).values()] \
        + [(r.get("table2") or {}).get("params") for r in s.get("readings") or []]
    return next(((p.get("planning") or {}) for p in found if p), {})


def budget_of(s: Mapping[str, Any]) -> str:
    """The budget an experiment's solves ran under (``work`` or ``time``; records made before the
    work budget existed were bounded by time)."""
    return _planning_of(s).get("budget", "time")


def stop_name(s: Mapping[str, Any]) -> str:
    """What a stop without a plan is in an experiment's tables: the limit of its budget."""
    return "work limit" if budget_of(s) == "work" else "time limit"


def _limit_text(s: Mapping[str, Any]) -> str:
    c = s.get("config", {})
    if budget_of(s) == "work":
        return "work-bounded solves (the budget in the parameters)"
    tl = c.get("time_limit_s")
    if tl is None:
        tl = _planning_of(s).get("time_limit_s")
    return f"time limit {tl:g} s per solve" if tl is not None else "time-bounded solves"


def _config_line(s: Mapping[str, Any]) -> str:
    c = s.get("config", {})
    run = s.get("run", {})
    if s.get("experiment") == "toy":
        what = (f"Deterministic solves (one per case), Monte Carlo {c.get('mc_runs')} runs with seed {c.get('seed')}, "
                f"random planning order drawn with seed {c.get('seed')}")
    else:
        what = f"Simulations: {c.get('sims')} (seeds {c.get('seed')}..{c.get('seed', 0) + (c.get('sims') or 1) - 1})"
        if c.get("reading_sims"):
            what += " except " + ", ".join(f"`{r}` {n}" for r, n in sorted(c["reading_sims"].items()))
    uavs = f", only the first {c['uavs']} UAVs of each instance" if c.get("uavs") else ""
    return (f"{what}, {_limit_text(s)}, formulation `{c.get('formulation')}`{uavs}, "
            f"extra settings {c.get('sets') or 'none'}; the last invocation ran {run.get('ran')} simulations "
            f"({run.get('resumed')} resumed) with {run.get('jobs')} jobs in {_fmt_hms(run.get('elapsed_s', math.nan))}.")


_TITLES = {"toy": "Toy example (Section 6.2, Fig. 3-4, Table 1)", "table2": "Table 2: admitted UAVs (Section 6.3)",
           "fig5": "Fig. 5: flying time vs number of UAVs", "fig6": "Fig. 6: larger airspaces",
           "sensitivity": "Sensitivity to the readings of the set-up"}


def _report_summary_table(S: Mapping[str, Any]) -> list[str]:
    rows = []
    toy = S.get("toy")
    if toy:
        for c in toy["cases"]:
            if c["k"] in PAPER["toy_savings_s"]:
                sv = c.get("saving_dist_s")
                rows.append([f"toy: centralized saving, {c['k']} UAVs (order uav1..)", f"{PAPER['toy_savings_s'][c['k']]:g} s",
                             _num(sv, "g") + " s" if sv is not None else _toy_missing(c), "-", "1 run",
                             _verdict(PAPER["toy_savings_s"][c["k"]], sv)])
        m = toy_total_match(toy["cases"])
        rows.append(["toy: 4-UAV aggregate flying time", "62 s",
                     f"{m['value_s']:g} s ({m['approach']}, {m['convention']})" if m else "no 4-UAV total",
                     "-", "1 run", _verdict(62.0, m["value_s"] if m else None)])
        if "table1" in toy and toy["table1"]["k"] == 4:
            vals = [p["min_m"] for p in toy["table1"]["pairs"]]
            rows.append(["toy Table 1: min expected pair distance range", "13.1-18.65 m",
                         f"{min(vals):.2f}-{max(vals):.2f} m", "-", "1 plan", "see Table 1"])
        mc = toy.get("montecarlo")
        if mc:
            rows.append(["toy Monte Carlo: min distance over all runs", f"{PAPER['mc_min_m']} m",
                         f"{mc['overall_min_distance_m']:.2f} m", "-", f"{mc['runs']} runs",
                         "above d_min" if mc["overall_min_distance_m"] >= min(p["d_min_m"] for p in mc["pairs"])
                         else "**below d_min**"])
            rows.append(["toy Monte Carlo: collisions", "0", str(mc["total_collisions"]), "-", f"{mc['runs']} runs",
                         _verdict(0.0, float(mc["total_collisions"]))])
            rows.append(["toy Monte Carlo: PDF peaks", "~14 and ~18 m",
                         ", ".join(f"{p:.1f}" for p in mc["pdf_peaks_m"]) + " m", "-", f"{mc['runs']} runs", "see Fig. 4"])
    t2 = S.get("table2")
    if t2:
        for a in ("CD", "DD"):
            s = t2["approaches"].get(a)
            if s:
                rows.append([f"Table 2: mean admitted, {s['label']}", f"{PAPER['table2_mean'][a]}",
                             f"{s['mean']:.2f}", _ci_text(s["ci95"]), f"{s['n_sims']} sims",
                             _verdict(PAPER["table2_mean"][a], s["mean"], s["ci95"])])
        cb, cd = t2["approaches"].get("CB"), t2["approaches"].get("CD")
        if cb and cd:
            p = t2["paired"].get("CB-CD")
            rows.append(["Table 2: Centralized Bound vs Centralized Dodecahedron", "close",
                         f"{cb['mean']:.2f} vs {cd['mean']:.2f} (diff {p['mean_diff']:+.2f})" if p else f"{cb['mean']:.2f}",
                         _ci_text(p["ci95"]) if p else "n/a", f"{cb['n_sims']} sims", "see Table 2"])
    f6 = S.get("fig6")
    if f6:
        for sc, s in f6["scenarios"].items():
            rows.append([f"Fig. 6 (l = {s['edge_m']:g} m): simulations with all {s['n_requests']} admitted",
                         f"{PAPER['fig6_sims']}/{PAPER['fig6_sims']} (25 UAVs)", f"{s['n_all_admitted']}/{s['n_sims']}",
                         "-", f"{s['n_sims']} sims",
                         "match" if s["n_all_admitted"] == s["n_sims"] and s["n_requests"] == 25 else
                         ("**deviation**" if s["n_requests"] == 25 else "reduced run")])
    n_viol = sum(_violations_of(s) for s in S.values())
    if S:
        rows.append(["independent validator: violations in admitted plans", "0 (no collision)", str(n_viol), "-",
                     "all records", "match" if n_viol == 0 else "**FAILED**"])
    if not rows:
        return []
    return ["## Summary: measured beside the paper", "",
            *_md_table(["quantity", "paper", "measured", "95% CI", "n", "verdict"], rows), ""]


def _violations_of(s: Mapping[str, Any]) -> int:
    """Validator violations recorded in an experiment's summary (every kind of summary)."""
    if s.get("experiment") == "toy":
        n = sum(c[w]["violations"] for c in s.get("cases", []) for w in ("dist", "rand", "cent") if w in c)
        return n
    if s.get("experiment") == "table2":
        return sum(a["violations"] for a in s["approaches"].values())
    if s.get("experiment") == "fig6":
        return sum(x["violations"] for x in s["scenarios"].values())
    if s.get("experiment") == "sensitivity":
        return sum(_violations_of({**r["table2"], "experiment": "table2"}) + _violations_of({**r["toy"], "experiment": "toy"})
                   for r in s["readings"])
    return 0


def _toy_missing(c: Mapping[str, Any]) -> str:
    parts = []
    for who in ("dist", "cent"):
        x = c.get(who)
        if x is None:
            parts.append(f"{who}: not run")
        elif x["aggregate_s"] is None:
            parts.append(f"{who}: {x['status']}")
    return "no value (" + ", ".join(parts) + ")"


def _report_toy(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    L = [f"## {_TITLES['toy']}", "", _config_line(s), "", "Set-up: " + _param_lines(s.get("params"))[0], ""]
    lone = (s.get("lone") or {}).get("arrival_steps") or {}
    lone_du = ((s.get("lone_du_large") or {}).get("arrival_steps")) or {}
    if lone:
        L += ["Each UAV alone (its minimum flying time, arrival_step * dt):", "",
              *_md_table(["UAV", "alone, this set-up [s]", "alone, Delta-u = 2 u_max [s]"],
                         [[u, _num(a, "g") if a is not None else "infeasible",
                           _num(lone_du.get(u), "g") if lone_du.get(u) is not None else "n/a"]
                          for u, a in lone.items()]), ""]
    rows = []
    for c in s["cases"]:
        def cell(who: str) -> str:
            x = c.get(who)
            if x is None:
                return "-"
            if x["aggregate_s"] is None:
                return f"{x['status']} ({len(x['arrival_steps'])}/{c['k']} planned)"
            gap = x.get("gap")
            g = f", gap {gap:.1%}" if gap else ""
            return f"{x['aggregate_s']:g} s ({x['aggregate_paper_convention_s']:g}){g}"
        rand_order = "-".join(u[3:] for u in c["rand"]["order"]) if c.get("rand") else ""
        rows.append([c["k"], cell("dist"), cell("rand") + (f" order {rand_order}" if rand_order else ""), cell("cent"),
                     _num(c.get("saving_dist_s"), "g"), _num(c.get("saving_rand_s"), "g"),
                     _num(c.get("paper_saving_s"), "g") if c.get("paper_saving_s") is not None else "-"])
    L += ["Aggregate flying times, `arrival_step*dt` (in brackets the paper's convention `(arrival_step-1)*dt`):", "",
          *_md_table(["k", "Distributed (uav1..uavk)", "Distributed (random order)", "Centralized",
                      "saving (vs uav1..)", "saving (vs random)", "paper saving"], rows), ""]
    figs = [n for n in links if n.startswith("toy_") and not n.startswith("toy_mc")]
    if figs:
        L += ["Trajectories (expected positions, dot size growing with time; cf. Fig. 3):", ""]
        L += [f"![{n}]({links[n]})" for n in sorted(figs)] + [""]
    t1 = s.get("table1")
    if t1:
        L += [f"Table 1: minimum expected distance per pair, Centralized Dodecahedron with {t1['k']} UAVs "
              "(UAV numbers as uav1..uav4 of `toy_6_2`; the paper's numbering of the same geometry is assumed):", "",
              *_md_table(["pair", "measured [m]", "paper [m]"],
                         [["-".join(p["pair"]), f"{p['min_m']:.2f}", _num(p["paper_m"], "g") if p["paper_m"] else "-"]
                          for p in t1["pairs"]]), ""]
    else:
        L += ["Table 1: no centralized plan with several UAVs was found (see the aggregates above).", ""]
    mc = s.get("montecarlo")
    if mc:
        k_mc = s.get("montecarlo_k")
        which = f"the {k_mc}-UAV centralized plan" if k_mc else "the centralized plan"
        if k_mc and k_mc != 4:
            which += " (the largest toy case with a centralized plan; the paper's Fig. 4 uses 4 UAVs)"
        L += [f"Monte Carlo of {which}: {mc['runs']} runs (seed {mc['seed']}), scope {mc['scope']}: "
              f"{mc['total_collisions']} collisions, minimum distance {mc['overall_min_distance_m']:.2f} m "
              f"(paper {PAPER['mc_min_m']} m), PDF peaks at {', '.join(f'{p:.1f}' for p in mc['pdf_peaks_m'])} m "
              f"(paper ~14 and ~18 m); fraction of UAV samples outside their 1-eps sphere "
              f"{mc['outside_fraction_uav']:.2g} (eps = {mc['epsilon']:.0e}), largest per-pair-and-step collision "
              f"rate {mc['max_step_collision_rate']:.2g} (bound 2 eps = {mc['bound_per_pair_step']:.0e}).", "",
              *_md_table(["pair", "d_min [m]", "expected-path min [m]", "simulated min [m]", "1st pct [m]",
                          "median [m]", "collisions"],
                         [["-".join(p["pair"]), f"{p['d_min_m']:g}", f"{p['mean_path_min_m']:.2f}",
                           f"{p['sim_min_m']:.2f}", f"{p['p01_m']:.2f}", f"{p['median_m']:.2f}", p["collisions"]]
                          for p in mc["pairs"]]), ""]
        L += [f"![{n}]({links[n]})" for n in ("toy_mc_pdf.png", "toy_mc_pdf_pairs.png") if n in links] + [""]
    else:
        L += ["Monte Carlo: not run (no centralized toy plan with 2 or more UAVs).", ""]
    return L


def _report_table2(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    L = [f"## {_TITLES['table2']}", "", _config_line(s), "", "Set-up: " + _param_lines(s.get("params"))[0], "",
         f"{s.get('n_requests')} UAVs request access one after another in arrival order (uav1, uav2, ...); an "
         "approach stops at the first request without a plan. Centralized: the admitted UAVs and the newcomer are "
         "re-planned jointly, warm-started from the previous joint plans.", ""]
    apps = s["approaches"]
    if not apps:
        return L + ["No records.", ""]
    support = max(len(a["cdf_support"]) for a in apps.values())
    rows = [[a["label"], *[f"{c:.2f}" for c in a["cdf"]], f"{a['mean']:.2f}", _ci_text(a["ci95"]),
             f"{PAPER['table2_mean'].get(code, '-')}"] for code, a in apps.items()]
    L += ["CDF of the number admitted before the first failure, P(N <= n):", "",
          *_md_table(["approach", *[f"n={n}" for n in range(support)], "mean", "95% CI (bootstrap)", "paper mean"], rows),
          ""]
    rows = []
    for a in apps.values():
        st = a["stops"]
        rows.append([a["label"], a["n_sims"], st["none"], st["infeasible"], st["time_limit"], st["error"],
                     a["stops_alone_infeasible"], a["nonoptimal_solves"], a["n_solves"],
                     _num(a["solve_time_s"]["mean"]), _num(a["solve_time_s"]["max"]), a["violations"]])
    stop = stop_name(s)
    L += [f"Why each simulation stopped, and solver statistics (a {stop} without a plan counts as a failure; "
          "'failing UAV infeasible alone' = the UAV cannot reach its target within T even in an empty airspace; "
          "'feasible, gap > 0' = admitted with a plan not proven optimal):", "",
          *_md_table(["approach", "sims", "all admitted", "infeasible", stop, "error",
                      "failing UAV infeasible alone", "feasible, gap > 0", "solves", "mean solve [s]",
                      "max solve [s]", "validator violations"], rows), ""]
    for name, p in s["paired"].items():
        b, a = name.split("-")
        L.append(f"* Paired on the same instances, {APPROACHES[b][2]} - {APPROACHES[a][2]}: mean {p['mean_diff']:+.2f} "
                 f"(95% CI {_ci_text(p['ci95'])}), >= in {p['n_ge']}/{p['n']} simulations; excluding simulations where "
                 f"{APPROACHES[b][2]} stopped on a {stop}: >= in {p['n_ge_comparable']}/{p['n_comparable']}.")
    L.append("")
    if "table2_cdf.png" in links:
        L += [f"![Table 2 CDF]({links['table2_cdf.png']})", ""]
    return L


def _report_fig5(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    L = [f"## {_TITLES['fig5']}", "", _config_line(s), "",
         "From the same simulations as Table 2. At k UAVs in the airspace: the flying times of the k admitted "
         "UAVs (for the centralized approaches, of the latest joint plan), pooled over the simulations that "
         "admitted at least k; mean with a 95% bootstrap CI over simulations, and the 20th-80th percentiles.", ""]
    rows = []
    for a in s["approaches"].values():
        for r in a["rows"]:
            rows.append([a["label"], r["k"], r["n_sims"], f"{r['mean_s']:.2f}", _ci_text(r["ci95"]),
                         f"{r['p20_s']:.1f}", f"{r['p80_s']:.1f}", f"{r['last_or_max_mean_s']:.2f}"])
    L += _md_table(["approach", "k", "sims", "mean [s]", "95% CI", "p20 [s]", "p80 [s]",
                    "mean of newest (distributed) / longest (centralized) [s]"], rows) + [""]
    if "fig5_flying_time.png" in links:
        L += [f"![Fig. 5]({links['fig5_flying_time.png']})", ""]
    return L


def _report_fig6(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    L = [f"## {_TITLES['fig6']}", "", _config_line(s), "",
         "Distributed Dodecahedron, UAVs in arrival order; a UAV without a plan is rejected and the next one goes on.", ""]
    rows = []
    for sc, x in s["scenarios"].items():
        rows.append([f"l = {x['edge_m']:g} m", x["n_sims"], x["n_requests"], f"{x['n_all_admitted']}/{x['n_sims']}",
                     f"{x['mean_admitted_total']:.2f} {_ci_text(x['ci95_admitted_total'])}",
                     f"{sum(x['admitted_before_first_failure']) / x['n_sims']:.2f}",
                     f"{x['failures']['infeasible']}/{x['failures']['time_limit']}/{x['failures']['error']}",
                     x["failures_alone_infeasible"], _num(x["mean_flying_time_s"]), _ci_text(x["ci95_mean_flying_time_s"]),
                     x["violations"]])
    L += _md_table(["airspace", "sims", "UAVs", "all admitted", "mean admitted (95% CI)",
                    "mean admitted before first failure", f"failures infeasible/{stop_name(s)}/error",
                    "failing UAV infeasible alone", "mean flying time [s]", "95% CI", "validator violations"], rows)
    L += ["", "Paper: all 25 UAVs admitted in all 100 simulations for both sizes; the curves stay flat in k and "
          "the l = 100 m times lie above the l = 70 m ones.", ""]
    rows = [[f"l = {x['edge_m']:g} m", r["k"], f"{r['mean_s']:.2f}", f"{r['p20_s']:.1f}", f"{r['p80_s']:.1f}"]
            for x in s["scenarios"].values() for r in x["rows"] if r["k"] in (1, 5, 10, 15, 20, 25) or r == x["rows"][-1]]
    L += _md_table(["airspace", "k", "mean [s]", "p20 [s]", "p80 [s]"], rows) + [""]
    if "fig6_flying_time.png" in links:
        L += [f"![Fig. 6]({links['fig6_flying_time.png']})", ""]
    return L


def _report_fig6_readings(s: Mapping[str, Any]) -> list[str]:
    """Fig. 6 (Distributed Dodecahedron, 25 UAVs, T = 25) under the readings run with --fig6-readings."""
    runs = s.get("fig6_readings") or []
    if not runs:
        return []
    L = ["### Fig. 6 under the readings", "",
         "Distributed Dodecahedron, 25 UAVs in arrival order, a UAV without a plan is rejected and the next one goes "
         f"on (as in `fig6`), with the {stop_name(s)} above. Paper: all 25 admitted in all 100 simulations, flying times "
         "larger at l = 100 m than at l = 70 m.", ""]
    rows = []
    for r in runs:
        for sc, x in sorted(r["scenarios"].items(), key=lambda kv: kv[1]["edge_m"]):
            reach = x.get("reach") or {}
            ft = x["mean_flying_time_s"]
            rows.append([f"`{r['reading']}`", f"{x['edge_m']:g} m", str(x["n_sims"]),
                         f"{x['n_all_admitted']}/{x['n_sims']}",
                         f"{x['mean_admitted_total']:.2f} {_ci_text(x['ci95_admitted_total'])}",
                         f"{x['failures']['infeasible']}/{x['failures']['time_limit']}/{x['failures']['error']}",
                         f"{reach.get('beyond_reach', '-')}/{reach.get('n_requests', '-')}",
                         _num(reach.get("top_speed_m_s"), ".2f"), "-" if ft is None else f"{ft:.2f}",
                         str(x["violations"])])
    L += _md_table(["reading", "airspace", "sims", "all 25 admitted", "mean admitted (95% CI)",
                    f"failures infeasible/{stop_name(s)}/error", "requests beyond reach", "top speed [m/s]",
                    "mean flying time [s]", "validator violations"], rows) + [""]
    return L


_CLOSED_LOOP_NOTE = (
    " Beyond the paper: `closed_loop` = the UAVs track their plans with LQR feedback and the radii come from the "
    "closed-loop covariance, the plan's force limits tightened by the feedback's margins (docs/closed-loop.md); "
    "`rate_applied` = Delta-u also binds the applied force; `track_rF` = LQR force weight F.")


def _report_sensitivity(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    c = s.get("config", {})
    L = [f"## {_TITLES['sensitivity']}", "", _config_line(s), "",
         "Each reading changes the set-up as named: `std` = Sigma_alpha entries are standard deviations (the "
         "default reads them as variances); `until_arrival` = separation only until the earlier UAV of a pair has "
         "arrived (the default keeps it over the whole horizon); `du_large` = Delta-u = 2 u_max, i.e. no rate "
         "limit (the default is Delta-u = 1 N); `sigma_xF` = Sigma_alpha scaled by F; `eta_F` = air resistance F "
         "(the default reads the paper's 0.8 as eta, so phi = 0.2; `eta_0.2` reads it as phi = 0.8). Table 2 uses the "
         "Distributed and Centralized Dodecahedron; the toy uses the order uav1..uav4."
         + (_CLOSED_LOOP_NOTE if any("closed_loop" in str(r.get("reading", "")) for r in s.get("readings", [])) else ""),
         "",
         "Score = mean relative error over the available metrics: |mean admitted - paper| / paper for both "
         "Dodecahedron approaches, |4-UAV toy total - 62| / 62 (closest interpretation), and |saving - paper| / "
         f"paper for the toy savings at k = 2, 3, 4. Lower is closer; a metric without data ({stop_name(s)}) is "
         "left out and listed.", ""]
    rows = []
    for r in sorted(s["readings"], key=lambda r: (r["score"]["score"] is None, r["score"]["score"] or 0.0)):
        a = r["table2"]["approaches"]
        cases = {x["k"]: x for x in r["toy"]["cases"]}
        m = r["score"]["toy_total_match"]

        def mean_ci(code: str) -> str:
            x = a.get(code)
            if not x:
                return "-"
            tl = x["stops"]["time_limit"]
            return f"{x['mean']:.2f} {_ci_text(x['ci95'])}" + (f", {tl} {stop_name(s)} stops" if tl else "")
        lone = (r.get("lone_arrival_steps") or {})
        n_sims = max((x.get("n_sims", 0) for x in a.values()), default=0)
        rows.append([f"`{r['reading']}`", _num(r["score"]["score"], ".3f"), str(n_sims), mean_ci("DD"), mean_ci("CD"),
                     " / ".join(_num(cases.get(k, {}).get("saving_dist_s"), "g") for k in (2, 3, 4)),
                     f"{m['value_s']:g} ({m['approach']}, {m['convention']})" if m else "-",
                     ", ".join("inf" if v is None else str(v) for v in lone.values()),
                     ", ".join(r["score"]["missing"]) or "-"])
    L += _md_table(["reading", "score", "Table-2 sims", "DD mean admitted (paper 5.91)", "CD mean admitted (paper 7.79)",
                    "toy savings k=2/3/4 (paper 1/2/3)", "toy 4-UAV total (paper 62)", "lone toy steps",
                    "missing metrics"], rows) + [""]
    if s["ranking"]:
        best = next(r for r in s["readings"] if r["reading"] == s["ranking"][0])
        base = next((r for r in s["readings"] if r["reading"] == "baseline"), None)
        txt = f"Closest reading: `{best['reading']}` (score {best['score']['score']:.3f}"
        if base and base["score"]["score"] is not None and base is not best:
            txt += f"; baseline {base['score']['score']:.3f}, i.e. {base['score']['score'] - best['score']['score']:.3f} closer"
        L += [txt + ").", ""]
    if "sensitivity_table2.png" in links:
        L += [f"![sensitivity]({links['sensitivity_table2.png']})", ""]
    L += _report_fig6_readings(s)
    del c
    return L
