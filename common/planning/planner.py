"""Planning entry points: one UAV against committed plans, all UAVs jointly, and whole runs.

Every plan is re-propagated from its controls, and (except for the ``bound`` variant, which is a
relaxation and not a safe plan) checked by the independent validator before it is returned. A
plan that fails the check becomes a ``SolveStatus.ERROR`` result without plans.
"""

from __future__ import annotations

import dataclasses
import math
import time
from functools import lru_cache
from typing import Sequence

import numpy as np

from atm4d.common.planning import formulation as fm
from atm4d.common.errors import ConfigError
from atm4d.common.planning.motion import min_distance_m, propagate_means
from atm4d.common.planning.tracking import tracking_model
from atm4d.common.params import Params
from atm4d.common.choices import FORMULATIONS, POLYHEDRA, VARIANTS
from atm4d.common.planning.polyhedra import polyhedron as get_polyhedron
from atm4d.common.planning.clearance import all_clear, polyhedron_clear, separation_violations
from atm4d.common.planning.reach import arrival_step, earliest_arrival_bound, reach_boxes, speed_limit_redundant
from atm4d.common.planning.solver import new_model, optimize, solve
from atm4d.common.planning.timeline import align
from atm4d.common.types import SolveResult, SolveStatus, UavPlan, UavRequest


_FORMULATIONS = {
    "baseline": fm.BASELINE,
    "fast": fm.FAST,
    "search": fm.SEARCH,
    "fast-eager": fm.FAST_EAGER,
}


def formulation_options(name: str) -> fm.FormulationOptions:
    """The named formulation (``baseline`` = the literal paper; ``fast`` = the exact fast path)."""
    try:
        return _FORMULATIONS[name]
    except KeyError:
        raise ConfigError(f"formulation must be one of {FORMULATIONS}, got {name!r}") from None


def check_variant(variant: str, poly_name: str) -> None:
    """ConfigError unless ``variant`` and ``poly_name`` are names of :mod:`atm4d.common.choices`."""
    if variant not in VARIANTS:
        raise ConfigError(f"variant must be one of {VARIANTS}, got {variant!r}")
    if poly_name not in POLYHEDRA:
        raise ConfigError(f"polyhedron must be one of {POLYHEDRA}, got {poly_name!r}")


def _plan_from_controls(uv: fm.UavVars, controls: np.ndarray, params: Params) -> UavPlan:
    means = propagate_means(np.array(uv.request.start_state), controls, uv.vehicle, params.planning.dt_s)
    track = tracking_model(uv.vehicle, params)
    return UavPlan(
        uav_id=uv.key,
        vehicle=uv.vehicle,
        start_state=uv.request.start_state,
        target_m=uv.request.target_m,
        controls_n=controls,
        mean_states=means,
        radii_m=track.radii_m,
        arrival_step=arrival_step(means, uv.request.target_m, params.airspace.target_edge_m),
        start_step=uv.request.start_step,
        uncertainty=track.uncertainty,
        feedback_gain=track.gain,
        control_margin_n=track.control_margin_n,
        rate_margin_n=track.rate_margin_n,
    )


def _start_conflicts(reqs: Sequence[UavRequest], params: Params, committed: Sequence[UavPlan]) -> list[str]:
    """Starts already inside the separation of another UAV at their own step 0 (no controls
    can change it): pairs of requests departing together from starts closer than d_min, and a
    start closer than r + d_min to a committed plan in the air at that absolute step."""
    out = []
    starts = [(r.uav_id, np.array(r.start_state[:3]), r.vehicle or params.vehicle) for r in reqs]
    for a, (ia, pa, va) in enumerate(starts):
        for b, (ib, pb, vb) in enumerate(starts[a + 1 :], start=a + 1):
            if reqs[a].start_step != reqs[b].start_step:
                continue  # the later start meets the earlier UAV in the air: a model row, not a given
            if np.linalg.norm(pa - pb) < min_distance_m(va, vb, params.safety):
                out.append(f"start of {ia} within d_min of {ib}")
    for req, (ia, pa, va) in zip(reqs, starts):
        for p in committed:
            seen = align(p, req.start_step, 0, params.safety)
            if seen.present[0] and np.linalg.norm(pa - seen.positions_m[0]) < (
                    seen.radii_m[0] + min_distance_m(va, p.vehicle, params.safety)):
                out.append(f"start of {ia} within d_min of {p.uav_id}")
    return out


