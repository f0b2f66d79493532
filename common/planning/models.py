"""What every planning strategy of :mod:`atm4d.common.planning.planner` builds on.

The named formulations, the SCIP model of a set of requests against committed plans (Eq. 17 /
18 and their variants), the obstacle-free bound of one UAV, the plan read back from the forces
(re-propagated, with its uncertainty model) and the independent validator's check of it. The
strategies (constraint generation, arrival search, the exact-sphere sandwich, joint solves) are
in the planner; they differ only in which of these models they solve and in what order.
"""

from __future__ import annotations

import dataclasses
import time
from functools import lru_cache
from typing import Sequence

import numpy as np
from pyscipopt import SCIP_STAGE

from atm4d.common.choices import FORMULATIONS, POLYHEDRA, VARIANTS
from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.planning.motion import min_distance_m, propagate_means
from atm4d.common.planning.nlp import sphere_plan_nlp
from atm4d.common.planning.polyhedra import polyhedron
from atm4d.common.planning.reach import arrival_step, earliest_arrival_bound, reach_boxes, speed_limit_redundant
from atm4d.common.planning.solver import new_model, solve
from atm4d.common.planning.support import axis_supports, face_supports, reach_supports
from atm4d.common.planning.timeline import align
from atm4d.common.planning.tracking import tracking_model
from atm4d.common.types import SolveResult, SolveStatus, UavPlan, UavRequest


FORMULATION_OPTIONS = {
    "baseline": fm.BASELINE,
    "fast": fm.FAST,
    "search": fm.SEARCH,
    "fast-eager": fm.FAST_EAGER,
    "realtime": fm.REALTIME,
}


def formulation_options(name: str) -> fm.FormulationOptions:
    """The named formulation (``baseline`` = the literal paper; ``fast`` = the exact fast path)."""
    try:
        return FORMULATION_OPTIONS[name]
    except KeyError:
        raise ConfigError(f"formulation must be one of {FORMULATIONS}, got {name!r}") from None


def check_variant(variant: str, poly_name: str) -> None:
    """ConfigError unless ``variant`` and ``poly_name`` are names of :mod:`atm4d.common.choices`."""
    if variant not in VARIANTS:
        raise ConfigError(f"variant must be one of {VARIANTS}, got {variant!r}")
    if poly_name not in POLYHEDRA:
        raise ConfigError(f"polyhedron must be one of {POLYHEDRA}, got {poly_name!r}")


def plan_from_controls(uv: fm.UavVars, controls: np.ndarray, params: Params) -> UavPlan:
    return plan_of(uv.request, uv.vehicle, controls, params)


def plan_of(req: UavRequest, vehicle, controls: np.ndarray, params: Params) -> UavPlan:
    """The plan of forces ``controls`` for ``req``: means re-propagated, radii of its policy."""
    means = propagate_means(np.array(req.start_state), controls, vehicle, params.planning.dt_s)
    track = tracking_model(vehicle, params)
    return UavPlan(
        uav_id=req.uav_id,
        vehicle=vehicle,
        start_state=req.start_state,
        target_m=req.target_m,
        controls_n=controls,
        mean_states=means,
        radii_m=track.radii_m,
        arrival_step=arrival_step(means, req.target_m, params.airspace.target_edge_m),
        start_step=req.start_step,
        uncertainty=track.uncertainty,
        feedback_gain=track.gain,
        control_margin_n=track.control_margin_n,
        rate_margin_n=track.rate_margin_n,
    )


def start_conflicts(reqs: Sequence[UavRequest], params: Params, committed: Sequence[UavPlan]) -> list[str]:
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


def build_uavs(model, reqs: Sequence[UavRequest], params: Params, opts: fm.FormulationOptions) -> tuple[list, list]:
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
            attach_reach_boxes(uv, params)
            if opts.directional_reach:  # the boxes narrowed by the one-axis LP (rate limit, both ends)
                lo, hi = axis_supports(req, vehicle, params)
                uv.reach_lo, uv.reach_hi = np.maximum(uv.reach_lo, lo), np.minimum(uv.reach_hi, hi)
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


def attach_reach_boxes(uv: fm.UavVars, params: Params, arrival: int | None = None) -> None:
    uv.reach_lo, uv.reach_hi = reach_boxes(uv.request, uv.vehicle, params, arrival)


def validate_plans(plans: Sequence[UavPlan], params: Params, against: Sequence[UavPlan], variant: str,
              requests: Sequence[UavRequest] = ()) -> list:
    from atm4d.common.validator import check_plans

    prev = {r.uav_id: r.prev_control_n for r in requests if r.prev_control_n is not None}
    return check_plans(plans, params, against=against, separation=(variant != "bound"), prev_controls=prev or None)


