"""Planner speed: the literal formulation ("baseline") against the fast path, side by side.

Run ``python -m benchmarks.planner [--workload table2|large|central|all] [--seeds N]
[--reading R] [--variant dodecahedron|bound|optimum] [--compare REF,CAND] [--bound-before-turn]
[--json out.json] [--png out.png]``.
``--reading`` takes a reading of the reproduction (``sigma_x0.2``, ``std``, ``eta_0.2+std``, ...:
see ``atm4d.reproduce.readings.parse_reading``), so the workloads can be measured where the
airspace is actually used rather than only under the default reading, where most solves are
infeasible. Prints one table per workload: per-solve median, p95 and max wall time
(model build + solve + independent validation), total time, infeasible / time-limit counts, objective
agreement and, for the sequential workloads, the mean admitted per seed (plans per sequence),
with the baseline/fast ratio. Both formulations face exactly the same
instances: every solve of the fast path is made against the committed set that the baseline
produced, so objectives are comparable one to one. The run fails loudly (exit 1) if any
objective differs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import platform
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from atm4d.common import choices
from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning.bounds import clear_turn_caches, prepare_turn
from atm4d.common.planning.planner import plan_centralized, plan_distributed
from atm4d.common.types import SolveResult, SolveStatus
from atm4d.common.process.flags import figure_suffixes
from atm4d.nm import fallback_after as fallback_after_flag
from atm4d.reproduce.readings import parse_reading
from atm4d.scenarios.loader import load_scenario
from atm4d.scenarios.overrides import apply_overrides
from benchmarks.plot import WORKLOADS, plot_result

#: (reference, candidate) by default: the literal formulation against the fast path; --compare and
#: --variant change them
COMPARED = (choices.PlanChoice(formulation=choices.BASELINE.name), choices.PlanChoice(formulation=choices.FAST.name))


@dataclass
class Tally:
    times_s: list[float] = field(default_factory=list)
    statuses: list[str] = field(default_factory=list)
    objectives: list[float] = field(default_factory=list)
    labels: list[str] = field(default_factory=list)
    runs: int = 0  # sequences of requests (seeds) the solves belong to, for the mean admitted
    probes: list[list[tuple[int, str, float]]] = field(default_factory=list)  # live: (slot, status, wall s)
    delays: list[int] = field(default_factory=list)  # live: steps waited on the ground, per plan
    turns: list[float] = field(default_factory=list)  # live: wall s of every turn (several per request with a budget)
    fallbacks: int = 0  # live: requests answered by the obstacle-free slot after an undecided search
    sizes: list[int] = field(default_factory=list)  # central: UAVs planned jointly, per solve
    pre_turn_s: float = 0.0  # --bound-before-turn: the obstacle-free solves made before the timed ones
    binaries: list[int] = field(default_factory=list)  # obstacles: the largest model's binaries, per solve

    def add(self, res: SolveResult, wall_s: float, label: str = "", *, status: str | None = None,
            objective: float | None = None, size: int | None = None) -> None:
        if size is not None:
            self.sizes.append(size)
        self.labels.append(label)
        self.times_s.append(wall_s)
        self.statuses.append(status or status_label(res))
        self.objectives.append(_objective(res) if objective is None else objective)

    def solve_before_turn(self, req, params: Params, choice: choices.PlanChoice) -> None:
        """What the request's turn needs of the request alone (its obstacle-free optimum, and the
        face supports if ``choice``'s formulation uses them: ``bounds.prepare_turn``), solved into
        the planner's caches as its agent does while it waits for its turn; its time goes to
        ``pre_turn_s``, not to the solves."""
        self.pre_turn_s += _timed(prepare_turn, req, params, choice)[1]

    def row(self) -> dict:
        t = np.array(self.times_s) if self.times_s else np.zeros(1)
        plans = self.statuses.count("optimal") + self.statuses.count("feasible")
        return {
            "mean_admitted": plans / self.runs if self.runs else float("nan"),
            "solves": len(self.times_s),
            "median_s": float(np.median(t)),
            "p95_s": float(np.percentile(t, 95)),
            "max_s": float(t.max()),
            "total_s": float(t.sum()),
            "optimal": self.statuses.count("optimal"),
            "infeasible": self.statuses.count("infeasible"),
            "time_limit": self.statuses.count("time_limit"),
            "work_limit": self.statuses.count("work_limit"),
            "feasible_gap": self.statuses.count("feasible"),
            "error": self.statuses.count("error"),
            **(_probe_row(self.probes, self.delays, float(t.sum())) if self.probes else {}),
            **({"pre_turn_s": self.pre_turn_s} if self.pre_turn_s else {}),
            **({"binaries_mean": float(np.mean(self.binaries)), "binaries_max": int(max(self.binaries))}
               if self.binaries else {}),
        }


def status_label(res: SolveResult) -> str:
    """A solve's status in the benchmark's rows and JSON: its outcome, except that a stopped solve
    with a plan counts as ``feasible`` (the rows' ``feasible_gap``, the plots' "with a gap")."""
    return "feasible" if res.has_plan and res.status is not SolveStatus.OPTIMAL else res.status.value


def _probe_row(probes: list[list[tuple[int, str, float]]], delays: list[int], total_s: float) -> dict:
    """Live workload: slots probed per request, the share of the time spent on slots refuted,
    and the delays (steps on the ground) of the plans."""
    refuting = sum(w for ps in probes for _, st, w in ps if st == "infeasible")
    d = np.array(delays if delays else [0])
    return {"probes_mean": float(np.mean([len(ps) for ps in probes])),
            "refuting_share": refuting / total_s if total_s > 0 else 0.0,
            "delay_mean_steps": float(d.mean()), "delay_p95_steps": float(np.percentile(d, 95)),
            "delay_max_steps": int(d.max())}


def _objective(res: SolveResult) -> float:
    """Aggregate arrival steps of the plans (comparable across formulations), NaN if none."""
    if not res.has_plan:
        return float("nan")
    return float(sum(p.arrival_step for p in res.plans))


def _timed(fn, *args, **kwargs) -> tuple[SolveResult, float]:
    t0 = time.perf_counter()
    res = fn(*args, **kwargs)
    return res, time.perf_counter() - t0


def _progress(label: str, i: int, n: int, t0: float) -> None:
    el = time.perf_counter() - t0
    eta = el / max(i, 1) * (n - i)
    print(f"\r[{label}] {i}/{n}  elapsed {el:6.1f} s  eta {eta:6.1f} s", end="", file=sys.stderr, flush=True)
    if i == n:
        print(file=sys.stderr)


def reading_params(params: Params, reading: str, time_limit_s: float) -> Params:
    """``params`` under a reading of the reproduction, with the benchmark's time limit."""
    params = apply_overrides(params, parse_reading(reading, params.vehicle))
    return params.replace(planning={"time_limit_s": time_limit_s})


