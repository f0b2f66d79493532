"""SCIP model builders for the paper's problem family, one function per constraint family.

Problems (Vitale et al. 2022):

* Distributed Dodecahedron (Eq. 17): one UAV against the fixed, committed plans of others.
* Centralized Dodecahedron (Eq. 18): all UAVs jointly.
* Bound: the same with the *inscribed* polyhedron (Section 5.4) -- a relaxation, not safe.
* Optimum (Eq. 8 / 10): the exact, non-convex sphere constraint, solved globally by SCIP.

Constraint names are readable: ``dyn_p[uav,t,axis]``, ``umax[uav,t]``, ``tgt_hi[uav,t,axis]``,
``sep[i,j,t,face]``, ``sepsel[i,j,t]``, ``sph[i,j,t]`` ...

Reading of Eq. 15-16: with outward face normals n_k and inradius d the printed form
``A (mu_j - mu_i) <= C + b M`` holds for every point (normals come in +- pairs). "Outside the
polyhedron" is ``n_k . (mu_j - mu_i) >= h_k d`` for at least one face k; the literal (baseline)
formulation writes it with relaxation binaries b_k: ``n_k . D >= h_k d - M b_k``,
``sum_k b_k <= n - 1`` (Eq. 17j's "< 12").

All builders take the model from :func:`atm4d.common.planning.solver.new_model` and return handles to the
variables the planner reads back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Collection, Mapping, Sequence

import numpy as np
from pyscipopt import Model, quicksum

from atm4d.common.choices import FormulationOptions
from atm4d.common.errors import ConfigError
from atm4d.common.planning.motion import min_distance_m, separation_distances
from atm4d.common.planning.tracking import tracking_model
from atm4d.common.params import Params, Vehicle
from atm4d.common.planning.polyhedra import Polyhedron
from atm4d.common.planning.support import face_supports
from atm4d.common.planning.timeline import align, presence_lag
from atm4d.common.types import UavPlan, UavRequest

# Margins keep solver tolerances (1e-6) from producing plans that the exact validator rejects.
SEP_MARGIN_M = 1e-4
TARGET_MARGIN_M = 1e-5
LIMIT_REL_MARGIN = 1e-6


@dataclass(frozen=True, eq=False)
class SepGroup:
    """The face binaries of one separation step, kept by the UAV that is the step's "j" (the
    warm start and the face probes choose their values from a known plan)."""

    other: "UavVars | None"  # the other planned UAV (its plan is the obstacle), or None
    # (3,) with other None: the committed plan's position at this step, or the origin for a static
    # obstacle (whose needs are then the faces' offsets pushed out)
    obstacle_m: np.ndarray | None
    step: int  # t, on the j UAV's clock
    normals: np.ndarray  # (n, 3) of the faces kept
    needs_m: np.ndarray  # (n,) n_k . (p_j - obstacle) >= need_k outside face k
    binaries: list  # one per face kept
    selection: str  # the formulation's face_selection ("select" or "relax")


@dataclass
class UavVars:
    """SCIP variables of one planned UAV (t = 0 entries are fixed to the start state)."""

    key: str
    request: UavRequest
    vehicle: Vehicle
    u: list[list]  # T x 3
    p: list[list]  # (T+1) x 3
    v: list[list]  # (T+1) x 3
    b: list  # index 0 is the constant 1 (not at target at the start), 1..T binaries
    radii_m: np.ndarray  # (T+1,)
    # limits of the nominal plan: the vehicle's, less the closed-loop margins (tracking.py)
    u_max_n: float = math.inf
    du_max_n: float = math.inf
    reach_lo: np.ndarray = field(default=None)  # (T+1, 3) reachable position box (for pruning)
    reach_hi: np.ndarray = field(default=None)
    w: dict = field(default_factory=dict)  # t -> the 3 rate variables u_t - u_{t-1}
    sep_groups: list[SepGroup] = field(default_factory=list)  # the groups this UAV is the "j" of

    def flat_controls(self) -> list:
        return [x for row in self.u for x in row]


def add_uav(model: Model, req: UavRequest, vehicle: Vehicle, params: Params) -> UavVars:
    """Create controls, states and target binaries of one UAV; t = 0 is fixed to the start.

    The airspace box (Eq. 17e) is set as bounds on the position variables, the speed box
    ``|v_k| <= v_max`` as bounds implied by Eq. 17g.
    """
    n = params.planning.horizon_steps
    key = req.uav_id
    half = params.airspace.half_edge_m  # exact: UAVs start on the boundary (Section 6.1)
    umax, vmax = vehicle.u_max_n, vehicle.v_max_m_s
    u = [[model.addVar(f"u[{key},{t},{k}]", lb=-umax, ub=umax) for k in range(3)] for t in range(n)]
    s = req.start_state
    p = [[model.addVar(f"p[{key},0,{k}]", lb=s[k], ub=s[k]) for k in range(3)]]
    v = [[model.addVar(f"v[{key},0,{k}]", lb=s[3 + k], ub=s[3 + k]) for k in range(3)]]
    for t in range(1, n + 1):
        p.append([model.addVar(f"p[{key},{t},{k}]", lb=-half, ub=half) for k in range(3)])
        v.append([model.addVar(f"v[{key},{t},{k}]", lb=-vmax, ub=vmax) for k in range(3)])
    b = [1.0] + [model.addVar(f"b[{key},{t}]", vtype="B") for t in range(1, n + 1)]
    model_ = tracking_model(vehicle, params, req.start_age_steps)
    uv = UavVars(key=key, request=req, vehicle=vehicle, u=u, p=p, v=v, b=b, radii_m=np.array(model_.radii_m),
                 u_max_n=model_.nominal_u_max_n(vehicle), du_max_n=model_.nominal_du_max_n(vehicle))
    _add_floor_ceiling(model, uv, params)
    return uv


def _add_floor_ceiling(model: Model, uv: UavVars, params: Params) -> None:
    """A floor or a ceiling that is set bounds the mean altitude, kept by r_t plus the chassis, at
    every step t >= 1 (t = 0 is the given start); the cube's own faces bound the mean itself."""
    air = params.airspace
    if air.floor_m is None and air.ceiling_m is None:
        return
    for t in range(1, len(uv.p)):
        keep = float(uv.radii_m[t]) + uv.vehicle.chassis_radius_m + SEP_MARGIN_M
        lo = -air.half_edge_m if air.floor_m is None else max(-air.half_edge_m, air.floor_m + keep)
        hi = air.half_edge_m if air.ceiling_m is None else min(air.half_edge_m, air.ceiling_m - keep)
        var = uv.p[t][2]
        if lo > hi:  # no altitude keeps clear of both: no plan
            model.addCons(var >= air.half_edge_m + 1.0, name=f"floorceil[{uv.key},{t}]")
            continue
        model.chgVarLb(var, lo)
        model.chgVarUb(var, hi)


