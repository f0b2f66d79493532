"""Closed-loop tracking: the feedback gain, the deviation covariance, its radii and the margins.

Under ``Safety.uncertainty = "closed_loop"`` a UAV flies ``u_t = u_bar_t + sat(-K e_t)`` with the
deviation ``e_t = x_t - x_bar_t`` from its nominal (planned, noise-free) state. Without
saturation ``e_{t+1} = (Phi - Gamma K) e_t + G alpha_t`` with ``e_0 = 0``, so its covariance is
the Lyapunov recursion ``Xi_{t+1} = A_cl Xi_t A_cl^T + G Sigma_alpha G^T`` from ``Xi_0 = 0``, which
converges for a stabilising K instead of growing like Eq. 3. The chance constraint of Eq. 5-7 is
unchanged; only the covariance it reads changes. The nominal plan keeps room for the feedback:

* ``m_u``: the 1 - delta quantile of ``||K e_t||`` (sphere about the ellipsoid of ``K Xi_t K^T``
  at the chi-square(3) quantile, as Eq. 6 does for positions), maximised over t; the plan uses
  ``||u_bar_t|| <= u_max - m_u``.
* ``m_du`` (only under ``Tracking.rate_limit = "applied"``): the same for the feedback's
  increments ``K (e_t - e_{t-1})``, capped at ``rate_share_max * Delta-u``; the plan uses
  ``||u_bar_t - u_bar_{t-1}|| <= Delta-u - m_du``. Under ``"planned"`` Delta-u binds the plan only
  and ``m_du = 0``.

Everything here is a pure function of a :class:`~atm4d.common.params.Vehicle` and the
:class:`~atm4d.common.params.Params`; :mod:`atm4d.common.validator` re-derives the same numbers with
its own code. docs/closed-loop.md has the derivation and what saturation does to the guarantee.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from atm4d.common.errors import ConfigError
from atm4d.common.params import Params, Vehicle
from atm4d.common.types import UavPlan
from atm4d.common.planning.motion import k_epsilon, safety_radii, system_matrices

RICCATI_TOL = 1e-13
RICCATI_MAX_ITER = 100_000


def lqr_gain(vehicle: Vehicle, dt_s: float, q_position: float, q_velocity: float, r_force: float) -> np.ndarray:
    """Infinite-horizon discrete LQR gain of Eq. 2 by Riccati iteration, shape (3, 6).

    Iterates ``P <- Q + A^T P A - A^T P B (R + B^T P B)^-1 B^T P A`` from ``P = Q`` until the
    relative change is below :data:`RICCATI_TOL`; ``K = (R + B^T P B)^-1 B^T P A``.

    Raises
    ------
    ConfigError
        If the iteration does not converge or the closed loop is not stable.
    """
    a, b, _ = system_matrices(vehicle, dt_s)
    q = np.diag([q_position] * 3 + [q_velocity] * 3).astype(float)
    r = float(r_force) * np.eye(3)
    p = q.copy()
    for _ in range(RICCATI_MAX_ITER):
        bp = b.T @ p
        k = np.linalg.solve(r + bp @ b, bp @ a)
        p_new = q + a.T @ p @ (a - b @ k)
        p_new = 0.5 * (p_new + p_new.T)
        if np.max(np.abs(p_new - p)) <= RICCATI_TOL * max(1.0, float(np.max(np.abs(p_new)))):
            p = p_new
            break
        p = p_new
    else:
        raise ConfigError("tracking: the Riccati iteration did not converge (check q_position, q_velocity)")
    bp = b.T @ p
    gain = np.linalg.solve(r + bp @ b, bp @ a)
    _check_stable(a - b @ gain)
    return gain


def _check_stable(a_cl: np.ndarray) -> None:
    rho = float(np.max(np.abs(np.linalg.eigvals(a_cl))))
    if not rho < 1.0:
        raise ConfigError(f"tracking: the closed loop Phi - Gamma K is not stable (spectral radius {rho:.6g})")


def feedback_gain(vehicle: Vehicle, params: Params) -> np.ndarray:
    """K of ``params.tracking``: the explicit ``gain`` if given, else the LQR gain; shape (3, 6)."""
    tr = params.tracking
    if tr.gain is not None:
        gain = np.array(tr.gain, dtype=float)
        a, b, _ = system_matrices(vehicle, params.planning.dt_s)
        _check_stable(a - b @ gain)
        return gain
    return _lqr_cached(vehicle, params.planning.dt_s, tr.q_position, tr.q_velocity, tr.r_force).copy()


@lru_cache(maxsize=256)
def _lqr_cached(vehicle: Vehicle, dt_s: float, qp: float, qv: float, r: float) -> np.ndarray:
    return lqr_gain(vehicle, dt_s, qp, qv, r)


def closed_loop_covariances(vehicle: Vehicle, dt_s: float, horizon_steps: int, gain: np.ndarray) -> np.ndarray:
    """Xi_t of the deviation e_t under u = u_bar - K e, t = 0..T, shape (T+1, 6, 6); Xi_0 = 0."""
    a, b, g = system_matrices(vehicle, dt_s)
    a_cl = a - b @ np.asarray(gain, dtype=float)
    qw = g @ np.diag(vehicle.noise_variances_m2_s4) @ g.T
    xi = np.zeros((horizon_steps + 1, 6, 6))
    for t in range(1, horizon_steps + 1):
        xi[t] = a_cl @ xi[t - 1] @ a_cl.T + qw
    return xi


def _sphere_radius(cov3: np.ndarray, k: float) -> np.ndarray:
    """sqrt(k * largest eigenvalue) of each (.., 3, 3) covariance: the sphere about its ellipsoid."""
    return np.sqrt(k * np.clip(np.linalg.eigvalsh(cov3), 0.0, None).max(axis=-1))


@dataclass(frozen=True)
class TrackingModel:
    """How one UAV's plan is flown and what that does to its safety radii and limits.

    Attributes
    ----------
    uncertainty : str
        ``"open_loop"`` or ``"closed_loop"``.
    gain : (3, 6) ndarray or None
        K (closed loop only).
    radii_m : (T+1,) ndarray
        r_t of Eq. 6 from the open- or closed-loop covariance.
    control_margin_n, rate_margin_n : float
        m_u and m_du taken off u_max and Delta-u for the nominal plan (0 under open loop).
    rate_cover_n : float
        The 1 - delta quantile of the feedback's increments (what m_du would need to be for
        them to fit with that probability; under ``rate_limit = "planned"`` only reported).
    """

    uncertainty: str
    gain: np.ndarray | None
    radii_m: np.ndarray
    control_margin_n: float
    rate_margin_n: float
    rate_cover_n: float

    def nominal_u_max_n(self, vehicle: Vehicle) -> float:
        return vehicle.u_max_n - self.control_margin_n

    def nominal_du_max_n(self, vehicle: Vehicle) -> float:
        return vehicle.du_max_n - self.rate_margin_n


def planning_vehicle(vehicle: Vehicle, params: Params) -> Vehicle:
    """``vehicle`` with the force limits its *plan* may use: u_max - m_u and Delta-u - m_du under
    closed loop (the feedback keeps the rest), ``vehicle`` itself under open loop. Reach and top
    speed of a plan come from this vehicle."""
    track = tracking_model(vehicle, params)
    if track.uncertainty == "open_loop":
        return vehicle
    return dataclasses.replace(vehicle, u_max_n=track.nominal_u_max_n(vehicle),
                               du_max_n=track.nominal_du_max_n(vehicle))


def tracking_model(vehicle: Vehicle, params: Params, age_steps: int = 0) -> TrackingModel:
    """The :class:`TrackingModel` of a UAV with ``vehicle`` under ``params`` (cached; read-only arrays).

    ``age_steps`` (:attr:`~atm4d.common.types.UavRequest.start_age_steps`): the start is a
    prediction with the error of that many steps of flight, so the covariances, radii and
    margins are those of steps ``age .. age + T`` (0: the exact start of Eq. 4).

    Raises
    ------
    ConfigError
        If the margins leave no room for the nominal plan (m_u >= u_max).
    """
    return _model_cached(vehicle, params, int(age_steps))


@lru_cache(maxsize=256)
def _model_cached(vehicle: Vehicle, params: Params, age: int) -> TrackingModel:
    n, dt = params.planning.horizon_steps, params.planning.dt_s
    if params.safety.uncertainty == "open_loop":
        radii = safety_radii(vehicle, params.planning, params.safety, age)
        radii.setflags(write=False)
        return TrackingModel("open_loop", None, radii, 0.0, 0.0, 0.0)
    gain = feedback_gain(vehicle, params)
    xi = closed_loop_covariances(vehicle, dt, n + age, gain)[age:]
    radii = _sphere_radius(xi[:, :3, :3], k_epsilon(params.safety.confidence))
    k_delta = k_epsilon(params.tracking.margin_confidence)
    m_u = float(_sphere_radius(gain @ xi @ gain.T, k_delta).max())
    # increments K (e_t - e_{t-1}) = K ((A_cl - I) e_{t-1} + G alpha_{t-1}), t = 1..T
    a, b, g = system_matrices(vehicle, dt)
    d = a - b @ gain - np.eye(6)
    qw = g @ np.diag(vehicle.noise_variances_m2_s4) @ g.T
    inc = d @ xi[:-1] @ d.T + qw
    cover = float(_sphere_radius(gain @ inc @ gain.T, k_delta).max()) if n >= 1 else 0.0
    m_du = 0.0
    if params.tracking.rate_limit == "applied":
        m_du = min(cover, params.tracking.rate_share_max * vehicle.du_max_n)
    if not m_u < vehicle.u_max_n:
        raise ConfigError(f"tracking: the control margin {m_u:.4g} N leaves no force for the plan "
                          f"(u_max = {vehicle.u_max_n:g} N); use a softer gain")
    for arr in (gain, radii):
        arr.setflags(write=False)
    return TrackingModel("closed_loop", gain, radii, m_u, m_du, cover)


def plan_radii(vehicle: Vehicle, params: Params, age_steps: int = 0) -> np.ndarray:
    """r_t, t = 0..T, under the plan's uncertainty model (a writable copy)."""
    return np.array(tracking_model(vehicle, params, age_steps).radii_m)


