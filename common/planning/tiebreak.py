"""The second stage of one UAV's solve: among its plans with the optimal arrival, the one a
secondary objective picks (``planning.tie_break``).

The first stage (Eq. 17) proves the least arrival; many plans usually share it, and which one
SCIP returns depends on its search path (its random seeds, the order of the rows). The second
stage fixes that arrival as a constraint (the first objective, ``sum_t b_t``, bounded by its
optimum: the arrival never changes) and minimises, over the full model of Eq. 17 (every
separation step), a secondary objective:

* ``energy``: the L1 norm of the planned forces, ``sum_t |u_t|_1`` (auxiliaries ``a >= +-u``);
* ``free``: the L1 distance of the planned positions from the UAV's obstacle-free plan (itself
  chosen by ``energy`` among the lone UAV's optimal plans, so it is one plan too).

An L1 objective ties often (mirror images of a plan cost the same, a force moved between
axes too): both add a third term, ``TIE_EPS * sum_(t,k) c_(t,k) u_(t,k)`` with fixed weights
c in no pattern (:func:`_order_weights`), so that among the second objective's optima one is
strictly least. SCIP finds that optimum to its tolerance only, and where within it depends on
its path: :func:`polish` solves the convex problem its plan lies in (its faces fixed) with
IPOPT to 1e-8, so that the plan no longer depends on SCIP's random seeds or row order. The second solve gets the same limits as the first stage; stopped
before a proof it keeps its best plan (at the same arrival), else the first stage's plan, and
the result's message says which.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache
from typing import Sequence

import numpy as np

from atm4d.common import budget as work
from atm4d.common.budget import Budget
from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.planning.bounds import add_request, free_arrival
from atm4d.common.planning.plans import finish, plan_of, validate_plans
from atm4d.common.planning.solver import new_model, solve
from atm4d.common.planning.timeline import last_present_step
from atm4d.common.types import SolveResult, SolveStatus, UavPlan, UavRequest

#: weight of the third term (its coefficients in (-1, 1), per N of force) against the
#: secondary objective's: small enough that the secondary objective decides, and below 1 so
#: that the sum stays bounded below by the L1 norm it perturbs
TIE_EPS = 1e-3


def tie_break(first: SolveResult, req: UavRequest, committed: Sequence[UavPlan], params: Params, poly,
              opts: fm.FormulationOptions, budget: Budget, limit: float) -> SolveResult:
    """``first``, a proven optimal result of one UAV (the Dodecahedron), with its plan replaced
    by the one ``params.planning.tie_break`` picks among the plans with the same first
    objective; ``first`` itself for ``"none"``, or when it holds no proven optimum. The second
    stage has ``limit`` of ``budget`` (in its unit)."""
    mode = params.planning.tie_break
    if mode == "none" or first.status is not SolveStatus.OPTIMAL or len(first.plans) != 1:
        return first
    plan = first.plans[0]
    reference = None
    if mode == "free":
        reference = obstacle_free_plan(req.off_clock(), req.vehicle or params.vehicle, params, opts)
        if reference is None:
            return _kept(first, "tie-break free: no obstacle-free reference; the first stage's plan")
        reference = dataclasses.replace(reference, start_step=req.start_step)
    found, raw, how = _pick(req, committed, params, poly, opts, plan, float(round(first.objective)), reference,
                            budget, limit)
    stats = first.stats + raw.stats
    if found is not None:
        return dataclasses.replace(first, plans=(found,), stats=stats, message=_note(first, f"tie-break {mode}: {how}"))
    return dataclasses.replace(_kept(first, f"tie-break {mode}: {how}; the first stage's plan"), stats=stats)


def _pick(req: UavRequest, committed: Sequence[UavPlan], params: Params, poly, opts: fm.FormulationOptions,
          first: UavPlan, spent: float, reference: UavPlan | None, budget: Budget, limit: float):
    """The second stage's plan (validated, at ``first``'s arrival) polished (:func:`polish`)
    where IPOPT succeeds and its plan passes the validator, or None; with the adapter's result
    and how the stage ended, in words."""
    raw, uv = _second_stage(req, committed, params, poly, opts, first, spent, reference, budget, limit)
    if raw.has_plan:
        res = finish(raw, [uv], params, committed, "dodecahedron")
        if res.has_plan and res.plans[0].arrival_step == first.arrival_step:
            how = "optimal" if raw.status is SolveStatus.OPTIMAL else f"stopped at its {raw.status.limit}; its best plan"
            found = res.plans[0]
            forces = polish(req, uv.vehicle, committed, params, poly, found, reference, budget)
            if forces is not None:
                polished = plan_of(req, uv.vehicle, forces, params)
                if polished.arrival_step == found.arrival_step and not validate_plans(
                        [polished], params, committed, "dodecahedron", [req]):
                    return polished, raw, how
            return found, raw, f"{how} (not polished)"
        if res.has_plan:  # (the 'literal' reading: the same count of steps outside, another arrival)
            return None, raw, "its plan arrives at another step"
    return None, raw, f"stopped at its {raw.status.limit}" if raw.status.stopped else raw.status.value


def _kept(first: SolveResult, note: str) -> SolveResult:
    return dataclasses.replace(first, message=_note(first, note))


def _note(first: SolveResult, note: str) -> str:
    return f"{first.message}; {note}" if first.message else note


@lru_cache(maxsize=1024)
def obstacle_free_plan(req: UavRequest, vehicle, params: Params, opts: fm.FormulationOptions) -> UavPlan | None:
    """The lone UAV's plan at its obstacle-free optimum with the least ``energy`` (the reference
    of ``free``), or None when there is none or its second stage found no plan."""
    step, plan = free_arrival(req, vehicle, params)
    if plan is None:
        return None
    # (the obstacle-free optimum is the 'stay' reading's, as free_arrival solves it)
    stay = params if params.planning.arrival == "stay" else params.replace(planning={"arrival": "stay"})
    budget = Budget.of(params.planning)
    found, _, _ = _pick(req, (), stay, None, opts, plan, float(step - 1), None, budget, budget.call_limit)
    return found


def _second_stage(req: UavRequest, committed: Sequence[UavPlan], params: Params, poly,
                  opts: fm.FormulationOptions, first: UavPlan, spent: float, reference: UavPlan | None,
                  budget: Budget, limit: float):
    """The model of Eq. 17 with the first objective bounded by its optimum ``spent`` (that of
    ``first``), minimising the
    secondary objective (the distance from ``reference``'s positions, or the forces' L1 norm
    when it is None), solved from ``first`` as the incumbent. Returns the adapter's result and
    the UAV's variables."""
    model = new_model(f"tiebreak-{req.uav_id}")
    uv, objective = add_request(model, req, params, opts, joint=False)
    for obs in committed:
        fm.add_separation_fixed(model, uv, obs, poly, params, opts)
    # the first objective at its optimum, a constraint (sum_t b_t: arrival - 1 under 'stay')
    if params.planning.arrival == "stay":
        fm.fix_not_arrived_before(model, uv, first.arrival_step)
    model.addCons(fm.quicksum(objective) <= spent, name=f"first_objective[{uv.key}]")
    terms, start = [], fm.complete_solution([uv], {uv.key: first}) or []
    if reference is None:
        for t, row in enumerate(uv.u):
            for k, var in enumerate(row):
                a = model.addVar(f"abs_u[{uv.key},{t},{k}]", lb=0.0)
                model.addCons(a - var >= 0, name=f"abs_u_hi[{uv.key},{t},{k}]")
                model.addCons(a + var >= 0, name=f"abs_u_lo[{uv.key},{t},{k}]")
                terms.append(a)
                start.append((a, abs(float(first.controls_n[t, k]))))
    else:
        for t in range(1, len(uv.p)):
            for k in range(3):
                r = float(reference.positions_m[t, k])
                d = model.addVar(f"dev_p[{uv.key},{t},{k}]", lb=0.0)
                model.addCons(d - uv.p[t][k] >= -r, name=f"dev_hi[{uv.key},{t},{k}]")
                model.addCons(d + uv.p[t][k] >= r, name=f"dev_lo[{uv.key},{t},{k}]")
                terms.append(d)
                start.append((d, abs(float(first.positions_m[t, k]) - r)))
    # the ordered third term: a tiny linear function of the forces with coefficients in no
    # pattern, so that no two plans tie on it (not mirror images either)
    order = _order_weights(len(uv.u))
    terms.append(TIE_EPS * fm.quicksum(float(order[t, k]) * x for t, row in enumerate(uv.u) for k, x in enumerate(row)))
    model.setObjective(fm.quicksum(terms), "minimize")

    def warm(m) -> None:
        sol = m.createSol()
        for var, val in start:
            m.setSolVal(sol, var, val)
        m.addSol(sol)

    raw = solve(model, [uv.flat_controls()], budget, limit, cuts=opts.cuts,
                settings=opts.solver_settings(), warm_start=warm, heuristics=opts.single_heuristics)
    return raw, uv