def obstacle_needs(offsets: np.ndarray, radius_m: float, vehicle: Vehicle) -> np.ndarray:
    """How far out along each face normal the mean must be to keep clear of an obstacle whose
    solid is ``normals @ x <= offsets``: by the safety radius, the chassis and the margin."""
    return offsets + float(radius_m) + vehicle.chassis_radius_m + SEP_MARGIN_M


def add_static_obstacles(model: Model, uv: UavVars, params: Params, opts: FormulationOptions,
                         steps: Mapping[str, set[int]] | None = None) -> int:
    """Keep ``uv``'s mean ``r_t`` + chassis (+ a margin) outside each obstacle that binds it, at
    every step t >= 1 it is airborne (the scope's presence) and the obstacle is active: rows
    ``obs[id,uav,t,face]`` and ``obssel[id,uav,t]``, one disjunction over the obstacle's faces
    (:meth:`~atm4d.common.obstacles.Obstacle.half_spaces`) as for a committed plan.

    With ``opts.prune`` a step whose reach box lies beyond some face gets no row (a building out
    of reach costs nothing), faces no reachable point satisfies are left out, and M is the
    least value over the box (the airspace box without the reach boxes). ``steps`` (obstacle id
    to local steps), when given, models only those pairs: a relaxation, for constraint
    generation (:func:`~atm4d.common.planning.clearance.obstacle_violations`). Returns the
    number of (obstacle, step) pairs that got rows.
    """
    air = params.airspace
    obstacles = air.binding(uv.key)
    if not obstacles:
        return 0
    n = len(uv.u)
    half = air.half_edge_m
    box_lo = np.array([-half, -half, air.z_floor_m])
    box_hi = np.array([half, half, air.z_ceiling_m])
    clock = np.arange(uv.request.start_step, uv.request.start_step + n + 1)  # each row's step on the clock
    rows = 0
    for ob in obstacles:
        normals, offsets = ob.half_spaces()
        active = ob.active_mask(clock)
        chosen = None if steps is None else steps.get(ob.id, set())
        for t in range(1, n + 1):
            if not active[t] or (chosen is not None and t not in chosen):
                continue
            need = obstacle_needs(offsets, uv.radii_m[t], uv.vehicle)
            lo, hi = (uv.reach_lo[t], uv.reach_hi[t]) if uv.reach_lo is not None else (box_lo, box_hi)
            low, high = box_support(normals, lo, hi)
            if np.any(low >= need):  # every reachable point is beyond some face: nothing to model
                continue
            faces = [k for k in range(len(need)) if high[k] >= need[k]] if opts.prune else list(range(len(need)))

            def face_row(k: int):  # (called at once, for this obstacle and step)
                lhs = quicksum(float(normals[k, a]) * uv.p[t][a] for a in range(3) if normals[k, a] != 0.0)
                return lhs, float(need[k] - min(low[k], need[k]))

            _face_disjunction(model, params, uv, t, ("obs", ob.id), np.zeros(3), normals, need, faces, face_row, opts)
            rows += 1
    return rows