def _build_uavs(model, reqs: Sequence[UavRequest], params: Params, opts: fm.FormulationOptions) -> tuple[list, list]:
    uavs, objective = [], []
    for req in reqs:
        vehicle = req.vehicle or params.vehicle
        uv = fm.add_uav(model, req, vehicle, params)
        fm.add_dynamics(model, uv, params.planning.dt_s)
        fm.add_control_limits(model, uv, params.planning.first_control)
        if not (opts.prune and speed_limit_redundant(req, vehicle, params)):
            fm.add_speed_limits(model, uv)
        objective += fm.add_target(model, uv, params, opts)
        if opts.prune:
            _attach_reach_boxes(uv, params)
            if not fm.tighten_position_bounds(model, uv):
                model.addCons(uv.b[len(uv.u)] >= 1, name=f"unreachable[{req.uav_id}]")
            # the obstacle-free optimum bounds each arrival; for a lone UAV SCIP finds that bound
            # itself faster than the extra convex solves cost (benchmarks.planner), so skip it
            # (a valid bound only under the 'stay' reading: a 'literal' plan may pass through early)
            use_free = opts.free_bound and len(reqs) > 1 and params.planning.arrival == "stay"
            free = free_arrival(req, vehicle, params)[0] if use_free else -1
            if free < 0:
                free = earliest_arrival_bound(req, uv.reach_lo, uv.reach_hi, params)
            fm.fix_not_arrived_before(model, uv, free)
        uavs.append(uv)
    return uavs, objective


def _attach_reach_boxes(uv: fm.UavVars, params: Params, arrival: int | None = None) -> None:
    uv.reach_lo, uv.reach_hi = reach_boxes(uv.request, uv.vehicle, params, arrival)


def _validate(plans: Sequence[UavPlan], params: Params, against: Sequence[UavPlan], variant: str,
              requests: Sequence[UavRequest] = ()) -> list:
    from atm4d.common.validator import check_plans

    prev = {r.uav_id: r.prev_control_n for r in requests if r.prev_control_n is not None}
    return check_plans(plans, params, against=against, separation=(variant != "bound"), prev_controls=prev or None)


def _finish(raw, uavs, params: Params, committed: Sequence[UavPlan], variant: str) -> SolveResult:
    stats = dict(objective=raw.objective, dual_bound=raw.dual_bound, gap=raw.gap, solve_time_s=raw.solve_time_s,
                 nodes=raw.nodes, n_binaries=raw.n_binaries, n_constraints=raw.n_constraints)
    if not raw.status.has_plan:
        return SolveResult(raw.status, message=raw.message, **stats)
    plans = tuple(_plan_from_controls(uv, vals.reshape(-1, 3), params) for uv, vals in zip(uavs, raw.values))
    violations = _validate(plans, params, committed, variant, [uv.request for uv in uavs])
    if violations:
        text = "; ".join(str(v) for v in violations[:10])
        more = f" (+{len(violations) - 10} more)" if len(violations) > 10 else ""
        return SolveResult(SolveStatus.ERROR, message=f"solver plan failed independent validation: {text}{more}", **stats)
    return SolveResult(raw.status, plans=plans, message=raw.message, **stats)


@lru_cache(maxsize=4096)
def free_arrival(req: UavRequest, vehicle, params: Params) -> tuple[int, UavPlan | None]:
    """Least step from which ``req`` can stay in its target with no other UAV around, and a
    plan achieving it.

    The lone UAV's MIQCP (arrival reading 'stay', fast formulation) solved to optimality:
    exact, and faster than a scan of convex probes once SCIP's multistart heuristic is off.
    Returns ``(T + 1, None)`` if the target cannot be reached within the horizon, ``(-1, None)``
    if the solve hit the time limit. The result bounds the arrival step of every plan from below
    under the 'stay' reading.
    """
    if req.start_step:
        # the lone UAV's optimum does not depend on the clock: one solve serves every slot
        step, plan = free_arrival(dataclasses.replace(req, start_step=0), vehicle, params)
        return step, (None if plan is None else dataclasses.replace(plan, start_step=req.start_step))
    n = params.planning.horizon_steps
    if req.vehicle is not None and req.vehicle != vehicle:
        req = dataclasses.replace(req, vehicle=vehicle)
    stay = params if params.planning.arrival == "stay" else params.replace(planning={"arrival": "stay"})
    model = new_model(f"free-{req.uav_id}")
    uavs, objective = _build_uavs(model, [req], stay, fm.FAST)
    model.setObjective(fm.quicksum(objective), "minimize")
    raw = solve(model, [uavs[0].flat_controls()], time_limit_s=params.planning.time_limit_s,
                cuts=fm.FAST.cuts, settings=fm.FAST.solver_settings())
    if raw.status is SolveStatus.OPTIMAL:
        plan = _plan_from_controls(uavs[0], raw.values[0].reshape(-1, 3), stay)
        return plan.arrival_step, plan
    if raw.status is SolveStatus.INFEASIBLE:
        return n + 1, None
    return -1, None


