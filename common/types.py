"""Value types shared by the planner, the network protocol and the plan file."""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field

import numpy as np

from atm4d.common.errors import ConfigError
from atm4d.common.params import UNCERTAINTIES, Vehicle

MAX_ID_LEN = 64


def check_uav_id(uav_id: object) -> str:
    """UAV ids are short printable strings usable inside a Zenoh key expression."""
    if not isinstance(uav_id, str) or not 1 <= len(uav_id) <= MAX_ID_LEN:
        raise ConfigError(f"uav id must be a string of 1..{MAX_ID_LEN} characters, got {uav_id!r}")
    if not all(c.isalnum() or c in "-_." for c in uav_id):
        raise ConfigError(f"uav id may hold only letters, digits, '-', '_' and '.', got {uav_id!r}")
    return uav_id


MAX_STEP = 1 << 31  # absolute steps of the airspace clock (also the wire's bound)


def check_step(step: object, what: str) -> int:
    """An absolute step of the airspace clock: an int in [0, MAX_STEP)."""
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or not 0 <= int(step) < MAX_STEP:
        raise ConfigError(f"{what} must be an int in [0, {MAX_STEP}), got {step!r}")
    return int(step)


def _vec(values: object, n: int, what: str) -> tuple[float, ...]:
    try:
        arr = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be {n} numbers, got {values!r}") from None
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{what} must be {n} finite numbers, got {values!r}")
    return tuple(float(x) for x in arr)


