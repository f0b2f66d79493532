"""Value types shared by the planner, the network protocol and the plan file."""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from atm4d.common.choices import UNCERTAINTIES, PlanChoice
from atm4d.common.errors import ConfigError
from atm4d.common.params import Vehicle

if TYPE_CHECKING:
    from atm4d.common.budget import Budget

MAX_ID_LEN = 64


def check_uav_id(uav_id: object) -> str:
    """UAV ids are short printable strings usable inside a Zenoh key expression."""
    if not isinstance(uav_id, str) or not 1 <= len(uav_id) <= MAX_ID_LEN:
        raise ConfigError(f"uav id must be a string of 1..{MAX_ID_LEN} characters, got {uav_id!r}")
    if not all(c.isalnum() or c in "-_." for c in uav_id):
        raise ConfigError(f"uav id may hold only letters, digits, '-', '_' and '.', got {uav_id!r}")
    return uav_id


MAX_STEP = 1 << 31  # absolute steps of the airspace clock (also the wire's bound)
#: a start state predicted this many steps ahead has an error no plan can bound usefully
MAX_AGE_STEPS = 10_000


def check_step(step: object, what: str) -> int:
    """An absolute step of the airspace clock: an int in [0, MAX_STEP)."""
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or not 0 <= int(step) < MAX_STEP:
        raise ConfigError(f"{what} must be an int in [0, {MAX_STEP}), got {step!r}")
    return int(step)


def check_age(age: object, what: str) -> int:
    """Steps of tracking error already in a start state: an int in [0, MAX_AGE_STEPS]."""
    if isinstance(age, bool) or not isinstance(age, (int, np.integer)) or not 0 <= int(age) <= MAX_AGE_STEPS:
        raise ConfigError(f"{what} must be an int in [0, {MAX_AGE_STEPS}], got {age!r}")
    return int(age)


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
    # the start state is a prediction whose error is that of a UAV which has flown its policy
    # this many steps from an exactly known state (a re-plan in flight; 0: the start is exact),
    # so the plan's radii are r_{age + t} instead of r_t
    start_age_steps: int = 0

    def __post_init__(self) -> None:
        check_uav_id(self.uav_id)
        object.__setattr__(self, "start_step", check_step(self.start_step, "start_step"))
        object.__setattr__(self, "start_age_steps", check_age(self.start_age_steps, "start_age_steps"))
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
    uncertainty: str = UNCERTAINTIES[0]
    feedback_gain: np.ndarray | None = None  # (3, 6) K, closed loop only
    control_margin_n: float = 0.0
    rate_margin_n: float = 0.0
    start_age_steps: int = 0  # as UavRequest.start_age_steps: its radii (and margins) are r_{age + t}

    def __post_init__(self) -> None:
        check_uav_id(self.uav_id)
        object.__setattr__(self, "start_step", check_step(self.start_step, "start_step"))
        object.__setattr__(self, "start_age_steps", check_age(self.start_age_steps, "start_age_steps"))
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
    """How a solve -- or a planning call of several -- ended: our own outcome vocabulary (the
    adapter maps every SCIP status to it: ``solver.STATUS_MAP``; raw solver strings never leave
    it). Whether a plan was found besides is the result's own field
    (:attr:`SolveResult.has_plan`): a stopped solve may hold a plan, with a gap."""

    OPTIMAL = "optimal"  # proven optimal (with its plan)
    INFEASIBLE = "infeasible"  # proven: no plan exists
    TIME_LIMIT = "time_limit"  # stopped at the time limit, before a proof
    WORK_LIMIT = "work_limit"  # stopped at a limit of the solver's work (nodes, gap, solutions, memory, ...)
    INTERRUPTED = "interrupted"  # stopped by an interrupt (SIGINT, or the solve asked to stop)
    ERROR = "error"  # the solver failed, or its plan failed the independent validator

    @property
    def decided(self) -> bool:
        """Ended with a proof: the same answer however long it had run."""
        return self in (SolveStatus.OPTIMAL, SolveStatus.INFEASIBLE)

    @property
    def stopped(self) -> bool:
        """Ended at a limit or an interrupt, before a proof (a plan may have been found)."""
        return self in _LIMITS

    @property
    def limit(self) -> str:
        """What stopped a stopped solve, in words for messages ("" for the others); the adapter
        names SCIP's limits more precisely ("node limit", ...)."""
        return _LIMITS.get(self, "")

    @classmethod
    def stop_of(cls, budget: "Budget") -> "SolveStatus":
        """The status of a call ``budget`` ended before it decided: ``WORK_LIMIT`` under the work
        budget, ``TIME_LIMIT`` under seconds."""
        return cls.WORK_LIMIT if budget.work else cls.TIME_LIMIT

    @property
    def known_gap(self) -> float:
        """The relative gap that the outcome alone implies: 0 for a proven optimum, unknown (nan)
        otherwise -- what a record holds when only the outcome was reported (a UAV's submission
        names its outcome, not its bounds)."""
        return 0.0 if self is SolveStatus.OPTIMAL else math.nan


_LIMITS = {SolveStatus.TIME_LIMIT: "time limit", SolveStatus.WORK_LIMIT: "work limit",
           SolveStatus.INTERRUPTED: "interrupt (SIGINT)"}


def no_plan_found(limit: str) -> str:
    """The one sentence for a stopped solve without a plan; ``limit`` names what stopped it
    (the adapter's words for SCIP's status: "time limit", "node limit", ...)."""
    return f"no plan found within the {limit}"


def stopped_with_plan(limit: str) -> str:
    """The sentence for a stopped solve that holds a plan (not proven optimal)."""
    return f"stopped at the {limit} with a plan"


