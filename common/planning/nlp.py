"""A local NLP for one UAV with the exact separation spheres, at a fixed arrival step.

SCIP proves the exact-sphere problem (Eq. 8i: ``|p_t - c_t| >= d_t``, non-convex) by spatial
branching, which is what makes the Optimum variant slow. Its relaxation with the *inscribed*
polyhedron (the ``bound`` variant) is a MIQCP that SCIP solves quickly, and its optimal arrival
step ``a`` bounds the exact optimum from below. If a plan that keeps clear of the exact spheres
and arrives by ``a`` exists near the relaxed plan, a local solver finds it in milliseconds:
IPOPT, started from the relaxed plan, minimises the distance to it subject to Eq. 1 (as the
mean recursion), the nominal force and rate limits, the speed and airspace limits, the target
cube from ``a`` on and the exact spheres. The states are variables of the NLP beside the
forces, tied to them by Eq. 1 as equality rows, so that every row touches a few variables.
Whatever it returns is only a candidate: the caller re-propagates it and gives it to the
independent validator, so a local solver's tolerance or a modelling slip here can cost a
proof, never safety.

Pure maths over numpy and CasADi (a dependency); no network, no viewer.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from atm4d.common.params import Params, Vehicle
from atm4d.common import budget as work
from atm4d.common.budget import Budget
from atm4d.common.planning.motion import min_distance_m, propagate_means, separation_distances, system_matrices
from atm4d.common.planning.timeline import align, presence_lag
from atm4d.common.planning.tracking import tracking_model
from atm4d.common.types import UavPlan, UavRequest

#: extra clearance beyond the planner's own margins, so that IPOPT's feasibility tolerance
#: (1e-8 on the constraint scale) never lands a plan on the wrong side of the validator's line
NLP_MARGIN_M = 2e-4
_LIMIT_REL = 1e-5  # the same for the force, rate and speed cones (relative)


def sphere_rows(request: UavRequest, vehicle: Vehicle, committed: Sequence[UavPlan], params: Params,
                arrival: int) -> list[tuple[int, np.ndarray, float]]:
    """The exact separation rows ``(t, centre, distance)`` of a plan of ``request`` that arrives
    at ``arrival``: every local step t >= 1 at which a committed plan and the UAV are both in
    the air on the airspace clock (the UAV until ``arrival`` + the scope's lag)."""
    n = params.planning.horizon_steps
    lag = presence_lag(params.safety)
    own_last = n if lag is None else min(n, arrival + lag)
    radii = np.asarray(tracking_model(vehicle, params, request.start_age_steps).radii_m)
    rows = []
    for obs in committed:
        seen = align(obs, request.start_step, n, params.safety)
        d_min = min_distance_m(obs.vehicle, vehicle, params.safety)
        dist = separation_distances(seen.radii_m, radii, d_min)
        for t in seen.steps:
            if t <= own_last:
                rows.append((t, seen.positions_m[t].copy(), float(dist[t])))
    return rows


#: IPOPT's iterations under the ``time`` budget (its wall time binds first on most calls)
TIME_MAX_ITER = 500


@dataclass
class LiftedNlp:
    """A one-UAV local NLP in CasADi being built: the forces ``u`` (``u[3t + k]``, force k at
    step t, as ``controls_n.reshape(-1)``) and the states ``x`` (``x[6(t - 1) + k]``, state k at
    step t) as variables, the constraint ``rows`` so far and the state bounds ``lbx``/``ubx``
    (6, T) (airspace, and the target cube from the arrival on)."""

    u: Any
    x: Any
    forces: Any  # (3, T): column t the force at step t
    pos: Any  # (3, T): column t - 1 the position at step t
    vel: Any
    lbx: np.ndarray
    ubx: np.ndarray
    rows: list = field(default_factory=list)  # (expression column, lower, upper) per family

    def family(self, expr, lower, upper) -> None:
        """Add the rows ``lower <= expr <= upper`` (bounds broadcast to ``expr``'s shape)."""
        import casadi as ca

        self.rows.append((ca.reshape(expr, -1, 1), np.broadcast_to(np.asarray(lower, dtype=float), expr.shape).reshape(-1, order="F"),
                          np.broadcast_to(np.asarray(upper, dtype=float), expr.shape).reshape(-1, order="F")))

    def g(self):
        import casadi as ca

        return ca.vertcat(*[e for e, _, _ in self.rows])

    def lbg(self) -> np.ndarray:
        return np.concatenate([lb for _, lb, _ in self.rows])

    def ubg(self) -> np.ndarray:
        return np.concatenate([ub for _, _, ub in self.rows])


def lifted_nlp(request: UavRequest, vehicle: Vehicle, params: Params, arrival: int, *, limit_rel: float,
               target_margins_m: Sequence[float]) -> LiftedNlp | None:
    """The rows every local NLP of a plan shares: Eq. 1 as equality rows between the state and
    force variables, the nominal force, rate (from the previous control under
    ``first_control = "rate_from_previous"``) and speed cones shrunk by ``limit_rel``, and as
    bounds the airspace and the target cube from ``arrival`` on, its half edge less each of
    ``target_margins_m`` in turn. None when the margins leave no target cube."""
    import casadi as ca

    n = params.planning.horizon_steps
    track = tracking_model(vehicle, params, request.start_age_steps)
    u_max = track.nominal_u_max_n(vehicle) * (1 - limit_rel)
    du_max = track.nominal_du_max_n(vehicle) * (1 - limit_rel)
    v_max = vehicle.v_max_m_s * (1 - limit_rel)
    half = params.airspace.half_edge_m
    g = np.asarray(request.target_m, dtype=float)
    lim = 0.5 * params.airspace.target_edge_m
    for margin in target_margins_m:
        lim = lim - margin
    lo, hi = np.maximum(g - lim, -half), np.minimum(g + lim, half)
    if np.any(lo > hi):
        return None
    # the states are variables too, tied to the forces by Eq. 1 as equality rows. With the
    # forces alone every position is a dense sum over the forces before it: CasADi then took
    # longer to derive the dense Hessian than IPOPT to solve, and IPOPT factored a dense KKT
    # system, several times slower per call (docs/decisions/lifted-nlp.md)
    phi, gamma, _ = system_matrices(vehicle, params.planning.dt_s)
    x0 = np.asarray(request.start_state, dtype=float)
    u = ca.SX.sym("u", 3 * n)
    x = ca.SX.sym("x", 6 * n)
    forces = ca.reshape(u, 3, n)
    states = ca.reshape(x, 6, n)  # column t - 1: the state at step t
    before = ca.horzcat(ca.DM(x0), states[:, :-1])
    in_target = np.arange(1, n + 1) >= arrival
    lbx = np.full((6, n), -np.inf)
    ubx = np.full((6, n), np.inf)
    lbx[:3], ubx[:3] = np.where(in_target, lo[:, None], -half), np.where(in_target, hi[:, None], half)
    nlp = LiftedNlp(u=u, x=x, forces=forces, pos=states[:3, :], vel=states[3:, :], lbx=lbx, ubx=ubx)
    nlp.family(states - ca.mtimes(ca.DM(phi), before) - ca.mtimes(ca.DM(gamma), forces), 0.0, 0.0)
    nlp.family(ca.sum1(forces ** 2), -np.inf, u_max ** 2)
    if np.isfinite(du_max):
        steps = forces[:, 1:] - forces[:, :-1]
        prev = request.prev_control_n
        if params.planning.first_control == "rate_from_previous" and prev is not None:
            steps = ca.horzcat(forces[:, 0] - ca.DM(np.asarray(prev, dtype=float)), steps)
        if steps.shape[1]:
            nlp.family(ca.sum1(steps ** 2), -np.inf, du_max ** 2)
    nlp.family(ca.sum1(nlp.vel ** 2), -np.inf, v_max ** 2)
    return nlp


def sphere_plan_nlp(request: UavRequest, vehicle: Vehicle, committed: Sequence[UavPlan], params: Params,
                    arrival: int, guess_controls_n: np.ndarray, budget: Budget, limit: float, *,
                    sep_margin_m: float, target_margin_m: float,
                    sphere_scale: float = 1.0) -> np.ndarray | None:
    """Forces (T, 3) of a plan that keeps clear of the exact spheres and stays in the target
    cube from ``arrival`` on, found by IPOPT from ``guess_controls_n``; None if IPOPT does not
    report success within its budget: ``limit`` seconds under the ``time`` budget, the budget's
    IPOPT iterations under ``work`` (where ``limit`` only says whether any of the call is left).

    Parameters
    ----------
    request, vehicle, committed, params
        The problem of :func:`atm4d.common.planning.planner.plan_distributed`.
    arrival : int
        The local step from which the UAV must be inside its target cube.
    guess_controls_n : (T, 3) ndarray
        The start point and the plan the NLP stays close to (the relaxed optimum).
    sep_margin_m, target_margin_m : float
        The planner's margins (added to the spheres, taken off the target cube).
    budget, limit : Budget, float
        What bounds IPOPT (:mod:`.budget`) and the NLP's share of the call, in the budget's unit.
    sphere_scale : float
        Factor on every sphere's radius (1: the exact spheres; above 1, a plan that keeps clear
        of the dodecahedron about them at most steps: :func:`atm4d.common.planning.probes.nlp_face_plan`).
    """
    import casadi as ca

    n = params.planning.horizon_steps
    dt = params.planning.dt_s
    if not 1 <= arrival <= n or limit <= 0:
        return None
    nlp = lifted_nlp(request, vehicle, params, arrival, limit_rel=_LIMIT_REL,
                     target_margins_m=(target_margin_m, NLP_MARGIN_M))
    if nlp is None:
        return None
    spheres = sphere_rows(request, vehicle, committed, params, arrival)
    if spheres:
        cols = [t - 1 for t, _, _ in spheres]
        centres = np.array([c for _, c, _ in spheres], dtype=float).T
        need = sphere_scale * np.array([d for _, _, d in spheres], dtype=float) + sep_margin_m + NLP_MARGIN_M
        nlp.family(ca.sum1((nlp.pos[:, cols] - ca.DM(centres)) ** 2).T, need[:, None] ** 2, np.inf)
    guess = np.asarray(guess_controls_n, dtype=float).reshape(-1)
    x0 = np.asarray(request.start_state, dtype=float)
    guess_x = propagate_means(x0, guess.reshape(n, 3), vehicle, dt)[1:].reshape(-1)
    u, x, lbx, ubx = nlp.u, nlp.x, nlp.lbx, nlp.ubx
    problem = {"x": ca.vertcat(u, x), "f": ca.sumsqr(u - ca.DM(guess)), "g": nlp.g()}
    # under work IPOPT stops at its iterations alone (the wall time only as the safety cap)
    wall_s, iterations = (budget.cap_s, budget.nlp_iterations) if budget.work else (float(limit), TIME_MAX_ITER)
    solver = ca.nlpsol("sphere_nlp", "ipopt", problem,
                       {"print_time": False,
                        "ipopt": {"print_level": 0, "sb": "yes", "max_wall_time": float(wall_s),
                                  "max_iter": int(iterations)}})
    free = np.full(3 * n, np.inf)  # the forces are bounded by their rows
    t0 = time.perf_counter()
    try:
        sol = solver(x0=np.concatenate([guess, guess_x]),
                     lbx=np.concatenate([-free, lbx.reshape(-1, order="F")]),
                     ubx=np.concatenate([free, ubx.reshape(-1, order="F")]),
                     lbg=nlp.lbg(), ubg=nlp.ubg())
    except RuntimeError:  # an evaluation error
        return None
    stats = solver.stats()
    if budget.work and stats.get("return_status") == "Maximum_WallTime_Exceeded":
        work.cap_fired(f"a local NLP stopped by the {budget.cap_s:g} s wall-clock safety cap")
    if not stats["success"]:  # IPOPT gave up (infeasible locally, iteration or time limit)
        return None
    if not budget.work and time.perf_counter() - t0 > limit * 1.5:
        return None
    return np.asarray(sol["x"], dtype=float)[: 3 * n].reshape(n, 3)