def _face_disjunction(model: Model, params: Params, uv: UavVars, t: int, tag: tuple[str, str],
                      centre: np.ndarray, normals: np.ndarray, need: np.ndarray, faces: Sequence[int],
                      face_row: Callable[[int], tuple[Any, float]], opts: FormulationOptions) -> None:
    """One disjunction at step ``t``: ``uv``'s mean lies beyond at least one of ``faces`` (a face
    binary each, big-M rows ``face_row(k) -> (n_k . p expression, M)``), while it is present;
    with no face that can hold, it must be gone. The rows are named ``tag[0][tag[1],key,t,k]``
    (``tag[0]inf[...]`` for the latter), and the group is kept for the incumbent's face choice."""
    kind, owner = tag
    count, pres = _presence_terms(params, [(uv, t)])
    if not faces:  # no reachable point is outside: the UAV must be gone, or no plan exists
        _forbid_presence(model, f"{kind}inf[{owner},{uv.key},{t}]", pres, uv.p[t][0], params.airspace.half_edge_m)
        return
    bins, relaxed = _face_binaries(model, f"{kind}[{owner},{uv.key},{t}]", len(faces), opts)
    uv.sep_groups.append(SepGroup(None, centre, t, normals[list(faces)], need[list(faces)], bins,
                                  opts.face_selection))
    for idx, k in enumerate(faces):
        lhs, m = face_row(k)
        slack = m * relaxed[idx]
        if count:
            slack = slack + m * (count - quicksum(pres))
        model.addCons(lhs + slack >= float(need[k]), name=f"{kind}[{owner},{uv.key},{t},{k}]")


def add_dynamics(model: Model, uv: UavVars, dt_s: float) -> None:
    """Eq. 1 without noise (the mean recursion of Eq. 4), rows ``dyn_p`` and ``dyn_v``."""
    phi = uv.vehicle.phi
    gamma = dt_s / uv.vehicle.mass_kg
    for t in range(len(uv.u)):
        for k in range(3):
            model.addCons(uv.p[t + 1][k] == uv.p[t][k] + dt_s * uv.v[t][k], name=f"dyn_p[{uv.key},{t},{k}]")
            model.addCons(uv.v[t + 1][k] == phi * uv.v[t][k] + gamma * uv.u[t][k], name=f"dyn_v[{uv.key},{t},{k}]")