def _single_arrival_model(req: UavRequest, vehicle, committed: Sequence[UavPlan], params: Params, variant: str,
                          poly, opts: fm.FormulationOptions, arrival: int):
    """Feasibility model of one UAV that must be in its target from ``arrival`` on."""
    model = new_model(f"{req.uav_id}-arrive-{arrival}")
    uv = fm.add_uav(model, req, vehicle, params)
    fm.add_dynamics(model, uv, params.planning.dt_s)
    fm.add_control_limits(model, uv, params.planning.first_control)
    if not speed_limit_redundant(req, vehicle, params):
        fm.add_speed_limits(model, uv)
    fm.add_target_fixed_arrival(model, uv, params, arrival)
    _attach_reach_boxes(uv, params, arrival)
    if not fm.tighten_position_bounds(model, uv):
        model.addCons(uv.b[len(uv.u)] >= 1, name=f"unreachable[{req.uav_id}]")  # b_T = 0: infeasible
    for obs in committed:
        if variant == "optimum":
            fm.add_sphere_separation_fixed(model, uv, obs, params)
        else:
            fm.add_separation_fixed(model, uv, obs, poly, params, opts)
    return model, uv


def _plan_single_arrival_search(req: UavRequest, committed: Sequence[UavPlan], params: Params, variant: str,
                                poly, opts: fm.FormulationOptions) -> SolveResult:
    """Exact arrival-time search (Section 5.2's suggestion) for one UAV, arrival reading 'stay'.

    With 'stay', a plan that arrives by step a is also a plan for every later step, so
    feasibility is monotone in the arrival step and the optimum is the least feasible one.
    The obstacle-free optimum bounds it from below (and is the answer if it keeps clear);
    then the horizon end is probed (admission), then the lower bound, then the search bisects
    between the best known plan and the highest step proven infeasible. Each probe is a
    feasibility MIQCP whose target constraints are plain bounds.
    """
    vehicle = req.vehicle or params.vehicle
    n = params.planning.horizon_steps
    budget = params.planning.time_limit_s
    t_start = time.perf_counter()
    stats = dict(solve_time_s=0.0, nodes=0, n_binaries=0, n_constraints=0)
    free, free_plan = free_arrival(req, vehicle, params)
    if free > n:
        return SolveResult(SolveStatus.INFEASIBLE, message="target not reachable within the horizon", **stats)
    if free < 0:
        return SolveResult(SolveStatus.TIME_LIMIT, message="no plan found within the time limit", **stats)
    if polyhedron_clear(free_plan, committed, None if variant == "optimum" else poly, params):
        # the obstacle-free optimum already keeps clear of everyone: nothing can arrive earlier
        if not _validate([free_plan], params, committed, variant):
            obj = float(max(free_plan.arrival_step - 1, 0))
            return SolveResult(SolveStatus.OPTIMAL, objective=obj, dual_bound=obj, gap=0.0, plans=(free_plan,),
                               message="obstacle-free optimum is clear", **stats)
    best: UavPlan | None = None
    proven_infeasible_upto = free - 1  # every arrival <= this is infeasible
    timed_out = False

    def probe(arrival: int):
        nonlocal timed_out
        left = budget - (time.perf_counter() - t_start)
        if left <= 0:
            timed_out = True
            return None
        model, uv = _single_arrival_model(req, vehicle, committed, params, variant, poly, opts, arrival)
        raw = solve(model, [uv.flat_controls()], time_limit_s=left, cuts=opts.cuts,
                    settings=opts.solver_settings())
        _tally(stats, raw)
        if raw.status is SolveStatus.ERROR:
            raise _ProbeError(raw.message)
        if raw.status.has_plan:
            return _plan_from_controls(uv, raw.values[0].reshape(-1, 3), params)
        if raw.status is SolveStatus.TIME_LIMIT:
            timed_out = True
        return None if raw.status is SolveStatus.INFEASIBLE else False

    try:
        first = probe(n)  # admission: is there any plan at all?
        if first is None and not timed_out:
            return SolveResult(SolveStatus.INFEASIBLE, message="no plan reaches the target by the horizon end", **stats)
        if not first:
            return SolveResult(SolveStatus.TIME_LIMIT, message="no plan found within the time limit", **stats)
        best = first
        proven_infeasible_upto = free - 1
        if free < best.arrival_step and not timed_out:
            got = probe(free)
            if got:
                best = got  # arrives at the obstacle-free optimum: nothing can be earlier
            elif got is None and not timed_out:
                proven_infeasible_upto = free
        while not timed_out and best.arrival_step - 1 > proven_infeasible_upto:
            mid = (proven_infeasible_upto + 1 + best.arrival_step - 1) // 2
            got = probe(mid)
            if got:
                best = got if got.arrival_step < best.arrival_step else best
            elif got is None and not timed_out:
                proven_infeasible_upto = mid
            else:
                break
    except _ProbeError as exc:
        return SolveResult(SolveStatus.ERROR, message=str(exc), **stats)

    violations = _validate([best], params, committed, variant, [req])
    if violations:
        text = "; ".join(str(v) for v in violations[:10])
        return SolveResult(SolveStatus.ERROR, message=f"solver plan failed independent validation: {text}", **stats)
    proven = best.arrival_step - 1 <= proven_infeasible_upto
    objective = float(max(best.arrival_step - 1, 0))
    dual = float(max(proven_infeasible_upto, 0)) if not proven else objective
    status = SolveStatus.OPTIMAL if proven else SolveStatus.FEASIBLE
    gap = 0.0 if proven else (objective - dual) / max(objective, 1e-9)
    msg = "" if proven else "stopped at the time limit with a plan"
    return SolveResult(status, objective=objective, dual_bound=dual, gap=gap, plans=(best,), message=msg, **stats)


