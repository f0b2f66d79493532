"""Planning entry points: one UAV against committed plans, all UAVs jointly, and whole runs.

Every plan is re-propagated from its controls, and (except for the ``bound`` variant, which is a
relaxation and not a safe plan) checked by the independent validator before it is returned. A
plan that fails the check becomes a ``SolveStatus.ERROR`` result without plans.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from . import formulation as fm
from .errors import ConfigError
from .motion import min_distance_m, propagate_means, safety_radii
from .params import Params
from .polyhedra import NAMES as POLYHEDRA
from .polyhedra import polyhedron as get_polyhedron
from .solver import new_model, solve
from .types import RunResult, SolveResult, SolveStatus, UavOutcome, UavPlan, UavRequest

MODES = ("distributed", "centralized")
ORDERS = ("arrival", "random", "shortest")
Progress = Callable[[int, int, str], None]

_FORMULATIONS = {
    "baseline": fm.BASELINE,
    "fast": fm.FAST,
}


def formulation_options(name: str) -> fm.FormulationOptions:
    """The named formulation (``baseline`` = the literal paper; ``fast`` = the exact fast path)."""
    try:
        return _FORMULATIONS[name]
    except KeyError:
        raise ConfigError(f"formulation must be one of {sorted(_FORMULATIONS)}, got {name!r}") from None


def register_formulation(name: str, opts: fm.FormulationOptions) -> None:
    """Make a formulation selectable by name (used by the fast path module)."""
    _FORMULATIONS[name] = opts


def _check_variant(variant: str, poly_name: str) -> None:
    if variant not in fm.VARIANTS:
        raise ConfigError(f"variant must be one of {fm.VARIANTS}, got {variant!r}")
    if poly_name not in POLYHEDRA:
        raise ConfigError(f"polyhedron must be one of {POLYHEDRA}, got {poly_name!r}")


def arrival_step(means: np.ndarray, target_m: Sequence[float], target_edge_m: float, tol: float = 1e-6) -> int:
    """First step from which the mean position stays in the target cube to the horizon end.

    Returns ``len(means)`` if it is not in the target at the last step.
    """
    inside = np.all(np.abs(means[:, :3] - np.asarray(target_m)) <= 0.5 * target_edge_m + tol, axis=1)
    step = len(means)
    for t in range(len(means) - 1, -1, -1):
        if not inside[t]:
            break
        step = t
    return step


def _plan_from_controls(uv: fm.UavVars, controls: np.ndarray, params: Params) -> UavPlan:
    means = propagate_means(np.array(uv.request.start_state), controls, uv.vehicle, params.planning.dt_s)
    return UavPlan(
        uav_id=uv.key,
        vehicle=uv.vehicle,
        start_state=uv.request.start_state,
        target_m=uv.request.target_m,
        controls_n=controls,
        mean_states=means,
        radii_m=safety_radii(uv.vehicle, params.planning, params.safety),
        arrival_step=arrival_step(means, uv.request.target_m, params.airspace.target_edge_m),
    )


def _start_conflicts(reqs: Sequence[UavRequest], params: Params, committed: Sequence[UavPlan]) -> list[str]:
    """Pairs already closer than d_min at t = 0 (no controls can change the start)."""
    out = []
    starts = [(r.uav_id, np.array(r.start_state[:3]), r.vehicle or params.vehicle) for r in reqs]
    others = [(p.uav_id, p.positions_m[0], p.vehicle) for p in committed]
    for a, (ia, pa, va) in enumerate(starts):
        for ib, pb, vb in starts[a + 1 :] + others:
            if np.linalg.norm(pa - pb) < min_distance_m(va, vb, params.safety):
                out.append(f"start of {ia} within d_min of {ib}")
    return out


def _build_uavs(model, reqs: Sequence[UavRequest], params: Params, opts: fm.FormulationOptions) -> tuple[list, list]:
    uavs, objective = [], []
    for req in reqs:
        vehicle = req.vehicle or params.vehicle
        uv = fm.add_uav(model, req, vehicle, params)
        fm.add_dynamics(model, uv, params.planning.dt_s)
        fm.add_control_limits(model, uv, params.planning.first_control)
        fm.add_speed_limits(model, uv)
        objective += fm.add_target(model, uv, params, opts)
        if opts.prune:
            _attach_reach_boxes(uv, params)
        uavs.append(uv)
    return uavs, objective


def _attach_reach_boxes(uv: fm.UavVars, params: Params) -> None:
    """Per-axis boxes that contain every position the UAV can reach at each step.

    The control set |u| <= u_max lies in the box |u_k| <= u_max; the dynamics are linear and
    decoupled per axis, so the extreme positions are reached with u_k = +-u_max at every step.
    The rate limit is ignored (it only shrinks the set), so the boxes are valid outer bounds.
    """
    from .motion import mean_map

    n = params.planning.horizon_steps
    a_x0, b_u = mean_map(uv.vehicle, params.planning.dt_s, n)
    x0 = np.array(uv.request.start_state)
    centre = a_x0[:, :3, :] @ x0  # (T+1, 3)
    spread = np.abs(b_u[:, :3, :]).sum(axis=2) * uv.vehicle.u_max_n
    half = params.airspace.half_edge_m
    uv.reach_lo = np.maximum(centre - spread, -half)
    uv.reach_hi = np.minimum(centre + spread, half)


def _validate(plans: Sequence[UavPlan], params: Params, against: Sequence[UavPlan], variant: str) -> list:
    from .validator import check_plans

    return check_plans(plans, params, against=against, separation=(variant != "bound"))


def _finish(raw, uavs, params: Params, committed: Sequence[UavPlan], variant: str) -> SolveResult:
    stats = dict(objective=raw.objective, dual_bound=raw.dual_bound, gap=raw.gap, solve_time_s=raw.solve_time_s,
                 nodes=raw.nodes, n_binaries=raw.n_binaries, n_constraints=raw.n_constraints)
    if not raw.status.has_plan:
        return SolveResult(raw.status, message=raw.message, **stats)
    plans = tuple(_plan_from_controls(uv, vals.reshape(-1, 3), params) for uv, vals in zip(uavs, raw.values))
    violations = _validate(plans, params, committed, variant)
    if violations:
        text = "; ".join(str(v) for v in violations[:10])
        more = f" (+{len(violations) - 10} more)" if len(violations) > 10 else ""
        return SolveResult(SolveStatus.ERROR, message=f"solver plan failed independent validation: {text}{more}", **stats)
    return SolveResult(raw.status, plans=plans, message=raw.message, **stats)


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
    return plan_centralized([request], params, committed=committed, variant=variant,
                            polyhedron=polyhedron, formulation=formulation)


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
    Plans in the result follow the order of ``requests``.
    """
    _check_variant(variant, polyhedron)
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

    model = new_model(f"{variant}-{len(requests)}")
    uavs, objective = _build_uavs(model, requests, params, opts)
    for uv in uavs:
        for obs in committed:
            if variant == "optimum":
                fm.add_sphere_separation_fixed(model, uv, obs, params)
            else:
                fm.add_separation_fixed(model, uv, obs, poly, params, opts)
    for a in range(len(uavs)):
        for b in range(a + 1, len(uavs)):
            if variant == "optimum":
                fm.add_sphere_separation_pair(model, uavs[a], uavs[b], params)
            else:
                fm.add_separation_pair(model, uavs[a], uavs[b], poly, params, opts)
    model.setObjective(fm.quicksum(objective), "minimize")

    hints = {p.uav_id: p for p in warm_start}
    start = None
    if hints:
        def start(m) -> None:
            sol = m.createPartialSol()
            for uv in uavs:
                plan = hints.get(uv.key)
                if plan is None or plan.horizon_steps != len(uv.u):
                    continue
                for t, row in enumerate(uv.u):
                    for k, var in enumerate(row):
                        m.setSolVal(sol, var, float(plan.controls_n[t, k]))
            m.addSol(sol)

    raw = solve(model, [uv.flat_controls() for uv in uavs], time_limit_s=params.planning.time_limit_s, warm_start=start)
    return _finish(raw, uavs, params, committed, variant)