def add_control_limits(model: Model, uv: UavVars, first_control: str) -> None:
    """Eq. 8f-8g as second-order cones: ``umax[uav,t]`` and ``du[uav,t]`` (through w = u_t - u_{t-1}).

    The limits are the nominal ones of ``uv`` (the vehicle's under open loop, less the
    feedback's margins under closed loop)."""
    umax2 = (uv.u_max_n * (1 - LIMIT_REL_MARGIN)) ** 2
    du = uv.du_max_n * (1 - LIMIT_REL_MARGIN)
    for t, ut in enumerate(uv.u):
        model.addCons(quicksum(x * x for x in ut) <= umax2, name=f"umax[{uv.key},{t}]")
    prev = uv.request.prev_control_n
    for t in range(len(uv.u)):
        if t == 0:
            if first_control != "rate_from_previous":
                continue
            if prev is None:
                raise ConfigError(f"uav {uv.key}: first_control='rate_from_previous' needs prev_control_n")
            before = list(prev)
        else:
            before = uv.u[t - 1]
        w = [model.addVar(f"w[{uv.key},{t},{k}]", lb=-du, ub=du) for k in range(3)]
        uv.w[t] = w
        for k in range(3):
            model.addCons(w[k] == uv.u[t][k] - before[k], name=f"dudef[{uv.key},{t},{k}]")
        model.addCons(quicksum(x * x for x in w) <= du * du, name=f"du[{uv.key},{t}]")


def add_speed_limits(model: Model, uv: UavVars) -> None:
    """Eq. 8h as second-order cones ``vmax[uav,t]``, t = 1..T."""
    vmax2 = (uv.vehicle.v_max_m_s * (1 - LIMIT_REL_MARGIN)) ** 2
    for t in range(1, len(uv.v)):
        model.addCons(quicksum(x * x for x in uv.v[t]) <= vmax2, name=f"vmax[{uv.key},{t}]")


def add_target(model: Model, uv: UavVars, params: Params, opts: FormulationOptions) -> list:
    """Eq. 17c-d: b_t = 0 only inside the target cube; b_T = 0; with ``arrival='stay'`` b_t >= b_{t+1}.

    Returns the objective terms (the b_t, t = 1..T).
    """
    g = uv.request.target_m
    lim = 0.5 * params.airspace.target_edge_m - TARGET_MARGIN_M
    half = params.airspace.half_edge_m
    n = len(uv.u)
    for t in range(1, n + 1):
        for k in range(3):
            if opts.big_m == "global":
                m_hi = m_lo = 2.0 * params.airspace.edge_m
            else:  # from the position bounds: |p - g| <= half + |g|
                m_hi = max(half - g[k] - lim, 0.0)
                m_lo = max(half + g[k] - lim, 0.0)
            model.addCons(uv.p[t][k] - g[k] - m_hi * uv.b[t] <= lim, name=f"tgt_hi[{uv.key},{t},{k}]")
            model.addCons(g[k] - uv.p[t][k] - m_lo * uv.b[t] <= lim, name=f"tgt_lo[{uv.key},{t},{k}]")
    model.fixVar(uv.b[n], 0.0)
    if params.planning.arrival == "stay":
        for t in range(1, n):
            model.addCons(uv.b[t] - uv.b[t + 1] >= 0, name=f"stay[{uv.key},{t}]")
    return uv.b[1:]


def add_target_fixed_arrival(model: Model, uv: UavVars, params: Params, arrival: int) -> None:
    """Eq. 17c-d with the arrival step fixed to ``arrival`` (used by the arrival-time search).

    b_t is fixed to 1 before ``arrival`` and 0 from it on, so Eq. 17c reduces to bounds: the
    position lies in the target cube (within the airspace) at every t >= ``arrival``.
    """
    g = uv.request.target_m
    lim = 0.5 * params.airspace.target_edge_m - TARGET_MARGIN_M
    half = params.airspace.half_edge_m
    n = len(uv.u)
    for t in range(1, n + 1):
        model.fixVar(uv.b[t], 1.0 if t < arrival else 0.0)
        if t < arrival:
            continue
        for k in range(3):
            lo, hi = max(g[k] - lim, -half), min(g[k] + lim, half)
            if lo > hi:  # the target cube does not meet the airspace on this axis
                model.addCons(uv.p[t][k] >= half + 1.0, name=f"tgtout[{uv.key},{t},{k}]")
                continue
            model.chgVarLb(uv.p[t][k], lo)
            model.chgVarUb(uv.p[t][k], hi)


