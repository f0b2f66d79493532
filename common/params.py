"""Frozen, validated parameter sets of the planner (defaults = Vitale et al. 2022, Section 6.1).

Units are part of every field name. Each dataclass checks its fields on construction and raises
:class:`~atm4d.common.errors.ConfigError` naming the offending field.

The paper is ambiguous in four places; each is an explicit field here, never a hidden choice:

* ``Vehicle.noise_reading`` -- whether the entries of Sigma_alpha are variances (``"variance"``,
  default: the paper calls Sigma_alpha a covariance matrix) or standard deviations (``"std"``;
  the paper writes their unit as m/s^2).
* ``Safety.scope`` -- separation enforced over the whole horizon (``"horizon"``, default) or only
  while both UAVs are still flying, i.e. up to the arrival step of the earlier one, after which
  it leaves the airspace (``"until_arrival"``). A third value, not one of the paper's readings,
  serves the shared airspace clock: ``"dwell"`` -- a plan constrains others until
  ``Safety.dwell_steps`` steps after its arrival, then the UAV has left (``"until_arrival"`` is
  ``"dwell"`` with ``dwell_steps = 0``).
* ``Planning.first_control`` -- the first control step is free (``"free"``, default: the paper
  states no bound) or bound by Delta-u relative to the UAV's previous control
  (``"rate_from_previous"``, needs ``UavRequest.prev_control_n``).
* ``Safety.uncertainty`` -- not an ambiguity of the paper but a step beyond it: ``"open_loop"``
  (default, the paper: each UAV applies its planned forces blindly and Xi_t grows as Eq. 3) or
  ``"closed_loop"`` (it tracks its plan with the feedback u_t = u_bar_t + sat(-K (x_t - x_bar_t))
  of :class:`Tracking`, and Xi_t follows the closed-loop Lyapunov recursion; docs/closed-loop.md).
* ``Tracking.rate_limit`` -- whether Delta-u binds only the planned forces (``"planned"``,
  default: the paper puts it on the planned forces) or the applied ones (``"applied"``).
* ``Planning.arrival`` -- how the binaries b_t of Eq. 17c-d define flying time. ``"stay"``
  (default) adds b_t >= b_{t+1}: once in its target cube a UAV stays, so sum_t b_t + 1 is the
  arrival step. ``"literal"`` is Eq. 17 as printed: the objective counts steps outside the
  target, and a UAV may pass through its target and come back.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from atm4d.common.choices import (ARRIVALS, BUDGETS, FIRST_CONTROLS, NOISE_READINGS, RATE_LIMITS, SCOPES, TIE_BREAKS,
                                  UNCERTAINTIES)
from atm4d.common.errors import ConfigError
from atm4d.common.obstacles import Obstacle, obstacle_from_dict


@dataclass(frozen=True)
class FieldDoc:
    """What one parameter field means, for the parameter reference: its unit (``""`` for a pure
    number or a choice), a sentence, and for a choice its allowed values (the first the default)."""

    unit: str
    meaning: str
    choices: tuple[str, ...] = ()


def _param(default: Any, unit: str, meaning: str, choices: tuple[str, ...] = ()) -> Any:
    """A field with its default and its :class:`FieldDoc` (in the field's metadata)."""
    return field(default=default, metadata={"doc": FieldDoc(unit, meaning, choices)})


def field_doc(f: "dataclasses.Field[Any]") -> FieldDoc:
    """The :class:`FieldDoc` of a field of a parameter section."""
    return f.metadata["doc"]


def _positive(obj: Any, name: str, allow_zero: bool = False) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{type(obj).__name__}.{name} must be a finite number, got {value!r}")
    if value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{type(obj).__name__}.{name} must be {bound}, got {value!r}")


def _choice(obj: Any, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(obj, name)
    if value not in choices:
        raise ConfigError(f"{type(obj).__name__}.{name} must be one of {choices}, got {value!r}")


def _probability(obj: Any, name: str) -> None:
    c = getattr(obj, name)
    if isinstance(c, bool) or not isinstance(c, (int, float)) or not 0.0 < c < 1.0:
        raise ConfigError(f"{type(obj).__name__}.{name} must be in (0, 1), got {c!r}")


@dataclass(frozen=True)
class Airspace:
    """The flying zone: a cube of edge ``edge_m`` centred at the origin, and target cube size.

    A floor and a ceiling (``floor_m``, ``ceiling_m``; none: the cube's faces) cut it
    vertically; the static ``obstacles`` (:class:`~atm4d.common.obstacles.Obstacle`: buildings,
    and the geofences that constrain) lie in it. A UAV's mean keeps ``r_t`` plus its chassis from
    a floor, a ceiling and every obstacle at every step it is airborne."""

    edge_m: float = _param(30.0, "m", "edge l of the cubic flying zone, centred at the origin (|coordinate| <= l/2)")
    target_edge_m: float = _param(2.0, "m", "edge of the cube around each target that counts as arrived (Eq. 17c-d)")
    floor_m: float | None = _param(None, "m", "lowest altitude z of the flying zone, kept by r_t plus the chassis "
                                   "(none: -l/2, the cube's face, kept by the mean itself)")
    ceiling_m: float | None = _param(None, "m", "highest altitude z of the flying zone, kept by r_t plus the chassis "
                                     "(none: +l/2, the cube's face, kept by the mean itself)")
    obstacles: tuple[Obstacle, ...] = _param((), "", "the static obstacles: a scenario's [[obstacle]] tables and the "
                                             "constraining windows of its [[zone]] tables (not a --set value)")

    def __post_init__(self) -> None:
        _positive(self, "edge_m")
        _positive(self, "target_edge_m")
        half = self.half_edge_m
        for name in ("floor_m", "ceiling_m"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not -half <= value <= half:
                raise ConfigError(f"Airspace.{name} must be a number in [-l/2, l/2] = [{-half:g}, {half:g}], "
                                  f"got {value!r}")
            object.__setattr__(self, name, float(value))
        if not self.z_floor_m < self.z_ceiling_m:
            raise ConfigError(f"Airspace.floor_m ({self.z_floor_m:g}) must be below ceiling_m ({self.z_ceiling_m:g})")
        obs = self.obstacles
        if isinstance(obs, (str, bytes, dict)) or not hasattr(obs, "__iter__"):
            raise ConfigError(f"Airspace.obstacles must be a list of obstacles, got {type(obs).__name__}")
        parsed = tuple(obstacle_from_dict(o, f"Airspace.obstacles[{k}]") for k, o in enumerate(obs))
        ids = [o.id for o in parsed]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ConfigError(f"Airspace.obstacles: duplicate obstacle id(s) {dup}")
        object.__setattr__(self, "obstacles", parsed)

    @property
    def half_edge_m(self) -> float:
        return 0.5 * self.edge_m

    @property
    def z_floor_m(self) -> float:
        """The floor's altitude (the cube's lower face when none is set)."""
        return -self.half_edge_m if self.floor_m is None else self.floor_m

    @property
    def z_ceiling_m(self) -> float:
        return self.half_edge_m if self.ceiling_m is None else self.ceiling_m

    def binding(self, uav_id: str) -> tuple[Obstacle, ...]:
        """The obstacles that constrain UAV ``uav_id`` (at the steps each is active)."""
        return tuple(o for o in self.obstacles if o.binds(uav_id))

    def to_dict(self) -> dict[str, Any]:
        """The section as plain JSON; a floor, a ceiling or obstacles only when set (a file of an
        empty cube stays what it was before they existed)."""
        out: dict[str, Any] = {"edge_m": self.edge_m, "target_edge_m": self.target_edge_m}
        for name in ("floor_m", "ceiling_m"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        if self.obstacles:
            out["obstacles"] = [o.to_dict() for o in self.obstacles]
        return out


@dataclass(frozen=True)
class Vehicle:
    """One UAV's physical model, noise and limits (Eq. 1-2, 8f-8h). UAVs may differ."""

    mass_kg: float = _param(3.0, "kg", "mass m: a force u changes the velocity by u dt / m per step (Eq. 1)")
    air_resistance: float = _param(0.8, "", "eta in [0, 1): the velocity keeps phi = 1 - eta of itself each step (Eq. 1)")
    sigma_alpha_m_s2: tuple[float, float, float] = _param(
        (0.1, 0.1, 0.1), "m/s^2", "diagonal of Sigma_alpha, the acceleration noise per axis (read as noise_reading says)")
    noise_reading: str = _param(NOISE_READINGS[0], "", "whether the entries of sigma_alpha_m_s2 are variances or standard "
                                "deviations (the paper is ambiguous)", NOISE_READINGS)
    chassis_radius_m: float = _param(0.0, "m", "d_i, barycentre-to-chassis distance: d_min = d_i + d_j + s")
    u_max_n: float = _param(10.0, "N", "largest control force |u_t|")
    du_max_n: float = _param(1.0, "N", "largest change of the control force between steps, Delta-u")
    v_max_m_s: float = _param(14.0, "m/s", "largest speed |v_t|")

    def __post_init__(self) -> None:
        _positive(self, "mass_kg")
        _positive(self, "u_max_n")
        _positive(self, "du_max_n")
        _positive(self, "v_max_m_s")
        _positive(self, "chassis_radius_m", allow_zero=True)
        eta = self.air_resistance
        if isinstance(eta, bool) or not isinstance(eta, (int, float)) or not 0.0 <= eta < 1.0:
            raise ConfigError(f"Vehicle.air_resistance must be in [0, 1), got {eta!r}")
        try:
            sig = tuple(self.sigma_alpha_m_s2)
        except TypeError:
            raise ConfigError(f"Vehicle.sigma_alpha_m_s2 needs 3 entries, got {self.sigma_alpha_m_s2!r}") from None
        if len(sig) != 3:
            raise ConfigError(f"Vehicle.sigma_alpha_m_s2 needs 3 entries, got {len(sig)}")
        for s in sig:
            if isinstance(s, bool) or not isinstance(s, (int, float)) or not math.isfinite(s) or s < 0:
                raise ConfigError(f"Vehicle.sigma_alpha_m_s2 entries must be finite and >= 0, got {sig!r}")
        object.__setattr__(self, "sigma_alpha_m_s2", tuple(float(s) for s in sig))
        _choice(self, "noise_reading", NOISE_READINGS)

    @property
    def phi(self) -> float:
        return 1.0 - self.air_resistance

    @property
    def noise_variances_m2_s4(self) -> tuple[float, float, float]:
        """Diagonal of Sigma_alpha as variances, whichever reading the entries use."""
        if self.noise_reading == "variance":
            return self.sigma_alpha_m_s2
        return tuple(s * s for s in self.sigma_alpha_m_s2)  # type: ignore[return-value]


@dataclass(frozen=True)
class Safety:
    """Collision-probability bound and separation (Eq. 5-7): d_min = d_i + d_j + s."""

    confidence: float = _param(0.99999, "", "1 - eps: each UAV lies in its safety sphere r_t with this probability; "
                               "a pair may collide with probability at most 2 eps per step (Eq. 5-7)")
    separation_m: float = _param(2.0, "m", "s, the inter-UAV safe distance: d_min = d_i + d_j + s")
    scope: str = _param(SCOPES[0], "", "when separation is enforced: the whole horizon, only while both fly, or "
                        "until dwell_steps after arrival", SCOPES)
    dwell_steps: int = _param(0, "steps", "scope dwell: steps a UAV stays in its target cube after arrival")
    uncertainty: str = _param(UNCERTAINTIES[0], "", "open_loop: planned forces applied blindly (Eq. 3, the paper); "
                              "closed_loop: tracked with the feedback of [tracking]", UNCERTAINTIES)

    def __post_init__(self) -> None:
        _probability(self, "confidence")
        _positive(self, "separation_m", allow_zero=True)
        _choice(self, "scope", SCOPES)
        d = self.dwell_steps
        if isinstance(d, bool) or not isinstance(d, int) or d < 0:
            raise ConfigError(f"Safety.dwell_steps must be an int >= 0, got {d!r}")
        _choice(self, "uncertainty", UNCERTAINTIES)

    @property
    def epsilon(self) -> float:
        return 1.0 - self.confidence


@dataclass(frozen=True)
class Tracking:
    """The feedback a UAV flies with under ``Safety.uncertainty = "closed_loop"`` (unused otherwise).

    The gain K (3 x 6, u = u_bar - K (x - x_bar) before saturation: the sign of LQR) is ``gain`` when given,
    else the discrete LQR gain of Eq. 2 with the state weights ``q_position`` (per position axis,
    1/m^2), ``q_velocity`` (per velocity axis, s^2/m^2) and the force weight ``r_force`` (1/N^2).
    ``margin_confidence`` is the probability 1 - delta with which the feedback must fit, at each
    step, into the margin taken off u_max (and off Delta-u under ``rate_limit = "applied"``).
    ``rate_limit`` says what Delta-u binds: the planned forces only (``"planned"``) or the
    applied ones (``"applied"``); under ``"applied"`` at most ``rate_share_max`` of Delta-u is
    reserved for the feedback's increments, which are clipped at flight time when they need more.
    """

    q_position: float = _param(1.0, "1/m^2", "LQR state weight per position axis")
    q_velocity: float = _param(1.0, "s^2/m^2", "LQR state weight per velocity axis")
    r_force: float = _param(1.0, "1/N^2", "LQR force weight")
    gain: tuple[tuple[float, ...], ...] | None = _param(
        None, "N/m, N s/m", "the gain K, 3 rows of 6 (position then velocity columns); none: the LQR gain of the weights")
    margin_confidence: float = _param(0.99999, "", "1 - delta: the probability with which the feedback fits, at each "
                                      "step, into the margin taken off u_max")
    rate_limit: str = _param(RATE_LIMITS[0], "", "what Delta-u binds: the planned forces only, or the applied ones",
                             RATE_LIMITS)
    rate_share_max: float = _param(0.5, "", "rate_limit applied: the largest share of Delta-u reserved for the "
                                   "feedback's increments, in (0, 1)")

    def __post_init__(self) -> None:
        _positive(self, "q_position", allow_zero=True)
        _positive(self, "q_velocity", allow_zero=True)
        _positive(self, "r_force")
        _probability(self, "margin_confidence")
        _choice(self, "rate_limit", RATE_LIMITS)
        _positive(self, "rate_share_max")
        if self.rate_share_max >= 1.0:
            raise ConfigError(f"Tracking.rate_share_max must be < 1, got {self.rate_share_max!r}")
        if self.gain is not None:
            object.__setattr__(self, "gain", _gain_3x6(self.gain))


def _gain_3x6(value: Any) -> tuple[tuple[float, ...], ...]:
    bad = ConfigError(f"Tracking.gain must be 3 rows of 6 finite numbers (N/m, N s/m), got {value!r}")
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 3:
        raise bad
    rows = []
    for row in value:
        if isinstance(row, (str, bytes)) or not hasattr(row, "__len__") or len(row) != 6:
            raise bad
        for x in row:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise bad
        rows.append(tuple(float(x) for x in row))
    return tuple(rows)


@dataclass(frozen=True)
class Planning:
    """Discretisation, horizon and solve options."""

    dt_s: float = _param(1.0, "s", "length of one step")
    horizon_steps: int = _param(20, "steps", "T, the planning horizon, in [1, 1000]")
    first_control: str = _param(FIRST_CONTROLS[0], "", "whether Delta-u binds the first control against the UAV's previous "
                                "one (rate_from_previous needs prev_control_n)", FIRST_CONTROLS)
    arrival: str = _param(ARRIVALS[0], "", "stay: once in its target cube a UAV stays (b_t >= b_t+1); literal: Eq. 17 "
                          "as printed", ARRIVALS)
    budget: str = _param(BUDGETS[0], "", "what bounds each planning call: work (SCIP's LP iterations and nodes, "
                         "IPOPT's iterations: the same answer on any machine) or time (time_limit_s of the wall "
                         "clock; the default of the live service, nm --live)", BUDGETS)
    time_limit_s: float = _param(60.0, "s", "budget time: the wall-clock limit of each planning call")
    work_lp_iterations: int = _param(300_000, "LP iterations", "budget work: the LP iterations of each planning call "
                                     "(one UAV's plan, one joint plan), shared among its SCIP solves")
    work_nodes: int = _param(200_000, "nodes", "budget work: the branch-and-bound nodes of each SCIP solve")
    work_nlp_iterations: int = _param(500, "iterations", "budget work: the IPOPT iterations of each local NLP")
    work_cap_s: float = _param(600.0, "s", "budget work: the wall-clock safety cap of each SCIP solve and NLP; a "
                               "result it stopped is marked not deterministic, with the reason")
    tie_break: str = _param(TIE_BREAKS[0], "", "which plan among one UAV's plans with the optimal arrival: none: the "
                            "one SCIP finds first; energy: least L1 norm of the forces; free: least L1 distance "
                            "from its obstacle-free plan (a second solve with the arrival fixed, under the same "
                            "limits; docs/tie-break.md)", TIE_BREAKS)
    latency_steps: int = _param(1, "steps", "live airspace on the simulated clock: the planning latency declared "
                                "in steps; a request granted at step s departs at s + latency_steps at the earliest "
                                "(the wall clock's live service uses its lead instead)")

    def __post_init__(self) -> None:
        _positive(self, "dt_s")
        _positive(self, "time_limit_s")
        n = self.latency_steps
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 1000:
            raise ConfigError(f"Planning.latency_steps must be an int in [1, 1000], got {n!r}")
        _choice(self, "budget", BUDGETS)
        for name in ("work_lp_iterations", "work_nodes", "work_nlp_iterations"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"Planning.{name} must be an int >= 1, got {v!r}")
        _positive(self, "work_cap_s")
        h = self.horizon_steps
        if isinstance(h, bool) or not isinstance(h, int) or not 1 <= h <= 1000:
            raise ConfigError(f"Planning.horizon_steps must be an int in [1, 1000], got {h!r}")
        _choice(self, "first_control", FIRST_CONTROLS)
        _choice(self, "arrival", ARRIVALS)
        _choice(self, "tie_break", TIE_BREAKS)


@dataclass(frozen=True)
class Params:
    """All parameters of one planning run. ``vehicle`` is the default for UAVs that give none."""

    airspace: Airspace = field(default_factory=Airspace)
    vehicle: Vehicle = field(default_factory=Vehicle)
    safety: Safety = field(default_factory=Safety)
    planning: Planning = field(default_factory=Planning)
    tracking: Tracking = field(default_factory=Tracking)

    def __post_init__(self) -> None:
        for name, cls in SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"Params.{name} must be a {cls.__name__}")

    def to_dict(self, full: bool = False) -> dict[str, dict[str, Any]]:
        """Plain JSON-able dict, nested by section (used in plan files and messages).

        Under ``safety.uncertainty = "open_loop"`` (the paper) the tracking parameters have no
        effect, so unless ``full`` the dict leaves them and ``safety.uncertainty`` out: open-loop
        plan files, messages and reproduction keys stay what they were before closed loop existed.
        The same for ``planning.tie_break = "none"`` (the plans before the second stage existed).
        Likewise ``planning.latency_steps`` (the live airspace's simulated clock only) is left out
        at its default.
        """
        out = {}
        closed = full or self.safety.uncertainty != "open_loop"
        for name in SECTIONS:
            if name == "tracking" and not closed:
                continue
            if name == "airspace":
                out[name] = self.airspace.to_dict()
                continue
            sec = dataclasses.asdict(getattr(self, name))
            out[name] = {k: _plain(v) for k, v in sec.items()}
            if name == "safety" and not closed:
                del out[name]["uncertainty"]
            if name == "planning" and not full and self.planning.tie_break == "none":
                del out[name]["tie_break"]
            if name == "planning" and not full and self.planning.latency_steps == Planning.latency_steps:
                del out[name]["latency_steps"]  # the simulated clock's only: plan files stay what they were
        return out

    @classmethod
    def from_dict(cls, data: Any) -> "Params":
        """Inverse of :meth:`to_dict`; unknown sections or keys raise ConfigError naming them."""
        if not isinstance(data, dict):
            raise ConfigError("params must be a mapping")
        unknown = set(data) - set(SECTIONS)
        if unknown:
            raise ConfigError(f"unknown params section(s): {sorted(unknown)}")
        kwargs = {name: section_from_dict(sc, data.get(name, {}), name) for name, sc in SECTIONS.items()}
        return cls(**kwargs)

    def replace(self, **sections: Any) -> "Params":
        """Copy with some sections' fields replaced: ``p.replace(airspace={"edge_m": 60})``."""
        kwargs = {}
        for name, changes in sections.items():
            current = getattr(self, name)
            kwargs[name] = dataclasses.replace(current, **changes) if isinstance(changes, dict) else changes
        return dataclasses.replace(self, **kwargs)


#: the sections of :class:`Params`, by the name they have in scenario files and overrides
SECTIONS: dict[str, type] = {"airspace": Airspace, "vehicle": Vehicle, "safety": Safety, "planning": Planning,
                             "tracking": Tracking}


def _plain(value: Any) -> Any:
    """Tuples (also nested, as the gain) as lists for JSON."""
    return [_plain(v) for v in value] if isinstance(value, tuple) else value


def section_from_dict(cls: type, data: Any, where: str) -> Any:
    """Build one parameter dataclass from a dict, rejecting unknown keys with their names."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"unknown key(s) in {where}: {sorted(unknown)} (allowed: {sorted(names)})")
    kw = dict(data)
    if "sigma_alpha_m_s2" in kw and isinstance(kw["sigma_alpha_m_s2"], list):
        kw["sigma_alpha_m_s2"] = tuple(kw["sigma_alpha_m_s2"])
    if "gain" in kw and isinstance(kw["gain"], list):
        kw["gain"] = tuple(tuple(r) if isinstance(r, list) else r for r in kw["gain"])
    try:
        return cls(**kw)
    except TypeError as exc:  # wrong types that dataclass itself rejects
        raise ConfigError(f"{where}: {exc}") from None


def vehicle_to_dict(v: Vehicle) -> dict[str, Any]:
    d = dataclasses.asdict(v)
    d["sigma_alpha_m_s2"] = list(d["sigma_alpha_m_s2"])
    return d