@dataclass(frozen=True)
class SolveStats:
    """What one solve, or a call of several, cost: ``solve_time_s`` (s) and branch-and-bound
    ``nodes``; the size of its (largest) model in binaries and constraints.

    ``a + b`` is the cost of both: times and nodes add up, sizes are the larger one's.
    """

    solve_time_s: float = 0.0
    nodes: int = 0
    n_binaries: int = 0
    n_constraints: int = 0

    def __add__(self, other: "SolveStats") -> "SolveStats":
        return SolveStats(self.solve_time_s + other.solve_time_s, self.nodes + other.nodes,
                          max(self.n_binaries, other.n_binaries), max(self.n_constraints, other.n_constraints))

    def timed(self, solve_time_s: float) -> "SolveStats":
        """The same with ``solve_time_s`` as the time (a call's wall time instead of its solves')."""
        return dataclasses.replace(self, solve_time_s=float(solve_time_s))


def relative_gap(objective: float, dual_bound: float) -> float:
    """The relative optimality gap of an incumbent ``objective`` over a proven ``dual_bound``."""
    return max((objective - dual_bound) / max(abs(objective), 1e-9), 0.0)


@dataclass(frozen=True)
class SolveResult:
    """Outcome of one solve (or planning call): how it ended, its bounds and cost, and what it found.

    The adapter's results carry the solution's ``values`` (one array per requested variable
    group); the planner's carry ``plans`` read back from them. ``has_plan`` is whether either
    holds a solution, whatever the status (a stopped solve may hold one). ``nondeterminism``
    says why another run may answer otherwise ("" when it cannot: bounded by the solver's work,
    no wall-clock safety cap fired; ``planning.budget``).
    """

    status: SolveStatus
    objective: float = math.nan
    dual_bound: float = math.nan
    gap: float = math.nan
    stats: SolveStats = SolveStats()
    plans: tuple[UavPlan, ...] = ()
    message: str = ""
    values: tuple[np.ndarray, ...] = ()
    nondeterminism: str = ""

    def __post_init__(self) -> None:
        if self.status in (SolveStatus.INFEASIBLE, SolveStatus.ERROR) and self.has_plan:
            raise ValueError(f"a {self.status.value} result holds no plan")

    @property
    def has_plan(self) -> bool:
        return bool(self.plans) or bool(self.values)

    @property
    def solve_time_s(self) -> float:
        return self.stats.solve_time_s

    @property
    def deterministic(self) -> bool:
        """The same answer on any machine and any run (see ``nondeterminism``)."""
        return not self.nondeterminism

    @classmethod
    def optimal(cls, plans: tuple[UavPlan, ...], objective: float, stats: SolveStats = SolveStats(),
                message: str = "") -> "SolveResult":
        """Proven optimal: the bound is the objective, the gap 0."""
        return cls(SolveStatus.OPTIMAL, objective=objective, dual_bound=objective, gap=0.0, stats=stats,
                   plans=tuple(plans), message=message)

    @classmethod
    def infeasible(cls, message: str = "", stats: SolveStats = SolveStats()) -> "SolveResult":
        return cls(SolveStatus.INFEASIBLE, stats=stats, message=message)

    @classmethod
    def error(cls, message: str, stats: SolveStats = SolveStats()) -> "SolveResult":
        return cls(SolveStatus.ERROR, stats=stats, message=message)

    @classmethod
    def no_plan(cls, status: SolveStatus = SolveStatus.TIME_LIMIT, stats: SolveStats = SolveStats()) -> "SolveResult":
        """Stopped (``status``, by default at the time limit) before any plan was found."""
        return cls(status, stats=stats, message=no_plan_found(status.limit))

    @classmethod
    def with_gap(cls, plans: tuple[UavPlan, ...], objective: float, dual_bound: float,
                 stats: SolveStats = SolveStats(), message: str | None = None,
                 status: SolveStatus = SolveStatus.TIME_LIMIT) -> "SolveResult":
        """Stopped (``status``, by default at the time limit) with ``plans``, not proven optimal:
        the gap of ``objective`` over the proven ``dual_bound``."""
        return cls(status, objective=objective, dual_bound=dual_bound, gap=relative_gap(objective, dual_bound),
                   stats=stats, plans=tuple(plans), message=stopped_with_plan(status.limit) if message is None else message)

    def timed(self, solve_time_s: float) -> "SolveResult":
        """The same result with ``solve_time_s`` as its time (a call's wall time)."""
        return dataclasses.replace(self, stats=self.stats.timed(solve_time_s))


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
    nondeterminism: str = ""  # why another run may decide otherwise ("" when it cannot: SolveResult's)


@dataclass(frozen=True)
class RunResult:
    """A whole planning run: the parameters, how it was planned, and every UAV's outcome.

    ``order`` lists UAV ids in planning order. ``outcomes`` follows that order.
    """

    params: "object"  # atm4d.common.params.Params (kept loose to avoid an import cycle in type hints)
    mode: str  # one of atm4d.common.choices.MODES
    order: tuple[str, ...]
    outcomes: tuple[UavOutcome, ...]
    choice: PlanChoice = PlanChoice()
    wall_time_s: float = 0.0
    vertiports: tuple = ()  # atm4d.common.vertiports.Vertiport, the pads the plans were made against

    @property
    def admitted(self) -> tuple[UavOutcome, ...]:
        return tuple(o for o in self.outcomes if o.admitted)

    @property
    def nondeterministic(self) -> tuple[UavOutcome, ...]:
        """The outcomes another run may decide otherwise (each with its ``nondeterminism``)."""
        return tuple(o for o in self.outcomes if o.nondeterminism)

    @property
    def aggregate_flying_time_s(self) -> float:
        dt = self.params.planning.dt_s  # type: ignore[attr-defined]
        return float(sum(o.plan.arrival_step * dt for o in self.admitted if o.plan is not None))