class _ProbeError(Exception):
    pass


def _tally(stats: dict, raw) -> None:
    """Add one solve's statistics to a multi-solve call's totals."""
    stats["solve_time_s"] += raw.solve_time_s
    stats["nodes"] += raw.nodes
    stats["n_binaries"] = max(stats["n_binaries"], raw.n_binaries)
    stats["n_constraints"] = max(stats["n_constraints"], raw.n_constraints)


def _widen(active: set, bad, n: int, width: int) -> bool:
    """Add the violated steps ``bad`` (+- ``width``, or every step for ``width < 0``) to the
    modelled steps ``active``; True if any step was not modelled yet."""
    new = set(int(t) for t in bad) - active
    if not new:
        return False
    if width < 0:
        active.update(range(1, n + 1))
    else:
        active.update(s for t in new for s in range(max(1, t - width), min(n, t + width) + 1))
    return True


def _plan_single_lazy(req: UavRequest, committed: Sequence[UavPlan], params: Params, variant: str,
                      poly, opts: fm.FormulationOptions) -> SolveResult:
    """Distributed Dodecahedron / Bound for one UAV by constraint generation (exact).

    Start from the obstacle-free optimum; while the current plan enters the polyhedron about a
    committed plan at steps not yet modelled, add those steps (and ``opts.lazy_width`` steps
    either side) and re-solve the MIQCP with only the modelled steps. Each model is a
    relaxation of Eq. 17, so its optimal arrival bounds the true one from below (and is fixed
    as a bound in the next model), its infeasibility proves Eq. 17 infeasible, and an optimal
    plan that keeps clear at every step is optimal for Eq. 17.
    """
    vehicle = req.vehicle or params.vehicle
    n = params.planning.horizon_steps
    budget = params.planning.time_limit_s
    t_start = time.perf_counter()
    stats = dict(solve_time_s=0.0, nodes=0, n_binaries=0, n_constraints=0)
    # SCIP's presolve refutes most infeasible requests on the full model at once (measured:
    # median 15 ms); generating constraints for them would take several rounds
    model, uavs, objective = _joint_model([req], committed, params, variant, poly, opts)
    model.setObjective(fm.quicksum(objective), "minimize")
    refuted = _presolve_refutes(model)
    del model, uavs, objective
    if refuted:
        return SolveResult(SolveStatus.INFEASIBLE, message="refuted in presolve", **stats)
    free, plan = free_arrival(req, vehicle, params)
    if free > n:
        return SolveResult(SolveStatus.INFEASIBLE, message="target not reachable within the horizon", **stats)
    if free < 0:
        return SolveResult(SolveStatus.TIME_LIMIT, message="no plan found within the time limit", **stats)
    lower = free
    active: list[set[int]] = [set() for _ in committed]
    rounds = 0
    raw = uavs = None
    while True:
        grew = False
        for i, obs in enumerate(committed):
            bad = separation_violations(plan, obs, poly, params, fm.SEP_MARGIN_M - 1e-7)
            grew |= _widen(active[i], bad, n, opts.lazy_width)
        if not grew:
            break
        left = budget - (time.perf_counter() - t_start)
        if left <= 0:
            return SolveResult(SolveStatus.TIME_LIMIT, message="no plan found within the time limit", **stats)
        rounds += 1
        model = new_model(f"{variant}-lazy-{req.uav_id}-{rounds}")
        uavs, objective = _build_uavs(model, [req], params, opts)
        fm.fix_not_arrived_before(model, uavs[0], lower)
        for i, obs in enumerate(committed):
            if active[i]:
                fm.add_separation_fixed(model, uavs[0], obs, poly, params, opts, steps=active[i])
        model.setObjective(fm.quicksum(objective), "minimize")
        raw = solve(model, [uavs[0].flat_controls()], time_limit_s=left, cuts=opts.cuts,
                    settings=opts.solver_settings())
        _tally(stats, raw)
        del model
        if raw.status is not SolveStatus.OPTIMAL:
            if raw.status is SolveStatus.FEASIBLE:
                # a relaxation's incumbent: a plan of Eq. 17 only if it happens to keep clear
                plan = _plan_from_controls(uavs[0], raw.values[0].reshape(-1, 3), params)
                if polyhedron_clear(plan, committed, poly, params):
                    return _finish(raw, uavs, params, committed, variant)
                return SolveResult(SolveStatus.TIME_LIMIT, message="no plan found within the time limit", **stats)
            return SolveResult(raw.status, message=raw.message, **stats)
        plan = _plan_from_controls(uavs[0], raw.values[0].reshape(-1, 3), params)
        lower = max(lower, plan.arrival_step)
    msg = f"constraint generation: {rounds} round(s), {sum(map(len, active))} separation steps modelled"
    if raw is None:  # the obstacle-free optimum keeps clear: nothing can arrive earlier
        if _validate([plan], params, committed, variant, [req]):
            return SolveResult(SolveStatus.ERROR, message="obstacle-free plan failed independent validation", **stats)
        obj = float(max(plan.arrival_step - 1, 0))
        return SolveResult(SolveStatus.OPTIMAL, objective=obj, dual_bound=obj, gap=0.0, plans=(plan,),
                           message="obstacle-free optimum is clear", **stats)
    res = _finish(raw, uavs, params, committed, variant)
    return dataclasses.replace(res, message=res.message or msg, **{k: v for k, v in stats.items()})


