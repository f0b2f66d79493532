"""Why a UAV was not admitted, in words a user can act on (numpy over the parameters, and the lone
UAV's cached solves when static obstacles bind it).

A solve only says *infeasible* or where it stopped; :func:`diagnose` finds what blocks the request,
each test a sound proof of infeasibility on its own (so the sentence never blames the wrong
thing), tried in this order:

``start_conflict``
    its start is within d_min of another UAV's start: no control can change t = 0;
``beyond_reach``
    the target cube is farther from where the UAV drifts to than full thrust can take it within
    the horizon (the reach bound in m against the distance);
``blocked``
    alone among the static obstacles it has no plan, but without the obstacles that bind it
    it has one: the reason names the obstacle (or geofence window) whose removal alone gives a
    plan, else the ones that together close the way (two solves of the lone UAV, one more per
    obstacle tried, nearest to its straight path first);
``target_blocked``
    at every step from k to the horizon end, its whole target cube lies inside the separation
    region (the polyhedron, or sphere, of radius d_t = r_t^i + r_t^j + d_min) about one other
    UAV that stays there: it can never be in its target at the end;
``no_gap``
    infeasible, and none of the above alone explains it: the committed plans together leave no
    route (their regions close the way, or together cover the target);
``no_slot``
    a request with a departure window (:mod:`atm4d.common.planning.slots`) has no plan at any
    step of it; with a window, or among plans departing at other steps, the tests above that
    compare equal rows are not made (rows of equal index are then not the same instants): only
    the reach bound, then ``no_slot`` / ``no_gap``;
``time_limit``, ``work_limit``, ``interrupted``
    no plan found before the solve stopped -- at its time limit, at a limit of the solver's
    work (nodes, gap, ...), or by an interrupt (SIGINT) -- not a proof of anything;
``error``
    the solver or the validator failed.

The codes are :data:`atm4d.common.choices.REASONS` (with what a user can do about each in
``choices.DESCRIPTIONS["reason"]``); summaries count rejections by them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from atm4d.common.choices import PlanChoice
from atm4d.common.params import Params
from atm4d.common.planning.motion import mean_map, min_distance_m
from atm4d.common.planning.tracking import plan_radii
from atm4d.common.planning.polyhedra import polyhedron as get_polyhedron
from atm4d.common.planning.reach import earliest_arrival_bound, reach_boxes
from atm4d.common.types import SolveStatus, UavPlan, UavRequest, no_plan_found

_TOL_M = 1e-6


@dataclass(frozen=True)
class Diagnosis:
    """One rejected request: the reason's code (one of ``choices.REASONS``) and one sentence."""

    code: str  # one of atm4d.common.choices.REASONS
    text: str
    blocker: str = ""  # the UAV that blocks it, if one does
    step: int = -1  # from which step on, if it applies

    @property
    def reason(self) -> str:
        """The outcome's reason as a line: ``code: sentence``."""
        return f"{self.code}: {self.text}"


def _vehicle(req: UavRequest, params: Params):
    return req.vehicle or params.vehicle


def _cube_corners(centre: Sequence[float], edge_m: float) -> np.ndarray:
    h = 0.5 * edge_m
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return np.asarray(centre, dtype=float) + h * signs


def _region(choice: PlanChoice):
    """The separation region the planner enforced: None for the exact sphere."""
    if choice.variant == "optimum":
        return None
    return get_polyhedron(choice.polyhedron, "inscribed" if choice.variant == "bound" else "circumscribed")


def _inside(diffs: np.ndarray, size_m: float, poly) -> bool:
    """True if every point ``diffs`` (offsets from the centre) is strictly inside the region."""
    if poly is None:
        return bool(np.all(np.linalg.norm(diffs, axis=1) < size_m - _TOL_M))
    return bool(np.all(diffs @ poly.normals.T < np.outer(np.ones(len(diffs)), poly.offsets) * size_m - _TOL_M))


