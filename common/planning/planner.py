"""Planning entry points: one UAV against committed plans, all UAVs jointly, and whole runs.

Every plan is re-propagated from its controls, and (except for the ``bound`` variant, which is a
relaxation and not a safe plan) checked by the independent validator before it is returned. A
plan that fails the check becomes a ``SolveStatus.ERROR`` result without plans.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import OrderedDict
from typing import Sequence

import numpy as np

from atm4d.common.choices import FAST, PlanChoice
from atm4d.common.planning import formulation as fm
from atm4d.common.errors import ConfigError
from atm4d.common import budget as work
from atm4d.common.planning.bounds import free_arrival
from atm4d.common.budget import Budget
from atm4d.common.planning.models import MIN_GRANT_S, build_uavs, joint_model, single_arrival_model, warm_start_of
from atm4d.common.planning.plans import finish, plan_from_controls, plan_of, validate_plans
from atm4d.common.params import Params
from atm4d.common.planning.polyhedra import polyhedron as get_polyhedron
from atm4d.common.planning import chains
from atm4d.common.planning.chains import aggregate
from atm4d.common.planning.clearance import all_clear, separation_violations, start_conflicts, target_blocked, widen
from atm4d.common.planning.single import plan_single_lazy
from atm4d.common.planning.solver import new_model, presolve_refutes, solve
from atm4d.common.planning.tiebreak import tie_break
from atm4d.common.types import SolveResult, SolveStats, SolveStatus, UavPlan, UavRequest


def plan_distributed(
    request: UavRequest,
    committed: Sequence[UavPlan],
    params: Params,
    *,
    choice: PlanChoice = PlanChoice(),
    limit: float | None = None,
) -> SolveResult:
    """Distributed Dodecahedron (Eq. 17) / Bound / Optimum for one UAV against committed plans.

    Parameters
    ----------
    request : UavRequest
        The UAV to plan.
    committed : sequence of UavPlan
        Plans of earlier UAVs; they are fixed moving obstacles.
    params : Params
    choice : PlanChoice
        The variant (Dodecahedron, Bound, Optimum), the polyhedron and the formulation
        (``baseline``: the literal Eq. 17; ``fast``: the same optimum, faster; ...).
    limit : float, optional
        The call's limit from now, in the unit of the parameters' budget (:mod:`.budget`;
        default: the budget's whole call); it bounds the solves, not the cached obstacle-free
        bound, which keeps the parameters' limit.

    Returns
    -------
    SolveResult
        With one plan when the status has one; ``nondeterminism`` set when another run may answer
        otherwise (the ``time`` budget, or a wall-clock safety cap that fired). For the
        Dodecahedron a proven optimum's plan is the one ``params.planning.tie_break`` picks among
        the plans with its arrival (:func:`atm4d.common.planning.tiebreak.tie_break`: a second
        solve with the same limit).
    """
    bud = Budget.of(params.planning)
    mark = work.caps_mark()
    budget = bud.call_limit if limit is None else max(float(limit), bud.amount(MIN_GRANT_S))
    t0 = time.perf_counter()
    res = _first_stage(request, committed, params, choice, bud, budget)
    if choice.variant == "dodecahedron" and params.planning.tie_break != "none":
        poly = get_polyhedron(choice.polyhedron, "circumscribed")
        res = tie_break(res, request, committed, params, poly, choice.options, bud, budget).timed(
            time.perf_counter() - t0)
    return _with_determinism(res, bud, mark)


def _with_determinism(res: SolveResult, bud: Budget, mark: int) -> SolveResult:
    """``res`` with why another run may answer otherwise: the time budget, or the safety caps
    that fired since ``mark``."""
    why = work.caps_since(mark) if bud.work else work.TIME_BUDGET_WHY
    return res if why == res.nondeterminism else dataclasses.replace(res, nondeterminism=why)


def _first_stage(request: UavRequest, committed: Sequence[UavPlan], params: Params, choice: PlanChoice,
                 bud: Budget, budget: float) -> SolveResult:
    """:func:`plan_distributed` without its second stage: a proven optimum's plan is the first
    SCIP finds (the joint solves' Distributed heuristics take it so: each is an incumbent only)."""
    opts, variant = choice.options, choice.variant
    if opts.sandwich and variant == "optimum" and params.planning.arrival == "stay":
        return _plan_sandwich(request, committed, params, choice, bud, budget)
    # (the obstacle-free arrival bounds the relaxations only under the 'stay' reading)
    lazy = (opts.lazy and (bool(committed) or opts.lone_from_bound) and variant != "optimum"
            and params.planning.arrival == "stay")
    if lazy:
        if any(p.uav_id == request.uav_id for p in committed):
            raise ConfigError(f"UAV {request.uav_id} is already among the committed plans")
        conflicts = start_conflicts([request], params, committed)
        if conflicts:
            return SolveResult.infeasible("; ".join(conflicts))
        for p in committed:
            if p.horizon_steps != params.planning.horizon_steps:
                raise ConfigError(f"committed plan {p.uav_id} has horizon {p.horizon_steps}, "
                                  f"expected {params.planning.horizon_steps}")
        poly = get_polyhedron(choice.polyhedron, "inscribed" if variant == "bound" else "circumscribed")
        t0 = time.perf_counter()
        res = plan_single_lazy(request, committed, params, variant, poly, opts, bud, budget)
        return res.timed(time.perf_counter() - t0)
    return plan_centralized([request], params, committed=committed, choice=choice, limit=budget)


def _plan_sandwich(request: UavRequest, committed: Sequence[UavPlan], params: Params, choice: PlanChoice,
                   bud: Budget, budget: float) -> SolveResult:
    """The exact-sphere Optimum by :func:`atm4d.common.planning.sandwich.plan_optimum`."""
    from atm4d.common.planning.sandwich import Solvers, plan_optimum

    vehicle = request.vehicle or params.vehicle
    t0 = time.perf_counter()

    def polyhedral(variant: str):
        polyhedral_choice = dataclasses.replace(choice, variant=variant)
        return lambda s: _first_stage(request, committed, params, polyhedral_choice, bud,
                                      max(s, bud.amount(MIN_GRANT_S)))

    def feasible_at(arrival: int, s: float) -> SolveResult:
        model, uv = single_arrival_model(request, vehicle, committed, params, "optimum", None, FAST, arrival)
        raw = solve(model, [uv.flat_controls()], bud, max(s, bud.amount(MIN_GRANT_S)), cuts=FAST.cuts,
                    settings={**FAST.solver_settings(), **dict(choice.options.sphere_settings)})
        return finish(raw, [uv], params, committed, "optimum")

    conflicts = start_conflicts([request], params, committed)
    if conflicts:
        return SolveResult.infeasible("; ".join(conflicts))
    if blocker := target_blocked(request, vehicle, committed, None, params):
        return SolveResult.infeasible(f"target cube inside {blocker}'s sphere at the horizon end")
    solvers = Solvers(relaxed=polyhedral("bound"), restricted=polyhedral("dodecahedron"), feasible_at=feasible_at,
                      plan_of=lambda u: plan_of(request, vehicle, np.asarray(u, dtype=float).reshape(-1, 3), params),
                      violations=lambda p: validate_plans([p], params, committed, "optimum", [request]))
    res = plan_optimum(request, vehicle, committed, params, solvers, bud, budget,
                       sep_margin_m=fm.SEP_MARGIN_M, target_margin_m=fm.TARGET_MARGIN_M,
                       unproven_nlp=choice.options.unproven_nlp,
                       local_nlp=not params.airspace.binding(request.uav_id))
    return res.timed(time.perf_counter() - t0)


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
    if validate_plans(plans, params, committed, variant):
        return None
    return SolveResult.optimal(tuple(plans), aggregate(plans), SolveStats(time.perf_counter() - t0),
                               "obstacle-free optima are clear")


def plan_centralized(
    requests: Sequence[UavRequest],
    params: Params,
    *,
    committed: Sequence[UavPlan] = (),
    choice: PlanChoice = PlanChoice(),
    warm_start: Sequence[UavPlan] = (),
    limit: float | None = None,
) -> SolveResult:
    """Centralized Dodecahedron (Eq. 18) / Bound / Optimum: all ``requests`` jointly.

    ``committed`` plans are fixed obstacles; ``warm_start`` plans (by UAV id) seed the solver.
    Plans in the result follow the order of ``requests``. ``solve_time_s`` of the result is the
    wall time of the whole call (model building, bounds, solve and validation); the time limit
    covers the whole call too (the one-by-one warm start included), up to SCIP's overshoot;
    ``limit`` replaces the budget's limit for this call (from now, in the budget's unit:
    :mod:`.budget`).
    """
    t0 = time.perf_counter()
    bud = Budget.of(params.planning)
    mark = work.caps_mark()
    res = _plan_centralized(requests, params, committed, choice, warm_start, bud,
                            deadline=bud.clock() + (bud.call_limit if limit is None else limit))
    return _with_determinism(res.timed(time.perf_counter() - t0), bud, mark)


def _plan_centralized(requests, params, committed, choice: PlanChoice, warm_start, bud: Budget,
                      deadline: float) -> SolveResult:
    if not requests:
        raise ConfigError("plan_centralized needs at least one request")
    ids = [r.uav_id for r in requests] + [p.uav_id for p in committed]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"duplicate UAV ids among requests and committed plans: {ids}")
    for p in committed:
        if p.horizon_steps != params.planning.horizon_steps:
            raise ConfigError(f"committed plan {p.uav_id} has horizon {p.horizon_steps}, expected {params.planning.horizon_steps}")
    conflicts = start_conflicts(requests, params, committed)
    if conflicts:
        return SolveResult.infeasible("; ".join(conflicts))
    opts, variant = choice.options, choice.variant
    kind = "inscribed" if variant == "bound" else "circumscribed"
    poly = get_polyhedron(choice.polyhedron, kind)

    grant = bud.amount(MIN_GRANT_S)

    def left() -> float:  # what remains of the call's limit (a little is always granted)
        return max(deadline - bud.clock(), grant)

    joint = opts.free_bound and params.planning.arrival == "stay" and len(requests) > 1
    if joint:
        # SCIP's presolve refutes most infeasible joint requests at once; only the others pay
        # for the obstacle-free bounds and the warm start below
        quick = dataclasses.replace(opts, free_bound=False)
        model, uavs, objective = joint_model(requests, committed, params, variant, poly, quick)
        model.setObjective(fm.quicksum(objective), "minimize")
        refuted = presolve_refutes(model, bud, min(PRESOLVE_S, left()))
        del model, uavs, objective
        if refuted:
            return SolveResult.infeasible("refuted in presolve")
        screened = _screen_free_plans(requests, committed, params, variant, poly)
        if screened is not None:
            return screened
    hints = {p.uav_id: p for p in warm_start}
    missing = [r for r in requests if r.uav_id not in hints]
    if missing and opts.prune and len(requests) > 1:
        # complete the hint: the missing UAVs planned one by one around the hinted plans
        known = [hints[r.uav_id] for r in requests if r.uav_id in hints]
        done = _sequential_plans(missing, list(committed) + known, params, choice, bud, deadline)
        for plan in done:
            hints[plan.uav_id] = plan
        if opts.joint_fallback and len(done) < len(missing) and deadline - bud.clock() > grant:
            # the new UAVs found no plan around the hinted ones: the Distributed plans of all
            # requests (Eq. 17's chain) are another incumbent, and with one the joint problem is
            # known feasible (a time limit then returns that plan, never nothing). The new UAVs
            # go first: one that crosses the earlier plans often has an easy plan alone, and the
            # others go around it, where placed last it may find no way through them; then the
            # requests' own order
            newcomers = {r.uav_id for r in missing}
            first = sorted(requests, key=lambda r: r.uav_id not in newcomers)  # stable: the rest keep their order
            same = [r.uav_id for r in first] == [r.uav_id for r in requests]
            for order in [first] + ([] if same else [list(requests)]):
                alt = _distributed_chain(order, committed, params, choice, bud, deadline)
                if len(alt) == len(requests):
                    hints = {p.uav_id: p for p in alt}
                    break
            else:
                if opts.order_search:
                    # neither order places everyone: further orders, for half of the time left (less
                    # time, or stopping at the first plans found, places fewer UAVs)
                    floor = sum(max(free_arrival(r, r.vehicle or params.vehicle, params)[0] - 1, 0)
                                for r in requests)
                    now = bud.clock()
                    found = _joint_heuristics(requests, committed, params, choice, poly, None, None, float(floor),
                                              bud, until=now + ORDER_SHARE * (deadline - now))
                    if found is not None:
                        hints = {p.uav_id: p for p in found}
    if (opts.lazy_joint and joint and variant != "optimum"
            and all(r.uav_id in hints and hints[r.uav_id].horizon_steps == params.planning.horizon_steps
                    for r in requests)):
        # a plan for every UAV is known, so the problem is feasible and only optimality is left
        # to prove: constraint generation does that faster. Without one, the request may well be
        # infeasible, and SCIP refutes it on the full model, where constraint generation tends to
        # run into the time limit instead
        return _plan_joint_lazy(requests, committed, params, choice, poly, hints, bud, left())
    model, uavs, objective = joint_model(requests, committed, params, variant, poly, opts)
    model.setObjective(fm.quicksum(objective), "minimize")
    start = warm_start_of(uavs, hints) if hints else None
    raw = solve(model, [uv.flat_controls() for uv in uavs], bud, left(),
                warm_start=start, cuts=opts.cuts, settings=opts.solver_settings())
    return finish(raw, uavs, params, committed, variant)


def _plan_joint_lazy(requests: Sequence[UavRequest], committed: Sequence[UavPlan], params: Params,
                     choice: PlanChoice, poly, hints: dict, bud: Budget, limit: float) -> SolveResult:
    """Centralized Dodecahedron / Bound by constraint generation (exact).

    As :func:`~atm4d.common.planning.single.plan_single_lazy`, over pairs of planned UAVs and (UAV, committed plan) pairs:
    start from the obstacle-free optima, model only the separation steps found violated so far
    (+- ``opts.lazy_width``), re-solve with the aggregate objective bounded below by the last
    relaxation's optimum and with the one-by-one plans (feasible for the full problem) as the
    incumbent, until the optimum keeps clear everywhere. With ``opts.order_search``, after each
    round whose plans cut in, :func:`_joint_heuristics` looks for better plans of Eq. 18 by
    Distributed solves: the next round's incumbent, the answer when they are at the proven
    bound, and the answer with its gap when time runs out.
    """
    opts, variant = choice.options, choice.variant
    n = params.planning.horizon_steps
    budget = limit
    t_start = bud.clock()
    frees = [free_arrival(r, r.vehicle or params.vehicle, params) for r in requests]
    if any(step > n for step, _ in frees):
        return SolveResult.infeasible("a target is not reachable within the horizon")
    if any(plan is None for _, plan in frees):
        return SolveResult.no_plan(SolveStatus.stop_of(bud))
    plans = [plan for _, plan in frees]
    lower = aggregate(plans)
    k = len(requests)
    obs_steps = {(i, j): set() for i in range(k) for j in range(len(committed))}
    starts = [r.start_step for r in requests]
    pair_steps = {fm.pair_order(a, b, starts): set() for a in range(k) for b in range(a + 1, k)}
    incumbent = [hints.get(r.uav_id) for r in requests]
    have_incumbent = all(p is not None for p in incumbent)
    margin = fm.SEP_MARGIN_M - 1e-7
    # the best validated plans of Eq. 18 known (order_search only: the hints, then the heuristics')
    best = incumbent if opts.order_search and have_incumbent and not validate_plans(
        incumbent, params, committed, variant, requests) else None

    rounds, raw, uavs, clear = 0, None, None, False
    stats = SolveStats()

    def at_bound() -> SolveResult:
        return SolveResult.optimal(tuple(best), aggregate(best), stats,
                                   f"known plans at the proven bound after {rounds} round(s)")

    while True:
        grew = False
        for (i, j), active in obs_steps.items():
            bad = separation_violations(plans[i], committed[j], poly, params, margin)
            grew |= widen(active, bad, n, opts.lazy_width)
        for (a, b), active in pair_steps.items():
            bad = separation_violations(plans[b], plans[a], poly, params, margin)
            grew |= widen(active, bad, n, opts.lazy_width)
        if not grew:
            clear = True
            break
        left = budget - (bud.clock() - t_start)
        if left <= 0:
            raw = None
            break
        if best is not None and aggregate(best) <= lower:
            return at_bound()  # the known plans are at the obstacle-free bound
        rounds += 1
        model = new_model(f"{variant}-lazy-{k}-{rounds}")
        uavs, objective = build_uavs(model, requests, params, opts)
        for (i, j), active in obs_steps.items():
            if active:
                fm.add_separation_fixed(model, uavs[i], committed[j], poly, params, opts, steps=active)
        for (a, b), active in pair_steps.items():
            if active:
                fm.add_separation_pair(model, uavs[a], uavs[b], poly, params, opts, steps=active)
        model.addCons(fm.quicksum(objective) >= lower, name="relaxation_bound")
        model.setObjective(fm.quicksum(objective), "minimize")
        if best is not None:
            start = warm_start_of(uavs, {p.uav_id: p for p in best})
        else:
            start = warm_start_of(uavs, hints) if have_incumbent else None
        raw = solve(model, [uv.flat_controls() for uv in uavs], bud, left, warm_start=start,
                    cuts=opts.cuts, settings=opts.solver_settings(),
                    heuristics=opts.joint_heuristics if start is not None else "default")
        stats += raw.stats
        del model
        if raw.status is not SolveStatus.OPTIMAL:
            break
        plans = [plan_from_controls(uv, vals.reshape(-1, 3), params) for uv, vals in zip(uavs, raw.values)]
        lower = max(lower, float(round(raw.objective)))
        if best is not None and aggregate(best) <= lower:
            return at_bound()  # (the relaxation's own optimum may still cut into unmodelled steps)
        if opts.order_search and not all_clear(plans, committed, poly, params):
            # SCIP finds the relaxation's optimum fast but a plan of Eq. 18 at it late: look for
            # one by Distributed solves, each far cheaper than the joint one
            now = bud.clock()
            best = _joint_heuristics(requests, committed, params, choice, poly, plans, best, lower,
                                     bud, until=now + ORDER_SHARE * (budget - (now - t_start)))
            if best is not None and aggregate(best) <= lower:
                return at_bound()
    msg = f"constraint generation: {rounds} round(s), " \
          f"{sum(map(len, obs_steps.values())) + sum(map(len, pair_steps.values()))} separation steps modelled"
    if clear and rounds == 0:  # the obstacle-free optima keep clear of everything
        if validate_plans(plans, params, committed, variant):
            return SolveResult.error("obstacle-free plans failed independent validation")
        return SolveResult.optimal(tuple(plans), lower, message="obstacle-free optima are clear")
    if clear and raw is not None and raw.status is SolveStatus.OPTIMAL:
        res = finish(raw, uavs, params, committed, variant)
        return dataclasses.replace(res, message=res.message or msg, stats=stats)
    if raw is not None and raw.status in (SolveStatus.INFEASIBLE, SolveStatus.ERROR):
        return SolveResult(raw.status, stats=stats, message=raw.message)
    # stopped (the call's time limit, or the round's solve at a limit): the relaxation's incumbent
    # counts only if it keeps clear; otherwise the one-by-one plans are a plan of the full problem
    stop = SolveStatus.stop_of(bud) if raw is None else raw.status
    dual = lower if raw is None or math.isnan(raw.dual_bound) else max(lower, raw.dual_bound)
    if raw is not None and raw.has_plan:
        cand = [plan_from_controls(uv, vals.reshape(-1, 3), params) for uv, vals in zip(uavs, raw.values)]
        if all_clear(cand, committed, poly, params) and (best is None or aggregate(cand) <= aggregate(best)):
            res = finish(raw, uavs, params, committed, variant)
            # (the time stays the round's: the call's wall time replaces it)
            return dataclasses.replace(res, dual_bound=dual, stats=stats.timed(res.stats.solve_time_s))
    if best is not None:
        return SolveResult.with_gap(tuple(best), aggregate(best), dual, stats, status=stop)
    if have_incumbent and not validate_plans(incumbent, params, committed, variant):
        return SolveResult.with_gap(tuple(incumbent), aggregate(incumbent), dual, stats, status=stop)
    return SolveResult.no_plan(stop, stats)


#: decided Distributed plans of request sequences: (prefix key) -> the plan of its last request,
#: or None when that request was proven to have none. A joint call of the admission sequence asks
#: for the chain of its k requests; the calls before it have usually decided the first k - 1.
_CHAIN: OrderedDict = OrderedDict()
_CHAIN_SIZE = 512


def _distributed_chain(requests: Sequence[UavRequest], committed: Sequence[UavPlan], params: Params,
                       choice: PlanChoice, bud: Budget, deadline: float) -> list[UavPlan]:
    """Distributed plans of ``requests`` in order (Eq. 17's sequence, each solve up to
    ``deadline``, a ``bud.clock()`` value), reusing the decided solves of earlier calls on the same sequence; the plans
    up to the first request without one."""
    base = (tuple(p.uav_id for p in committed), tuple(p.start_step for p in committed),
            tuple(p.controls_n.tobytes() for p in committed), params, choice)
    plans: list[UavPlan] = []
    decided = True  # every plan so far is the one a call without a deadline would find
    for j, req in enumerate(requests):
        key = (base, tuple(requests[: j + 1]))
        if decided and key in _CHAIN:
            _CHAIN.move_to_end(key)
            plan = _CHAIN[key]
        else:
            left = deadline - bud.clock()
            if left <= bud.amount(MIN_GRANT_S):
                break
            res = _first_stage(req, list(committed) + plans, params, choice, bud, left)
            plan = res.plans[0] if res.has_plan else None
            decided = decided and res.status.decided
            if decided:  # the same answer next time (a plan after an undecided one is not kept)
                _CHAIN[key] = plan
                while len(_CHAIN) > _CHAIN_SIZE:
                    _CHAIN.popitem(last=False)
        if plan is None:
            break
        plans.append(plan)
    return plans  # a joint call still validates them before it returns them


ORDER_SOLVE_S = 2.0  # the most one Distributed solve of the joint heuristics is given
PRESOLVE_S = 5.0  # the most SCIP's presolve refutation of a joint request may take (time budget)
SEQUENTIAL_S = 10.0  # the most each one-by-one solve of a joint call's warm start is given
ORDER_SHARE = 0.5  # the share of a joint call's remaining time the joint heuristics may use


def _joint_heuristics(requests: Sequence[UavRequest], committed: Sequence[UavPlan], params: Params,
                      choice: PlanChoice, poly, relaxed: Sequence[UavPlan] | None,
                      best: list[UavPlan] | None, lower: float, bud: Budget,
                      until: float) -> list[UavPlan] | None:
    """The best validated plans of Eq. 18 among ``best`` and those :func:`chains.repair` (from
    a relaxation's plans ``relaxed``, if any) and then :func:`chains.order_search` find by
    ``until`` (a ``bud.clock()`` value), both by Distributed solves; they stop at ``lower``, a
    proven lower bound of the aggregate objective."""
    def solve_one(req: UavRequest, avoid: Sequence[UavPlan], limit: float) -> SolveResult:
        return _first_stage(req, avoid, params, choice, bud, max(limit, bud.amount(MIN_GRANT_S)))

    solve_cap = bud.amount(ORDER_SOLVE_S)

    def better(cand: list[UavPlan]) -> bool:
        return (best is None or aggregate(cand) < aggregate(best)) and not validate_plans(
            cand, params, committed, choice.variant, requests)

    if relaxed is not None:
        for fixed in chains.repair(requests, committed, relaxed, poly, params, solve_one, bud, until, solve_cap):
            if better(fixed):
                best = fixed
        if best is not None and aggregate(best) <= lower:
            return best
    lone = [free_arrival(r, r.vehicle or params.vehicle, params) for r in requests]
    found, _ = chains.order_search(requests, committed, solve_one, lone, best, lower, bud, until, solve_cap)
    return found if found is not None and found is not best and better(found) else best


def _sequential_plans(requests: Sequence[UavRequest], committed: Sequence[UavPlan], params: Params,
                      choice: PlanChoice, bud: Budget, deadline: float) -> list[UavPlan]:
    """Distributed plans of ``requests`` in order: a feasible start for the joint problem when
    all of them succeed (each later UAV avoids the earlier ones). Each solve gets at most
    ``SEQUENTIAL_S`` (its work equivalent under the work budget) and none starts after
    ``deadline`` (a ``bud.clock()`` value)."""
    plans: list[UavPlan] = []
    cap = min(bud.call_limit, bud.amount(SEQUENTIAL_S))
    for req in requests:
        left = deadline - bud.clock()
        if left <= bud.amount(MIN_GRANT_S):
            break
        res = _first_stage(req, list(committed) + plans, params, choice, bud, min(cap, left))
        if not res.has_plan:
            break
        plans.append(res.plans[0])
    return plans

