"""What a UAV can reach: per-axis reach boxes, the earliest arrival they allow, whether the speed
limit can bind, and the arrival step of a mean trajectory (pure numpy over the parameters)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from atm4d.common.params import Params
from atm4d.common.planning.motion import mean_map
from atm4d.common.types import UavRequest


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


def reach_boxes(request: UavRequest, vehicle, params: Params, arrival: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis boxes (lo, hi), shape (T+1, 3), containing every position a plan can visit.

    Forward: the control set |u| <= u_max lies in the box |u_k| <= u_max and the dynamics are
    linear and decoupled per axis, so the extreme positions and speeds come from u_k = +-u_max
    at every step (rate limits only shrink the set). Backward: a plan ends in the target cube at
    T, so at step t the UAV is within dt * sum_{s >= t} max|v_s,k| of it. Both are outer bounds,
    so pruning with them never removes a feasible plan. With ``arrival`` given, the UAV is in
    its target cube from that step on, and the backward bound runs to that step.
    """
    n = params.planning.horizon_steps
    dt = params.planning.dt_s
    a_x0, b_u = mean_map(vehicle, dt, n)
    centre = a_x0 @ np.array(request.start_state)  # (T+1, 6)
    spread = np.abs(b_u).sum(axis=2) * vehicle.u_max_n  # (T+1, 6)
    half = params.airspace.half_edge_m
    lo = np.maximum(centre[:, :3] - spread[:, :3], -half)
    hi = np.minimum(centre[:, :3] + spread[:, :3], half)
    vmag = np.minimum(np.maximum(np.abs(centre[:, 3:] - spread[:, 3:]), np.abs(centre[:, 3:] + spread[:, 3:])),
                      vehicle.v_max_m_s)  # (T+1, 3) bound on |v_t,k|
    # still to fly after t: p_end - p_t = dt * sum_{s=t}^{end-1} v_s
    end = n if arrival is None else arrival
    tail = np.zeros((n + 1, 3))
    if end > 0:
        tail[:end] = dt * np.cumsum(vmag[:end][::-1], axis=0)[::-1]
    g = np.array(request.target_m)
    lg = 0.5 * params.airspace.target_edge_m
    return np.maximum(lo, g - lg - tail), np.minimum(hi, g + lg + tail)


def speed_limit_redundant(request: UavRequest, vehicle, params: Params) -> bool:
    """True when no control sequence can exceed v_max (Eq. 8h can never bind).

    The per-axis speed bounds come from u_k = +-u_max at every step; if even their norm stays
    below v_max the second-order cone adds nothing. With the paper's parameters the steady
    speed under full thrust is gamma u_max / (1 - phi) = 4.17 m/s against v_max = 14 m/s.
    """
    n = params.planning.horizon_steps
    a_x0, b_u = mean_map(vehicle, params.planning.dt_s, n)
    centre = (a_x0 @ np.array(request.start_state))[1:, 3:]
    spread = np.abs(b_u[1:, 3:, :]).sum(axis=2) * vehicle.u_max_n
    vmax_axis = np.maximum(np.abs(centre - spread), np.abs(centre + spread))
    return bool(np.all(np.linalg.norm(vmax_axis, axis=1) < vehicle.v_max_m_s * (1 - 1e-6)))


def earliest_arrival_bound(request: UavRequest, lo: np.ndarray, hi: np.ndarray, params: Params) -> int:
    """A lower bound on the arrival step: the first step whose reach box meets the target cube
    (``T + 1`` if none does)."""
    g = np.array(request.target_m)
    lg = 0.5 * params.airspace.target_edge_m
    meets = np.all((lo <= g + lg) & (hi >= g - lg) & (lo <= hi), axis=1)
    hits = np.nonzero(meets)[0]
    return int(hits[0]) if len(hits) else params.planning.horizon_steps + 1