def workload_sequential(scenario: str, seeds: list[int], time_limit_s: float, label: str,
                        count: int | None = None, compared: tuple[choices.PlanChoice, choices.PlanChoice] = COMPARED,
                        reading: str = "baseline", bound_before_turn: bool = False) -> dict[str, Tally]:
    """UAVs of each seed's scenario request one after another (Distributed, the variant of
    ``compared``; the tallies by formulation name).

    With ``bound_before_turn`` each request's obstacle-free optimum is solved before its timed
    solve, as an agent does while it waits for its turn (``uav_agent.core``), and tallied apart
    (``pre_turn_s``): the times are then what the NM waits for.
    """
    ref, cand = (c.formulation for c in compared)
    tallies = {c.formulation: Tally(runs=len(seeds)) for c in compared}
    t0 = time.perf_counter()
    for i, seed in enumerate(seeds):
        sc = load_scenario(scenario, seed=seed)
        params = reading_params(sc.params, reading, time_limit_s)
        reqs = sc.requests[:count] if count else sc.requests
        committed = []
        for req in reqs:
            results = {}
            for c in compared:
                f = c.formulation
                clear_turn_caches()  # each formulation pays for its own bounds
                if bound_before_turn:
                    tallies[f].solve_before_turn(req, params, c)
                res, wall = _timed(plan_distributed, req, committed, params, choice=c)
                tallies[f].add(res, wall, f"seed {seed} {req.uav_id} ({len(committed)} committed)")
                results[f] = res
            base = results[ref]
            if base.has_plan:
                committed.append(base.plans[0])
            elif results[cand].has_plan and base.status.stopped:
                committed.append(results[cand].plans[0])
        _progress(label, i + 1, len(seeds), t0)
    return tallies


