"""Independent numpy check of UAV plans: dynamics, limits, airspace, target, radii, separation,
static obstacles.

This module is the *second* check of every plan the planner returns, so it deliberately shares
no code with :mod:`atm4d.common.planning.motion`, :mod:`atm4d.common.planning.formulation` or :mod:`atm4d.common.planning.planner`:

* The dynamics (Eq. 1-2) are re-derived per axis. Because Phi, Gamma and G act on every axis
  separately with the same scalars, the mean velocity is computed in closed form,
  ``v_t = phi^t v_0 + gamma * sum_{k<t} phi^(t-1-k) u_k`` (one lower-triangular matrix product),
  and the mean position as ``p_t = p_0 + dt * sum_{s<t} v_s`` (a cumulative sum), instead of
  the recursion ``x_{t+1} = Phi x_t + Gamma u_t`` used by :mod:`atm4d.common.planning.motion`.
* The position covariance M_t (Eq. 4) is evaluated from the *sum* form of Eq. 4 with the closed
  form ``Phi^tau = [[I, dt s_tau I], [0, phi^tau I]]``, ``s_tau = sum_{i<tau} phi^i``. With a
  diagonal Sigma_alpha, M_t is diagonal, ``M_t = c_t Sigma_alpha`` with
  ``c_t = sum_{tau<t} (dt^2/2 + dt^2 s_tau)^2``, so its eigenvalues are read off the diagonal
  and ``r_t = sqrt(K_eps c_t max_k sigma_k^2)`` (Eq. 6) needs no eigen-solver.
* K_eps, the chi-square(3) quantile at 1 - eps, is found by a safeguarded Newton iteration on
  the logarithm of the smaller tail: the closed-form survival function
  ``S(x) = erfc(sqrt(x/2)) + sqrt(2x/pi) exp(-x/2)`` for the upper tail, the power series of the
  regularised lower incomplete gamma function P(3/2, x/2) for the lower tail.

* Closed loop (``params.safety.uncertainty == "closed_loop"``, docs/closed-loop.md): the gain
  is ``params.tracking.gain`` or the LQR gain, which this module finds per axis (Eq. 2 acts on
  each axis alike, so the 6-state problem is three copies of a 2-state one) by the structured
  doubling algorithm instead of the planner's Riccati iteration; the deviation covariance is
  the *sum* ``Xi_t = sum_{tau<t} A_cl^tau G Sigma_alpha G^T A_cl^tau^T`` instead of the
  planner's Lyapunov recursion; radii and the margins m_u, m_du follow from it. The plan's
  stated gain and margins must match these, and its controls must keep the tightened limits
  ``|u_t| <= u_max - m_u``, ``|u_t - u_{t-1}| <= du_max - m_du``.

* Static obstacles (``params.airspace.obstacles``): the exact Euclidean distance from the mean
  to each obstacle that binds the UAV and is active at that absolute step, by
  :meth:`atm4d.common.obstacles.Obstacle.signed_distance_m` (the distance to the footprint and to
  the height interval combined), not the planner's face disjunction; it must be at least
  ``r_t + d_i`` at every step ``t >= 1`` the UAV is in the air, and so must the gap to a floor or
  a ceiling that is set.

Tolerances: a quantity ``q`` bounded by ``b`` fails when ``q - b > tol * max(1, |b|)``; comparisons
are written so that NaN always fails. Every violation is listed, not only the first one.

The geometric checks (speed, airspace, target, arrival, separation) use the means re-propagated
from ``start_state`` and ``controls_n``, i.e. the trajectory the controls really produce; a stored
``mean_states`` that differs from it is reported as a ``"dynamics"`` violation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields

import numpy as np

from atm4d.common.params import Params, Vehicle
from atm4d.common.registry import Registry
from atm4d.common.types import RunResult, UavPlan
from atm4d.common.vertiports import overfull, plan_uses

KINDS = (
    "horizon",  # plan length differs from params.planning.horizon_steps
    "finite",  # NaN or infinite values in the plan (no further check of that plan)
    "duplicate",  # the same UAV id twice among the plans (or in plans and `against`)
    "request",  # validate_run: admitted outcome without a plan, or plan/request mismatch
    "start",  # mean_states[0] != start_state
    "dynamics",  # stored mean state differs from the re-propagated one
    "control",  # |u_t| > u_max
    "rate",  # |u_t - u_{t-1}| > du_max
    "speed",  # |v_t| > v_max, t = 1..T
    "airspace",  # |p_t,k| > edge/2
    "target",  # |p_T - g|_inf > target_edge/2
    "radii",  # stored r_t differs from the independently computed one
    "tracking",  # stated uncertainty model, feedback gain or margins differ from the derived ones
    "arrival",  # stored arrival_step is not the first step from which the UAV stays in its target
    "separation",  # ||mu_i - mu_j|| < r_i + r_j + d_min on an absolute step both are in the air
    "obstacle",  # distance from mu_t to a binding, active obstacle < r_t + d_i at a step it is in the air
    "altitude",  # mu_t,z within r_t + d_i of a floor or a ceiling that is set, at a step it is in the air
    "registry",  # validate_run with a registry: an unregistered id, or a vehicle other than the registered one
    "vertiport",  # a vertiport holds more UAVs than its capacity at a step (atm4d.common.vertiports)
)

RADII_RTOL = 1e-6
GAIN_RTOL = 1e-6


@dataclass(frozen=True)
class Violation:
    """One failed check.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    uav_ids : tuple of str
        The UAV (or the two UAVs of a pair) concerned.
    step : int or None
        Time step of the violation, None when it concerns the whole plan.
    detail : str
        Human-readable description with the offending values.
    excess : float
        By how much the bound is exceeded (same unit as the checked quantity; NaN if undefined).
    """

    kind: str
    uav_ids: tuple[str, ...]
    step: int | None
    detail: str
    excess: float

    def __str__(self) -> str:
        who = " & ".join(self.uav_ids) if self.uav_ids else "-"
        at = f" at step {self.step}" if self.step is not None else ""
        return f"{self.kind}: {who}{at}: {self.detail} (excess {self.excess:.6g})"


# ---------------------------------------------------------------------------------------------
# chi-square(3) quantile
# ---------------------------------------------------------------------------------------------

_SQRT_2PI = math.sqrt(2.0 * math.pi)


def _chi2_3_pdf(x: float) -> float:
    return math.sqrt(x) * math.exp(-0.5 * x) / _SQRT_2PI


def _chi2_3_sf(x: float) -> float:
    """Upper tail P(X > x), closed form (accurate far into the tail: no cancellation)."""
    if x <= 0.0:
        return 1.0
    return math.erfc(math.sqrt(0.5 * x)) + math.sqrt(2.0 * x / math.pi) * math.exp(-0.5 * x)


def _chi2_3_cdf_series(x: float) -> float:
    """Lower tail P(X <= x) = P(3/2, x/2) by its power series (accurate for small x)."""
    if x <= 0.0:
        return 0.0
    a, z = 1.5, 0.5 * x
    term = 1.0 / math.gamma(a + 1.0)
    total = term
    n = 0
    while True:
        n += 1
        term *= z / (a + n)
        total += term
        if term < 1e-17 * total or n > 10_000:
            break
    return math.exp(a * math.log(z) - z) * total


def chi2_3_quantile(confidence: float) -> float:
    """K_eps: the chi-square(3) quantile at ``confidence`` (= 1 - eps).

    Safeguarded Newton iteration on ``log(tail(x)) = log(target tail)``, using the smaller tail
    (upper closed form for confidence >= 1/2, lower series otherwise); a bisection step is taken
    whenever Newton would leave the current bracket.

    Parameters
    ----------
    confidence : float
        In (0, 1).

    Returns
    -------
    float
        x with P(chi2_3 <= x) = confidence.
    """
    c = float(confidence)
    if not 0.0 < c < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    upper = c >= 0.5
    goal = math.log(1.0 - c) if upper else math.log(c)

    def h(x: float) -> float:  # increasing in x for both branches after the sign below
        if upper:
            return goal - math.log(_chi2_3_sf(x))
        return math.log(_chi2_3_cdf_series(x)) - goal

    def dh(x: float) -> float:
        if upper:
            return _chi2_3_pdf(x) / _chi2_3_sf(x)
        return _chi2_3_pdf(x) / _chi2_3_cdf_series(x)

    lo, hi = 0.0, 4.0
    while h(hi) < 0.0:
        lo, hi = hi, 2.0 * hi
    x = 0.5 * (lo + hi)
    for _ in range(200):
        hx = h(x)
        if hx == 0.0:
            return x
        if hx < 0.0:
            lo = x
        else:
            hi = x
        d = dh(x)
        x_new = x - hx / d if d > 0.0 and math.isfinite(d) else math.nan
        if not lo < x_new < hi:
            x_new = 0.5 * (lo + hi)
        if abs(x_new - x) <= 4e-16 * max(x, 1e-300):
            return x_new
        x = x_new
    return x


# ---------------------------------------------------------------------------------------------
# independent dynamics and radii
# ---------------------------------------------------------------------------------------------


def _geometric_sums(phi: float, n: int) -> np.ndarray:
    """s_tau = sum_{i<tau} phi^i for tau = 0..n (s_0 = 0), by cumulative sum (exact for phi=1)."""
    powers = phi ** np.arange(n, dtype=float)
    return np.concatenate([[0.0], np.cumsum(powers)])


def mean_trajectory(start_state: Sequence[float], controls_n: np.ndarray, vehicle: Vehicle, dt_s: float) -> np.ndarray:
    """Mean states (T+1, 6) from the closed-form per-axis solution of Eq. 1 without noise.

    Parameters
    ----------
    start_state : 6 floats
        ``[p, v]`` at t = 0.
    controls_n : (T, 3) array
        Forces u_0..u_{T-1}.
    vehicle : Vehicle
        Mass and air resistance of this UAV.
    dt_s : float
        Sampling time.
    """
    x0 = np.asarray(start_state, dtype=float).reshape(6)
    u = np.asarray(controls_n, dtype=float).reshape(-1, 3)
    n = u.shape[0]
    phi = 1.0 - vehicle.air_resistance
    gamma = dt_s / vehicle.mass_kg
    t_idx = np.arange(1, n + 1)[:, None]
    k_idx = np.arange(n)[None, :]
    expo = t_idx - 1 - k_idx
    lower = np.where(expo >= 0, phi ** np.clip(expo, 0, None), 0.0)  # (T, T): phi^(t-1-k), k < t
    vel = np.empty((n + 1, 3))
    vel[0] = x0[3:]
    vel[1:] = (phi ** t_idx) * x0[3:][None, :] + gamma * (lower @ u)
    pos = np.empty((n + 1, 3))
    pos[0] = x0[:3]
    pos[1:] = x0[:3][None, :] + dt_s * np.cumsum(vel[:-1], axis=0)
    return np.hstack([pos, vel])


def position_variances(vehicle: Vehicle, dt_s: float, horizon_steps: int) -> np.ndarray:
    """Diagonal of M_t (position block of Xi_t, Eq. 4) for t = 0..T, shape (T+1, 3).

    From the sum form ``Xi_t = sum_{tau<t} Phi^tau Q Phi^tau^T`` with the closed-form
    ``Phi^tau``: the position row of ``Phi^tau G`` is ``dt^2/2 + dt^2 s_tau`` per axis.
    """
    phi = 1.0 - vehicle.air_resistance
    s = _geometric_sums(phi, horizon_steps)[:horizon_steps]  # s_tau for tau = 0..T-1
    w = (0.5 * dt_s**2 + dt_s**2 * s) ** 2
    c = np.concatenate([[0.0], np.cumsum(w)])  # c_t = sum_{tau<t} w_tau
    var = np.asarray(vehicle.noise_variances_m2_s4, dtype=float)
    return c[:, None] * var[None, :]


def safety_radii_m(vehicle: Vehicle, params: Params, horizon_steps: int | None = None,
                   age_steps: int = 0) -> np.ndarray:
    """r_t = sqrt(K_eps * max eigenvalue of M_t) (Eq. 6), shape (T+1,), r_0 = 0; with
    ``age_steps`` (a start predicted with that many steps of error) r_{age + t}."""
    n = params.planning.horizon_steps if horizon_steps is None else int(horizon_steps)
    k_eps = chi2_3_quantile(params.safety.confidence)
    lam_max = position_variances(vehicle, params.planning.dt_s, n + age_steps)[age_steps:].max(axis=1)
    return np.sqrt(k_eps * lam_max)


def _axis_lqr_gain(vehicle: Vehicle, dt_s: float, qp: float, qv: float, r: float) -> np.ndarray:
    """LQR gain (1, 2) of one axis, ``[k_p, k_v]``, by the structured doubling algorithm.

    With ``A_0 = A``, ``G_0 = B R^-1 B^T``, ``H_0 = Q``:
    ``A_{k+1} = A_k W A_k``, ``G_{k+1} = G_k + A_k W G_k A_k^T``, ``H_{k+1} = H_k + A_k^T H_k W A_k``,
    ``W = (I + G_k H_k)^-1``; H_k converges (quadratically) to the Riccati solution P.
    """
    phi = 1.0 - vehicle.air_resistance
    a = np.array([[1.0, dt_s], [0.0, phi]])
    b = np.array([[0.0], [dt_s / vehicle.mass_kg]])
    ak, gk, hk = a.copy(), (b @ b.T) / r, np.diag([qp, qv]).astype(float)
    for _ in range(200):
        w = np.linalg.inv(np.eye(2) + gk @ hk)
        h_new = hk + ak.T @ hk @ w @ ak
        gk, ak = gk + ak @ w @ gk @ ak.T, ak @ w @ ak
        done = np.max(np.abs(h_new - hk)) <= 1e-15 * max(1.0, float(np.max(np.abs(h_new))))
        hk = h_new
        if done:
            break
    return np.linalg.solve(r + b.T @ hk @ b, b.T @ hk @ a)


def feedback_gain_n(vehicle: Vehicle, params: Params) -> np.ndarray:
    """K (3, 6) of ``params.tracking``: its explicit gain, else the per-axis LQR gain."""
    tr = params.tracking
    if tr.gain is not None:
        return np.array(tr.gain, dtype=float)
    k = _axis_lqr_gain(vehicle, params.planning.dt_s, tr.q_position, tr.q_velocity, tr.r_force)
    return np.hstack([k[0, 0] * np.eye(3), k[0, 1] * np.eye(3)])


@dataclass(frozen=True)
class ClosedLoop:
    """The closed-loop numbers of one UAV as this module derives them (see the module text)."""

    gain: np.ndarray  # (3, 6)
    radii_m: np.ndarray  # (T+1,)
    control_margin_n: float
    rate_margin_n: float


def closed_loop_model(vehicle: Vehicle, params: Params, horizon_steps: int | None = None,
                      gain: np.ndarray | None = None, age_steps: int = 0) -> ClosedLoop:
    """Gain, radii and margins under ``u = u_bar - K e`` (``gain`` given, or :func:`feedback_gain_n`);
    with ``age_steps`` those of steps ``age .. age + T`` (a start predicted with that many steps of error)."""
    n = params.planning.horizon_steps if horizon_steps is None else int(horizon_steps)
    xi, k_mat, first = deviation_covariances(vehicle, params, n + age_steps, gain)
    xi = xi[age_steps:]
    k_eps = chi2_3_quantile(params.safety.confidence)
    radii = np.sqrt(k_eps * np.clip(np.linalg.eigvalsh(xi[:, :3, :3]), 0.0, None)[:, -1])
    k_del = chi2_3_quantile(params.tracking.margin_confidence)
    fb = k_mat @ xi @ k_mat.T
    m_u = float(np.sqrt(k_del * np.clip(np.linalg.eigvalsh(fb), 0.0, None)[:, -1]).max())
    m_du = 0.0
    if params.tracking.rate_limit == "applied" and n >= 1:
        a_cl = closed_loop_matrix(vehicle, params.planning.dt_s, k_mat)
        d = a_cl - np.eye(6)
        inc = k_mat @ (d @ xi[:-1] @ d.T + first) @ k_mat.T  # e_t - e_{t-1} = D e_{t-1} + G alpha
        cover = float(np.sqrt(k_del * np.clip(np.linalg.eigvalsh(inc), 0.0, None)[:, -1]).max())
        m_du = min(cover, params.tracking.rate_share_max * vehicle.du_max_n)
    return ClosedLoop(k_mat, radii, m_u, m_du)


def closed_loop_matrix(vehicle: Vehicle, dt_s: float, k_mat: np.ndarray) -> np.ndarray:
    """A_cl = A - B K of the deviation e under ``u = u_bar - K e``."""
    phi, gam = 1.0 - vehicle.air_resistance, dt_s / vehicle.mass_kg
    eye = np.eye(3)
    return np.block([[eye, dt_s * eye], [np.zeros((3, 3)), phi * eye]]) - np.vstack([np.zeros((3, 3)), gam * eye]) @ k_mat


def deviation_covariances(vehicle: Vehicle, params: Params, n: int,
                          gain: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Xi_t, t = 0..n, of the closed-loop deviation from an exact start (shape (n+1, 6, 6)), the
    gain K, and G Sigma_alpha G^T (one step's noise)."""
    dt = params.planning.dt_s
    k_mat = feedback_gain_n(vehicle, params) if gain is None else np.asarray(gain, dtype=float)
    a_cl = closed_loop_matrix(vehicle, dt, k_mat)
    eye = np.eye(3)
    g_sq = np.vstack([0.5 * dt * dt * eye, dt * eye]) * np.sqrt(np.asarray(vehicle.noise_variances_m2_s4))[None, :]
    terms = np.empty((max(n, 1), 6, 6))  # A_cl^tau G Sigma^1/2 (..)^T, tau = 0..n-1
    m = g_sq
    for tau in range(max(n, 1)):
        terms[tau] = m @ m.T
        m = a_cl @ m
    xi = np.concatenate([np.zeros((1, 6, 6)), np.cumsum(terms[:n], axis=0)])  # Xi_t = sum_{tau<t}
    return xi, k_mat, terms[0]


