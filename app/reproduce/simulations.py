"""The simulations, each a pure function of its spec, and :func:`execute`, which runs one and
writes its record (in worker processes)."""

from __future__ import annotations

import math
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from atm4d.common.choices import PlanChoice
from atm4d.common.errors import ConfigError
from atm4d.common.outputs.planfile import run_from_dict, run_to_dict
from atm4d.common.planning.montecarlo import monte_carlo
from atm4d.common.types import RunResult, SolveStatus, UavOutcome
from atm4d.common.validator import check_plans
from atm4d.reproduce.env import env_info
from atm4d.reproduce.stats import pdf_peaks
from atm4d.reproduce.store import SCHEMA, Store, _write_json, spec_key
from atm4d.scenarios.loader import load_scenario


def _finite_or_none(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


class SolveInterrupted(RuntimeError):
    """SCIP stopped on a user interrupt (Ctrl-C): the simulation must not be recorded."""


def _guard(res: Any) -> Any:
    if "interrupt" in (res.message or ""):  # the solve adapter's words for SCIP's userinterrupt
        raise SolveInterrupted("a solve was interrupted; the simulation is not recorded")
    if res.status.value == "error":
        print(f"atm4d reproduce: SOLVER ERROR (counted as a failure): {res.message[:300]}", file=sys.stderr, flush=True)
    return res


class SimContext:
    """Per-simulation state: the store root (for Monte Carlo sources) and solve counters."""

    #: the independent plan check (atm4d.common.validator.check_plans when None; tests may replace it)
    checker: Callable[..., list] | None = None

    def __init__(self, root: Path, home: str, key: str) -> None:
        self.root = root
        self.home = home
        self.key = key
        self.n_solves = 0
        self.violations: list[str] = []

    def distributed(self, req: Any, committed: Sequence[Any], params: Any, choice: PlanChoice) -> Any:
        # lazy (here and in centralized): the planner loads SCIP (pyscipopt), which the report and the
        # summaries never need; called through the module, so tests can replace its functions
        from atm4d.common.planning import planner

        self.n_solves += 1
        return _guard(planner.plan_distributed(req, list(committed), params, choice=choice))

    def centralized(self, reqs: Sequence[Any], params: Any, choice: PlanChoice, warm_start: Sequence[Any] = ()) -> Any:
        from atm4d.common.planning import planner

        self.n_solves += 1
        return _guard(planner.plan_centralized(list(reqs), params, choice=choice, warm_start=tuple(warm_start)))

    def check(self, plans: Sequence[Any], params: Any, variant: str, what: str, against: Sequence[Any] = ()) -> int:
        """Independent validator on admitted plans (separation only for safe variants)."""
        checker = type(self).checker or check_plans
        violations = checker(list(plans), params, against=list(against), separation=(variant != "bound"))
        for v in violations:
            msg = f"{what}: {v}"
            self.violations.append(msg)
            print(f"atm4d reproduce: VALIDATION FAILURE in record {self.key}: {msg}", file=sys.stderr, flush=True)
        return len(violations)


def _choice_of(spec: Mapping[str, Any]) -> PlanChoice:
    """The plan choice a simulation's spec names (its polyhedron is always the paper's)."""
    return PlanChoice(spec["variant"], formulation=spec["formulation"])


def _load(spec: Mapping[str, Any]) -> Any:
    sc = load_scenario(spec["scenario"], seed=spec.get("seed"), overrides=spec["params"])
    k = spec.get("uavs")
    reqs = list(sc.requests if k is None else sc.requests[:k])
    return sc, reqs


def _solve_info(res: Any, uav_id: str, n_planned: int) -> dict[str, Any]:
    return {
        "uav": uav_id, "n_planned": n_planned, "status": res.status.value, "has_plan": bool(res.has_plan),
        "solve_time_s": float(res.stats.solve_time_s), "objective": _finite_or_none(res.objective),
        "dual_bound": _finite_or_none(res.dual_bound), "gap": _finite_or_none(res.gap),
        "nodes": int(res.stats.nodes), "message": res.message[:500],
    }


def nonoptimal(solve: Mapping[str, Any]) -> bool:
    """A solve record that stopped with a plan not proven optimal (``feasible`` in older records)."""
    return solve["status"] == "feasible" or (solve["status"] != "optimal" and bool(solve.get("has_plan")))


def _plans_dict(params: Any, mode: str, choice: PlanChoice, considered: Sequence[Any],
                plans: Sequence[Any], reasons: Mapping[str, str]) -> dict[str, Any]:
    """An ``atm4d.plans/1`` dict of the considered requests (admitted ones with their plans)."""
    by_id = {p.uav_id: p for p in plans}
    outcomes = []
    for req in considered:
        if req.uav_id in by_id:
            outcomes.append(UavOutcome(req, True, by_id[req.uav_id]))
        else:
            outcomes.append(UavOutcome(req, False, reason=reasons.get(req.uav_id, "not admitted")))
    run = RunResult(params=params, mode=mode, order=tuple(r.uav_id for r in considered), outcomes=tuple(outcomes),
                    choice=choice)
    return run_to_dict(run)


def _failure_kind(status: SolveStatus) -> str:
    """The failure's column in the tables: a stop without a plan (time, work or interrupt) is a time limit."""
    if status is SolveStatus.INFEASIBLE:
        return "infeasible"
    return "time_limit" if status.stopped else "error"


def sim_admission(spec: Mapping[str, Any], ctx: SimContext) -> dict[str, Any]:
    """UAVs request access one after another; count admissions before the first failure.

    ``spec["stop"] == "first_failure"`` stops there (Table 2); ``"continue"`` rejects the UAV
    and goes on (Fig. 6), recording every failure. The admission itself is the one loop of
    :func:`atm4d.common.planning.run.admit` (centralized: one by one, each newcomer solved
    jointly with the admitted set).
    """
    from atm4d.common.planning.run import admit  # lazy: the planner loads SCIP (pyscipopt)

    sc, reqs = _load(spec)
    params = sc.params
    mode, choice = spec["mode"], _choice_of(spec)
    variant = choice.variant
    stop_first = spec["stop"] == "first_failure"
    dt = params.planning.dt_s
    solves: list[dict] = []
    stages: list[dict] = []  # after each admission: ids and arrival steps of the admitted set
    failures: list[dict] = []
    reasons: dict[str, str] = {}
    decisions: list[Any] = []
    n_checks = 0

    def decided(idx: int, d: Any) -> None:
        nonlocal n_checks
        decisions.append(d)
        req, res = d.request, d.result
        solves.append(_solve_info(res, req.uav_id, d.n_planned))
        if d.admitted:
            n_checks += 1
            if mode == "distributed":
                before = list(d.plans[:-1])
                ctx.check([d.plans[-1]], params, variant, f"{req.uav_id} against {len(before)} committed",
                          against=before)
            else:
                ctx.check(list(d.plans), params, variant, f"joint plan of {len(d.plans)}")
            stages.append({"ids": [p.uav_id for p in d.plans], "arrival_steps": [int(p.arrival_step) for p in d.plans],
                           "flying_times_s": [float(p.arrival_step * dt) for p in d.plans]})
            return
        n_admitted = sum(1 for x in decisions if x.admitted)
        fail = {"uav": req.uav_id, "index": idx, "n_admitted": n_admitted, "status": res.status.value,
                "kind": _failure_kind(res.status), "message": res.message[:500]}
        if d.n_planned > 1:  # would it fit in an empty airspace?
            alone = ctx.distributed(req, [], params, choice)
            solves.append(_solve_info(alone, req.uav_id, 1) | {"alone_check": True})
            fail["alone_status"] = alone.status.value
        else:
            fail["alone_status"] = res.status.value
        failures.append(fail)
        reasons[req.uav_id] = f"{res.status.value}: {res.message}"[:500]

    adm = admit(reqs, params, mode=mode, joint_first=False, stop_at_first_failure=stop_first,
                solve_one=lambda req, committed, params, **kw: ctx.distributed(req, committed, params, choice),
                solve_joint=lambda reqs_, params, *, committed, warm_start=(), **kw: ctx.centralized(
                    reqs_, params, choice, warm_start=warm_start),
                on_decision=decided)
    considered = [d.request for d in adm.decisions]
    plans = list(adm.plans)
    admitted_reqs = [d.request for d in adm.decisions if d.admitted]
    final_check = 0
    if mode == "distributed" and len(plans) > 1:  # whole committed set once more, all pairs
        final_check = ctx.check(plans, params, variant, "final committed set")
    first = failures[0] if failures else None
    return {
        "n_requests": len(reqs),
        "admitted": first["n_admitted"] if first else len(admitted_reqs),
        "admitted_total": len(admitted_reqs),
        "stop": first,
        "failures": failures,
        "solves": solves,
        "stages": stages,
        "dt_s": dt,
        "validation": {"checks": n_checks + (1 if mode == "distributed" and len(plans) > 1 else 0),
                       "violations": list(ctx.violations), "final_check_violations": final_check},
        "plans": _plans_dict(params, mode, choice, considered, plans, reasons),
    }


def sim_toy_case(spec: Mapping[str, Any], ctx: SimContext) -> dict[str, Any]:
    """The first k UAVs of the toy: distributed (given order, a rejected UAV is skipped) or one joint solve."""
    from atm4d.common.planning.run import admit, order_requests  # lazy: the planner loads SCIP (pyscipopt)

    sc, reqs = _load(spec)
    params = sc.params
    choice = _choice_of(spec)
    variant = choice.variant
    dt = params.planning.dt_s
    solves: list[dict] = []
    reasons: dict[str, str] = {}
    hint_info = None
    if spec["mode"] == "distributed":
        ordered = order_requests(reqs, spec["order"], spec.get("order_seed", 0))

        def decided(idx: int, d: Any) -> None:
            req, res = d.request, d.result
            solves.append(_solve_info(res, req.uav_id, d.n_planned))
            if d.admitted:
                before = list(d.plans[:-1])
                ctx.check([d.plans[-1]], params, variant, f"{req.uav_id} against {len(before)} committed",
                          against=before)
            else:
                reasons[req.uav_id] = f"{res.status.value}: {res.message}"[:500]

        plans: list[Any] = list(admit(
            ordered, params, mode="distributed", on_decision=decided,
            solve_one=lambda req, committed, params, **kw: ctx.distributed(req, committed, params, choice)).plans)
        if len(plans) > 1:
            ctx.check(plans, params, variant, "final committed set")
        status = "all_admitted" if len(plans) == len(ordered) else "some_rejected"
        considered = ordered
    else:
        hint: list[Any] = []
        if spec.get("warm_start") == "distributed":
            for req in reqs:
                res = ctx.distributed(req, hint, params, choice)
                solves.append(_solve_info(res, req.uav_id, len(hint) + 1) | {"hint": True})
                if res.has_plan:
                    hint.append(res.plans[0])
            hint_info = {"plans": len(hint), "of": len(reqs)}
        res = ctx.centralized(reqs, params, choice, warm_start=hint)
        solves.append(_solve_info(res, "+".join(r.uav_id for r in reqs), len(reqs)))
        plans = list(res.plans) if res.has_plan else []
        if plans:
            ctx.check(plans, params, variant, f"joint plan of {len(plans)}")
        else:
            for r in reqs:
                reasons[r.uav_id] = f"joint solve {res.status.value}: {res.message}"[:500]
        status = res.status.value
        considered = reqs
    arrivals = {p.uav_id: int(p.arrival_step) for p in plans}
    complete = len(plans) == len(considered)
    return {
        "k": len(reqs),
        "status": status,
        "order": [r.uav_id for r in considered],
        "arrival_steps": arrivals,
        "flying_times_s": {u: a * dt for u, a in arrivals.items()},
        "aggregate_flying_time_s": float(sum(arrivals.values()) * dt) if complete else None,
        "aggregate_paper_convention_s": float(sum(a - 1 for a in arrivals.values()) * dt) if complete else None,
        "gap": _finite_or_none(solves[-1]["gap"]) if spec["mode"] == "centralized" else None,
        "hint": hint_info,
        "solves": solves,
        "dt_s": dt,
        "validation": {"violations": list(ctx.violations)},
        "plans": _plans_dict(params, spec["mode"], choice, considered, plans, reasons),
    }


def sim_lone(spec: Mapping[str, Any], ctx: SimContext) -> dict[str, Any]:
    """Each UAV of the scenario alone in the airspace: its minimum flying time."""
    sc, reqs = _load(spec)
    params = sc.params
    out = {}
    solves = []
    for req in reqs:
        res = ctx.distributed(req, [], params, PlanChoice(formulation=spec["formulation"]))
        solves.append(_solve_info(res, req.uav_id, 1))
        if res.has_plan:
            ctx.check(res.plans, params, PlanChoice().variant, f"{req.uav_id} alone")
            out[req.uav_id] = int(res.plans[0].arrival_step)
        else:
            out[req.uav_id] = None
    return {"arrival_steps": out, "dt_s": params.planning.dt_s, "solves": solves,
            "validation": {"violations": list(ctx.violations)}}


def sim_montecarlo(spec: Mapping[str, Any], ctx: SimContext) -> dict[str, Any]:
    """Monte Carlo of the admitted plans of a source record (its samples go to ``<key>.npz``)."""
    src = Store(ctx.root).load(spec_key(spec["source"]))
    if src is None:
        raise ConfigError("Monte Carlo source record is missing")
    run = run_from_dict(src["result"]["plans"])
    plans = [o.plan for o in run.outcomes if o.admitted and o.plan is not None]
    if len(plans) < 2:
        raise ConfigError("Monte Carlo source has fewer than 2 plans")
    mc = monte_carlo(plans, run.params, runs=int(spec["runs"]), seed=int(spec["seed"]))
    npz = ctx.root / ctx.home / f"{ctx.key}.npz"
    npz.parent.mkdir(parents=True, exist_ok=True)
    tmp = npz.with_name(f".{npz.name}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, min_distance_m=mc.min_distance_m, pair_ids=np.array(mc.pair_ids, dtype=str))
    os.replace(tmp, npz)
    pairs = []
    for k, (a, b) in enumerate(mc.pair_ids):
        col = mc.min_distance_m[:, k].astype(float)
        pairs.append({"pair": [a, b], "d_min_m": float(mc.d_min_m[k]), "mean_path_min_m": float(mc.mean_min_distance_m[k]),
                      "sim_min_m": float(col.min()), "p01_m": float(np.percentile(col, 1)),
                      "median_m": float(np.median(col)), "collisions": int(mc.collisions[k])})
    return {
        "runs": mc.runs, "seed": mc.seed, "chunk": mc.chunk, "scope": mc.scope,
        "overall_min_distance_m": float(mc.overall_min_distance_m), "total_collisions": mc.total_collisions,
        "max_step_collision_rate": mc.max_step_collision_rate, "bound_per_pair_step": mc.bound_per_pair_step,
        "outside_fraction_uav": mc.outside_fraction_uav, "outside_fraction_pair": mc.outside_fraction_pair,
        "epsilon": mc.epsilon, "pairs": pairs, "pdf_peaks_m": pdf_peaks(mc.min_distance_m.astype(float)),
        "samples_file": npz.name,
    }


SIMULATIONS: dict[str, Callable[[Mapping[str, Any], SimContext], dict[str, Any]]] = {
    "admission": sim_admission,
    "toy_case": sim_toy_case,
    "lone": sim_lone,
    "montecarlo": sim_montecarlo,
}


def execute(home: str, spec: Mapping[str, Any], root: str | os.PathLike) -> dict[str, Any]:
    """Run one simulation and write its record atomically; returns a short summary.

    This is the function the worker processes run.
    """
    root = Path(root)
    key = spec_key(spec)
    ctx = SimContext(root, home, key)
    t0 = time.perf_counter()
    result = SIMULATIONS[spec["kind"]](spec, ctx)
    wall = time.perf_counter() - t0
    record = {
        "schema": SCHEMA, "key": key, "experiment": home, "spec": dict(spec), "result": result,
        "wall_time_s": wall, "n_solves": ctx.n_solves,
        "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"), "env": env_info(),
    }
    _write_json(root / home / f"{key}.json", record)
    return {"key": key, "wall_time_s": wall, "n_solves": ctx.n_solves, "violations": len(ctx.violations)}