def reach_gap(req: UavRequest, params: Params) -> tuple[float, float, int]:
    """``(need_m, reach_m, step)``: at the step where it is closest, how far the target cube is
    from where the UAV drifts with no thrust, and how far full thrust can take it by then."""
    vehicle = _vehicle(req, params)
    n, dt = params.planning.horizon_steps, params.planning.dt_s
    a_x0, b_u = mean_map(vehicle, dt, n)
    drift = (a_x0 @ np.array(req.start_state))[:, :3]  # (T+1, 3)
    reach = np.abs(b_u[:, 0, :]).sum(axis=1) * vehicle.u_max_n  # same on each axis (decoupled, isotropic)
    h = 0.5 * params.airspace.target_edge_m
    out = np.maximum(np.abs(drift - np.array(req.target_m)) - h, 0.0)
    need = np.linalg.norm(out, axis=1)
    t = int(np.argmin(need - reach))
    return float(need[t]), float(reach[t]), t


def _start_conflict(req: UavRequest, params: Params, others: Sequence[tuple[str, np.ndarray, object]]) -> Diagnosis | None:
    p = np.array(req.start_state[:3])
    for uid, q, veh in others:
        gap = float(np.linalg.norm(p - q))
        d_min = min_distance_m(_vehicle(req, params), veh, params.safety)
        if gap < d_min:
            return Diagnosis("start_conflict", f"its start is {gap:.2f} m from {uid}'s, within d_min = {d_min:g} m",
                             blocker=uid, step=0)
    return None


def _blocked_from(blocked: np.ndarray, first: int) -> int:
    """The first step k of the run of blocked steps that ends at the horizon end, if that run
    covers every step from ``first`` on (-1 otherwise)."""
    if not blocked[-1]:
        return -1
    k = len(blocked) - 1
    while k - 1 >= 1 and blocked[k - 1]:
        k -= 1
    return k if k <= first else -1


def diagnose(
    req: UavRequest,
    status: SolveStatus,
    message: str,
    params: Params,
    *,
    fixed: Sequence[UavPlan] = (),
    joint: Sequence[UavRequest] = (),
    choice: PlanChoice = PlanChoice(),
    obstacle_solves: bool = True,
) -> Diagnosis:
    """Why ``req`` got no plan.

    Parameters
    ----------
    req : UavRequest
        The rejected request.
    status, message : SolveStatus, str
        How its solve ended.
    fixed : sequence of UavPlan
        Plans it was planned against, which could not move (committed plans, and in distributed
        mode the plans admitted before it).
    joint : sequence of UavRequest
        Requests solved jointly with it (centralized mode), whose plans could move.
    choice : PlanChoice
        Its variant and polyhedron: the separation constraint that was enforced.
    obstacle_solves : bool
        Whether the ``blocked`` test may solve the lone UAV (a process that must answer at
        once, the NM, passes False: the sentence then only says that obstacles bind it).
    """
    if obstacle_solves and status is SolveStatus.INFEASIBLE and (req.latest_step is None
                                                                 or req.latest_step == req.start_step):
        found = _blocked_by_obstacles(req, params)
        if found is not None:
            return found
    if _off_one_clock(req, fixed, joint):
        return _clock_diagnosis(req, status, message, params)
    if status is SolveStatus.TIME_LIMIT:
        return Diagnosis("time_limit", f"no plan found within the {params.planning.time_limit_s:g} s time limit"
                                       " (raise it with --time-limit SEC)")
    if status.stopped:
        return _stopped(status, message)
    if status is not SolveStatus.INFEASIBLE:
        return Diagnosis("error", message or status.value)
    others = [(p.uav_id, p.positions_m[0], p.vehicle) for p in fixed]
    others += [(r.uav_id, np.array(r.start_state[:3]), _vehicle(r, params)) for r in joint if r.uav_id != req.uav_id]
    found = _start_conflict(req, params, others)
    if found is not None:
        return found
    n, dt = params.planning.horizon_steps, params.planning.dt_s
    need, reach, t = reach_gap(req, params)
    lo, hi = reach_boxes(req, _vehicle(req, params), params)
    if need > reach + _TOL_M or earliest_arrival_bound(req, lo, hi, params) > n:
        return Diagnosis("beyond_reach", f"its target cube is {need:.1f} m beyond where it drifts to, but in "
                                         f"{n} steps ({n * dt:g} s) full thrust moves it at most {reach:.1f} m",
                         step=t)
    blocked = _target_blocked(req, params, fixed, joint, _region(choice), lo, hi)
    if blocked is not None:
        return blocked
    names = [p.uav_id for p in fixed] + [r.uav_id for r in joint if r.uav_id != req.uav_id]
    binding = params.airspace.binding(req.uav_id)
    among = f" and the {len(binding)} static obstacle(s) that bind it" if binding else ""
    if not names:  # infeasible alone: the limits the reach bound leaves out (speed, control rate, airspace)
        return Diagnosis("beyond_reach", f"even with no other UAV, no plan reaches its target within {n} steps under "
                                         f"its speed, control-rate and airspace limits{among} "
                                         f"({message or 'infeasible'})")
    near = _covering_at_end(req, params, fixed, _region(choice))
    covers = f"the safety region of {near[0]} covers" if len(near) == 1 else \
        f"the safety regions of {_names(near)} cover"
    where = (f"; at step {n} {covers} part of its target cube" if near else
             f"; its target cube is clear at step {n}, so they close the way there" if fixed else "")
    return Diagnosis("no_gap", f"no route to its target within {n} steps keeps clear of the plans of "
                               f"{_names(names) or 'none'}{among}{where} ({message or 'infeasible'})",
                     blocker=near[0] if near else "")