def finish(raw, uavs, params: Params, committed: Sequence[UavPlan], variant: str) -> SolveResult:
    stats = dict(objective=raw.objective, dual_bound=raw.dual_bound, gap=raw.gap, solve_time_s=raw.solve_time_s,
                 nodes=raw.nodes, n_binaries=raw.n_binaries, n_constraints=raw.n_constraints)
    if not raw.status.has_plan:
        return SolveResult(raw.status, message=raw.message, **stats)
    plans = tuple(plan_from_controls(uv, vals.reshape(-1, 3), params) for uv, vals in zip(uavs, raw.values))
    violations = validate_plans(plans, params, committed, variant, [uv.request for uv in uavs])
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
    if req.start_step or req.latest_step is not None:
        # the lone UAV's optimum does not depend on the clock: one solve (one cache entry) serves
        # every slot and every departure window, and an agent's solve before its turn
        # (uav_agent.core) serves the turn's
        step, plan = free_arrival(req.off_clock(), vehicle, params)
        return step, (None if plan is None else dataclasses.replace(plan, start_step=req.start_step))
    n = params.planning.horizon_steps
    if req.vehicle is not None and req.vehicle != vehicle:
        req = dataclasses.replace(req, vehicle=vehicle)
    stay = params if params.planning.arrival == "stay" else params.replace(planning={"arrival": "stay"})
    model = new_model(f"free-{req.uav_id}")
    uavs, objective = build_uavs(model, [req], stay, fm.FAST)
    model.setObjective(fm.quicksum(objective), "minimize")
    raw = solve(model, [uavs[0].flat_controls()], time_limit_s=params.planning.time_limit_s,
                cuts=fm.FAST.cuts, settings=fm.FAST.solver_settings())
    if raw.status is SolveStatus.OPTIMAL:
        plan = plan_from_controls(uavs[0], raw.values[0].reshape(-1, 3), stay)
        return plan.arrival_step, plan
    if raw.status is SolveStatus.INFEASIBLE:
        return n + 1, None
    return -1, None


def prepare_turn(req: UavRequest, params: Params, formulation: str | None = None) -> int:
    """Solve into the planner's caches what a turn of ``req`` needs that depends on the request
    alone, and return its obstacle-free arrival step (:func:`free_arrival`).

    With ``formulation`` None (an agent waiting for its grant, which names the formulation) or
    one with ``directional_reach``, the reach supports too: along the dodecahedron's face normals
    and along the axes (:mod:`atm4d.common.planning.support`, about 10 ms).
    """
    vehicle = req.vehicle or params.vehicle
    step, _ = free_arrival(req, vehicle, params)
    opts = None if formulation is None else formulation_options(formulation)
    if opts is None or (opts.prune and opts.directional_reach):
        face_supports(req, vehicle, params, polyhedron("dodecahedron", "circumscribed").normals)
        axis_supports(req, vehicle, params)
    return step


def clear_turn_caches() -> None:
    """Forget what :func:`prepare_turn` cached (a fresh agent process, in the benchmarks)."""
    free_arrival.cache_clear()
    reach_supports.cache_clear()


def fixed_face_plan(req: UavRequest, committed: Sequence[UavPlan], params: Params, variant: str, poly,
                    opts: fm.FormulationOptions, reference: UavPlan, lower: int, time_limit_s: float) -> UavPlan | None:
    """A validated plan of Eq. 17 near ``reference``, or None: a primal heuristic.

    Every separation step (against every committed plan) where ``reference`` keeps clear keeps
    the face it satisfies most there; only the steps where it cuts in keep their face binaries,
    so the model is a restriction of Eq. 17 with few binaries left. The earliest arrival from
    ``lower`` on is sought. Its plan keeps clear of every committed plan at every step, so it is
    an incumbent for the relaxation a constraint-generation round solves (and the answer when it
    arrives at the round's proven lower bound). Fixing the face also where ``reference`` cuts in
    (the least violated one) found no plan on most slow solves; freeing the steps where it is
    within 1 m or 3 m of a region was slower (docs/architecture.md).
    """
    model = new_model(f"{variant}-faces-{req.uav_id}")
    uavs, objective = build_uavs(model, [req], params, opts)
    uv = uavs[0]
    fm.fix_not_arrived_before(model, uv, lower)
    for obs in committed:
        fm.add_separation_fixed(model, uv, obs, poly, params, opts)
    for other, centre, t, normals, needs, bins, selection in uv.sep_groups:
        slack, values = fm.chosen_face(normals, needs, reference.positions_m[t] - centre, selection)
        if slack < 0:  # the reference is inside here: the face stays the solver's choice
            continue
        for var, value in zip(bins, values):
            model.fixVar(var, value)
    model.setObjective(fm.quicksum(objective), "minimize")
    raw = solve(model, [uv.flat_controls()], time_limit_s=time_limit_s, cuts=opts.cuts,
                settings={**opts.solver_settings(), **dict(opts.probe_settings)}, heuristics=opts.single_heuristics)
    if not raw.status.has_plan:
        return None
    plan = plan_from_controls(uv, raw.values[0].reshape(-1, 3), params)
    return None if validate_plans([plan], params, committed, variant, [req]) else plan