def plan_distributed(
    request: UavRequest,
    committed: Sequence[UavPlan],
    params: Params,
    *,
    variant: str = "dodecahedron",
    polyhedron: str = "dodecahedron",
    formulation: str = "fast",
) -> SolveResult:
    """Distributed Dodecahedron (Eq. 17) / Bound / Optimum for one UAV against committed plans.

    Parameters
    ----------
    request : UavRequest
        The UAV to plan.
    committed : sequence of UavPlan
        Plans of earlier UAVs; they are fixed moving obstacles.
    params : Params
    variant : {"dodecahedron", "bound", "optimum"}
    polyhedron : {"dodecahedron", "cube", "octahedron", "icosahedron"}
    formulation : str
        ``"baseline"`` (literal Eq. 17) or ``"fast"`` (same optimum, faster).

    Returns
    -------
    SolveResult
        With one plan when the status has one.
    """
    opts = formulation_options(formulation)
    search = opts.arrival_search and params.planning.arrival == "stay"
    # (the obstacle-free arrival bounds the relaxations only under the 'stay' reading)
    lazy = (not search and opts.lazy and bool(committed) and variant != "optimum"
            and params.planning.arrival == "stay")
    if search or lazy:
        check_variant(variant, polyhedron)
        if any(p.uav_id == request.uav_id for p in committed):
            raise ConfigError(f"UAV {request.uav_id} is already among the committed plans")
        conflicts = _start_conflicts([request], params, committed)
        if conflicts:
            return SolveResult(SolveStatus.INFEASIBLE, message="; ".join(conflicts))
        if lazy:
            for p in committed:
                if p.horizon_steps != params.planning.horizon_steps:
                    raise ConfigError(f"committed plan {p.uav_id} has horizon {p.horizon_steps}, "
                                      f"expected {params.planning.horizon_steps}")
        poly = get_polyhedron(polyhedron, "inscribed" if variant == "bound" else "circumscribed")
        t0 = time.perf_counter()
        single = _plan_single_arrival_search if search else _plan_single_lazy
        res = single(request, committed, params, variant, poly, opts)
        return dataclasses.replace(res, solve_time_s=time.perf_counter() - t0)
    return plan_centralized([request], params, committed=committed, variant=variant,
                            polyhedron=polyhedron, formulation=formulation)


def _screen_free_plans(requests: Sequence[UavRequest], committed: Sequence[UavPlan], params: Params,
                       variant: str, poly) -> SolveResult | None:
    """If every UAV's obstacle-free optimum keeps clear of the others and of the committed
    plans, those plans are jointly optimal (each arrival is at its own lower bound)."""
    t0 = time.perf_counter()
    plans = []
    for req in requests:
        step, plan = free_arrival(req, req.vehicle or params.vehicle, params)
        if plan is None:
            return None
        plans.append(plan)
    if not all_clear(plans, committed, None if variant == "optimum" else poly, params):
        return None
    if _validate(plans, params, committed, variant):
        return None
    obj = float(sum(max(p.arrival_step - 1, 0) for p in plans))
    return SolveResult(SolveStatus.OPTIMAL, objective=obj, dual_bound=obj, gap=0.0, plans=tuple(plans),
                       solve_time_s=time.perf_counter() - t0, message="obstacle-free optima are clear")