def order_requests(requests: Sequence[UavRequest], policy: str = "arrival", seed: int = 0) -> list[UavRequest]:
    """Planning order: ``arrival`` (as given), ``random`` (seeded shuffle, the paper's), or
    ``shortest`` (shortest straight-line trip first, ties by arrival)."""
    reqs = list(requests)
    if policy == "arrival":
        return reqs
    if policy == "random":
        perm = np.random.default_rng(seed).permutation(len(reqs))
        return [reqs[i] for i in perm]
    if policy == "shortest":
        def trip(r: UavRequest) -> float:
            return float(np.linalg.norm(np.array(r.target_m) - np.array(r.start_state[:3])))
        return sorted(reqs, key=trip)  # sorted is stable: ties keep arrival order
    raise ConfigError(f"order must be one of {ORDERS}, got {policy!r}")


def _reason(res: SolveResult) -> str:
    return res.status.value + (f": {res.message}" if res.message else "")


def run_scenario(
    requests: Sequence[UavRequest],
    params: Params,
    *,
    mode: str = "distributed",
    variant: str = "dodecahedron",
    polyhedron: str = "dodecahedron",
    order: str = "arrival",
    seed: int = 0,
    formulation: str = "fast",
    progress: Progress | None = None,
) -> RunResult:
    """Plan a whole scenario in-process.

    ``distributed``: UAVs in order, each against the plans committed before it (Eq. 17);
    a UAV with no plan is rejected and the next one goes on.
    ``centralized``: first all UAVs jointly (Eq. 18); if that has no plan, UAVs are admitted
    one by one, each admission re-solving the admitted set plus the newcomer jointly (warm
    started from the previous joint plan), and a newcomer that does not fit is rejected.
    """
    if mode not in MODES:
        raise ConfigError(f"mode must be one of {MODES}, got {mode!r}")
    _check_variant(variant, polyhedron)
    ordered = order_requests(requests, order, seed)
    t0 = time.perf_counter()
    total = len(ordered)
    kw = dict(variant=variant, polyhedron=polyhedron, formulation=formulation)
    outcomes: dict[str, UavOutcome] = {}

    def tell(done: int, msg: str) -> None:
        if progress is not None:
            progress(done, total, msg)

    if mode == "distributed":
        committed: list[UavPlan] = []
        for i, req in enumerate(ordered):
            tell(i, f"planning {req.uav_id}")
            res = plan_distributed(req, committed, params, **kw)
            if res.status.has_plan:
                committed.append(res.plans[0])
                outcomes[req.uav_id] = UavOutcome(req, True, res.plans[0], solve_time_s=res.solve_time_s)
            else:
                outcomes[req.uav_id] = UavOutcome(req, False, reason=_reason(res), solve_time_s=res.solve_time_s)
            tell(i + 1, f"{req.uav_id}: {res.status.value} in {res.solve_time_s:.2f} s")
    else:
        tell(0, f"joint solve of {total} UAVs")
        res = plan_centralized(ordered, params, **kw)
        if res.status.has_plan:
            share = res.solve_time_s / total
            for req, plan in zip(ordered, res.plans):
                outcomes[req.uav_id] = UavOutcome(req, True, plan, solve_time_s=share)
            tell(total, f"all {total} admitted jointly in {res.solve_time_s:.2f} s")
        else:
            tell(0, f"joint solve: {res.status.value}; admitting one by one")
            admitted: list[UavRequest] = []
            plans: tuple[UavPlan, ...] = ()
            for i, req in enumerate(ordered):
                res = plan_centralized(admitted + [req], params, warm_start=plans, **kw)
                if res.status.has_plan:
                    admitted.append(req)
                    plans = res.plans
                    outcomes[req.uav_id] = UavOutcome(req, True, None, solve_time_s=res.solve_time_s)
                else:
                    outcomes[req.uav_id] = UavOutcome(req, False, reason=_reason(res), solve_time_s=res.solve_time_s)
                tell(i + 1, f"{req.uav_id}: {res.status.value} in {res.solve_time_s:.2f} s")
            by_id = {p.uav_id: p for p in plans}
            for uid, o in list(outcomes.items()):
                if o.admitted:
                    outcomes[uid] = UavOutcome(o.request, True, by_id[uid], solve_time_s=o.solve_time_s)
    return RunResult(
        params=params, mode=mode, variant=variant, polyhedron=polyhedron,
        order=tuple(r.uav_id for r in ordered),
        outcomes=tuple(outcomes[r.uav_id] for r in ordered),
        formulation=formulation, wall_time_s=time.perf_counter() - t0,
    )