def tighten_position_bounds(model: Model, uv: UavVars) -> bool:
    """Shrink position bounds to the reach boxes; False if some step has an empty box."""
    for t in range(1, len(uv.p)):
        for k in range(3):
            var = uv.p[t][k]
            lb = max(var.getLbOriginal(), float(uv.reach_lo[t, k]) - 1e-7)
            ub = min(var.getUbOriginal(), float(uv.reach_hi[t, k]) + 1e-7)
            if lb > ub + 1e-9:
                return False
            lb = min(lb, ub)
            model.chgVarLb(var, lb)
            model.chgVarUb(var, ub)
    return True


def fix_not_arrived_before(model: Model, uv: UavVars, step: int) -> None:
    """Fix b_t = 1 for t < ``step`` (a proven lower bound on the arrival step).

    A bound beyond the horizon makes the model infeasible through b_T = 0 = 1.
    """
    n = len(uv.u)
    for t in range(1, min(step, n + 1)):
        if t == n:
            model.addCons(uv.b[t] >= 1, name=f"noarrive[{uv.key}]")  # contradicts b_T = 0
        else:
            model.chgVarLb(uv.b[t], 1.0)


def _presence_terms(params: Params, at: Sequence[tuple[UavVars, int]]) -> tuple[int, list]:
    """For the scopes that end a UAV's presence (``until_arrival``, ``dwell``): a mover is
    present at its local step t while b_{t-1-lag} = 1 (lag = 0 for 'until_arrival',
    ``dwell_steps`` for 'dwell'), i.e. until ``lag`` steps after its arrival. ``at`` pairs each
    mover with its local step (the movers of a pair may run on different start steps).

    Returns (count of movers, their binaries) so callers add ``M * (count - sum b)`` slack.
    """
    lag = presence_lag(params.safety)
    if lag is None:
        return 0, []
    # b_0 = 1 (and rows before it): a mover is present that early, no term needed
    terms = [m.b[t - 1 - lag] for m, t in at if t - 1 - lag >= 1 and not isinstance(m.b[t - 1 - lag], float)]
    return len(terms), terms


def _face_binaries(model: Model, name: str, n_faces: int, opts: FormulationOptions) -> tuple[list, list]:
    """Per-face binaries; returns (vars, the 'relaxed' expression per face: b_k or 1 - z_k)."""
    if opts.face_selection == "relax":
        bs = [model.addVar(f"{name}_b[{k}]", vtype="B") for k in range(n_faces)]
        model.addCons(quicksum(bs) <= n_faces - 1, name=name.replace("[", "sel[", 1))
        return bs, bs
    zs = [model.addVar(f"{name}_z[{k}]", vtype="B") for k in range(n_faces)]
    model.addCons(quicksum(zs) == 1, name=name.replace("[", "sel[", 1))
    return zs, [1 - z for z in zs]


