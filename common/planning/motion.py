"""Linear-Gaussian UAV motion model (Eq. 1-4) and the chance-constraint safety distance (Eq. 5-7).

All functions are pure numpy over the frozen parameter dataclasses of :mod:`atm4d.common.params`.
States are ``[p_x, p_y, p_z, v_x, v_y, v_z]`` (m, m/s); controls are forces (N).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from atm4d.common.errors import ConfigError
from atm4d.common.params import Planning, Safety, Vehicle


def system_matrices(vehicle: Vehicle, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phi, Gamma and G of Eq. 2.

    Returns
    -------
    phi_mat : (6, 6) ndarray
    gamma_mat : (6, 3) ndarray
    g_mat : (6, 3) ndarray
    """
    i3 = np.eye(3)
    phi_mat = np.block([[i3, dt_s * i3], [np.zeros((3, 3)), vehicle.phi * i3]])
    gamma_mat = np.vstack([np.zeros((3, 3)), (dt_s / vehicle.mass_kg) * i3])
    g_mat = np.vstack([0.5 * dt_s**2 * i3, dt_s * i3])
    return phi_mat, gamma_mat, g_mat


def mean_map(vehicle: Vehicle, dt_s: float, horizon_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean states as an affine map of the stacked controls (Eq. 4).

    ``mu[t] = a_x0[t] @ x0 + b_u[t] @ u.reshape(-1)`` with ``u`` of shape (T, 3), row k = u_k.

    Returns
    -------
    a_x0 : (T+1, 6, 6) ndarray
        Phi^t.
    b_u : (T+1, 6, 3T) ndarray
        Block k of row t is Phi^(t-1-k) Gamma for k < t, else 0.
    """
    phi_mat, gamma_mat, _ = system_matrices(vehicle, dt_s)
    n = horizon_steps
    a_x0 = np.empty((n + 1, 6, 6))
    b_u = np.zeros((n + 1, 6, 3 * n))
    a_x0[0] = np.eye(6)
    for t in range(1, n + 1):
        a_x0[t] = phi_mat @ a_x0[t - 1]
        b_u[t] = phi_mat @ b_u[t - 1]
        b_u[t][:, 3 * (t - 1) : 3 * t] = gamma_mat
    return a_x0, b_u


def propagate_means(x0: np.ndarray, controls_n: np.ndarray, vehicle: Vehicle, dt_s: float) -> np.ndarray:
    """Recursively apply Eq. 1 without noise: (T+1, 6) mean states, row 0 = ``x0``."""
    phi_mat, gamma_mat, _ = system_matrices(vehicle, dt_s)
    u = np.asarray(controls_n, dtype=float).reshape(-1, 3)
    out = np.empty((len(u) + 1, 6))
    out[0] = np.asarray(x0, dtype=float)
    for t in range(len(u)):
        out[t + 1] = phi_mat @ out[t] + gamma_mat @ u[t]
    return out


def travel_bound_m(vehicle: Vehicle, dt_s: float, horizon_steps: int, speed0_m_s: float) -> np.ndarray:
    """Upper bound on the distance a mean trajectory can cover from its start, per step.

    From Eq. 1, ``|v_{t+1}| <= phi |v_t| + (dt/m) |u_t|`` with ``|u_t| <= u_max`` and
    ``|v_t| <= v_max``, so the speed is at most ``s_{t+1} = min(v_max, phi s_t + dt u_max / m)``
    and ``|p_t - p_0| <= dt * sum_{s<t} s_s``. Rate limits and stopping at the target only
    shorten the trip, so a target farther than ``bound[t]`` cannot be reached by step t.

    Parameters
    ----------
    vehicle : Vehicle
    dt_s : float
    horizon_steps : int
    speed0_m_s : float
        Initial speed |v_0|.

    Returns
    -------
    (T+1,) ndarray
        ``bound[t]`` in metres, ``bound[0] = 0``.
    """
    if horizon_steps < 0 or speed0_m_s < 0:
        raise ConfigError("travel_bound_m: horizon_steps and speed0_m_s must be >= 0")
    gain = dt_s * vehicle.u_max_n / vehicle.mass_kg
    out = np.zeros(horizon_steps + 1)
    s = float(speed0_m_s)  # the start is given; v_max binds from t = 1 on
    for t in range(horizon_steps):
        out[t + 1] = out[t] + dt_s * s
        s = min(vehicle.v_max_m_s, abs(vehicle.phi) * s + gain)
    return out


def top_speed_m_s(vehicle: Vehicle, dt_s: float) -> float:
    """The speed bound of :func:`travel_bound_m` in the limit: full thrust settles at
    ``gamma u_max / (1 - phi)`` (with ``gamma = dt / m``), capped by ``v_max``."""
    if abs(vehicle.phi) >= 1.0:
        return float(vehicle.v_max_m_s)
    steady = dt_s * vehicle.u_max_n / vehicle.mass_kg / (1.0 - abs(vehicle.phi))
    return float(min(vehicle.v_max_m_s, steady))


def state_covariances(vehicle: Vehicle, dt_s: float, horizon_steps: int) -> np.ndarray:
    """Xi_t of Eq. 4 for t = 0..T, shape (T+1, 6, 6); Xi_0 = 0 (start known exactly).

    Computed by the recursion Xi_t = Phi Xi_{t-1} Phi^T + Q, Q = G Sigma_alpha G^T, which equals
    the sum of Eq. 4.
    """
    phi_mat, _, g_mat = system_matrices(vehicle, dt_s)
    q = g_mat @ np.diag(vehicle.noise_variances_m2_s4) @ g_mat.T
    xi = np.zeros((horizon_steps + 1, 6, 6))
    for t in range(1, horizon_steps + 1):
        xi[t] = phi_mat @ xi[t - 1] @ phi_mat.T + q
    return xi


def chi2_3_cdf(x: float) -> float:
    """CDF of the chi-square distribution with 3 degrees of freedom (closed form)."""
    if x <= 0:
        return 0.0
    return math.erf(math.sqrt(x / 2.0)) - math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)


@lru_cache(maxsize=64)
def k_epsilon(confidence: float) -> float:
    """K_eps: the chi-square(3) quantile at ``confidence`` = 1 - eps (bisection on the CDF)."""
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence!r}")
    lo, hi = 0.0, 1.0
    while chi2_3_cdf(hi) < confidence:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if chi2_3_cdf(mid) < confidence:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def ellipsoid_semi_axes(vehicle: Vehicle, planning: Planning, safety: Safety, age_steps: int = 0) -> np.ndarray:
    """Semi-axes a_{t,k} = sqrt(K_eps lambda_{t,k}) of the 1-eps position ellipsoid, shape (T+1, 3)
    (of steps ``age_steps + t``: a start predicted with that many steps of error)."""
    xi = state_covariances(vehicle, planning.dt_s, planning.horizon_steps + age_steps)[age_steps:]
    lam = np.linalg.eigvalsh(xi[:, :3, :3])
    return np.sqrt(k_epsilon(safety.confidence) * np.clip(lam, 0.0, None))


def safety_radii(vehicle: Vehicle, planning: Planning, safety: Safety, age_steps: int = 0) -> np.ndarray:
    """r_t of Eq. 6 (radius of the sphere enclosing the ellipsoid), shape (T+1,), r_0 = 0 (with
    ``age_steps``: r_{age + t}, the radii of a start predicted with that many steps of error)."""
    return ellipsoid_semi_axes(vehicle, planning, safety, age_steps).max(axis=1)


def min_distance_m(vehicle_i: Vehicle, vehicle_j: Vehicle, safety: Safety) -> float:
    """d_min = d_i + d_j + s."""
    return vehicle_i.chassis_radius_m + vehicle_j.chassis_radius_m + safety.separation_m


def separation_distances(radii_i_m: np.ndarray, radii_j_m: np.ndarray, d_min_m: float) -> np.ndarray:
    """d_t^{ij} = r_t^i + r_t^j + d_min (Eq. 7), elementwise over t."""
    return np.asarray(radii_i_m, dtype=float) + np.asarray(radii_j_m, dtype=float) + float(d_min_m)