def _joint_model(requests, committed, params: Params, variant: str, poly, opts: fm.FormulationOptions):
    """The model of Eq. 18 (or its bound / optimum variants) with committed plans as obstacles."""
    model = new_model(f"{variant}-{len(requests)}")
    uavs, objective = _build_uavs(model, requests, params, opts)
    for uv in uavs:
        for obs in committed:
            if variant == "optimum":
                fm.add_sphere_separation_fixed(model, uv, obs, params)
            else:
                fm.add_separation_fixed(model, uv, obs, poly, params, opts)
    starts = [r.start_step for r in requests]
    for a in range(len(uavs)):
        for b in range(a + 1, len(uavs)):
            i, j = fm.pair_order(a, b, starts)  # on the airspace clock: j departs no later than i
            if variant == "optimum":
                fm.add_sphere_separation_pair(model, uavs[i], uavs[j], params)
            else:
                fm.add_separation_pair(model, uavs[i], uavs[j], poly, params, opts)
    return model, uavs, objective


_MIN_GRANT_S = 0.05  # the least time a solve is given once a call's time limit has run out


def _presolve_refutes(model, time_limit_s: float = 5.0) -> bool:
    """True if SCIP's presolve alone proves the model infeasible.

    Run as a GIL-free solve stopped before the first node (``Model.presolve`` holds the GIL,
    which stalled the transport callbacks of an agent for a few hundred milliseconds).
    """
    try:
        model.setParams({"limits/time": min(5.0, time_limit_s), "limits/nodes": 0})
        return optimize(model) == "infeasible"
    except Exception:  # a presolve failure only means we learnt nothing
        return False


def plan_centralized(
    requests: Sequence[UavRequest],
    params: Params,
    *,
    committed: Sequence[UavPlan] = (),
    variant: str = "dodecahedron",
    polyhedron: str = "dodecahedron",
    formulation: str = "fast",
    warm_start: Sequence[UavPlan] = (),
) -> SolveResult:
    """Centralized Dodecahedron (Eq. 18) / Bound / Optimum: all ``requests`` jointly.

    ``committed`` plans are fixed obstacles; ``warm_start`` plans (by UAV id) seed the solver.
    Plans in the result follow the order of ``requests``. ``solve_time_s`` of the result is the
    wall time of the whole call (model building, bounds, solve and validation); the time limit
    covers the whole call too (the one-by-one warm start included), up to SCIP's overshoot.
    """
    t0 = time.perf_counter()
    res = _plan_centralized(requests, params, committed, variant, polyhedron, formulation, warm_start,
                            deadline=t0 + params.planning.time_limit_s)
    return dataclasses.replace(res, solve_time_s=time.perf_counter() - t0)


def _plan_centralized(requests, params, committed, variant, polyhedron, formulation, warm_start,
                      deadline: float) -> SolveResult:
    check_variant(variant, polyhedron)
    if not requests:
        raise ConfigError("plan_centralized needs at least one request")
    ids = [r.uav_id for r in requests] + [p.uav_id for p in committed]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"duplicate UAV ids among requests and committed plans: {ids}")
    for p in committed:
        if p.horizon_steps != params.planning.horizon_steps:
            raise ConfigError(f"committed plan {p.uav_id} has horizon {p.horizon_steps}, expected {params.planning.horizon_steps}")
    conflicts = _start_conflicts(requests, params, committed)
    if conflicts:
        return SolveResult(SolveStatus.INFEASIBLE, message="; ".join(conflicts))
    opts = formulation_options(formulation)
    kind = "inscribed" if variant == "bound" else "circumscribed"
    poly = get_polyhedron(polyhedron, kind)

    def left() -> float:  # what remains of the call's time limit (a little is always granted)
        return max(deadline - time.perf_counter(), _MIN_GRANT_S)

    joint = opts.free_bound and params.planning.arrival == "stay" and len(requests) > 1
    if joint:
        # SCIP's presolve refutes most infeasible joint requests at once; only the others pay
        # for the obstacle-free bounds and the warm start below
        quick = dataclasses.replace(opts, free_bound=False)
        model, uavs, objective = _joint_model(requests, committed, params, variant, poly, quick)
        model.setObjective(fm.quicksum(objective), "minimize")
        refuted = _presolve_refutes(model, left())
        del model, uavs, objective
        if refuted:
            return SolveResult(SolveStatus.INFEASIBLE, message="refuted in presolve")
        screened = _screen_free_plans(requests, committed, params, variant, poly)
        if screened is not None:
            return screened
    hints = {p.uav_id: p for p in warm_start}
    missing = [r for r in requests if r.uav_id not in hints]
    if missing and opts.prune and len(requests) > 1:
        # complete the hint: the missing UAVs planned one by one around the hinted plans
        known = [hints[r.uav_id] for r in requests if r.uav_id in hints]
        for plan in _sequential_plans(missing, list(committed) + known, params, variant, polyhedron, deadline):
            hints[plan.uav_id] = plan
    if (opts.lazy_joint and joint and variant != "optimum"
            and all(r.uav_id in hints and hints[r.uav_id].horizon_steps == params.planning.horizon_steps
                    for r in requests)):
        # a plan for every UAV is known, so the problem is feasible and only optimality is left
        # to prove: constraint generation does that faster. Without one, the request may well be
        # infeasible, and SCIP proves that faster on the full model (measured on the Section 6.1
        # set-up: 3-UAV refusals in 2-7 s on the full model, time limits by generation)
        return _plan_joint_lazy(requests, committed, params, variant, poly, opts, hints, budget_s=left())
    model, uavs, objective = _joint_model(requests, committed, params, variant, poly, opts)
    model.setObjective(fm.quicksum(objective), "minimize")
    start = _warm_start(uavs, hints) if hints else None
    raw = solve(model, [uv.flat_controls() for uv in uavs], time_limit_s=left(),
                warm_start=start, cuts=opts.cuts, settings=opts.solver_settings())
    return _finish(raw, uavs, params, committed, variant)