def workload_obstacles(scenario: str, time_limit_s: float, choice: choices.PlanChoice,
                       reading: str = "baseline") -> dict[str, Tally]:
    """What the static obstacles cost per solve: the scenario's UAVs request one after another
    (Distributed, ``choice``), each solved twice against the same committed set -- with the
    scenario's obstacles and with none -- and the plan made with them committed. The tallies
    are ``"with"`` and ``"without"``; a solve's model size is in its result's stats."""
    sc = load_scenario(scenario)
    with_obs = reading_params(sc.params, reading, time_limit_s)
    if not with_obs.airspace.obstacles:
        raise ConfigError(f"scenario {scenario!r} has no obstacle: nothing to compare")
    without = with_obs.replace(airspace={"obstacles": ()})
    tallies = {"with": Tally(runs=1), "without": Tally(runs=1)}
    committed = []
    t0 = time.perf_counter()
    for i, req in enumerate(sc.requests):
        made = {}
        for name, params in (("with", with_obs), ("without", without)):
            clear_turn_caches()
            made[name], wall = _timed(plan_distributed, req, committed, params, choice=choice)
            tallies[name].add(made[name], wall, f"{req.uav_id} ({len(committed)} committed)")
            tallies[name].binaries.append(made[name].stats.n_binaries)
        if made["with"].has_plan:
            committed.append(made["with"].plans[0])
        _progress("obstacles", i + 1, len(sc.requests), t0)
    return tallies


def workload_centralized(seeds: list[int], sizes: list[int], time_limit_s: float,
                         compared: tuple[choices.PlanChoice, choices.PlanChoice] = COMPARED,
                         reading: str = "baseline") -> dict[str, Tally]:
    """Centralized, the variant of ``compared``, with the first k UAVs of the Section 6.1 set-up."""
    tallies = {c.formulation: Tally() for c in compared}
    t0 = time.perf_counter()
    jobs = [(s, k) for s in seeds for k in sizes]
    for i, (seed, k) in enumerate(jobs):
        sc = load_scenario("paper_6_1", seed=seed)
        params = reading_params(sc.params, reading, time_limit_s)
        for c in compared:
            clear_turn_caches()
            res, wall = _timed(plan_centralized, sc.requests[:k], params, choice=c)
            tallies[c.formulation].add(res, wall, f"seed {seed} k={k}", size=k)
        _progress("central", i + 1, len(jobs), t0)
    return tallies