def _frozen(arr: np.ndarray) -> np.ndarray:
    out = np.array(arr, dtype=float, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class UavRequest:
    """A UAV's request for access: where it is, where it goes, and (optionally) its own model."""

    uav_id: str
    start_state: tuple[float, ...]  # p (m), v (m/s)
    target_m: tuple[float, ...]
    vehicle: Vehicle | None = None  # None: the run's default vehicle
    prev_control_n: tuple[float, ...] | None = None  # for Planning.first_control="rate_from_previous"
    # departure on the airspace clock: the plan's row 0 is the absolute step start_step (the
    # earliest departure); with latest_step set, any later slot up to it is acceptable too
    start_step: int = 0
    latest_step: int | None = None

    def __post_init__(self) -> None:
        check_uav_id(self.uav_id)
        object.__setattr__(self, "start_step", check_step(self.start_step, "start_step"))
        if self.latest_step is not None:
            object.__setattr__(self, "latest_step", check_step(self.latest_step, "latest_step"))
            if self.latest_step < self.start_step:
                raise ConfigError(f"uav {self.uav_id}: latest_step {self.latest_step} is before the earliest "
                                  f"departure {self.start_step}")
        object.__setattr__(self, "start_state", _vec(self.start_state, 6, "start_state"))
        object.__setattr__(self, "target_m", _vec(self.target_m, 3, "target_m"))
        if self.prev_control_n is not None:
            object.__setattr__(self, "prev_control_n", _vec(self.prev_control_n, 3, "prev_control_n"))
        if self.vehicle is not None and not isinstance(self.vehicle, Vehicle):
            raise ConfigError("vehicle must be a Vehicle or None")

    @property
    def last_departure_step(self) -> int:
        """The latest acceptable departure step (start_step when the request has no window)."""
        return self.start_step if self.latest_step is None else self.latest_step

    def off_clock(self) -> "UavRequest":
        """This request departing at step 0 without a window: what depends on the request alone
        (its obstacle-free optimum, its reach) is the same for every slot, so caches key on it."""
        if self.start_step == 0 and self.latest_step is None:
            return self
        return dataclasses.replace(self, start_step=0, latest_step=None)


@dataclass(frozen=True)
class UavPlan:
    """A UAV's planned open-loop controls and the resulting mean trajectory with safety radii."""

    uav_id: str
    vehicle: Vehicle
    start_state: tuple[float, ...]
    target_m: tuple[float, ...]
    controls_n: np.ndarray  # (T, 3)
    mean_states: np.ndarray  # (T+1, 6), row 0 = start
    radii_m: np.ndarray  # (T+1,)
    arrival_step: int  # local: steps after start_step
    start_step: int = 0  # absolute step of the airspace clock at which row 0 is
    # how the plan is flown (Safety.uncertainty): "closed_loop" tracks the means with
    # u = u_bar + sat(-K e) and plans ||u_bar|| <= u_max - control_margin_n,
    # ||u_bar_t - u_bar_{t-1}|| <= du_max - rate_margin_n (docs/closed-loop.md)
    uncertainty: str = "open_loop"
    feedback_gain: np.ndarray | None = None  # (3, 6) K, closed loop only
    control_margin_n: float = 0.0
    rate_margin_n: float = 0.0

    def __post_init__(self) -> None:
        check_uav_id(self.uav_id)
        object.__setattr__(self, "start_step", check_step(self.start_step, "start_step"))
        object.__setattr__(self, "start_state", _vec(self.start_state, 6, "start_state"))
        object.__setattr__(self, "target_m", _vec(self.target_m, 3, "target_m"))
        for name in ("controls_n", "mean_states", "radii_m"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        self._check_tracking()
        t = self.controls_n.shape[0]
        if self.controls_n.shape != (t, 3) or self.mean_states.shape != (t + 1, 6) or self.radii_m.shape != (t + 1,):
            raise ConfigError(
                f"plan {self.uav_id}: shapes controls {self.controls_n.shape}, means {self.mean_states.shape}, "
                f"radii {self.radii_m.shape} do not fit one horizon"
            )

    def _check_tracking(self) -> None:
        if self.uncertainty not in UNCERTAINTIES:
            raise ConfigError(f"plan {self.uav_id}: uncertainty must be one of {UNCERTAINTIES}, got {self.uncertainty!r}")
        closed = self.uncertainty == "closed_loop"
        if closed != (self.feedback_gain is not None):
            raise ConfigError(f"plan {self.uav_id}: a feedback gain is given iff the plan is flown closed loop")
        if closed:
            gain = _frozen(self.feedback_gain)
            if gain.shape != (3, 6) or not np.all(np.isfinite(gain)):
                raise ConfigError(f"plan {self.uav_id}: feedback_gain must be 3 x 6 finite numbers")
            object.__setattr__(self, "feedback_gain", gain)
        for name in ("control_margin_n", "rate_margin_n"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"plan {self.uav_id}: {name} must be a finite number >= 0, got {v!r}")
            if not closed and v != 0:
                raise ConfigError(f"plan {self.uav_id}: {name} must be 0 for an open-loop plan")
            object.__setattr__(self, name, float(v))

    @property
    def horizon_steps(self) -> int:
        return int(self.controls_n.shape[0])

    @property
    def positions_m(self) -> np.ndarray:
        return self.mean_states[:, :3]


class SolveStatus(str, enum.Enum):
    """Our own solver outcome; raw solver strings never leave the adapter."""

    OPTIMAL = "optimal"
    FEASIBLE = "feasible"  # a plan, optimality not proven (gap > 0)
    INFEASIBLE = "infeasible"
    TIME_LIMIT = "time_limit"  # no plan found within the time limit
    ERROR = "error"

    @property
    def has_plan(self) -> bool:
        return self in (SolveStatus.OPTIMAL, SolveStatus.FEASIBLE)


@dataclass(frozen=True)
class SolveResult:
    """Outcome of one solve: status, bounds and statistics, and the plans when there are any."""

    status: SolveStatus
    objective: float = math.nan
    dual_bound: float = math.nan
    gap: float = math.nan
    solve_time_s: float = 0.0
    nodes: int = 0
    plans: tuple[UavPlan, ...] = field(default_factory=tuple)
    message: str = ""
    n_binaries: int = 0
    n_constraints: int = 0


@dataclass(frozen=True)
class UavOutcome:
    """What happened to one UAV's request in a run."""

    request: UavRequest
    admitted: bool
    plan: UavPlan | None = None  # set when admitted
    reason: str = ""  # set when rejected ("infeasible", "time_limit", "start conflict", ...)
    solve_time_s: float = 0.0  # time of the solve(s) that decided this request
    reason_code: str = ""  # set when rejected and diagnosed: one of atm4d.common.choices.REASONS
    solve_status: str = ""  # how the deciding solve ended (a SolveStatus value; "" if not known)
    solve_gap: float = math.nan  # its relative optimality gap (0 when proven optimal)


@dataclass(frozen=True)
class RunResult:
    """A whole planning run: the parameters, how it was planned, and every UAV's outcome.

    ``order`` lists UAV ids in planning order. ``outcomes`` follows that order.
    """

    params: "object"  # atm4d.common.params.Params (kept loose to avoid an import cycle in type hints)
    mode: str  # one of atm4d.common.choices.MODES
    variant: str  # one of atm4d.common.choices.VARIANTS
    polyhedron: str  # one of atm4d.common.choices.POLYHEDRA
    order: tuple[str, ...]
    outcomes: tuple[UavOutcome, ...]
    formulation: str = "fast"  # one of atm4d.common.choices.FORMULATIONS
    wall_time_s: float = 0.0

    @property
    def admitted(self) -> tuple[UavOutcome, ...]:
        return tuple(o for o in self.outcomes if o.admitted)

    @property
    def aggregate_flying_time_s(self) -> float:
        dt = self.params.planning.dt_s  # type: ignore[attr-defined]
        return float(sum(o.plan.arrival_step * dt for o in self.admitted if o.plan is not None))