def with_policy(plan: UavPlan, params: Params) -> UavPlan:
    """``plan`` stating the uncertainty model, gain and margins that ``params`` give its vehicle.

    For plans that travel without them (the wire's committed plans, a submission): the NM and
    the agents derive the policy from their own params, never from what another process says.
    """
    track = tracking_model(plan.vehicle, params, plan.start_age_steps)
    return dataclasses.replace(plan, uncertainty=track.uncertainty, feedback_gain=track.gain,
                               control_margin_n=track.control_margin_n, rate_margin_n=track.rate_margin_n)


def applied_force(nominal_n: np.ndarray, feedback_n: np.ndarray, previous_n: np.ndarray | None,
                  vehicle: Vehicle, rate_bound: bool) -> tuple[np.ndarray, np.ndarray]:
    """The force a UAV applies, ``nominal_n + feedback_n`` (feedback ``-K e``) saturated, over a batch.

    First (with ``rate_bound``, i.e. ``rate_limit = "applied"`` and a previous applied force)
    the step from ``previous_n`` is clipped to the ball of radius Delta-u, then the force to the
    ball of radius u_max. The projection onto a convex set that holds ``previous_n`` moves no
    point farther from it, so both limits hold afterwards.

    Parameters
    ----------
    nominal_n, feedback_n : (..., 3) arrays
    previous_n : (..., 3) array or None
        The force applied at the previous step.

    Returns
    -------
    force : (..., 3) ndarray
    saturated : (...,) bool ndarray
        Where the force differs from ``u_bar - K e`` (the feedback was cut).
    """
    want = np.asarray(nominal_n, dtype=float) + np.asarray(feedback_n, dtype=float)
    force = want
    cut = np.zeros(want.shape[:-1], dtype=bool)
    if rate_bound and previous_n is not None:
        step = force - previous_n
        norm = np.linalg.norm(step, axis=-1, keepdims=True)
        over = norm > vehicle.du_max_n
        force = np.where(over, previous_n + step * (vehicle.du_max_n / np.maximum(norm, 1e-300)), force)
        cut |= over[..., 0]
    norm = np.linalg.norm(force, axis=-1, keepdims=True)
    over = norm > vehicle.u_max_n
    force = np.where(over, force * (vehicle.u_max_n / np.maximum(norm, 1e-300)), force)
    cut |= over[..., 0]
    return force, cut