def workload_live(scenario: str, seeds: list[int], time_limit_s: float, duration_s: float,
                  compared: tuple[choices.PlanChoice, choices.PlanChoice] = COMPARED, reading: str = "baseline",
                  lead_steps: int = 2, budget_s: float | None = None,
                  max_undecided: int | None = None, probe_cap_s: float | None = None,
                  fallback_after: int | None = 0, improve_share: float | None = None,
                  bound_before_turn: bool = False) -> dict[str, Tally]:
    """The planning of a live session (``atm4d traffic``) on a simulated clock, in this process.

    The scenario's ``[traffic]`` table gives the Poisson rate, the pads and the longest delay;
    a request arriving at step ``a`` is served the window ``[a + lead_steps, + max delay]`` by
    the slot search of the live service (:func:`plan_first_slot`) against the committed plans
    still in the air then, exactly what an agent solves at its grant. The clock does not wait
    for planning (one request at a time, each decided at its arrival step), so every
    formulation meets the same sequence of instances: the reference's plans are the ones
    committed. A request's answer counts as proven ("optimal") only when every earlier slot
    was refuted and its own solve is optimal (the earliest departure, then the earliest
    arrival); its objective is the absolute arrival step. ``budget_s`` bounds each turn's
    whole slot search, as ``--turn-budget`` in the service: a turn that ends undecided is
    granted again later, up to ``LiveConfig.max_undecided`` times; a request's time is then the
    sum of its turns (its decision latency without the queue). ``probe_cap_s`` bounds each
    slot's solve inside a turn (``--probe-cap``; not an option of the service, which docs/live.md
    compares it with). ``fallback_after`` is the service's ``--fallback-after``: from that
    many undecided turns of a request on (and at its last allowed one), a turn that decides no
    slot answers with :func:`atm4d.common.planning.slots.free_slot`'s; None: never.
    ``improve_share`` (``--improve-share``, not offered by the service) keeps that share of each
    turn's budget for probing the slots before the fallback's, downwards.
    ``bound_before_turn``: the request's obstacle-free optimum is solved before its first turn,
    as its agent does while it waits for the grant, and tallied apart (``pre_turn_s``).
    """
    from atm4d.common.planning.slots import plan_first_slot
    from atm4d.nm import LiveConfig
    from atm4d.common.planning.timeline import constraining
    from atm4d.traffic.arrivals import choose_pair, poisson_times, session_pool, traffic_request

    ref, cand = (c.formulation for c in compared)
    tallies = {c.formulation: Tally(runs=len(seeds)) for c in compared}
    if max_undecided is None:
        max_undecided = LiveConfig().max_undecided
    policy = LiveConfig(turn_budget_s=budget_s, max_undecided=max_undecided, fallback_after=fallback_after)
    for k, seed in enumerate(seeds):
        t0 = time.perf_counter()  # the eta of this session: the next one's arrivals are not drawn yet
        sc = load_scenario(scenario, seed=seed)
        params = reading_params(sc.params, reading, time_limit_s)
        if params.safety.scope == "horizon":
            raise ConfigError(f"{scenario}: live traffic needs UAVs that land (safety.scope dwell or until_arrival)")
        traffic = sc.traffic
        dt = params.planning.dt_s
        max_delay = int(round(traffic.get("max_delay_s", 60.0) / dt))
        dwell = params.safety.dwell_steps
        pool = session_pool(sc.requests, params, traffic.get("pads"), seed)
        d_min = 2 * params.vehicle.chassis_radius_m + params.safety.separation_m
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xBAD5])
        committed: list = []
        in_use: dict[str, tuple[tuple, int]] = {}  # pads held: (pair, step the UAV is gone)
        times = poisson_times(traffic.get("rate_per_min", 20.0), duration_s, seed)
        for i, t in enumerate(times):
            step = math.ceil(t / dt - 1e-9)
            in_use = {u: v for u, v in in_use.items() if v[1] > step}
            pair = choose_pair(pool, [q for v in in_use.values() for q in (v[0][0][:3], v[0][1])], d_min, rng)
            if pair is None:
                continue  # every pad in use: the traffic source skips the arrival too
            uid = f"t{i + 1:04d}"
            req = traffic_request(uid, pair, max_delay)
            first = step + lead_steps
            live = constraining(committed, first, params.safety)
            results = {}
            for c in compared:
                f = c.formulation
                clear_turn_caches()  # an agent is a fresh process: no bound cached from others
                if bound_before_turn:
                    tallies[f].solve_before_turn(req, params, c)
                probes: list[tuple[int, str, float]] = []

                def one(r, c, p, _probes=probes, **kw):
                    res, w = _timed(plan_distributed, r, c, p, **kw)
                    _probes.append((r.start_step, res.status.value, round(w, 4)))
                    return res

                # with a budget, as the service with --turn-budget: a turn that ends undecided is
                # granted again later (the clock moved on by the turn's whole steps), its window's
                # end kept, up to max_undecided times
                turns: list[float] = []
                at = step
                while True:
                    sr, wall = _timed(plan_first_slot, req, live, params, at + lead_steps, first + max_delay,
                                      solve_one=one, budget_s=budget_s, probe_cap_s=probe_cap_s,
                                      fallback=policy.fallback_at(len(turns)), improve_share=improve_share,
                                      choice=c)
                    turns.append(wall)
                    at += max(1, math.ceil(wall / dt - 1e-9))
                    if (budget_s is None or sr.result.has_plan or not sr.result.status.stopped
                            or len(turns) > max_undecided or at + lead_steps > first + max_delay):
                        break
                proven = (sr.result.status is SolveStatus.OPTIMAL and len(turns) == 1
                          and all(st == "infeasible" for _, st, _ in probes[:-1]))
                status = "optimal" if proven else ("feasible" if sr.result.has_plan else sr.result.status.value)
                arrival = float(sr.start_step + sr.result.plans[0].arrival_step) if sr.result.has_plan \
                    else float("nan")
                tallies[f].add(sr.result, sum(turns), f"seed {seed} {uid} at step {step} ({len(live)} in the air)",
                               status=status, objective=arrival)
                tallies[f].probes.append(probes)
                tallies[f].turns += turns
                tallies[f].fallbacks += sr.fallback
                if sr.start_step is not None:
                    tallies[f].delays.append(sr.start_step - first)
                results[f] = sr
            _progress(f"live session {k + 1} of {len(seeds)}, seed {seed}", i + 1, len(times), t0)
            chosen = results[ref] if results[ref].result.has_plan else results[cand]
            if chosen.result.has_plan:
                plan = dataclasses.replace(chosen.result.plans[0], start_step=chosen.start_step)
                committed.append(plan)
                in_use[uid] = (pair, chosen.start_step + plan.arrival_step + dwell + 1)
    return tallies


