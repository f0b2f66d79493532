"""The report's deviations section: where the measurements differ from the paper, and why."""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any, Mapping

import numpy as np

from atm4d.common.params import Params
from atm4d.common.validator import safety_radii_m
from atm4d.reproduce.formatting import _ci_text, _num
from atm4d.reproduce.paper import PAPER
from atm4d.reproduce.report_sections import _limit_text, _toy_missing, stop_name
from atm4d.scenarios.loader import pool_points


def _report_deviations(S: Mapping[str, Any]) -> list[str]:
    """Deviations beyond the statistical noise and what the data says about their cause."""
    L = ["## Deviations and their explanations", ""]
    notes = []
    toy = S.get("toy")
    sens = S.get("sensitivity")
    sens_rows = {r["reading"]: r for r in (sens or {}).get("readings", [])}
    if toy:
        lone = (toy.get("lone") or {}).get("arrival_steps") or {}
        lone_du = ((toy.get("lone_du_large") or {}).get("arrival_steps")) or {}
        dt = (toy.get("lone") or {}).get("dt_s", 1.0)
        if lone and all(v is not None for v in lone.values()):
            lo_sum = sum(lone.values()) * dt
            k4 = len(lone) == 4
            du = toy["params"]["vehicle"]["du_max_n"] if toy.get("params") else None
            txt = (f"**Toy total.** Alone, the {len(lone)} toy UAVs need {', '.join(f'{v * dt:g}' for v in lone.values())} s "
                   f"(Delta-u = {du:g} N), {lo_sum:g} s together ({lo_sum - len(lone) * dt:g} s in the paper's "
                   f"`arrival_step - 1` convention): no plan of these {len(lone)} UAVs can have a smaller aggregate.")
            if k4 and lo_sum - 4 * dt > PAPER["toy_total_4_s"]:
                txt += (" The paper's 62 s is below this floor, so the paper's runs cannot have had the 1 N rate limit "
                        "binding as we model it (Eq. 17f with Delta-u = 1 N from the first step on).")
            if lone_du and all(v is not None for v in lone_du.values()):
                s_du = sum(lone_du.values()) * dt
                txt += (f" With Delta-u = 2 u_max (no rate limit) the lone times are "
                        f"{', '.join(f'{v * dt:g}' for v in lone_du.values())} s, floor {s_du:g} s "
                        f"({s_du - len(lone_du) * dt:g} s in the paper's convention).")
            notes.append(txt)
        for c in toy["cases"]:
            if c["k"] in PAPER["toy_savings_s"]:
                sv = c.get("saving_dist_s")
                if sv is None:
                    notes.append(f"**Toy, {c['k']} UAVs:** no saving measured: {_toy_missing(c)}. A {stop_name(toy)} "
                                 f"({_limit_text(toy)}) means SCIP found no plan within it; the paper's GUROBI runs "
                                 "have no stated limit.")
                elif abs(sv - PAPER["toy_savings_s"][c["k"]]) > 1e-9:
                    gap = (c.get("cent") or {}).get("gap")
                    notes.append(f"**Toy, {c['k']} UAVs:** saving {sv:g} s vs the paper's {PAPER['toy_savings_s'][c['k']]:g} s. "
                                 "The toy's initial speeds are not given in the paper (ours are drawn once, see "
                                 "`toy_6_2.toml`), and the distributed result depends on the planning order (the paper "
                                 "used a random order it does not state)"
                                 + (f"; the centralized plan is not proven optimal (gap {gap:.1%})" if gap else "") + ".")
        t1 = toy.get("table1")
        if t1 and t1["k"] == 4:
            diffs = [abs(p["min_m"] - p["paper_m"]) for p in t1["pairs"] if p["paper_m"]]
            notes.append(f"**Table 1:** measured pair minima differ from the paper's by up to {max(diffs):.2f} m "
                         f"(mean {sum(diffs) / len(diffs):.2f} m). Distances of an optimal plan are not unique (many plans "
                         "share the optimal flying time), so only the range and the qualitative pattern can be compared.")
    t2 = S.get("table2")
    if t2:
        for code in ("CD", "DD"):
            a = t2["approaches"].get(code)
            if not a:
                continue
            paper = PAPER["table2_mean"][code]
            lo, hi = a["ci95"]
            if lo <= paper <= hi:
                continue
            st = a["stops"]
            stops = a["n_sims"] - st["none"]
            txt = (f"**Table 2, {a['label']}:** mean {a['mean']:.2f} (95% CI {_ci_text(a['ci95'])}) vs the paper's {paper}. "
                   f"Of {a['n_sims']} simulations {st['none']} admitted everyone; of the {stops} stops {st['infeasible']} "
                   f"were infeasible solves, {st['time_limit']} {stop_name(t2)}s without a plan "
                   f"({_limit_text(t2)}) and {st['error']} errors; in "
                   f"{a['stops_alone_infeasible']} stops the failing UAV cannot reach its target within T even alone.")
            if a["stops_alone_infeasible"]:
                txt += " Those UAVs are rejected by every approach, whatever the others do."
            if st["time_limit"]:
                txt += (f" {stop_name(t2).capitalize()} stops make the measured mean a lower bound of what a larger "
                        "limit would admit.")
            best = _best_reading_for(sens_rows, code)
            if best:
                txt += (f" In the sensitivity runs the reading `{best[0]}` gives {best[1]:.2f} (the closest to the paper"
                        f" among those run).")
            notes.append(txt)
    f6 = S.get("fig6")
    if f6:
        for sc, x in f6["scenarios"].items():
            if x["n_requests"] == 25 and x["n_all_admitted"] < x["n_sims"]:
                f = x["failures"]
                notes.append(f"**Fig. 6, l = {x['edge_m']:g} m:** all 25 admitted in {x['n_all_admitted']}/{x['n_sims']} "
                             f"simulations (paper: all). Failures: {f['infeasible']} infeasible ({x['failures_alone_infeasible']} "
                             f"of them infeasible even alone), {f['time_limit']} {stop_name(f6)}s, {f['error']} errors."
                             + _reach_text(x, sc, S.get("sensitivity")))
    notes += _radius_notes(S)
    notes.append("**Solver.** The paper used GUROBI with no stated time limit; we use SCIP with the limits given "
                 "above per solve. Optimal values agree whenever both prove optimality; differences arise only from "
                 "stops at those limits (counted above) and from ties between optimal plans.")
    return L + [f"* {n}" for n in notes] + [""]


