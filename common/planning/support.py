"""Directional reach supports: how far along a direction a UAV's plan can be at each step.

The reach boxes (:mod:`atm4d.common.planning.reach`) bound each axis on its own, with the
control box |u_k| <= u_max and without the rate limit. Along a face normal ``n`` of the
polyhedron the separation rows need the lowest and highest value of ``n . p_t`` instead; the
box gives ``|n|_1`` (1.38 for the dodecahedron's normals) times the thrust a UAV has along
``n``. The projection of a plan onto ``n`` is itself a plan of one axis (the dynamics are linear,
decoupled and the same on every axis), with

* ``|n . u_s| <= u_max`` (the projection of the ball |u| <= u_max, exact),
* ``|n . (u_s - u_{s-1})| <= du_max`` (the projection of the rate cone),
* ``|n . v_s| <= v_max``, ``|n . p_s| <= half |n|_1`` (the airspace box),
* ``n . p_T`` within the target cube's projection (b_T = 0 in every model),

so the largest ``n . p_t`` of that one-axis LP bounds every plan's (an outer bound: it relaxes
the coupling between the axes). One LP, re-solved with a warm start per step and direction,
gives all of them (SCIP's LP interface; a few milliseconds per request, cached per request).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyscipopt import LP

from atm4d.common.params import Params, Vehicle
from atm4d.common.planning.tracking import planning_vehicle
from atm4d.common.types import UavRequest

# Each support is padded by this much, so that the LP solver's tolerances never make a
# bound tighter than the true reachable set (it only loosens the rows by a hair).
PAD_M = 1e-4


def _one_axis_lp(vehicle: Vehicle, params: Params) -> tuple[LP, int]:
    """The one-axis LP with columns u_0..u_{T-1}, q_0..q_T, w_0..w_T (no bounds on q, w yet)."""
    n = params.planning.horizon_steps
    dt = params.planning.dt_s
    gamma = dt / vehicle.mass_kg
    lp = LP(name="support", sense="maximize")
    inf = lp.infinity()
    # columns: u then q then w (bounds set per direction)
    for _ in range(n):
        lp.addCol([], obj=0.0, lb=-vehicle.u_max_n, ub=vehicle.u_max_n)
    for _ in range(2 * (n + 1)):
        lp.addCol([], obj=0.0, lb=-inf, ub=inf)
    q0, w0 = n, 2 * n + 1
    for s in range(n):  # q_{s+1} = q_s + dt w_s; w_{s+1} = phi w_s + gamma u_s
        lp.addRow([(q0 + s + 1, 1.0), (q0 + s, -1.0), (w0 + s, -dt)], lhs=0.0, rhs=0.0)
        lp.addRow([(w0 + s + 1, 1.0), (w0 + s, -vehicle.phi), (s, -gamma)], lhs=0.0, rhs=0.0)
    for s in range(1, n):  # the rate limit from the second control on ('free' first control)
        lp.addRow([(s, 1.0), (s - 1, -1.0)], lhs=-vehicle.du_max_n, rhs=vehicle.du_max_n)
    return lp, q0


@lru_cache(maxsize=4096)
def reach_supports(request: UavRequest, vehicle: Vehicle, params: Params,
                   directions: tuple[tuple[float, float, float], ...]) -> np.ndarray:
    """Upper bounds on ``d . p_t`` over every plan of ``request``, shape (len(directions), T+1).

    ``vehicle`` is the request's; the plan's own limits (less the closed-loop margins) are used.
    A row of ``-inf`` marks a direction along which no plan exists (the target is out of reach).
    """
    veh = planning_vehicle(vehicle, params)
    n = params.planning.horizon_steps
    half = params.airspace.half_edge_m
    lim = 0.5 * params.airspace.target_edge_m
    lp, q0 = _one_axis_lp(veh, params)
    w0 = q0 + n + 1
    x0 = np.asarray(request.start_state, dtype=float)
    g = np.asarray(request.target_m, dtype=float)
    out = np.empty((len(directions), n + 1))
    for i, d in enumerate(directions):
        d = np.asarray(d, dtype=float)
        l1 = float(np.abs(d).sum())
        start_q, start_w = float(d @ x0[:3]), float(d @ x0[3:])
        lp.chgBound(q0, start_q, start_q)
        lp.chgBound(w0, start_w, start_w)
        for s in range(1, n + 1):
            lp.chgBound(q0 + s, -half * l1, half * l1)
            lp.chgBound(w0 + s, -veh.v_max_m_s, veh.v_max_m_s)
        centre = float(d @ g)
        lp.chgBound(q0 + n, max(centre - lim * l1, -half * l1), min(centre + lim * l1, half * l1))
        out[i, 0] = start_q
        for t in range(1, n + 1):
            lp.chgObj(q0 + t, 1.0)
            value = lp.solve()
            solved = lp.isOptimal()  # (read before the objective changes: that resets the status)
            lp.chgObj(q0 + t, 0.0)
            if not solved:  # no plan at all reaches the target: nothing to bound
                out[i, :] = -np.inf
                break
            out[i, t] = value + PAD_M
    return out


def face_supports(request: UavRequest, vehicle: Vehicle, params: Params,
                  normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest ``n_k . p_t`` over every plan, each (n_faces, T+1), for the rows of
    :func:`atm4d.common.planning.formulation.add_separation_fixed`."""
    request = request.off_clock()  # the clock does not move the reachable set: one cache entry
    # one LP per distinct direction: the polyhedra here have their faces in opposite pairs, so
    # the lowest value along n_k is minus the highest along the opposite normal
    both = np.vstack([normals, -normals]).round(12)
    dirs, index = np.unique(both, axis=0, return_inverse=True)
    highest = reach_supports(request, vehicle, params, tuple(tuple(float(x) for x in row) for row in dirs))
    k = len(normals)
    index = np.asarray(index).reshape(-1)
    return -highest[index[k:]], highest[index[:k]]


_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))


def axis_supports(request: UavRequest, vehicle: Vehicle, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis position bounds (lo, hi), each (T+1, 3), from the one-axis LP: within the reach
    boxes of :func:`atm4d.common.planning.reach.reach_boxes` and tighter mid-flight, where the
    rate limit keeps a plan from turning back in time to reach its target."""
    highest = reach_supports(request.off_clock(), vehicle, params, _AXES)
    return -highest[3:].T, highest[:3].T