#: the NLP reference's spheres, scaled: at 1.1 the face probe from its plan found plans for 12 of
#: the 25 closed-loop turns that ended with nothing at 1 s (16 from rest), at 1.0 for 12 (slower),
#: at the dodecahedron's circumradius (1.26) the NLP's plan itself for 10, all at the horizon's
#: end (docs/architecture.md)
NLP_PROBE_SCALE = 1.1
NLP_PROBE_CAP_S = 0.5  # per NLP (a success takes 0.05-0.3 s there, a failure up to the cap)


def nlp_face_plan(req: UavRequest, committed: Sequence[UavPlan], params: Params, variant: str, poly,
                  opts: fm.FormulationOptions, free_plan: UavPlan, lower: int,
                  time_limit_s: float) -> UavPlan | None:
    """A validated plan of Eq. 17 by :func:`fixed_face_plan` from an NLP plan, or None.

    The obstacle-free plan is a poor reference where it cuts through several committed regions
    (its face probe keeps those steps' binaries free, and often finds nothing). An exact-sphere
    NLP (:func:`atm4d.common.planning.nlp.sphere_plan_nlp`, spheres scaled by
    ``NLP_PROBE_SCALE``) that may arrive as late as the horizon's end finds a plan around the
    regions more often; it starts from the obstacle-free plan and, if IPOPT gives up, from rest.
    Its plan keeps clear of the dodecahedra at most steps, so the face probe from it has few
    binaries left and seeks the earliest arrival from ``lower`` on.
    """
    t0 = time.perf_counter()
    vehicle = req.vehicle or params.vehicle
    n = params.planning.horizon_steps
    for start in (free_plan.controls_n, np.zeros_like(free_plan.controls_n)):
        left = time_limit_s - (time.perf_counter() - t0)
        if left <= 0:
            return None
        forces = sphere_plan_nlp(req, vehicle, committed, params, n, start, sep_margin_m=fm.SEP_MARGIN_M,
                                 target_margin_m=fm.TARGET_MARGIN_M, time_limit_s=min(NLP_PROBE_CAP_S, 0.5 * left),
                                 sphere_scale=NLP_PROBE_SCALE)
        if forces is None:
            continue
        left = time_limit_s - (time.perf_counter() - t0)
        if left <= 0:
            return None
        plan = fixed_face_plan(req, committed, params, variant, poly, opts, plan_of(req, vehicle, forces, params),
                               lower, left)
        if plan is not None:
            return plan
    return None


def single_arrival_model(req: UavRequest, vehicle, committed: Sequence[UavPlan], params: Params, variant: str,
                          poly, opts: fm.FormulationOptions, arrival: int):
    """Feasibility model of one UAV that must be in its target from ``arrival`` on."""
    model = new_model(f"{req.uav_id}-arrive-{arrival}")
    uv = fm.add_uav(model, req, vehicle, params)
    fm.add_dynamics(model, uv, params.planning.dt_s)
    fm.add_control_limits(model, uv, params.planning.first_control)
    if not speed_limit_redundant(req, vehicle, params):
        fm.add_speed_limits(model, uv)
    fm.add_target_fixed_arrival(model, uv, params, arrival)
    attach_reach_boxes(uv, params, arrival)
    if not fm.tighten_position_bounds(model, uv):
        model.addCons(uv.b[len(uv.u)] >= 1, name=f"unreachable[{req.uav_id}]")  # b_T = 0: infeasible
    for obs in committed:
        if variant == "optimum":
            fm.add_sphere_separation_fixed(model, uv, obs, params)
        else:
            fm.add_separation_fixed(model, uv, obs, poly, params, opts)
    return model, uv


def tally(stats: dict, raw) -> None:
    """Add one solve's statistics to a multi-solve call's totals."""
    stats["solve_time_s"] += raw.solve_time_s
    stats["nodes"] += raw.nodes
    stats["n_binaries"] = max(stats["n_binaries"], raw.n_binaries)
    stats["n_constraints"] = max(stats["n_constraints"], raw.n_constraints)


def widen(active: set, bad, n: int, width: int) -> bool:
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


def joint_model(requests, committed, params: Params, variant: str, poly, opts: fm.FormulationOptions):
    """The model of Eq. 18 (or its bound / optimum variants) with committed plans as obstacles."""
    model = new_model(f"{variant}-{len(requests)}")
    uavs, objective = build_uavs(model, requests, params, opts)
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


MIN_GRANT_S = 0.05  # the least time a solve is given once a call's time limit has run out


def warm_start_of(uavs: Sequence[fm.UavVars], hints: dict[str, UavPlan]):
    """Give SCIP the known plans: a complete solution when every UAV has one (then SCIP starts
    with a feasible incumbent), else a partial one that its completesol heuristic may finish."""
    values = fm.complete_solution(uavs, hints)

    def add(model) -> None:
        # a solve that goes on (solver.resume): SCIP takes a plan of the original problem then,
        # checked, whatever its presolve fixed (and a partial one no longer)
        going_on = model.getStage() != SCIP_STAGE.PROBLEM
        if values is not None:
            sol = model.createOrigSol() if going_on else model.createSol()
            for var, val in values:
                model.setSolVal(sol, var, val)
            if going_on:
                model.trySol(sol)
            else:
                model.addSol(sol)
            return
        if going_on:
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