def d_min_m(vehicle_i: Vehicle, vehicle_j: Vehicle, params: Params) -> float:
    """d_min = d_i + d_j + s (Section 4.1)."""
    return vehicle_i.chassis_radius_m + vehicle_j.chassis_radius_m + params.safety.separation_m


def _target_deviation(pos: np.ndarray, target: Sequence[float]) -> np.ndarray:
    """|p_t - g|_inf per step."""
    return np.max(np.abs(pos - np.asarray(target, dtype=float)[None, :]), axis=1)


def _first_staying_step(inside: np.ndarray) -> int:
    """First a with inside[a:] all True; len(inside) if inside[-1] is False."""
    outside = np.flatnonzero(~inside)
    return 0 if outside.size == 0 else int(outside[-1]) + 1


def _arrival_consistent(dev: np.ndarray, half: float, arrival: int, tol_abs: float) -> bool:
    """The stored arrival step is right up to ``tol_abs`` on the cube boundary."""
    n = dev.shape[0] - 1
    if isinstance(arrival, bool) or not isinstance(arrival, (int, np.integer)) or not 0 <= arrival <= n:
        return False
    if not bool(np.all(dev[arrival:] <= half + tol_abs)):
        return False
    return arrival == 0 or not bool(dev[arrival - 1] <= half - tol_abs)