def add_separation_fixed(
    model: Model,
    uv: UavVars,
    obstacle: UavPlan,
    poly: Polyhedron,
    params: Params,
    opts: FormulationOptions,
    steps: Collection[int] | None = None,
) -> int:
    """Eq. 17h-17j: keep ``uv`` outside the polyhedron about the committed plan ``obstacle``.

    Rows ``sep[obs,uav,t,face]`` and ``sepsel[obs,uav,t]``, t = 1..T (t = 0 is the given
    start, checked by the planner), or only the ``steps`` given (constraint generation).
    Returns the number of steps that got rows.
    """
    d_min = min_distance_m(obstacle.vehicle, uv.vehicle, params.safety)
    half = params.airspace.half_edge_m
    n = len(uv.u)
    # the obstacle on this UAV's clock: rows only where both are in the air (timeline.align)
    seen = align(obstacle, uv.request.start_step, n, params.safety)
    if not seen.steps:
        return 0
    dist = separation_distances(seen.radii_m, uv.radii_m, d_min)
    c = seen.positions_m
    # (the whole-horizon bound keeps M -- and so the model -- as it was when both start together)
    d_big = max(float(separation_distances(obstacle.radii_m, uv.radii_m, d_min).max()), float(np.nanmax(dist)))
    m_global = float(poly.offsets.max() * d_big + SEP_MARGIN_M + math.sqrt(3.0) * params.airspace.edge_m)
    abs_n = np.abs(poly.normals).sum(axis=1)
    supports = (face_supports(uv.request, uv.vehicle, params, poly.normals)
                if opts.prune and opts.directional_reach else None)
    rows = 0
    for t in seen.steps:
        if steps is not None and t not in steps:
            continue
        need = poly.offsets * dist[t] + SEP_MARGIN_M  # (n_faces,)
        # lowest value of n_k . (p - c_t) over the airspace box
        lowest = -abs_n * half - poly.normals @ c[t]
        faces = range(poly.n_faces)
        if opts.prune:
            low, high = box_support(poly.normals, uv.reach_lo[t], uv.reach_hi[t])
            reach_low, reach_high = low - poly.normals @ c[t], high - poly.normals @ c[t]
            if supports is not None:  # along the normals themselves, with the rate limit: tighter
                reach_low = np.maximum(reach_low, supports[0][:, t] - poly.normals @ c[t])
                reach_high = np.minimum(reach_high, supports[1][:, t] - poly.normals @ c[t])
            if np.any(reach_low >= need):  # some face is satisfied by every reachable point
                continue
            faces = [k for k in faces if reach_high[k] >= need[k]]  # others can never be chosen

        def face_row(k: int):  # (called at once, for this step)
            if opts.big_m == "global":
                m = m_global
            else:  # from the lowest value of n_k . (p - c_t) over the box p can occupy
                low_k = reach_low[k] if opts.prune else lowest[k]
                m = float(need[k] - min(low_k, need[k]))
            return quicksum(float(poly.normals[k, a]) * (uv.p[t][a] - float(c[t, a])) for a in range(3)), m

        _face_disjunction(model, params, uv, t, ("sep", obstacle.uav_id), c[t], poly.normals, need, faces,
                          face_row, opts)
        rows += 1
    return rows


def add_separation_pair(
    model: Model,
    ui: UavVars,
    uj: UavVars,
    poly: Polyhedron,
    params: Params,
    opts: FormulationOptions,
    steps: Collection[int] | None = None,
) -> int:
    """Eq. 18i-18k for two planned UAVs: ``uj`` outside the polyhedron about ``ui`` at every
    local step t of ``uj`` (or only at the ``steps`` given: constraint generation).

    On the airspace clock ``ui``'s row at ``uj``'s row t is ``t + shift`` (shift = uj's start
    step - ui's); rows exist where both rows are in the horizon. ``uj`` must not depart after
    ``ui`` (:func:`pair_order`), so ``uj``'s row 0 -- its given start -- meets ``ui`` only at
    ``ui``'s row 0 (the planner's start check) and every other common step has a row here.
    """
    shift = uj.request.start_step - ui.request.start_step
    if shift > 0:
        raise ConfigError(f"add_separation_pair: {uj.key} departs after {ui.key}; pass it as ui (pair_order)")
    d_min = min_distance_m(ui.vehicle, uj.vehicle, params.safety)
    n = len(ui.u)
    # (the same-step bound when both start together keeps M -- and so the model -- as it was)
    d_big = float(separation_distances(ui.radii_m, uj.radii_m, d_min).max() if shift == 0
                  else ui.radii_m.max() + uj.radii_m.max() + d_min)
    edge = params.airspace.edge_m
    abs_n = np.abs(poly.normals).sum(axis=1)
    m_global = float(poly.offsets.max() * d_big + SEP_MARGIN_M + math.sqrt(3.0) * edge)
    supports = None
    if opts.prune and opts.directional_reach and ui.reach_lo is not None and uj.reach_lo is not None:
        # each UAV's own supports along the normals (local steps): bounds of n . (p_j - p_i)
        supports = (face_supports(ui.request, ui.vehicle, params, poly.normals),
                    face_supports(uj.request, uj.vehicle, params, poly.normals))
    rows = 0
    for t in range(max(1, -shift), n + 1):
        tau = t + shift  # ui's row at uj's row t
        if steps is not None and t not in steps:
            continue
        need = poly.offsets * (ui.radii_m[tau] + uj.radii_m[t] + d_min) + SEP_MARGIN_M
        faces = range(poly.n_faces)
        if opts.prune and ui.reach_lo is not None and uj.reach_lo is not None:
            lo = uj.reach_lo[t] - ui.reach_hi[tau]  # box of D = p_j - p_i
            hi = uj.reach_hi[t] - ui.reach_lo[tau]
            low, high = box_support(poly.normals, lo, hi)
            if supports is not None:
                (lo_i, hi_i), (lo_j, hi_j) = supports
                low = np.maximum(low, lo_j[:, t] - hi_i[:, tau])
                high = np.minimum(high, hi_j[:, t] - lo_i[:, tau])
            if np.any(low >= need):
                continue
            faces = [k for k in faces if high[k] >= need[k]]
        count, pres = _presence_terms(params, [(ui, tau), (uj, t)])
        if not faces:
            _forbid_presence(model, f"sepinf[{ui.key},{uj.key},{t}]", pres, ui.p[tau][0], edge)
            rows += 1
            continue
        name = f"sep[{ui.key},{uj.key},{t}]"
        bins, relaxed = _face_binaries(model, name, len(faces), opts)
        uj.sep_groups.append(SepGroup(ui, None, t, poly.normals[list(faces)], need[list(faces)], bins,
                                     opts.face_selection))
        for idx, k in enumerate(faces):
            if opts.big_m == "global":
                m = m_global
            elif opts.prune and ui.reach_lo is not None and uj.reach_lo is not None:
                m = float(need[k] - min(low[k], need[k]))
            else:
                m = float(need[k] + abs_n[k] * edge)
            lhs = quicksum(float(poly.normals[k, a]) * (uj.p[t][a] - ui.p[tau][a]) for a in range(3))
            slack = m * relaxed[idx]
            if count:
                slack = slack + m * (count - quicksum(pres))
            model.addCons(lhs + slack >= float(need[k]), name=f"sep[{ui.key},{uj.key},{t},{k}]")
        rows += 1
    return rows