#: the most obstacles :func:`_blocked_by_obstacles` tries one at a time
MAX_OBSTACLES_TRIED = 8


def _blocked_by_obstacles(req: UavRequest, params: Params) -> Diagnosis | None:
    """``blocked`` when the lone UAV has no plan among the obstacles that bind it and has one
    without them (each a solve of the lone UAV, cached: the planner's own start); None if that
    is not so, or a solve stopped."""
    from atm4d.common.planning.bounds import free_arrival

    binding = params.airspace.binding(req.uav_id)
    if not binding:
        return None
    vehicle, n = _vehicle(req, params), params.planning.horizon_steps

    def feasible(without: Sequence[str]) -> bool | None:
        kept = tuple(o for o in params.airspace.obstacles if o.id not in without)
        step = free_arrival(req, vehicle, params.replace(airspace={"obstacles": kept}))[0]
        return None if step < 0 else step <= n

    if feasible(()) is not False or feasible([o.id for o in binding]) is not True:
        return None
    a, b = np.array(req.start_state[:3]), np.array(req.target_m)
    line = a + np.linspace(0.0, 1.0, 33)[:, None] * (b - a)
    nearest = sorted(binding, key=lambda o: float(o.signed_distance_m(line).min()))
    for ob in nearest[:MAX_OBSTACLES_TRIED]:
        if feasible([ob.id]):
            when = "" if ob.active_steps is None else f", active in steps {ob.active_steps[0]}-{ob.active_steps[1]}"
            return Diagnosis("blocked", f"obstacle {ob.id} ({ob.source}{when}) closes every route to its target "
                                        f"within {n} steps: without it a plan exists", blocker=ob.id)
    ids = [o.id for o in nearest]
    return Diagnosis("blocked", f"the obstacles {_names(ids)} together close every route to its target within {n} "
                                f"steps (no one of the nearest alone does)", blocker=ids[0])


def _off_one_clock(req: UavRequest, fixed: Sequence[UavPlan], joint: Sequence[UavRequest]) -> bool:
    """True if the request has a departure window or meets plans departing at other steps:
    the tests below compare rows of equal index, which are then not the same instants."""
    return (req.latest_step is not None and req.latest_step != req.start_step) or \
        any(p.start_step != req.start_step for p in fixed) or any(r.start_step != req.start_step for r in joint)


def _clock_diagnosis(req: UavRequest, status: SolveStatus, message: str, params: Params) -> Diagnosis:
    """The sound part of the diagnosis on the airspace clock: the reach bound does not depend on
    the departure; a refused window is ``no_slot`` (every slot of it was probed); otherwise the
    solve's own words."""
    n, dt = params.planning.horizon_steps, params.planning.dt_s
    need, reach, t = reach_gap(req, params)
    if need > reach + _TOL_M:
        return Diagnosis("beyond_reach", f"its target cube is {need:.1f} m beyond where it drifts to, but in "
                                         f"{n} steps ({n * dt:g} s) full thrust moves it at most {reach:.1f} m",
                         step=t)
    if status is SolveStatus.TIME_LIMIT:
        return Diagnosis("time_limit", message or f"no plan found within the {params.planning.time_limit_s:g} s "
                                                  "time limit")
    if status.stopped:
        return _stopped(status, message)
    if status is not SolveStatus.INFEASIBLE:
        return Diagnosis("error", message or status.value)
    if req.latest_step is not None and req.latest_step != req.start_step:  # (the slot search probed each)
        return Diagnosis("no_slot", f"no feasible slot in [{req.start_step}, {req.latest_step}]")
    return Diagnosis("no_gap", f"no route to its target keeps clear of the plans in the air on the airspace clock "
                               f"({message or 'infeasible'})")