def scope_arrival_step(plan: UavPlan, params: Params, tol: float = 1e-6) -> int:
    """Arrival step used for ``Safety.scope == "until_arrival"``.

    The stored ``arrival_step`` when it passes the ``"arrival"`` check, else the independently
    computed one (capped at T). Shared with :func:`atm4d.common.planning.montecarlo.monte_carlo`.
    """
    means = mean_trajectory(plan.start_state, plan.controls_n, plan.vehicle, params.planning.dt_s)
    dev = _target_deviation(means[:, :3], plan.target_m)
    half = 0.5 * params.airspace.target_edge_m
    if _arrival_consistent(dev, half, plan.arrival_step, tol * max(1.0, half)):
        return int(plan.arrival_step)
    return min(_first_staying_step(dev <= half), plan.horizon_steps)


def last_in_air_step(plan: UavPlan, params: Params, tol: float = 1e-6) -> int:
    """Last local step (inclusive) at which ``plan`` must keep clear of others under
    ``params.safety.scope``: T (``"horizon"``), its arrival (``"until_arrival"``), or
    ``dwell_steps`` after its arrival, at most T (``"dwell"``)."""
    scope = params.safety.scope
    if scope == "horizon":
        return plan.horizon_steps
    after = params.safety.dwell_steps if scope == "dwell" else 0
    return min(plan.horizon_steps, scope_arrival_step(plan, params, tol) + after)