def add_sphere_separation_fixed(model: Model, uv: UavVars, obstacle: UavPlan, params: Params) -> int:
    """Eq. 8i exactly (non-convex): ``sph[obs,uav,t]``: |p_t - c_t|^2 >= d_t^2."""
    d_min = min_distance_m(obstacle.vehicle, uv.vehicle, params.safety)
    seen = align(obstacle, uv.request.start_step, len(uv.u), params.safety)
    dist = separation_distances(seen.radii_m, uv.radii_m, d_min) + SEP_MARGIN_M
    c = seen.positions_m
    for t in seen.steps:
        count, pres = _presence_terms(params, [(uv, t)])
        lhs = quicksum((uv.p[t][a] - float(c[t, a])) * (uv.p[t][a] - float(c[t, a])) for a in range(3))
        slack = dist[t] ** 2 * (count - quicksum(pres)) if count else 0.0
        model.addCons(lhs + slack >= float(dist[t] ** 2), name=f"sph[{obstacle.uav_id},{uv.key},{t}]")
    return len(seen.steps)


def add_sphere_separation_pair(model: Model, ui: UavVars, uj: UavVars, params: Params) -> int:
    """Eq. 10i exactly (non-convex): ``sph[i,j,t]``: |p^j_t - p^i_(t+shift)|^2 >= d^2, on the
    airspace clock as :func:`add_separation_pair` (``uj`` must not depart after ``ui``)."""
    shift = uj.request.start_step - ui.request.start_step
    if shift > 0:
        raise ConfigError(f"add_sphere_separation_pair: {uj.key} departs after {ui.key}; pass it as ui")
    d_min = min_distance_m(ui.vehicle, uj.vehicle, params.safety)
    n = len(ui.u)
    rows = 0
    for t in range(max(1, -shift), n + 1):
        tau = t + shift
        dist = float(ui.radii_m[tau] + uj.radii_m[t] + d_min + SEP_MARGIN_M)
        count, pres = _presence_terms(params, [(ui, tau), (uj, t)])
        lhs = quicksum((uj.p[t][a] - ui.p[tau][a]) * (uj.p[t][a] - ui.p[tau][a]) for a in range(3))
        slack = dist ** 2 * (count - quicksum(pres)) if count else 0.0
        model.addCons(lhs + slack >= dist ** 2, name=f"sph[{ui.key},{uj.key},{t}]")
        rows += 1
    return rows


