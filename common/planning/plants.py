"""Plants to fly: the planning model itself, or a nonlinear one that makes deviations happen.

The planner plans with the linear-Gaussian model of Eq. 1 (``x+ = Phi x + Gamma u + G alpha``).
A UAV can be *flown* on a different plant, so that conformance monitoring and re-planning meet
realistic deviations on purpose:

* **quadratic drag** against the air: a force ``-c |v - w| (v - w)`` (N, with ``c`` in
  N s^2/m^2), on top of the model's linear air resistance;
* a **wind field** ``w_t``: a mean wind plus gusts, a first-order Gauss-Markov process per axis
  with standard deviation ``gust_m_s`` and correlation time ``gust_tau_s`` (seeded);
* a **degraded-thrust fault**: from step ``thrust_from_step`` on, the applied force is
  ``thrust_factor`` times the commanded one.

The step map is one CasADi function of the state, the commanded force, the wind and the noise
(:func:`plant_step`), with the extra forces held over the step like the commanded one (zero-order
hold). With the nominal spec (no drag, no wind, full thrust) it *is* Eq. 1, to rounding, which
the tests check; so a plant only ever adds what its spec names.

Specs come from the scenario (a ``plant`` table per UAV) or the command line:
``--plant uav3:gust=3,drag=0.05,thrust=0.5@10,wind=2/0/0`` (:func:`parse_plant_spec`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

from atm4d.common.errors import ConfigError
from atm4d.common.params import Vehicle
from atm4d.common.planning.motion import system_matrices
from atm4d.common.types import check_uav_id


@dataclass(frozen=True)
class PlantSpec:
    """What a flown plant adds to the planning model (all zero / one: the planning model)."""

    drag_n_s2_m2: float = 0.0  # c of the quadratic drag force -c |v - w| (v - w)
    wind_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)  # mean wind
    gust_m_s: float = 0.0  # standard deviation of the gusts, per axis
    gust_tau_s: float = 5.0  # correlation time of the gusts
    thrust_factor: float = 1.0  # applied / commanded force once the fault is on
    thrust_from_step: int = 0  # the step from which the thrust is degraded

    def __post_init__(self) -> None:
        for name in ("drag_n_s2_m2", "gust_m_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"plant {name} must be a finite number >= 0, got {v!r}")
        tau = self.gust_tau_s
        if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not math.isfinite(tau) or tau <= 0:
            raise ConfigError(f"plant gust_tau_s must be > 0, got {tau!r}")
        f = self.thrust_factor
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0.0 <= f <= 1.0:
            raise ConfigError(f"plant thrust_factor must be in [0, 1], got {f!r}")
        s = self.thrust_from_step
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ConfigError(f"plant thrust_from_step must be an int >= 0, got {s!r}")
        try:
            wind = tuple(float(x) for x in self.wind_m_s)
        except (TypeError, ValueError):
            raise ConfigError(f"plant wind_m_s needs 3 numbers, got {self.wind_m_s!r}") from None
        if len(wind) != 3 or not all(math.isfinite(x) for x in wind):
            raise ConfigError(f"plant wind_m_s needs 3 finite numbers, got {self.wind_m_s!r}")
        object.__setattr__(self, "wind_m_s", wind)

    @property
    def nominal(self) -> bool:
        """True if this plant is the planning model (nothing added)."""
        return (self.drag_n_s2_m2 == 0.0 and self.gust_m_s == 0.0 and self.wind_m_s == (0.0, 0.0, 0.0)
                and self.thrust_factor == 1.0)


NOMINAL = PlantSpec()

_KEYS = {"drag": "drag_n_s2_m2", "gust": "gust_m_s", "tau": "gust_tau_s", "wind": "wind_m_s", "thrust": "thrust_factor"}
_UNITS = ("m/s", "s", "N")


def _number(text: str, what: str) -> float:
    t = text.strip()
    for unit in _UNITS:  # a unit is allowed for readability: "gust=3m/s", "tau=5s"
        if t.endswith(unit):
            t = t[: -len(unit)]
            break
    try:
        v = float(t)
    except ValueError:
        raise ConfigError(f"--plant {what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"--plant {what}: {text!r} is not finite")
    return v


def parse_plant_spec(text: str) -> tuple[str, PlantSpec]:
    """``"uav3:gust=3,drag=0.05,thrust=0.5@10,wind=2/0/0,tau=5"`` -> ``("uav3", PlantSpec(...))``.

    ``thrust=F@K``: the thrust factor F from step K on (``@K`` omitted: from the start).
    """
    uav, sep, body = str(text).partition(":")
    if not sep or not body.strip():
        raise ConfigError(f"--plant expects UAV:key=value,..., got {text!r}")
    uav = check_uav_id(uav.strip())
    kw: dict[str, Any] = {}
    for item in body.split(","):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or key not in _KEYS:
            raise ConfigError(f"--plant {uav}: {item!r}: expected one of {', '.join(_KEYS)} as key=value")
        if key == "wind":
            parts = value.split("/")
            if len(parts) != 3:
                raise ConfigError(f"--plant {uav}: wind takes three components x/y/z, got {value!r}")
            kw["wind_m_s"] = tuple(_number(p, "wind") for p in parts)
        elif key == "thrust":
            factor, at, step = value.partition("@")
            kw["thrust_factor"] = _number(factor, "thrust")
            if at:
                if not step.strip().isdigit():
                    raise ConfigError(f"--plant {uav}: thrust=F@K needs a step K >= 0, got {value!r}")
                kw["thrust_from_step"] = int(step)
        else:
            kw[_KEYS[key]] = _number(value, key)
    return uav, PlantSpec(**kw)


@lru_cache(maxsize=64)
def plant_step(vehicle: Vehicle, dt_s: float) -> Any:
    """The CasADi step ``F(x, u, w, alpha, c, thrust) -> x+`` of the flown plant.

    ``x`` state (6), ``u`` commanded force (3, N), ``w`` wind (3, m/s), ``alpha`` the model's
    acceleration noise (3, m/s^2), ``c`` the drag coefficient, ``thrust`` the thrust factor.
    The applied force is ``thrust u - c |v - w| (v - w)``, held over the step, so with ``c = 0``
    and ``thrust = 1`` this is Eq. 1.
    """
    import casadi as ca

    phi, gamma, g = system_matrices(vehicle, dt_s)
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 3)
    w = ca.SX.sym("w", 3)
    alpha = ca.SX.sym("alpha", 3)
    c = ca.SX.sym("c")
    thrust = ca.SX.sym("thrust")
    rel = x[3:] - w
    speed = ca.sqrt(ca.dot(rel, rel) + 1e-12)  # smooth at rest (|.| has no derivative at 0)
    force = thrust * u - c * speed * rel
    x_next = ca.DM(phi) @ x + ca.DM(gamma) @ force + ca.DM(g) @ alpha
    return ca.Function("plant_step", [x, u, w, alpha, c, thrust], [x_next],
                       ["x", "u", "w", "alpha", "c", "thrust"], ["x_next"])


def wind_series(spec: PlantSpec, dt_s: float, steps: int, rng: np.random.Generator) -> np.ndarray:
    """The wind ``w_t`` for ``t = 0..steps-1``, shape (steps, 3): mean plus Gauss-Markov gusts.

    ``g_{t+1} = a g_t + sqrt(1 - a^2) sigma n_t`` with ``a = exp(-dt / tau)``, started from its
    stationary law, so every ``g_t`` has standard deviation ``sigma`` per axis.
    """
    mean = np.asarray(spec.wind_m_s, dtype=float)
    if spec.gust_m_s == 0.0:
        return np.tile(mean, (steps, 1))
    a = math.exp(-dt_s / spec.gust_tau_s)
    gust = np.empty((steps, 3))
    g = rng.normal(0.0, spec.gust_m_s, 3)
    for t in range(steps):
        gust[t] = g
        g = a * g + math.sqrt(1.0 - a * a) * spec.gust_m_s * rng.normal(0.0, 1.0, 3)
    return mean + gust


def thrust_at(spec: PlantSpec, step: int) -> float:
    """The thrust factor in force at ``step``."""
    return spec.thrust_factor if step >= spec.thrust_from_step else 1.0


def fly_open_loop(x0: Sequence[float], controls_n: np.ndarray, vehicle: Vehicle, dt_s: float, spec: PlantSpec,
                  rng: np.random.Generator, *, noise: bool = True) -> np.ndarray:
    """States (T+1, 6) of the plant under a plan's forces (row 0 = ``x0``).

    The noise is the model's acceleration noise, drawn as in the agents' flights; the wind is
    drawn from the same generator after it (both seeded).
    """
    step = plant_step(vehicle, dt_s)
    u = np.asarray(controls_n, dtype=float).reshape(-1, 3)
    std = np.sqrt(np.asarray(vehicle.noise_variances_m2_s4, dtype=float))
    alphas = rng.normal(0.0, 1.0, (len(u), 3)) * std if noise else np.zeros((len(u), 3))
    winds = wind_series(spec, dt_s, len(u), rng)
    out = np.empty((len(u) + 1, 6))
    out[0] = np.asarray(x0, dtype=float)
    for t in range(len(u)):
        out[t + 1] = np.asarray(step(out[t], u[t], winds[t], alphas[t], spec.drag_n_s2_m2,
                                     thrust_at(spec, t))).reshape(6)
    return out


def fly_plan_on(plan: Any, dt_s: float, spec: PlantSpec, rng: np.random.Generator, rate_bound: bool = False) -> Any:
    """Fly ``plan`` once on the plant ``spec`` with the policy the plan states (a
    :class:`atm4d.common.planning.tracking.Flight`): open loop its forces, closed loop its forces
    plus the saturated feedback ``-K (x_t - x_bar_t)`` (:func:`~atm4d.common.planning.tracking.applied_force`).

    The thrust fault scales the applied force *after* the limits (the motors deliver less than
    commanded); the noise is drawn as in :func:`fly_open_loop`, the wind after it.
    """
    from atm4d.common.planning.tracking import Flight, applied_force

    step = plant_step(plan.vehicle, dt_s)
    u_bar = np.asarray(plan.controls_n, dtype=float).reshape(-1, 3)
    std = np.sqrt(np.asarray(plan.vehicle.noise_variances_m2_s4, dtype=float))
    alphas = rng.normal(0.0, 1.0, (len(u_bar), 3)) * std
    winds = wind_series(spec, dt_s, len(u_bar), rng)
    closed = plan.uncertainty == "closed_loop"
    x = np.array(plan.start_state, dtype=float)
    states, forces, cut, prev = [x.copy()], [], [], None
    for t in range(len(u_bar)):
        u, sat = u_bar[t], False
        if closed:
            u, s = applied_force(u_bar[t], -plan.feedback_gain @ (x - plan.mean_states[t]), prev, plan.vehicle,
                                 rate_bound)
            sat = bool(s)
        x = np.asarray(step(x, u, winds[t], alphas[t], spec.drag_n_s2_m2, thrust_at(spec, t))).reshape(6)
        prev = u
        states.append(x.copy())
        forces.append(np.array(u, dtype=float))
        cut.append(sat)
    return Flight(np.array(states), np.array(forces).reshape(len(forces), 3), np.array(cut, dtype=bool))