def pair_last_step(plan_i: UavPlan, plan_j: UavPlan, params: Params, tol: float = 1e-6) -> int:
    """Last step t (inclusive) at which the pair must be separated under ``params.safety.scope``
    (both plans on the same start step; :func:`check_plans` handles any two start steps)."""
    return min(last_in_air_step(plan_i, params, tol), last_in_air_step(plan_j, params, tol))


# ---------------------------------------------------------------------------------------------
# the checks
# ---------------------------------------------------------------------------------------------


def _atol(tol: float, bound: float) -> float:
    return tol * max(1.0, abs(float(bound)))


def _fails(value: float, bound: float, tol: float) -> bool:
    """value <= bound up to the scaled tolerance; NaN fails."""
    return not (value - bound <= _atol(tol, bound))


class _Checked:
    """Per-plan data computed once: re-propagated means and independent radii."""

    def __init__(self, plan: UavPlan, params: Params, tol: float) -> None:
        self.plan = plan
        self.means = mean_trajectory(plan.start_state, plan.controls_n, plan.vehicle, params.planning.dt_s)
        self.closed = None
        if params.safety.uncertainty == "closed_loop":
            self.closed = closed_loop_model(plan.vehicle, params, plan.horizon_steps, age_steps=plan.start_age_steps)
            self.radii = self.closed.radii_m
        else:
            self.radii = safety_radii_m(plan.vehicle, params, plan.horizon_steps, plan.start_age_steps)
        # the absolute steps (airspace clock) in which this plan is in the air and keeps clear
        self.first_abs = int(plan.start_step)
        self.last_abs = self.first_abs + last_in_air_step(plan, params, tol)