def _plan_joint_lazy(requests: Sequence[UavRequest], committed: Sequence[UavPlan], params: Params, variant: str,
                     poly, opts: fm.FormulationOptions, hints: dict, budget_s: float | None = None) -> SolveResult:
    """Centralized Dodecahedron / Bound by constraint generation (exact).

    As :func:`_plan_single_lazy`, over pairs of planned UAVs and (UAV, committed plan) pairs:
    start from the obstacle-free optima, model only the separation steps found violated so far
    (+- ``opts.lazy_width``), re-solve with the aggregate objective bounded below by the last
    relaxation's optimum and with the one-by-one plans (feasible for the full problem) as the
    incumbent, until the optimum keeps clear everywhere.
    """
    n = params.planning.horizon_steps
    budget = params.planning.time_limit_s if budget_s is None else budget_s
    t_start = time.perf_counter()
    frees = [free_arrival(r, r.vehicle or params.vehicle, params) for r in requests]
    if any(step > n for step, _ in frees):
        return SolveResult(SolveStatus.INFEASIBLE, message="a target is not reachable within the horizon")
    if any(plan is None for _, plan in frees):
        return SolveResult(SolveStatus.TIME_LIMIT, message="no plan found within the time limit")
    plans = [plan for _, plan in frees]
    lower = float(sum(max(p.arrival_step - 1, 0) for p in plans))
    k = len(requests)
    obs_steps = {(i, j): set() for i in range(k) for j in range(len(committed))}
    starts = [r.start_step for r in requests]
    pair_steps = {fm.pair_order(a, b, starts): set() for a in range(k) for b in range(a + 1, k)}
    incumbent = [hints.get(r.uav_id) for r in requests]
    have_incumbent = all(p is not None for p in incumbent)
    margin = fm.SEP_MARGIN_M - 1e-7

    rounds, raw, uavs, clear = 0, None, None, False
    stats = dict(solve_time_s=0.0, nodes=0, n_binaries=0, n_constraints=0)
    while True:
        grew = False
        for (i, j), active in obs_steps.items():
            bad = separation_violations(plans[i], committed[j], poly, params, margin)
            grew |= _widen(active, bad, n, opts.lazy_width)
        for (a, b), active in pair_steps.items():
            bad = separation_violations(plans[b], plans[a], poly, params, margin)
            grew |= _widen(active, bad, n, opts.lazy_width)
        if not grew:
            clear = True
            break
        left = budget - (time.perf_counter() - t_start)
        if left <= 0:
            raw = None
            break
        rounds += 1
        model = new_model(f"{variant}-lazy-{k}-{rounds}")
        uavs, objective = _build_uavs(model, requests, params, opts)
        for (i, j), active in obs_steps.items():
            if active:
                fm.add_separation_fixed(model, uavs[i], committed[j], poly, params, opts, steps=active)
        for (a, b), active in pair_steps.items():
            if active:
                fm.add_separation_pair(model, uavs[a], uavs[b], poly, params, opts, steps=active)
        model.addCons(fm.quicksum(objective) >= lower, name="relaxation_bound")
        model.setObjective(fm.quicksum(objective), "minimize")
        start = _warm_start(uavs, hints) if have_incumbent else None
        raw = solve(model, [uv.flat_controls() for uv in uavs], time_limit_s=left, warm_start=start,
                    cuts=opts.cuts, settings=opts.solver_settings())
        _tally(stats, raw)
        del model
        if raw.status is not SolveStatus.OPTIMAL:
            break
        plans = [_plan_from_controls(uv, vals.reshape(-1, 3), params) for uv, vals in zip(uavs, raw.values)]
        lower = max(lower, float(round(raw.objective)))
    msg = f"constraint generation: {rounds} round(s), " \
          f"{sum(map(len, obs_steps.values())) + sum(map(len, pair_steps.values()))} separation steps modelled"
    if clear and rounds == 0:  # the obstacle-free optima keep clear of everything
        if _validate(plans, params, committed, variant):
            return SolveResult(SolveStatus.ERROR, message="obstacle-free plans failed independent validation")
        return SolveResult(SolveStatus.OPTIMAL, objective=lower, dual_bound=lower, gap=0.0, plans=tuple(plans),
                           message="obstacle-free optima are clear")
    if clear and raw is not None and raw.status is SolveStatus.OPTIMAL:
        res = _finish(raw, uavs, params, committed, variant)
        return dataclasses.replace(res, message=res.message or msg, **stats)
    if raw is not None and raw.status in (SolveStatus.INFEASIBLE, SolveStatus.ERROR):
        return SolveResult(raw.status, message=raw.message, **stats)
    # stopped at the time limit: the relaxation's incumbent counts only if it keeps clear;
    # otherwise the one-by-one plans are a plan of the full problem
    dual = lower if raw is None or math.isnan(raw.dual_bound) else max(lower, raw.dual_bound)
    if raw is not None and raw.status is SolveStatus.FEASIBLE:
        cand = [_plan_from_controls(uv, vals.reshape(-1, 3), params) for uv, vals in zip(uavs, raw.values)]
        if all_clear(cand, committed, poly, params):
            res = _finish(raw, uavs, params, committed, variant)
            return dataclasses.replace(res, dual_bound=dual, **{x: y for x, y in stats.items() if x != "solve_time_s"})
    if have_incumbent and not _validate(incumbent, params, committed, variant):
        obj = float(sum(max(p.arrival_step - 1, 0) for p in incumbent))
        gap = (obj - dual) / max(obj, 1e-9)
        return SolveResult(SolveStatus.FEASIBLE, objective=obj, dual_bound=dual, gap=max(gap, 0.0),
                           plans=tuple(incumbent), message="stopped at the time limit with a plan", **stats)
    return SolveResult(SolveStatus.TIME_LIMIT, message="no plan found within the time limit", **stats)


