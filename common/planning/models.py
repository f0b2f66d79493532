"""The SCIP models of a set of requests against committed plans (Eq. 17 / 18 and their variants),
built from :mod:`atm4d.common.planning.formulation`'s constraint families, and the warm start
that gives SCIP known plans.

The strategies of :mod:`atm4d.common.planning.planner` (constraint generation, the
exact-sphere sandwich, joint solves) differ only in which of these models they solve and in
what order.
"""

from __future__ import annotations

from typing import Mapping, Sequence

from pyscipopt import SCIP_STAGE

from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.planning.bounds import add_request, attach_reach_boxes
from atm4d.common.planning.reach import speed_limit_redundant
from atm4d.common.planning.solver import new_model
from atm4d.common.types import UavPlan, UavRequest


def build_uavs(model, reqs: Sequence[UavRequest], params: Params, opts: fm.FormulationOptions,
               obstacle_steps: Mapping[str, set[int]] | None = None) -> tuple[list, list]:
    """The rows of every request in ``reqs`` (:func:`bounds.add_request`, the static obstacles
    at ``obstacle_steps`` only when given), without separation; their variables and the
    objective's terms."""
    uavs, objective = [], []
    for req in reqs:
        uv, terms = add_request(model, req, params, opts, joint=len(reqs) > 1, obstacle_steps=obstacle_steps)
        uavs.append(uv)
        objective += terms
    return uavs, objective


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
    fm.add_static_obstacles(model, uv, params, opts)
    for obs in committed:
        if variant == "optimum":
            fm.add_sphere_separation_fixed(model, uv, obs, params)
        else:
            fm.add_separation_fixed(model, uv, obs, poly, params, opts)
    return model, uv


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