def _reach_text(x: Mapping[str, Any], scenario: str, sens: Mapping[str, Any] | None) -> str:
    """Why UAVs fail even alone: the speed the dynamics allow (from :func:`reach_analysis`), and
    what fig6 gave under other readings in the sensitivity runs."""
    r = x.get("reach")
    if not r or not r["failed_alone"] or r["top_speed_m_s"] is None:
        return ""
    veh = x["params"]["vehicle"]
    T = x["params"]["planning"]["horizon_steps"]
    why = (f"gamma u_max / (1 - phi); v_max = {veh['v_max_m_s']:g} m/s never binds then"
           if r["top_speed_m_s"] < veh["v_max_m_s"] else "v_max")
    txt = (f" Why UAVs fail even alone: with phi = 1 - eta = {1.0 - veh['air_resistance']:g} the mean speed can never "
           f"exceed {r['top_speed_m_s']:.2f} m/s ({why}), so from rest a UAV covers at most {r['travel_bound_from_rest_m']:.0f} m in T = {T} steps. "
           f"{r['beyond_reach']} of the {r['n_requests']} requests ({r['beyond_reach'] / r['n_requests']:.0%}) have a "
           f"target farther than that bound (longest trip {r['longest_trip_m']:.0f} m), and they account for "
           f"{r['failed_alone_beyond_reach']} of the {r['failed_alone']} alone-infeasible failures; the others are "
           "within the bound but cannot also brake to stay in the target cube under the rate limit "
           f"(Delta-u = {veh['du_max_n']:g} N per step). {r['sims_with_beyond_reach']} of the {r['n_sims']} "
           "simulations contain at least one request beyond reach, so under this reading of Eq. 1 they cannot admit "
           "everyone whatever the planner does; faster dynamics (for instance phi = 0.8, the `eta_0.2` reading, whose "
           "speed is capped only by v_max) remove that limit.")
    other = [(f["reading"], f["scenarios"][scenario]) for f in (sens or {}).get("fig6_readings", [])
             if scenario in f["scenarios"]]
    if other:
        txt += " In the sensitivity runs: " + "; ".join(
            f"`{name}` admitted all {y['n_requests']} in {y['n_all_admitted']}/{y['n_sims']} simulations (mean "
            f"{y['mean_admitted_total']:.2f}, top speed {_num((y.get('reach') or {}).get('top_speed_m_s'), '.2f')} m/s)"
            for name, y in other) + "."
    else:
        txt += " Fig. 6 was not run under other readings (`--fig6-readings`)."
    return txt