def _order_weights(n: int) -> np.ndarray:
    """(n, 3) weights in (-1, 1) of the third term: the fractional parts of multiples of the
    golden ratio (a fixed sequence, the same for every solve)."""
    golden = (1.0 + 5.0 ** 0.5) / 2.0
    return (np.arange(1, 3 * n + 1, dtype=float) * golden % 1.0 * 2.0 - 1.0).reshape(n, 3)


#: the polish's rows inside the model's by this much (the force, rate and speed cones relative,
#: the separation faces and the target cube in metres), so that IPOPT's tolerance (1e-8 on the
#: constraint scale) never lands a plan on the wrong side of the validator's line
POLISH_REL = 1e-5
POLISH_MARGIN_M = 2e-5


def polish(req: UavRequest, vehicle, committed: Sequence[UavPlan], params: Params, poly, found: UavPlan,
           reference: UavPlan | None, budget: Budget, polish_s: float = 1.0) -> np.ndarray | None:
    """The forces (T, 3) of the second stage's optimum to IPOPT's precision, or None.

    SCIP meets the force, rate and speed cones by outer approximation: its optimum is exact in
    value to its tolerance, but along a cone's boundary, where the objective is flat to first
    order, its plan is only within about the square root of that tolerance of the optimum, and
    where in that margin depends on SCIP's path. With the face of every separation row fixed to
    the one ``found`` satisfies most and the arrival fixed to ``found``'s, the problem is convex
    (linear rows, second-order cones) with the one optimum the third term makes strict, which
    IPOPT reaches from any start (``found``) within its tolerance. Where the found plan sits on
    an edge of a polyhedron, either face gives that same optimum. A static obstacle's rows are
    fixed the same way, at the steps the found plan is in the air and the obstacle binds it.
    """
    import casadi as ca

    from atm4d.common.planning.nlp import lifted_nlp, sphere_rows

    n = params.planning.horizon_steps
    arrival = found.arrival_step
    if not 1 <= arrival <= n:
        return None
    nlp = lifted_nlp(req, vehicle, params, arrival, limit_rel=POLISH_REL,
                     target_margins_m=(fm.TARGET_MARGIN_M, POLISH_MARGIN_M))
    if nlp is None:
        return None
    u, x, pos, family = nlp.u, nlp.x, nlp.pos, nlp.family
    a = ca.SX.sym("a", 3 * n)  # the L1 term's auxiliaries: a >= |u| (energy) or |p - r| (free)
    spheres = sphere_rows(req, vehicle, committed, params, arrival)
    if spheres:
        cols = [t - 1 for t, _, _ in spheres]
        centres = np.array([c for _, c, _ in spheres], dtype=float)  # (rows, 3)
        dist = np.array([d for _, _, d in spheres], dtype=float)
        need = poly.offsets[None, :] * dist[:, None] + fm.SEP_MARGIN_M  # (rows, faces)
        slack = (found.positions_m[[t for t, _, _ in spheres]] - centres) @ poly.normals.T - need
        face = np.argmax(slack, axis=1)
        normals = ca.DM(poly.normals[face].T)  # (3, rows)
        family(ca.sum1(normals * (pos[:, cols] - ca.DM(centres.T))), need[np.arange(len(face)), face] + POLISH_MARGIN_M,
               np.inf)
    for ob in params.airspace.binding(req.uav_id):
        # each static obstacle's row at every step it binds the found plan, on the face that
        # plan satisfies most (as in the MIQCP: r_t plus the chassis beyond it)
        normals_o, offsets_o = ob.half_spaces()
        last = last_present_step(found, params.safety)
        for t in range(1, last + 1):
            if not ob.active_at(req.start_step + t):
                continue
            need_o = offsets_o + float(found.radii_m[t]) + vehicle.chassis_radius_m + fm.SEP_MARGIN_M
            k = int(np.argmax(normals_o @ found.positions_m[t] - need_o))
            family(ca.dot(ca.DM(normals_o[k]), pos[:, t - 1]), need_o[k] + POLISH_MARGIN_M, np.inf)
    target = u if reference is None else ca.reshape(pos, -1, 1)
    ref = np.zeros(3 * n) if reference is None else reference.positions_m[1:].reshape(-1)
    family(a - (target - ca.DM(ref)), 0.0, np.inf)
    family(a + (target - ca.DM(ref)), 0.0, np.inf)
    order = ca.DM(_order_weights(n).reshape(-1))
    lbx, ubx = nlp.lbx, nlp.ubx
    problem = {"x": ca.vertcat(u, x, a), "f": ca.sum1(a) + TIE_EPS * ca.dot(order, u), "g": nlp.g()}
    solver = ca.nlpsol("tie_break_polish", "ipopt", problem,
                       {"print_time": False,
                        "ipopt": {"print_level": 0, "sb": "yes",
                                  # under work IPOPT stops at its iterations (the wall time only as the safety cap)
                                  "max_wall_time": float(budget.cap_s if budget.work else polish_s),
                                  "max_iter": 1000, "tol": 1e-10}})
    guess_u = found.controls_n.reshape(-1)
    guess_x = found.mean_states[1:].reshape(-1)
    guess_a = np.abs((guess_u if reference is None else found.positions_m[1:].reshape(-1)) - ref) + 1e-6
    free = np.full(3 * n, np.inf)
    try:
        sol = solver(x0=np.concatenate([guess_u, guess_x, guess_a]),
                     lbx=np.concatenate([-free, lbx.reshape(-1, order="F"), np.zeros(3 * n)]),
                     ubx=np.concatenate([free, ubx.reshape(-1, order="F"), free]),
                     lbg=nlp.lbg(), ubg=nlp.ubg())
    except RuntimeError:  # an evaluation error
        return None
    stats = solver.stats()
    if budget.work and stats.get("return_status") == "Maximum_WallTime_Exceeded":
        work.cap_fired(f"the tie-break's polish stopped by the {budget.cap_s:g} s wall-clock safety cap")
    if not stats["success"]:
        return None
    return np.asarray(sol["x"], dtype=float)[: 3 * n].reshape(n, 3)