def _check_one(plan: UavPlan, data: _Checked, params: Params, prev: np.ndarray | None, tol: float) -> list[Violation]:
    out: list[Violation] = []
    ids = (plan.uav_id,)
    veh = plan.vehicle
    n = plan.horizon_steps
    if n != params.planning.horizon_steps:
        out.append(Violation("horizon", ids, None, f"plan has {n} steps, params.planning.horizon_steps is "
                             f"{params.planning.horizon_steps}", float(n - params.planning.horizon_steps)))
    start = np.asarray(plan.start_state)
    err0 = float(np.max(np.abs(plan.mean_states[0] - start)))
    if _fails(err0, 0.0, tol * max(1.0, float(np.max(np.abs(start))))):
        out.append(Violation("start", ids, 0, f"mean_states[0]={plan.mean_states[0].tolist()} != start_state="
                             f"{list(plan.start_state)}", err0))
    means = data.means
    for t in range(1, n + 1):
        err = float(np.max(np.abs(plan.mean_states[t] - means[t])))
        scale = max(1.0, float(np.max(np.abs(means[t]))))
        if _fails(err, 0.0, tol * scale):
            out.append(Violation("dynamics", ids, t, f"stored mean {plan.mean_states[t].tolist()} differs from "
                                 f"re-propagated {means[t].tolist()}", err))
    out.extend(_check_tracking(plan, data, params))
    u = plan.controls_n
    unorm = np.linalg.norm(u, axis=1)
    u_lim, du_lim, what = veh.u_max_n, veh.du_max_n, ""
    if data.closed is not None:  # the nominal plan leaves the feedback its margins
        u_lim -= data.closed.control_margin_n
        du_lim -= data.closed.rate_margin_n
        what = " less the feedback margin"
    for t in range(n):
        if _fails(unorm[t], u_lim, tol):
            out.append(Violation("control", ids, t, f"|u_{t}| = {unorm[t]:.9g} N > u_max{what} = {u_lim:.9g} N",
                                 float(unorm[t] - u_lim)))
    if prev is not None and n >= 1:
        d0 = float(np.linalg.norm(u[0] - prev))
        if _fails(d0, du_lim, tol):
            out.append(Violation("rate", ids, 0, f"|u_0 - u_prev| = {d0:.9g} N > du_max{what} = {du_lim:.9g} N",
                                 d0 - du_lim))
    if n >= 2:
        dnorm = np.linalg.norm(np.diff(u, axis=0), axis=1)
        for t in range(1, n):
            if _fails(dnorm[t - 1], du_lim, tol):
                out.append(Violation("rate", ids, t, f"|u_{t} - u_{t - 1}| = {dnorm[t - 1]:.9g} N > du_max{what} = "
                                     f"{du_lim:.9g} N", float(dnorm[t - 1] - du_lim)))
    vnorm = np.linalg.norm(means[:, 3:], axis=1)
    for t in range(1, n + 1):
        if _fails(vnorm[t], veh.v_max_m_s, tol):
            out.append(Violation("speed", ids, t, f"|v_{t}| = {vnorm[t]:.9g} m/s > v_max = {veh.v_max_m_s:g} m/s",
                                 float(vnorm[t] - veh.v_max_m_s)))
    half = params.airspace.half_edge_m
    pabs = np.max(np.abs(means[:, :3]), axis=1)
    for t in range(n + 1):
        if _fails(pabs[t], half, tol):
            out.append(Violation("airspace", ids, t, f"position {means[t, :3].tolist()} leaves the cube "
                                 f"|p|_inf <= {half:g} m", float(pabs[t] - half)))
    thalf = 0.5 * params.airspace.target_edge_m
    dev = _target_deviation(means[:, :3], plan.target_m)
    reached = not _fails(dev[n], thalf, tol)
    if not reached:
        out.append(Violation("target", ids, n, f"final position {means[n, :3].tolist()} is {dev[n]:.9g} m "
                             f"(inf-norm) from target {list(plan.target_m)} > {thalf:g} m", float(dev[n] - thalf)))
    rerr = np.abs(plan.radii_m - data.radii)
    for t in range(n + 1):
        if not rerr[t] <= RADII_RTOL * max(1.0, abs(data.radii[t])):
            out.append(Violation("radii", ids, t, f"stored r_{t} = {plan.radii_m[t]:.12g} m, computed "
                                 f"{data.radii[t]:.12g} m", float(rerr[t])))
    if reached and not _arrival_consistent(dev, thalf, plan.arrival_step, _atol(tol, thalf)):
        expected = _first_staying_step(dev <= thalf)
        out.append(Violation("arrival", ids, None, f"arrival_step = {plan.arrival_step}, but the mean stays in "
                             f"its target cube from step {expected}", float(plan.arrival_step) - expected))
    return out


