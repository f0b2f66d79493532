"""What bounds one request's plan, and its rows bounded by them: the reach boxes (narrowed by the
directional supports), the arrival floor -- the obstacle-free optimum of the UAV alone, cached per
request, in joint models -- and what an agent's turn solves into the caches before it is granted.

The obstacle-free optimum is itself the solve of a lone request's rows (:func:`add_request`),
so both live here."""

from __future__ import annotations

import dataclasses
from functools import lru_cache
from typing import Mapping

import numpy as np

from atm4d.common.choices import FAST, PlanChoice
from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.planning.clearance import obstacle_violations, widen
from atm4d.common.planning.plans import plan_from_controls
from atm4d.common.planning.polyhedra import polyhedron
from atm4d.common.planning.reach import earliest_arrival_bound, reach_boxes, speed_limit_redundant
from atm4d.common.budget import Budget
from atm4d.common.planning.solver import new_model, solve
from atm4d.common.planning.support import axis_supports, face_supports, reach_supports
from atm4d.common.types import SolveStatus, UavPlan, UavRequest


def add_request(model, req: UavRequest, params: Params, opts: fm.FormulationOptions,
                joint: bool, obstacle_steps: Mapping[str, set[int]] | None = None) -> tuple[fm.UavVars, list]:
    """One request's variables with its dynamics, control, speed and target rows; when ``opts``
    prunes, its reach boxes and its arrival floor too (the obstacle-free optimum in a ``joint``
    model); the static obstacles' rows at every step, or at ``obstacle_steps`` only
    (:func:`formulation.add_static_obstacles`). Returns its variables and its terms of the
    objective."""
    vehicle = req.vehicle or params.vehicle
    uv = fm.add_uav(model, req, vehicle, params)
    fm.add_dynamics(model, uv, params.planning.dt_s)
    fm.add_control_limits(model, uv, params.planning.first_control)
    if not (opts.prune and speed_limit_redundant(req, vehicle, params)):
        fm.add_speed_limits(model, uv)
    objective = fm.add_target(model, uv, params, opts)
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
        use_free = opts.free_bound and joint and params.planning.arrival == "stay"
        free = free_arrival(req, vehicle, params)[0] if use_free else -1
        if free < 0:
            free = earliest_arrival_bound(req, uv.reach_lo, uv.reach_hi, params)
        fm.fix_not_arrived_before(model, uv, free)
    fm.add_static_obstacles(model, uv, params, opts, obstacle_steps)
    return uv, objective


def attach_reach_boxes(uv: fm.UavVars, params: Params, arrival: int | None = None) -> None:
    uv.reach_lo, uv.reach_hi = reach_boxes(uv.request, uv.vehicle, params, arrival)


@lru_cache(maxsize=4096)
def free_arrival(req: UavRequest, vehicle, params: Params) -> tuple[int, UavPlan | None]:
    """Least step from which ``req`` can stay in its target with no other UAV around (among the
    static obstacles that bind it, which are part of its own rows), and a plan achieving it.

    The lone UAV's MIQCP (arrival reading 'stay', fast formulation) solved to optimality:
    exact, and faster than a scan of convex probes once SCIP's multistart heuristic is off.
    The static obstacles by constraint generation: a round models the (obstacle, step) pairs
    that the plans of the rounds before entered (+- ``lazy_width`` steps), so its optimum
    bounds the arrival from below (and is fixed as a bound in the next round), and the first
    optimum that keeps clear of every obstacle is the lone UAV's (a building far from the
    UAV's path costs nothing).
    Returns ``(T + 1, None)`` if the target cannot be reached within the horizon, ``(-1, None)``
    if the solve hit the time limit. The result bounds the arrival step of every plan from below
    under the 'stay' reading.
    """
    # the lone UAV's optimum does not depend on the clock unless a time-windowed obstacle binds
    # it: then one solve (one cache entry) serves every slot and every departure window, and an
    # agent's solve before its turn (uav_agent.core) serves the turn's
    windowed = any(o.active_steps is not None for o in params.airspace.binding(req.uav_id))
    key = dataclasses.replace(req, latest_step=None) if windowed else req.off_clock()
    if key != req:
        step, plan = free_arrival(key, vehicle, params)
        return step, (None if plan is None else dataclasses.replace(plan, start_step=req.start_step))
    n = params.planning.horizon_steps
    if req.vehicle is not None and req.vehicle != vehicle:
        req = dataclasses.replace(req, vehicle=vehicle)
    stay = params if params.planning.arrival == "stay" else params.replace(planning={"arrival": "stay"})
    bud = Budget.of(params.planning)
    t0 = bud.clock()
    modelled: dict[str, set[int]] = {}
    lower = 0  # the arrival of the round before: a round's optimum bounds the next one's
    while True:
        model = new_model(f"free-{req.uav_id}")
        uv, objective = add_request(model, req, stay, FAST, joint=False, obstacle_steps=modelled)
        if lower:
            fm.fix_not_arrived_before(model, uv, lower)
        model.setObjective(fm.quicksum(objective), "minimize")
        # (the first round has the whole call, the others what is left of it)
        left = None if not modelled else bud.call_limit - (bud.clock() - t0)
        if left is not None and left <= 0:
            return -1, None
        raw = solve(model, [uv.flat_controls()], bud, left, cuts=FAST.cuts, settings=FAST.solver_settings())
        if raw.status is SolveStatus.INFEASIBLE:
            return n + 1, None
        if raw.status is not SolveStatus.OPTIMAL:
            return -1, None
        plan = plan_from_controls(uv, raw.values[0].reshape(-1, 3), stay)
        lower = plan.arrival_step
        grew = False
        for ob_id, bad in obstacle_violations(plan, stay).items():
            grew |= widen(modelled.setdefault(ob_id, set()), bad, n, FAST.lazy_width)
        if not grew:
            return plan.arrival_step, plan


def prepare_turn(req: UavRequest, params: Params, choice: PlanChoice | None = None) -> int:
    """Solve into the planner's caches what a turn of ``req`` needs that depends on the request
    alone, and return its obstacle-free arrival step (:func:`free_arrival`).

    With ``choice`` None (an agent waiting for its grant, which names the choice: the default
    one's polyhedron) or one whose formulation has ``directional_reach``, the reach supports too:
    along the polyhedron's face normals and along the axes (:mod:`atm4d.common.planning.support`,
    about 10 ms).
    """
    vehicle = req.vehicle or params.vehicle
    step, _ = free_arrival(req, vehicle, params)
    if choice is None or (choice.options.prune and choice.options.directional_reach):
        name = (choice or PlanChoice()).polyhedron
        face_supports(req, vehicle, params, polyhedron(name, "circumscribed").normals)
        axis_supports(req, vehicle, params)
    return step


def clear_turn_caches() -> None:
    """Forget what :func:`prepare_turn` cached (a fresh agent process, in the benchmarks)."""
    free_arrival.cache_clear()
    reach_supports.cache_clear()
