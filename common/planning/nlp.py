"""A local NLP for one UAV with the exact separation spheres, at a fixed arrival step.

SCIP proves the exact-sphere problem (Eq. 8i: ``|p_t - c_t| >= d_t``, non-convex) by spatial
branching, which is what makes the Optimum variant slow. Its relaxation with the *inscribed*
polyhedron (the ``bound`` variant) is a MIQCP that SCIP solves quickly, and its optimal arrival
step ``a`` bounds the exact optimum from below. If a plan that keeps clear of the exact spheres
and arrives by ``a`` exists near the relaxed plan, a local solver finds it in milliseconds:
IPOPT, started from the relaxed plan, minimises the distance to it subject to Eq. 1 (as the
mean recursion), the nominal force and rate limits, the speed and airspace limits, the target
cube from ``a`` on and the exact spheres. Whatever it returns is only a candidate: the caller
re-propagates it and gives it to the independent validator, so a local solver's tolerance or a
modelling slip here can cost a proof, never safety.

Pure maths over numpy and CasADi (a dependency); no network, no viewer.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from atm4d.common.params import Params, Vehicle
from atm4d.common.planning.motion import min_distance_m, separation_distances, system_matrices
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
    radii = np.asarray(tracking_model(vehicle, params).radii_m)
    rows = []
    for obs in committed:
        seen = align(obs, request.start_step, n, params.safety)
        d_min = min_distance_m(obs.vehicle, vehicle, params.safety)
        dist = separation_distances(seen.radii_m, radii, d_min)
        for t in seen.steps:
            if t <= own_last:
                rows.append((t, seen.positions_m[t].copy(), float(dist[t])))
    return rows


def sphere_plan_nlp(request: UavRequest, vehicle: Vehicle, committed: Sequence[UavPlan], params: Params,
                    arrival: int, guess_controls_n: np.ndarray, *, sep_margin_m: float,
                    target_margin_m: float, time_limit_s: float = 1.0) -> np.ndarray | None:
    """Forces (T, 3) of a plan that keeps clear of the exact spheres and stays in the target
    cube from ``arrival`` on, found by IPOPT from ``guess_controls_n``; None if IPOPT does not
    report success within ``time_limit_s``.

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
    time_limit_s : float
        IPOPT's wall-clock limit.
    """
    import casadi as ca

    n = params.planning.horizon_steps
    dt = params.planning.dt_s
    if not 1 <= arrival <= n or time_limit_s <= 0:
        return None
    track = tracking_model(vehicle, params)
    u_max = track.nominal_u_max_n(vehicle) * (1 - _LIMIT_REL)
    du_max = track.nominal_du_max_n(vehicle) * (1 - _LIMIT_REL)
    v_max = vehicle.v_max_m_s * (1 - _LIMIT_REL)
    half = params.airspace.half_edge_m
    g = np.asarray(request.target_m, dtype=float)
    lim = 0.5 * params.airspace.target_edge_m - target_margin_m - NLP_MARGIN_M
    lo, hi = np.maximum(g - lim, -half), np.minimum(g + lim, half)
    if np.any(lo > hi):
        return None
    phi, gamma, _ = system_matrices(vehicle, dt)

    opti = ca.Opti()
    u = opti.variable(n, 3)
    x = ca.DM(np.asarray(request.start_state, dtype=float))
    states = []
    for t in range(n):
        x = ca.DM(phi) @ x + ca.DM(gamma) @ u[t, :].T
        states.append(x)  # row t + 1
    for t in range(n):
        opti.subject_to(ca.sumsqr(u[t, :]) <= u_max ** 2)
    prev = request.prev_control_n
    for t in range(n):
        if t == 0:
            if params.planning.first_control != "rate_from_previous" or prev is None:
                continue
            before = ca.DM(np.asarray(prev, dtype=float)).T
        else:
            before = u[t - 1, :]
        if np.isfinite(du_max):
            opti.subject_to(ca.sumsqr(u[t, :] - before) <= du_max ** 2)
    for t in range(1, n + 1):
        p, v = states[t - 1][:3], states[t - 1][3:]
        opti.subject_to(ca.sumsqr(v) <= v_max ** 2)
        if t >= arrival:
            opti.subject_to(opti.bounded(ca.DM(lo), p, ca.DM(hi)))
        else:
            opti.subject_to(opti.bounded(-half, p, half))
    for t, centre, dist in sphere_rows(request, vehicle, committed, params, arrival):
        need = dist + sep_margin_m + NLP_MARGIN_M
        opti.subject_to(ca.sumsqr(states[t - 1][:3] - ca.DM(centre)) >= need ** 2)
    guess = np.asarray(guess_controls_n, dtype=float).reshape(n, 3)
    opti.minimize(ca.sumsqr(u - ca.DM(guess)))
    opti.set_initial(u, guess)
    opti.solver("ipopt", {"print_time": False, "expand": True},
                {"print_level": 0, "sb": "yes", "max_wall_time": float(time_limit_s), "max_iter": 500})
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
    except RuntimeError:  # IPOPT gave up (infeasible locally, iteration or time limit)
        return None
    if time.perf_counter() - t0 > time_limit_s * 1.5:
        return None
    return np.asarray(sol.value(u), dtype=float).reshape(n, 3)