def _check_tracking(plan: UavPlan, data: _Checked, params: Params) -> list[Violation]:
    """The plan states the run's uncertainty model, and (closed loop) the derived gain and margins."""
    ids = (plan.uav_id,)
    want = params.safety.uncertainty
    if plan.uncertainty != want:
        return [Violation("tracking", ids, None, f"plan is flown {plan.uncertainty}, the run's params say {want}",
                          math.nan)]
    if data.closed is None:
        return []
    out = []
    cl = data.closed
    gain = plan.feedback_gain
    scale = max(1.0, float(np.max(np.abs(cl.gain))))
    err = math.inf if gain is None or gain.shape != (3, 6) else float(np.max(np.abs(gain - cl.gain)))
    if not err <= GAIN_RTOL * scale:
        out.append(Violation("tracking", ids, None, f"stated feedback gain differs from the derived one by {err:.6g}",
                             err))
    for name, mine in (("control_margin_n", cl.control_margin_n), ("rate_margin_n", cl.rate_margin_n)):
        stated = float(getattr(plan, name))
        if not abs(stated - mine) <= RADII_RTOL * max(1.0, mine):
            out.append(Violation("tracking", ids, None, f"stated {name} = {stated:.9g} N, derived {mine:.9g} N",
                                 abs(stated - mine)))
    return out


def _check_pair(a: _Checked, b: _Checked, params: Params, tol: float) -> list[Violation]:
    """Sphere separation on the absolute steps both plans are in the air, each plan's row (and
    radius) taken at its own elapsed time. The reported step is plan ``a``'s row when both
    start together (the plans' common step), else the absolute step."""
    pi, pj = a.plan, b.plan
    first, last = max(a.first_abs, b.first_abs), min(a.last_abs, b.last_abs)
    if last < first:
        return []
    ra = np.arange(first - a.first_abs, last - a.first_abs + 1)
    rb = np.arange(first - b.first_abs, last - b.first_abs + 1)
    dmin = d_min_m(pi.vehicle, pj.vehicle, params)
    dist = np.linalg.norm(a.means[ra, :3] - b.means[rb, :3], axis=1)
    need = a.radii[ra] + b.radii[rb] + dmin
    bad = ~(need - dist <= tol * np.maximum(1.0, np.abs(dist)))  # NaN fails
    together = a.first_abs == b.first_abs
    out = []
    for k in np.flatnonzero(bad).tolist():
        at = int(ra[k]) if together else first + k
        when = "" if together else f" (rows {int(ra[k])} and {int(rb[k])})"
        out.append(Violation("separation", (pi.uav_id, pj.uav_id), at, f"distance {dist[k]:.9g} m < r_i + r_j "
                             f"+ d_min = {a.radii[ra[k]]:.6g} + {b.radii[rb[k]]:.6g} + {dmin:g} = {need[k]:.9g} m"
                             f"{when}", float(need[k] - dist[k])))
    return out