def pair_order(a: int, b: int, starts: Sequence[int]) -> tuple[int, int]:
    """The pair (i, j) of planned UAVs ``a`` < ``b`` as the pair builders take it: ``j`` departs
    no later than ``i`` (with equal starts, as given: the model of a batch is unchanged)."""
    return (a, b) if starts[b] <= starts[a] else (b, a)


def box_support(normals: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The least and the greatest ``n . x`` over the box ``[lo, hi]``, one per row of ``normals``.
    A zero component adds nothing even where the box is unbounded (``0 * inf`` would be NaN, and
    a NaN bound silently drops the face)."""
    with np.errstate(invalid="ignore"):
        low = np.where(normals > 0, normals * lo, np.where(normals < 0, normals * hi, 0.0)).sum(axis=1)
        high = np.where(normals > 0, normals * hi, np.where(normals < 0, normals * lo, 0.0)).sum(axis=1)
    return low, high


def _forbid_presence(model: Model, name: str, presence: list, any_pos_var, bound: float) -> None:
    """No reachable configuration is separated at this step: with scope 'until_arrival' one of
    the UAVs must already have arrived; with scope 'horizon' the model is infeasible."""
    if presence:
        model.addCons(quicksum(presence) <= len(presence) - 1, name=name)
    else:
        model.addCons(any_pos_var >= bound + 1.0, name=name)  # outside its own bounds: infeasible


def chosen_face(normals: np.ndarray, needs: np.ndarray, offset: np.ndarray, selection: str) -> tuple[float, list[float]]:
    """The face a position satisfies most in one separation group, and the group's binary values
    that choose it.

    ``offset`` is the position less the obstacle's centre. Returns the face's slack (negative:
    the position is inside the polyhedron) and one value per face binary (``select``: z = 1 for
    the chosen face; ``relax``: b = 0 for it, 1 for the others).
    """
    slack = normals @ offset - needs
    best = int(np.argmax(slack))
    on, off = (1.0, 0.0) if selection == "select" else (0.0, 1.0)
    return float(slack[best]), [on if k == best else off for k in range(len(needs))]


def complete_solution(uavs: Sequence[UavVars], plans: dict) -> list[tuple[object, float]] | None:
    """Values of every variable for known plans of all ``uavs`` (by UAV id), or None.

    States come from the plans' means, rate variables from the controls, arrival binaries from
    the arrival steps, and each face group picks its most satisfied face -- so a plan set that
    keeps clear gives SCIP a complete, feasible incumbent instead of a partial hint.
    """
    if any(uv.key not in plans or plans[uv.key].horizon_steps != len(uv.u) for uv in uavs):
        return None
    vals: list[tuple[object, float]] = []
    for uv in uavs:
        plan = plans[uv.key]
        for t, row in enumerate(uv.u):
            vals += [(var, float(plan.controls_n[t, k])) for k, var in enumerate(row)]
        for t in range(len(uv.p)):  # t = 0 too: unset values of a SCIP solution are 0
            vals += [(uv.p[t][k], float(plan.mean_states[t, k])) for k in range(3)]
            vals += [(uv.v[t][k], float(plan.mean_states[t, 3 + k])) for k in range(3)]
            if t > 0 and not isinstance(uv.b[t], float):
                vals.append((uv.b[t], 1.0 if t < plan.arrival_step else 0.0))
        prev = uv.request.prev_control_n
        for t, w in uv.w.items():
            before = plan.controls_n[t - 1] if t > 0 else np.asarray(prev)
            vals += [(w[k], float(plan.controls_n[t, k] - before[k])) for k in range(3)]
    for uv in uavs:
        pj = plans[uv.key].positions_m
        for g in uv.sep_groups:
            centre = g.obstacle_m if g.other is None else \
                plans[g.other.key].positions_m[g.step + uv.request.start_step - g.other.request.start_step]
            _, values = chosen_face(g.normals, g.needs_m, pj[g.step] - centre, g.selection)
            vals += list(zip(g.binaries, values))
    return vals