def _stopped(status: SolveStatus, message: str) -> Diagnosis:
    """A solve stopped without a plan by a work limit or an interrupt (the code is its status)."""
    if status is SolveStatus.INTERRUPTED:
        return Diagnosis("interrupted", "the solve was interrupted (SIGINT) before it found a plan")
    return Diagnosis(status.value, message or no_plan_found(status.limit))


def _names(ids: Sequence[str], most: int = 5) -> str:
    return ", ".join(ids[:most]) + (f" and {len(ids) - most} more" if len(ids) > most else "")


def _covering_at_end(req: UavRequest, params: Params, fixed: Sequence[UavPlan], poly) -> list[str]:
    """The fixed plans whose separation region at the horizon end holds a corner or the centre
    of the target cube (the cube is only partly covered: it is not blocked by one alone)."""
    n = params.planning.horizon_steps
    points = np.vstack([_cube_corners(req.target_m, params.airspace.target_edge_m), np.asarray(req.target_m)])
    vi = _vehicle(req, params)
    r_i = plan_radii(vi, params, req.start_age_steps)
    out = []
    for plan in fixed:
        if params.safety.scope != "horizon" and plan.arrival_step < n:
            continue  # its region is gone by then
        size = r_i[n] + plan.radii_m[n] + min_distance_m(vi, plan.vehicle, params.safety)
        diffs = points - plan.positions_m[n]
        if any(_inside(diffs[k : k + 1], size, poly) for k in range(len(points))):
            out.append(plan.uav_id)
    return out


def _target_blocked(req: UavRequest, params: Params, fixed: Sequence[UavPlan], joint: Sequence[UavRequest],
                    poly, lo: np.ndarray, hi: np.ndarray) -> Diagnosis | None:
    n = params.planning.horizon_steps
    edge = params.airspace.target_edge_m
    corners = _cube_corners(req.target_m, edge)
    vi = _vehicle(req, params)
    r_i = plan_radii(vi, params, req.start_age_steps)
    # 'stay': in the target from its arrival to T, so blocked at T suffices; 'literal': it may
    # be in the target at any one step from the earliest it can get there
    first = n if params.planning.arrival == "stay" else earliest_arrival_bound(req, lo, hi, params)
    what = "sphere" if poly is None else f"{poly.name}"
    for plan in fixed:
        d_min = min_distance_m(vi, plan.vehicle, params.safety)
        size = r_i + plan.radii_m + d_min  # (T+1,)
        last = n if params.safety.scope == "horizon" else min(n, plan.arrival_step)
        blocked = np.array([1 <= t <= last and _inside(corners - plan.positions_m[t], size[t], poly)
                            for t in range(n + 1)])
        k = _blocked_from(blocked, first)
        if k >= 0:
            far = float(np.linalg.norm(corners - plan.positions_m[n], axis=1).max())
            return Diagnosis("target_blocked", f"its target cube lies inside {plan.uav_id}'s committed safety "
                                               f"{what} from step {k} on (d_t = {size[n]:.1f} m at step {n}; the "
                                               f"cube's farthest corner is {far:.1f} m from {plan.uav_id})",
                             blocker=plan.uav_id, step=k)
    if params.planning.arrival == "stay" and params.safety.scope == "horizon":
        # jointly planned UAVs can move, but both end in their target cubes: blocked if every
        # point of one cube is inside the region about every point of the other at T
        corner_pairs = (corners[:, None, :] - _cube_corners((0, 0, 0), edge)[None, :, :]).reshape(-1, 3)
        for other in joint:
            if other.uav_id == req.uav_id:
                continue
            vj = _vehicle(other, params)
            size_t = r_i[n] + plan_radii(vj, params, other.start_age_steps)[n] + min_distance_m(vi, vj, params.safety)
            if _inside(corner_pairs - np.array(other.target_m), size_t, poly):
                return Diagnosis("target_blocked", f"its target cube and {other.uav_id}'s are too close: at step {n}"
                                                   f" both must be in their cubes, but every pair of points of the two"
                                                   f" is within d_t = {size_t:.1f} m", blocker=other.uav_id, step=n)
    return None