def _check_obstacles(data: _Checked, params: Params, tol: float) -> list[Violation]:
    """Every step t >= 1 it is in the air (t = 0 is the given start): the exact distance from
    the mean to each obstacle that binds the UAV and is active at that absolute step is at least
    r_t plus the chassis radius; a floor or a ceiling that is set is kept by as much."""
    plan, air = data.plan, params.airspace
    rows = np.arange(1, data.last_abs - data.first_abs + 1)
    if rows.size == 0:
        return []
    pos = data.means[rows, :3]
    keep = data.radii[rows] + plan.vehicle.chassis_radius_m
    out = []
    for ob in air.obstacles:
        if plan.uav_id in ob.exempt:
            continue
        active = ob.active_mask(rows + data.first_abs)
        if not active.any():
            continue
        dist = ob.signed_distance_m(pos)
        bad = active & ~(keep - dist <= tol * np.maximum(1.0, np.abs(dist)))  # NaN fails
        for k in np.flatnonzero(bad).tolist():
            t = int(rows[k])
            out.append(Violation("obstacle", (plan.uav_id,), t, f"mean {pos[k].tolist()} is {dist[k]:.9g} m from "
                                 f"obstacle {ob.id!r} ({ob.source}) at absolute step {t + data.first_abs}, "
                                 f"< r_t + d_i = {keep[k]:.9g} m", float(keep[k] - dist[k])))
    for name, limit, sign in (("floor", air.floor_m, 1.0), ("ceiling", air.ceiling_m, -1.0)):
        if limit is None:
            continue
        gap = sign * (pos[:, 2] - limit)
        for k in np.flatnonzero(~(keep - gap <= tol * np.maximum(1.0, np.abs(gap)))).tolist():
            out.append(Violation("altitude", (plan.uav_id,), int(rows[k]), f"mean altitude {pos[k, 2]:.9g} m is "
                                 f"{gap[k]:.9g} m from the {name} at {limit:g} m, < r_t + d_i = {keep[k]:.9g} m",
                                 float(keep[k] - gap[k])))
    return out


def _finite(plan: UavPlan) -> bool:
    return bool(np.all(np.isfinite(plan.controls_n)) and np.all(np.isfinite(plan.mean_states))
                and np.all(np.isfinite(plan.radii_m)))


def check_plans(
    plans: Sequence[UavPlan],
    params: Params,
    *,
    against: Sequence[UavPlan] = (),
    separation: bool = True,
    tol: float = 1e-6,
    prev_controls: Mapping[str, Sequence[float]] | None = None,
) -> list[Violation]:
    """Check plans independently of the planner; return every violation found (empty = valid).

    Parameters
    ----------
    plans : sequence of UavPlan
        Plans to check individually and pairwise.
    params : Params
        Run parameters (horizon, dt, airspace, target edge, confidence, separation, scope).
        Each plan's own ``plan.vehicle`` gives its dynamics, limits, noise and chassis radius.
    against : sequence of UavPlan
        Already committed plans; each plan of ``plans`` is checked for separation against each of
        them (they are not checked themselves, nor against each other).
    separation : bool
        Check the pairwise sphere separation ``||mu_i - mu_j|| >= r_i + r_j + d_min`` at every
        absolute step both plans are in the air: plan rows 0..T from each ``start_step``, up to
        its arrival under scope ``"until_arrival"``, ``dwell_steps`` after it under ``"dwell"``
        (:func:`last_in_air_step`); each plan's mean and radius at its own elapsed time.
    tol : float
        Absolute tolerance, scaled by ``max(1, |bound|)``. Radii use a 1e-6 relative tolerance.
    prev_controls : mapping uav id -> 3 floats, optional
        Previous control of each UAV; when ``params.planning.first_control ==
        "rate_from_previous"``, ``|u_0 - prev| <= du_max`` is checked for the ids present.

    Returns
    -------
    list of Violation
        Kinds as in :data:`KINDS`; each lists its UAV id(s) and step.
    """
    out: list[Violation] = []
    ok: list[_Checked] = []
    seen: set[str] = set()
    for plan in plans:
        if plan.uav_id in seen:
            out.append(Violation("duplicate", (plan.uav_id,), None, "UAV id appears twice among the plans", math.nan))
        seen.add(plan.uav_id)
        if not _finite(plan):
            out.append(Violation("finite", (plan.uav_id,), None, "controls, mean states or radii hold NaN/inf",
                                 math.nan))
            continue
        data = _Checked(plan, params, tol)
        prev = None
        if params.planning.first_control == "rate_from_previous" and prev_controls is not None:
            if plan.uav_id in prev_controls and prev_controls[plan.uav_id] is not None:
                prev = np.asarray(prev_controls[plan.uav_id], dtype=float).reshape(3)
        out.extend(_check_one(plan, data, params, prev, tol))
        out.extend(_check_obstacles(data, params, tol))
        ok.append(data)
    if not separation:
        return out
    for a_idx in range(len(ok)):
        for b_idx in range(a_idx + 1, len(ok)):
            out.extend(_check_pair(ok[a_idx], ok[b_idx], params, tol))
    others: list[_Checked] = []
    for plan in against:
        if plan.uav_id in seen:
            out.append(Violation("duplicate", (plan.uav_id,), None, "UAV id is both checked and committed", math.nan))
        if _finite(plan):
            others.append(_Checked(plan, params, tol))
        else:
            out.append(Violation("finite", (plan.uav_id,), None, "committed plan holds NaN/inf", math.nan))
    for a in ok:
        for b in others:
            out.extend(_check_pair(a, b, params, tol))
    return out