def _radius_notes(S: Mapping[str, Any]) -> list[str]:
    """What the growing 1-eps radii r_t (Eq. 6) imply under each noise reading, from the set-up."""
    out = []
    sources = [(exp, what, (S.get(exp) or {}).get("params")) for exp, what in (("toy", "toy"), ("table2", "Table 2"))]
    for x in ((S.get("fig6") or {}).get("scenarios") or {}).values():
        sources.append(("fig6", f"Fig. 6, l = {x['edge_m']:g} m", x.get("params")))
    for exp, what, pdict in sources:
        if not pdict:
            continue
        params = Params.from_dict(pdict)
        v = params.vehicle
        sep = {}
        for reading in ("variance", "std"):
            veh = dataclasses.replace(v, noise_reading=reading)
            r = safety_radii_m(veh, params)
            sep[reading] = 2.0 * r + 2.0 * v.chassis_radius_m + params.safety.separation_m
        T = params.planning.horizon_steps
        mid = T // 2
        txt = (f"**Required separation ({what} set-up).** d_t = r_i + r_j + d_min grows with t: at t = {mid} it is "
               f"{sep['variance'][mid]:.1f} m reading Sigma_alpha as variances and {sep['std'][mid]:.1f} m as standard "
               f"deviations; at T = {T}, {sep['variance'][T]:.1f} m and {sep['std'][T]:.1f} m (this run reads them as "
               f"{v.noise_reading}, scope {params.safety.scope}).")
        if exp == "toy":
            t_star = next((t for t in range(T + 1) if sep["variance"][t] > 13.1), None)
            if t_star is not None:
                txt += (f" The paper's smallest Table 1 pair minimum (13.1 m) is below the variance-reading d_t from "
                        f"t = {t_star} on, while the standard-deviation reading never asks for more than "
                        f"{sep['std'].max():.1f} m: a crossing 13.1 m apart after t = {t_star} is allowed only under the "
                        "latter.")
        else:
            pool = pool_points("corners_edges_faces", params.airspace.edge_m)
            d = [float(np.linalg.norm(a - b)) for a, b in itertools.combinations(pool, 2)]
            for reading in ("variance", "std"):
                need = sep[reading][T] - math.sqrt(3) * params.airspace.target_edge_m  # both anywhere in their cubes
                frac = sum(1 for x in d if x < need) / len(d)
                txt += (f" Under the {reading} reading with separation over the whole horizon, two UAVs parked at "
                        f"targets less than {need:.1f} m apart (centre to centre, allowing for the {params.airspace.target_edge_m:g} m "
                        f"target cubes) cannot both stay to T: {frac:.0%} of the pairs of pool points.")
        out.append(txt)
    return out


def _best_reading_for(rows: Mapping[str, Any], code: str) -> tuple[str, float] | None:
    best = None
    for name, r in rows.items():
        a = r["table2"]["approaches"].get(code)
        if a and a["mean"] is not None:
            err = abs(a["mean"] - PAPER["table2_mean"][code])
            if best is None or err < best[2]:
                best = (name, a["mean"], err)
    return (best[0], best[1]) if best else None
