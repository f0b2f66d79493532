"""One UAV against committed plans by constraint generation (``lazy``).

:func:`plan_single_lazy` solves the Distributed Dodecahedron (or the Bound) by constraint
generation with the realtime levers (face probes, the NLP probe, anytime answers);
:func:`atm4d.common.planning.planner.plan_distributed` picks it (or the sandwich, or the eager
model); every plan it returns has passed the independent validator.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

from atm4d.common.planning import formulation as fm
from atm4d.common.budget import Budget
from atm4d.common.planning.bounds import free_arrival
from atm4d.common.planning.models import build_uavs, joint_model, warm_start_of
from atm4d.common.planning.plans import finish, plan_from_controls, validate_plans
from atm4d.common.planning.probes import fixed_face_plan, nlp_face_plan
from atm4d.common.params import Params
from atm4d.common.planning.clearance import (obstacle_violations, polyhedron_clear, separation_violations,
                                             target_blocked, widen)
from atm4d.common.planning.solver import new_model, presolve_refutes, resume, solve
from atm4d.common.types import SolveResult, SolveStats, SolveStatus, UavPlan, UavRequest, no_plan_found


#: the most a face probe (a primal heuristic of constraint generation) may take: a cap above what
#: a probe usually needs, so that one stuck probe cannot eat a round's time (under the work
#: budget its work equivalent, ``Budget.amount``)
PROBE_S = 1.0
#: the most SCIP's presolve refutation of a request may take under the time budget
PRESOLVE_S = 5.0
#: a round that has not finished by then, with no plan to answer with, waits for the face probe
#: from an NLP plan (probes.nlp_face_plan); the rounds that finish earlier -- most quick
#: refutations among them -- do not pay for it
NLP_PROBE_AFTER_S = 0.25


def plan_single_lazy(req: UavRequest, committed: Sequence[UavPlan], params: Params, variant: str,
                      poly, opts: fm.FormulationOptions, bud: Budget, limit: float) -> SolveResult:
    """Distributed Dodecahedron / Bound for one UAV by constraint generation (exact).

    Start from the obstacle-free optimum; while the current plan enters the polyhedron about a
    committed plan, or a static obstacle, at steps not yet modelled, add those steps (and
    ``opts.lazy_width`` steps either side) and re-solve the MIQCP with only the modelled steps.
    Each model is a relaxation of Eq. 17, so its optimal arrival bounds the true one from below
    (and is fixed as a bound in the next model), its infeasibility proves Eq. 17 infeasible, and an optimal
    plan that keeps clear at every step is optimal for Eq. 17. ``limit`` bounds the call, in the
    unit of the budget ``bud``; the probes' caps are its work equivalents of seconds.
    """
    vehicle = req.vehicle or params.vehicle
    n = params.planning.horizon_steps
    budget = limit
    t_start = bud.clock()
    probe_cap = bud.amount(PROBE_S)
    stats = SolveStats()

    def refuted() -> bool:
        # SCIP's presolve refutes most infeasible requests on the full model at once; generating
        # constraints for them would take several rounds
        model, uavs, objective = joint_model([req], committed, params, variant, poly, opts)
        model.setObjective(fm.quicksum(objective), "minimize")
        return presolve_refutes(model, bud, min(PRESOLVE_S, budget))

    # (screen_first: a nearly free screen instead, and constraint generation refutes the rest:
    # less time in total where most requests are feasible)
    if not opts.screen_first and refuted():
        return SolveResult.infeasible("refuted in presolve", stats)
    if opts.screen_first and (blocker := target_blocked(req, vehicle, committed, poly, params)):
        return SolveResult.infeasible(f"target cube inside {blocker}'s region at the horizon end", stats)
    free, plan = free_arrival(req, vehicle, params)
    if free > n:
        return SolveResult.infeasible("target not reachable within the horizon", stats)
    if free < 0:
        return SolveResult.no_plan(SolveStatus.stop_of(bud), stats)
    lower = free
    active: list[set[int]] = [set() for _ in committed]
    obstacle_steps: dict[str, set[int]] = {}  # the static obstacles' modelled steps, by id
    rounds = 0
    raw = uavs = None
    best: UavPlan | None = None  # the best plan of Eq. 17 the face probes found
    stop = SolveStatus.stop_of(bud)  # the call's budget ran out

    def anytime(status: SolveStatus, message: str | None = None) -> SolveResult:
        # stopped (out of time, or a round at a limit): the best probe plan, safe and validated,
        # with its gap to the proven bound
        message = no_plan_found(status.limit) if message is None else message
        if best is None:
            return SolveResult(status, stats=stats, message=message)
        return SolveResult.with_gap((best,), float(best.arrival_step - 1), float(max(lower - 1, 0)), stats,
                                    f"{message}; a face probe's plan", status)

    def at_bound() -> SolveResult:
        return SolveResult.optimal((best,), float(best.arrival_step - 1), stats,
                                   f"a face probe's plan at the proven bound after {rounds} round(s)")

    def solve_round(limit_s: float):
        nonlocal stats
        # the relaxation with the separation steps modelled so far, the best plan as incumbent
        model = new_model(f"{variant}-lazy-{req.uav_id}-{rounds}")
        uavs, objective = build_uavs(model, [req], params, opts, obstacle_steps)
        fm.fix_not_arrived_before(model, uavs[0], lower)
        for i, obs in enumerate(committed):
            if active[i]:
                fm.add_separation_fixed(model, uavs[0], obs, poly, params, opts, steps=active[i])
        model.setObjective(fm.quicksum(objective), "minimize")
        start = warm_start_of(uavs, {req.uav_id: best}) if best is not None else None
        out = solve(model, [uavs[0].flat_controls()], bud, limit_s, cuts=opts.cuts,
                    settings=opts.solver_settings(), warm_start=start, heuristics=opts.single_heuristics)
        stats += out.stats
        return out, uavs, model

    free_plan = plan
    nlp_pending = opts.nlp_probe  # the NLP reference is tried once, when a round first runs long
    while True:
        grew = False
        for i, obs in enumerate(committed):
            bad = separation_violations(plan, obs, poly, params, fm.SEP_MARGIN_M - 1e-7)
            grew |= widen(active[i], bad, n, opts.lazy_width)
        for ob_id, bad in obstacle_violations(plan, params).items():
            grew |= widen(obstacle_steps.setdefault(ob_id, set()), bad, n, opts.lazy_width)
        if not grew:
            break
        left = budget - (bud.clock() - t_start)
        if left <= 0:
            return anytime(stop)
        if opts.face_probe:
            # SCIP finds the optimum of the round late when left to itself, and far sooner with
            # a plan at it as the incumbent (docs/decisions/face-probe.md)
            probe = fixed_face_plan(req, committed, params, variant, poly, opts, plan, lower, bud, min(left, probe_cap))
            if probe is not None and (best is None or probe.arrival_step < best.arrival_step):
                best = probe
            if best is not None and best.arrival_step <= lower:  # at a proven lower bound: optimal
                return at_bound()
            left = budget - (bud.clock() - t_start)
            if left <= 0:
                return anytime(stop, _unproven(stop))
        rounds += 1
        # (the Bound variant is only asked for a bound: no plan of its own is worth the time)
        first_slice = best is None and nlp_pending and variant == "dodecahedron"
        raw, uavs, model = solve_round(min(left, bud.amount(NLP_PROBE_AFTER_S)) if first_slice else left)
        if first_slice and not raw.status.decided:
            # the round needs longer and nothing could answer at a deadline: the face probe from
            # an NLP plan around the regions (probes.nlp_face_plan), then the round goes on
            # with its plan as the incumbent
            nlp_pending = False
            left = budget - (bud.clock() - t_start)
            best = nlp_face_plan(req, committed, params, variant, poly, opts, free_plan, lower, bud,
                                 min(left, probe_cap))
            if best is not None and best.arrival_step <= lower:
                return at_bound()
            left = budget - (bud.clock() - t_start)
            if left <= 0:
                return anytime(stop, _unproven(stop))
            if opts.resume_round:
                start = warm_start_of(uavs, {req.uav_id: best}) if best is not None else None
                raw = resume(model, [uavs[0].flat_controls()], bud, left, warm_start=start)
                stats += raw.stats
            else:
                raw, uavs, model = solve_round(left)
        if raw.status is not SolveStatus.OPTIMAL:
            if raw.status.stopped and raw.has_plan:
                # a relaxation's incumbent: a plan of Eq. 17 only if it happens to keep clear
                plan = plan_from_controls(uavs[0], raw.values[0].reshape(-1, 3), params)
                if polyhedron_clear(plan, committed, poly, params) and not obstacle_violations(plan, params) and (
                        best is None or plan.arrival_step <= best.arrival_step):
                    return finish(raw, uavs, params, committed, variant)
                return anytime(raw.status, _unproven(raw.status))
            if raw.status.stopped:
                return anytime(raw.status, raw.message)
            return SolveResult(raw.status, stats=stats, message=raw.message)
        plan = plan_from_controls(uavs[0], raw.values[0].reshape(-1, 3), params)
        lower = max(lower, plan.arrival_step)
        if best is not None and best.arrival_step <= lower:
            # the relaxation's optimum is the probe plan's arrival: that plan is optimal (a plan
            # of the relaxation with the same arrival may still cut into unmodelled steps)
            return at_bound()
    msg = f"constraint generation: {rounds} round(s), {sum(map(len, active))} separation steps modelled"
    if obstacle_steps:
        msg += f", and {sum(map(len, obstacle_steps.values()))} steps of static obstacles"
    if raw is None:  # the obstacle-free optimum keeps clear: nothing can arrive earlier
        if validate_plans([plan], params, committed, variant, [req]):
            return SolveResult.error("obstacle-free plan failed independent validation", stats)
        return SolveResult.optimal((plan,), float(max(plan.arrival_step - 1, 0)), stats, "obstacle-free optimum is clear")
    res = finish(raw, uavs, params, committed, variant)
    return dataclasses.replace(res, message=res.message or msg, stats=stats)


def _unproven(status: SolveStatus) -> str:
    return f"no plan proven within the {status.limit}"