def _sequential_plans(requests: Sequence[UavRequest], committed: Sequence[UavPlan], params: Params,
                      variant: str, polyhedron: str, deadline: float | None = None) -> list[UavPlan]:
    """Distributed plans of ``requests`` in order: a feasible start for the joint problem when
    all of them succeed (each later UAV avoids the earlier ones). Each solve gets at most 10 s
    and none starts after ``deadline`` (a ``time.perf_counter`` value)."""
    plans: list[UavPlan] = []
    cap = min(params.planning.time_limit_s, 10.0)
    quick = params.replace(planning={"time_limit_s": cap})  # one Params: free_arrival's cache hits
    for req in requests:
        if deadline is not None:
            left = deadline - time.perf_counter()
            if left <= _MIN_GRANT_S:
                break
            if left < cap:
                quick = params.replace(planning={"time_limit_s": left})
        res = plan_distributed(req, list(committed) + plans, quick, variant=variant, polyhedron=polyhedron)
        if not res.status.has_plan:
            break
        plans.append(res.plans[0])
    return plans


def _warm_start(uavs: Sequence[fm.UavVars], hints: dict[str, UavPlan]):
    """Give SCIP the known plans: a complete solution when every UAV has one (then SCIP starts
    with a feasible incumbent), else a partial one that its completesol heuristic may finish."""
    values = fm.complete_solution(uavs, hints)

    def add(model) -> None:
        if values is not None:
            sol = model.createSol()
            for var, val in values:
                model.setSolVal(sol, var, val)
            model.addSol(sol)
            return
        sol = model.createPartialSol()
        for uv in uavs:
            plan = hints.get(uv.key)
            if plan is None or plan.horizon_steps != len(uv.u):
                continue
            for t, row in enumerate(uv.u):
                for k, var in enumerate(row):
                    model.setSolVal(sol, var, float(plan.controls_n[t, k]))
        model.addSol(sol)
    return add