@dataclass(frozen=True)
class Flight:
    """One simulated flight of a plan: the states, the forces applied, where the feedback was cut."""

    states: np.ndarray  # (T+1, 6), row 0 = start
    forces_n: np.ndarray  # (T, 3) applied forces
    saturated: np.ndarray  # (T,) bool: the feedback did not fit into the limits at that step


def fly_plan(plan: UavPlan, dt_s: float, rng: np.random.Generator, rate_bound: bool = False) -> Flight:
    """Fly ``plan`` once under the acceleration noise, with the policy the plan states.

    Open loop applies ``u_bar_t``; closed loop ``u_bar_t + sat(-K (x_t - x_bar_t))`` through
    :func:`applied_force` (``rate_bound``: Delta-u binds the applied force, from step 1 on).
    The noise is drawn as one ``rng.normal(0, 1, 3)`` per step in both cases, so an open-loop
    flight is the same draw for draw as before closed loop existed.
    """
    phi, gamma, g = system_matrices(plan.vehicle, dt_s)
    std = np.sqrt(np.asarray(plan.vehicle.noise_variances_m2_s4, dtype=float))
    closed = plan.uncertainty == "closed_loop"
    x = np.array(plan.start_state, dtype=float)
    states, forces, cut = [x.copy()], [], []
    prev = None
    for t, u_bar in enumerate(plan.controls_n):
        alpha = rng.normal(0.0, 1.0, 3) * std
        u, sat = u_bar, False
        if closed:
            feedback = -plan.feedback_gain @ (x - plan.mean_states[t])
            u, s = applied_force(u_bar, feedback, prev, plan.vehicle, rate_bound)
            sat = bool(s)
        x = phi @ x + gamma @ u + g @ alpha
        prev = u
        states.append(x.copy())
        forces.append(np.array(u, dtype=float))
        cut.append(sat)
    n = len(forces)
    return Flight(np.array(states), np.array(forces).reshape(n, 3), np.array(cut, dtype=bool))