def checked_params(params: Params) -> dict[str, object]:
    """What of ``params`` the checks of this module read, by ``section.field``: the airspace, the
    time grid, the first control's rule, the safety model (``dwell_steps`` under scope ``dwell``)
    and, under closed loop, the feedback of :class:`~atm4d.common.params.Tracking`. (Each plan
    carries its own vehicle; a registry checks those.) A plan file checked "against a scenario"
    means these values are the scenario's (:func:`params_differences`)."""
    a, pl, sf = params.airspace, params.planning, params.safety
    out: dict[str, object] = {
        "airspace.edge_m": a.edge_m, "airspace.target_edge_m": a.target_edge_m,
        "planning.dt_s": pl.dt_s, "planning.horizon_steps": pl.horizon_steps,
        "planning.first_control": pl.first_control,
        "safety.confidence": sf.confidence, "safety.separation_m": sf.separation_m, "safety.scope": sf.scope,
        "safety.uncertainty": sf.uncertainty,
    }
    if sf.scope == "dwell":
        out["safety.dwell_steps"] = sf.dwell_steps
    for name in ("floor_m", "ceiling_m"):
        if getattr(a, name) is not None:
            out[f"airspace.{name}"] = getattr(a, name)
    if a.obstacles:
        out["airspace.obstacles"] = a.obstacles
    if sf.uncertainty == "closed_loop":
        out.update({f"tracking.{f.name}": getattr(params.tracking, f.name) for f in fields(params.tracking)})
    return out


def params_differences(mine: Params, theirs: Params) -> list[tuple[str, object, object]]:
    """``(field, mine, theirs)`` for every field of :func:`checked_params` on which the two differ."""
    a, b = checked_params(mine), checked_params(theirs)
    return [(k, a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def validate_run(run: RunResult, tol: float = 1e-6, registry: Registry | None = None) -> list[Violation]:
    """Check all admitted plans of a run (individually and pairwise) with :func:`check_plans`.

    Also reports (kind ``"request"``) admitted outcomes without a plan and plans whose id, start,
    target or vehicle differ from their request (a request without vehicle uses
    ``params.vehicle``). Previous controls are taken from the requests.

    For ``run.choice.variant == "bound"`` separation is **not** checked: the Bound variant uses the
    polyhedron inscribed in the separation sphere, so its plans are a performance bound (a lower
    bound on flying time), not safe plans, and are expected to violate the sphere separation.

    With a ``registry`` (:class:`~atm4d.common.registry.Registry`, e.g. the scenario's), every
    admitted UAV must be registered and fly its registered vehicle (kind ``"registry"``): a plan
    file whose vehicles were declared by the UAVs themselves does not pass.
    """
    params: Params = run.params  # type: ignore[assignment]
    out: list[Violation] = []
    plans: list[UavPlan] = []
    prev: dict[str, Sequence[float]] = {}
    for o in run.admitted:
        req = o.request
        if o.plan is None:
            out.append(Violation("request", (req.uav_id,), None, "admitted without a plan", math.nan))
            continue
        p = o.plan
        expected_vehicle = req.vehicle if req.vehicle is not None else params.vehicle
        problems = []
        if p.uav_id != req.uav_id:
            problems.append(f"plan id {p.uav_id!r} != request id {req.uav_id!r}")
        if tuple(p.start_state) != tuple(req.start_state):
            problems.append("start_state differs from the request")
        if tuple(p.target_m) != tuple(req.target_m):
            problems.append("target differs from the request")
        if p.vehicle != expected_vehicle:
            problems.append("vehicle differs from the request's")
        latest = req.start_step if req.latest_step is None else req.latest_step
        if not req.start_step <= p.start_step <= latest:
            problems.append(f"departs at step {p.start_step}, outside the requested window "
                            f"[{req.start_step}, {latest}]")
        for msg in problems:
            out.append(Violation("request", (req.uav_id,), None, msg, math.nan))
        if registry is not None:
            if req.uav_id not in registry:
                out.append(Violation("registry", (req.uav_id,), None, "not a registered uav id", math.nan))
            elif p.vehicle != registry.vehicle(req.uav_id):
                out.append(Violation("registry", (req.uav_id,), None,
                                     registry.mismatch(req.uav_id, p.vehicle, params.vehicle), math.nan))
        plans.append(p)
        if req.prev_control_n is not None:
            prev[p.uav_id] = req.prev_control_n
    out.extend(check_plans(plans, params, separation=run.choice.variant != "bound", tol=tol, prev_controls=prev))
    out.extend(_check_pads(run))
    return out


def _check_pads(run: RunResult) -> list[Violation]:
    """The vertiports' occupancy over the admitted plans (each request's window start, its
    plan's departure and landing): kind ``"vertiport"`` at every step a pad is over-full."""
    if not run.vertiports:
        return []
    uses = [u for o in run.admitted if o.plan is not None for u in plan_uses(o.request, o.plan, run.vertiports)]
    return [Violation("vertiport", e.holders, e.step, str(e), float(len(e.holders) - e.capacity))
            for e in overfull(uses, run.vertiports)]
