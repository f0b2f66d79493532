"""Whether plans keep clear of each other: the steps at which a plan enters the polyhedron (or the
exact sphere) about another, used by constraint generation and the obstacle-free screens, and
two refutations: a target cube that a committed plan's region holds at the horizon end, and
starts already within the separation of another UAV."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from atm4d.common.params import Params, Vehicle
from atm4d.common.planning import formulation as fm
from atm4d.common.planning.motion import min_distance_m
from atm4d.common.planning.timeline import align, last_present_step
from atm4d.common.planning.tracking import tracking_model
from atm4d.common.types import UavPlan, UavRequest


def separation_violations(plan: UavPlan, obstacle: UavPlan, poly, params: Params, margin_m: float) -> np.ndarray:
    """Local steps t >= 1 of ``plan`` (where separation applies) at which it is inside the
    polyhedron about ``obstacle`` grown by ``margin_m`` (``poly`` None: the exact sphere).

    Both plans are put on one clock (:func:`timeline.align`): only the absolute steps at which
    both are in the air under ``params.safety.scope`` count, each plan with its own radii.
    """
    n = plan.horizon_steps
    seen = align(obstacle, plan.start_step, n, params.safety)
    here = seen.present.copy()
    here[0] = False  # t = 0 is the given start (the planner's start check)
    here[last_present_step(plan, params.safety) + 1:] = False
    if not here.any():
        return np.zeros(0, dtype=int)
    d_min = min_distance_m(obstacle.vehicle, plan.vehicle, params.safety)
    offsets = np.ones(1) if poly is None else poly.offsets
    need = np.outer(seen.radii_m[here] + plan.radii_m[here] + d_min, offsets) + margin_m
    diff = plan.positions_m[here] - seen.positions_m[here]
    if poly is None:
        ok = np.linalg.norm(diff, axis=1) >= need[:, 0]
    else:
        ok = np.any(diff @ poly.normals.T >= need, axis=1)
    return np.flatnonzero(here)[~ok]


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


def obstacle_violations(plan: UavPlan, params: Params) -> dict[str, list[int]]:
    """The local steps t >= 1 at which ``plan``'s mean is inside an obstacle that binds it,
    grown as :func:`formulation.add_static_obstacles` grows it (each obstacle's id to its
    steps, only the obstacles with one): the pairs a relaxation without them has to model.

    Every step counts, the UAV's presence aside: a step it has left at is one whose rows the
    presence terms relax, so modelling it cuts off no plan.
    """
    obstacles = params.airspace.binding(plan.uav_id)
    if not obstacles:
        return {}
    n = plan.horizon_steps
    clock = np.arange(plan.start_step, plan.start_step + n + 1)
    out: dict[str, list[int]] = {}
    for ob in obstacles:
        normals, offsets = ob.half_spaces()
        active = ob.active_mask(clock)
        bad = [t for t in range(1, n + 1) if active[t] and np.all(
            normals @ plan.positions_m[t] < fm.obstacle_needs(offsets, plan.radii_m[t], plan.vehicle) - 1e-7)]
        if bad:
            out[ob.id] = bad
    return out


def polyhedron_clear(plan: UavPlan, others: Sequence[UavPlan], poly, params: Params) -> bool:
    """True if ``plan`` lies outside the polyhedron about every plan in ``others`` at every
    step (t >= 1) where separation applies -- i.e. it satisfies Eq. 17h-17j as it is."""
    return all(len(separation_violations(plan, obs, poly, params, 2 * fm.SEP_MARGIN_M)) == 0 for obs in others)


def all_clear(plans: Sequence[UavPlan], committed: Sequence[UavPlan], poly, params: Params) -> bool:
    """True if each plan keeps clear of the committed plans and of the plans before it."""
    return all(polyhedron_clear(p, list(committed) + list(plans[:i]), poly, params) for i, p in enumerate(plans))


def target_blocked(request: UavRequest, vehicle: Vehicle, committed: Sequence[UavPlan], poly, params: Params) -> str:
    """The id of a committed plan whose separation region holds the whole target cube of
    ``request`` at its last step, or "" -- a proof of infeasibility without a solve.

    Sound only where the UAV must be in its cube *and* separated at step T: the arrival
    reading 'stay' (b_T = 0) with the scope 'horizon' (both UAVs in the air to the end); under
    the other scopes a UAV leaves after its arrival and "" is returned. The region (``poly``
    about the obstacle's mean, None: the exact sphere) is convex, so the cube lies in it when
    its eight corners do, each by more than the planner's separation margin.
    """
    if params.safety.scope != "horizon" or params.planning.arrival != "stay":
        return ""
    n = params.planning.horizon_steps
    h = 0.5 * params.airspace.target_edge_m
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    corners = np.asarray(request.target_m, dtype=float) + h * signs
    own = tracking_model(vehicle, params, request.start_age_steps).radii_m[n]
    for obs in committed:
        seen = align(obs, request.start_step, n, params.safety)
        if not seen.present[n]:
            continue
        d = own + seen.radii_m[n] + min_distance_m(obs.vehicle, vehicle, params.safety)
        diff = corners - seen.positions_m[n]
        if poly is None:
            inside = np.linalg.norm(diff, axis=1) < d - 2 * fm.SEP_MARGIN_M
        else:
            inside = np.all(diff @ poly.normals.T < np.outer(np.ones(8), poly.offsets) * d - 2 * fm.SEP_MARGIN_M, axis=1)
        if inside.all():
            return obs.uav_id
    return ""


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