def agreement(tallies: dict[str, Tally]) -> tuple[int, int, list[str]]:
    """(#compared, #equal, indices that differ) over solves where both proved optimality or
    infeasibility."""
    a, b = tallies.values()
    compared = equal = 0
    bad = []
    for i, (sa, sb) in enumerate(zip(a.statuses, b.statuses)):
        decided = {"optimal", "infeasible"}
        if sa in decided and sb in decided:
            compared += 1
            oa, ob = a.objectives[i], b.objectives[i]
            same = (sa == sb) and (np.isnan(oa) and np.isnan(ob) or oa == ob)
            equal += int(same)
            if not same:
                bad.append(f"{a.labels[i]}: {oa:g} vs {ob:g}")
    return compared, equal, bad


def proven_by_size(tally: Tally) -> dict[int, tuple[int, int]]:
    """Joint solves proven optimal and solves in all, per number of UAVs planned jointly."""
    out: dict[int, tuple[int, int]] = {}
    for k, status in zip(tally.sizes, tally.statuses):
        n_opt, n = out.get(k, (0, 0))
        out[k] = (n_opt + (status == "optimal"), n + 1)
    return dict(sorted(out.items()))


def print_table(name: str, tallies: dict[str, Tally], per: str = "solves", step_s: float = 1.0,
                same_problems: bool = True) -> dict:
    """One workload's table; ``same_problems`` False when the two tallies solve different
    problems (with and without obstacles), whose objectives are not compared."""
    rows = {f: t.row() for f, t in tallies.items()}
    comp, eq, bad = agreement(tallies) if same_problems else (0, 0, [])
    print(f"\n== {name} ==")
    hdr = (f"{'':10s} {per[:6]:>6s} {'median s':>9s} {'p95 s':>8s} {'max s':>8s} {'total s':>9s} {'optim':>6s} "
           f"{'infeas':>6s} {'tlimit':>6s} {'wlimit':>6s} {'gap':>4s} {'err':>4s} {'admitted':>8s}")
    print(hdr)
    for f in rows:
        r = rows[f]
        print(f"{f:10s} {r['solves']:6d} {r['median_s']:9.3f} {r['p95_s']:8.3f} {r['max_s']:8.3f} {r['total_s']:9.2f} "
              f"{r['optimal']:6d} {r['infeasible']:6d} {r['time_limit']:6d} {r['work_limit']:6d} {r['feasible_gap']:4d} {r['error']:4d} "
              f"{r['mean_admitted']:8.2f}")
    for f, t in tallies.items():
        if t.probes:  # live: the latency against the step, and where it went
            within = float(np.mean(np.array(t.times_s) <= step_s))
            turns = np.array(t.turns if t.turns else [np.nan])
            rows[f].update(within_step=within, turns=len(t.turns), turn_p95_s=float(np.percentile(turns, 95)),
                           turns_within_step=float(np.mean(turns <= step_s)), fallbacks=t.fallbacks)
            print(f"{f:10s} {100 * within:5.1f} % of the requests decided within one {step_s:g} s step "
                  f"({len(t.turns)} turns, p95 {rows[f]['turn_p95_s']:.3f} s, "
                  f"{100 * rows[f]['turns_within_step']:.1f} % within the step); "
                  f"{rows[f]['probes_mean']:.2f} slots probed per request, "
                  f"{100 * rows[f]['refuting_share']:.0f} % of the time on slots refuted; delay mean "
                  f"{rows[f]['delay_mean_steps']:.2f} / p95 {rows[f]['delay_p95_steps']:.0f} / max "
                  f"{rows[f]['delay_max_steps']} steps"
                  + (f"; {t.fallbacks} answered by the obstacle-free slot" if t.fallbacks else ""))
    for f, t in tallies.items():
        if t.pre_turn_s:
            print(f"{f:10s} + {t.pre_turn_s:.2f} s of obstacle-free solves before the turns (not in the times above)")
    for f, t in tallies.items():
        if t.sizes:  # central: how many of each size were proven optimal within the limit
            rows[f]["proven_by_size"] = by_size = proven_by_size(t)
            print(f"{f:10s} proven optimal per size: "
                  + ", ".join(f"{k} UAVs {n_opt}/{n}" for k, (n_opt, n) in by_size.items()))
    ra, rb = rows.values()
    ratio = {k: (ra[k] / rb[k] if rb[k] > 0 else float("inf")) for k in ("median_s", "p95_s", "max_s", "total_s")}
    print(f"{'ratio':10s} {'':6s} {ratio['median_s']:9.1f}x {ratio['p95_s']:7.1f}x {ratio['max_s']:7.1f}x {ratio['total_s']:8.1f}x")
    if same_problems:
        print(f"objective agreement: {eq}/{comp} decided solves equal" + (f"; DIFFER at {bad}" if bad else ""))
    solves = {f: [{"label": lab, "status": st, "wall_s": round(w, 4), "objective": None if np.isnan(o) else o}
                  for lab, st, w, o in zip(t.labels, t.statuses, t.times_s, t.objectives)]
              for f, t in tallies.items()}
    return {"rows": rows, "ratio": ratio, "compared": comp, "equal": eq, "differ": bad, "solves": solves}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workload", choices=WORKLOADS + ("all", "obstacles"), default="all",
                    help="the workload (all: the four before obstacles; obstacles: the solves of --scenario with "
                         "its static obstacles and without them, the candidate formulation)")
    ap.add_argument("--scenario", default="buildings_demo",
                    help="the obstacles workload's scenario (default buildings_demo)")
    ap.add_argument("--seeds", type=int, default=30, help="seeds of the Table-2 workload (default 30)")
    ap.add_argument("--central-seeds", type=int, default=10)
    ap.add_argument("--central-sizes", default="2,3,4,5,6,7,8")
    ap.add_argument("--live-seeds", type=int, default=2, help="sessions of the live workload (default 2)")
    ap.add_argument("--live-duration", type=float, default=180.0,
                    help="simulated seconds of each live session of live_6_1 (default 180)")
    ap.add_argument("--lead-steps", type=int, default=2,
                    help="live: steps between a request's arrival and its earliest departure (default 2)")
    ap.add_argument("--live-budget", type=float, default=None, metavar="S",
                    help="live: wall seconds for each request's whole slot search (default: none, each "
                         "slot's solve has --time-limit)")
    ap.add_argument("--max-undecided", type=int, default=None, metavar="N",
                    help="live, with --live-budget: turns that may end undecided before a request is refused "
                         "(default: the live service's)")
    ap.add_argument("--probe-cap", type=float, default=None, metavar="S",
                    help="live: wall seconds for one slot's solve at most, then the next slot (default: none)")
    ap.add_argument("--fallback-after", type=fallback_after_flag, default=0, metavar="N|never",
                    help="live, with --live-budget: as the service's flag (default 0: a turn that decides no slot "
                         "answers with the first slot where the obstacle-free plan keeps clear; never: it ends "
                         "undecided)")
    ap.add_argument("--improve-share", type=float, default=None, metavar="F",
                    help="live, with the fallback: the share of each turn's budget kept for probing the slots "
                         "before the fallback's, downwards (default: none)")
    ap.add_argument("--bound-before-turn", action="store_true",
                    help="table2/large/live: solve each request's obstacle-free optimum before its timed solve "
                         "(live: its first turn), as an agent does while it waits for its turn, and report it apart")
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--json", default=None, help="also write the results as JSON here")
    ap.add_argument("--png", default=None, metavar="OUT.png",
                    help=f"also draw each formulation's solve times as a CDF here ({figure_suffixes()}; one file "
                         "per workload, OUT_WORKLOAD.png, when several run; python -m benchmarks.plot draws it "
                         "from a JSON)")
    default_compare = ",".join(c.formulation for c in COMPARED)
    ap.add_argument("--compare", default=default_compare, metavar="REF,CAND",
                    help=f"the two formulations to compare (default {default_compare}; of "
                         f"{', '.join(choices.FORMULATIONS)})")
    ap.add_argument("--reading", default="baseline",
                    help="a reading of the reproduction, e.g. sigma_x0.2, std, eta_0.2+std (default baseline)")
    ap.add_argument("--variant", choices=choices.VARIANTS, default=choices.default("variant"),
                    help=choices.help_text("variant", "separation constraint"))
    args = ap.parse_args(argv)
    forms = tuple(args.compare.split(","))
    if len(forms) != 2 or len(set(forms)) != 2 or not set(forms) <= set(choices.FORMULATIONS):
        ap.error(f"--compare takes two different formulation names of {', '.join(choices.FORMULATIONS)}, "
                 f"e.g. {default_compare}")
    for flag, value in (("--seeds", args.seeds), ("--central-seeds", args.central_seeds),
                        ("--live-seeds", args.live_seeds), ("--lead-steps", args.lead_steps)):
        if value < 1:  # (a run of nothing printed an empty table and exited 0)
            ap.error(f"{flag} takes an integer >= 1, got {value}")
    if not (math.isfinite(args.time_limit) and args.time_limit > 0):
        ap.error(f"--time-limit must be > 0 s, got {args.time_limit:g}")
    n_central = len(load_scenario("paper_6_1", seed=0).requests)
    try:
        sizes = [int(x) for x in args.central_sizes.split(",")]
    except ValueError:
        ap.error(f"--central-sizes takes integers separated by commas, e.g. 2,3,8; got {args.central_sizes!r}")
    if not sizes or not all(1 <= k <= n_central for k in sizes):
        ap.error(f"--central-sizes: each size must be in [1, {n_central}] (the UAVs of paper_6_1), got {args.central_sizes!r}")
    if args.max_undecided is not None and args.max_undecided < 0:
        ap.error(f"--max-undecided must be >= 0, got {args.max_undecided}")
    if not (math.isfinite(args.live_duration) and args.live_duration > 0):
        ap.error(f"--live-duration must be > 0 s, got {args.live_duration:g}")
    if args.live_budget is not None and not (math.isfinite(args.live_budget) and args.live_budget > 0):
        ap.error(f"--live-budget must be > 0 s, got {args.live_budget:g}")
    if args.improve_share is not None and not (0.0 < args.improve_share < 1.0):
        ap.error(f"--improve-share must be in (0, 1), got {args.improve_share:g}")
    if args.probe_cap is not None and not (math.isfinite(args.probe_cap) and args.probe_cap > 0):
        ap.error(f"--probe-cap must be > 0 s, got {args.probe_cap:g}")
    try:
        parse_reading(args.reading, Params().vehicle)
    except ConfigError as exc:
        ap.error(f"--reading: {exc}")
    from atm4d.common.process.outpaths import check_outputs

    try:
        check_outputs(files=[("--json", args.json)], figures=[("--png", args.png)])  # before the minutes of solving
    except ConfigError as exc:
        ap.error(str(exc))
    if args.workload == "obstacles" and args.png:
        ap.error("--png draws the timing workloads, not obstacles (its figures are in the table it prints)")
    kw = dict(compared=tuple(choices.PlanChoice(args.variant, formulation=f) for f in forms), reading=args.reading)
    what = f"reading {args.reading}, variant {args.variant}"
    out: dict = {"machine": platform.platform(), "python": platform.python_version(), "compare": list(forms),
                 "reading": args.reading, "variant": args.variant,
                 "time_limit_s": args.time_limit, "when": time.strftime("%Y-%m-%dT%H:%M:%S")}
    seq = dict(kw, bound_before_turn=args.bound_before_turn)
    pre = ", obstacle-free bound before the turn" if args.bound_before_turn else ""
    out["bound_before_turn"] = args.bound_before_turn
    if args.workload in ("table2", "all"):
        t = workload_sequential("paper_6_1", list(range(args.seeds)), args.time_limit, "table2", **seq)
        out["table2"] = print_table(f"Table-2 workload: {args.seeds} seeds x 8 UAVs, distributed, {what}{pre}", t)
    if args.workload in ("large", "all"):
        t = workload_sequential("large_6_3_l100", [0], args.time_limit, "large", **seq)
        out["large"] = print_table(f"large_6_3_l100: 25 UAVs, T = 25, distributed, {what}{pre}", t)
    if args.workload in ("central", "all"):
        t = workload_centralized(list(range(args.central_seeds)), sizes, args.time_limit, **kw)
        out["central"] = print_table(f"Centralized, sizes {sizes}, {args.central_seeds} seeds, {what}", t)
    if args.workload in ("live", "all"):
        t = workload_live("live_6_1", list(range(1, args.live_seeds + 1)), args.time_limit, args.live_duration,
                          lead_steps=args.lead_steps, budget_s=args.live_budget, max_undecided=args.max_undecided,
                          probe_cap_s=args.probe_cap, fallback_after=args.fallback_after,
                          improve_share=args.improve_share, bound_before_turn=args.bound_before_turn, **kw)
        out["live"] = print_table(f"Live traffic of live_6_1 on a simulated clock: {args.live_seeds} session(s) of "
                                  f"{args.live_duration:g} s, slot search per request"
                                  + (f" within {args.live_budget:g} s" if args.live_budget else "")
                                  + ("" if args.max_undecided is None else f", {args.max_undecided} undecided again")
                                  + ("" if args.probe_cap is None else f", {args.probe_cap:g} s per slot at most")
                                  + ("" if not args.live_budget else ", fallback never" if args.fallback_after is None
                                     else f", fallback after {args.fallback_after} undecided turn(s)")
                                  + ("" if not args.improve_share else f", {args.improve_share:g} of it kept to improve it")
                                  + f", {what}{pre}",
                                  t, per="requests")
    if args.workload == "obstacles":
        try:
            t = workload_obstacles(args.scenario, args.time_limit, kw["compared"][1], args.reading)
        except ConfigError as exc:
            ap.error(f"--scenario: {exc}")
        out["obstacles"] = print_table(f"{args.scenario}: its UAVs in turn, distributed, {forms[1]} formulation, "
                                       f"with its static obstacles and without them, {what}", t, same_problems=False)
        for name, row in out["obstacles"]["rows"].items():
            print(f"{name:10s} binaries of a solve's largest model: mean {row['binaries_mean']:.0f}, "
                  f"max {row['binaries_max']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)
    if args.png:
        for path in plot_result(out, args.png):
            print(f"wrote {path}")
    differ = any(out[w]["differ"] for w in WORKLOADS if w in out)
    if differ:
        print("FAIL: the fast path and the baseline disagree on some optimal objective", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    from benchmarks import run_command

    run_command(main, "python -m benchmarks.planner")
