"""The NM's configuration and the small value types it keeps: queued requests, the open turn,
the counters of its summary, and the reject codes of solve outcomes."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from atm4d.common.budget import call_wall_s
from atm4d.common.choices import CLOCKS, MODES, ON_DEADLINE, ORDERS, PlanChoice
from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.registry import Registry
from atm4d.nm.intake import IntakeLimits
from atm4d.common.types import SolveStatus, UavRequest
from atm4d.common.vertiports import Vertiport, check_vertiports
from atm4d.common.wire import protocol as P


@dataclass(frozen=True)
class LiveConfig:
    """How the live service keeps time.

    ``time_scale``: wall seconds per second of the airspace clock (0.05 runs a 1 s step in 50 ms);
    ``lead_s``: wall time a grant leaves for planning and the commit before the earliest departure
    it allows (at least one step); ``max_late``: how often a turn whose departure passed before its
    plan could be committed is granted again; ``conformance_steps``: consecutive telemetry samples
    outside the plan's sphere that make a UAV non-conforming; ``step_tolerance``: telemetry whose
    step is further than this from the NM's clock is refused (``off_clock``); ``parallel_turns``:
    turns open at once -- above 1 the turns are optimistic: each plans against the set of its
    grant, and a submission whose version is older is committed only if it still passes the
    validator against every plan committed since (else a new turn follows); ``turn_budget_s``:
    wall seconds an agent's planning may take in one turn (sent in the grant; None: a share of the
    grant's deadline), and ``max_undecided``: how often a turn that ended undecided within it (no
    plan, no proof: a time limit) is granted again with a later window before the request is
    rejected ``time_limit``; ``fallback_after``: from this many undecided turns of a request on
    (and always at its last allowed turn, or without a budget), a turn whose slot search decides no
    slot answers with the first slot at which the UAV's obstacle-free plan keeps clear
    (:func:`atm4d.common.planning.slots.free_slot`: a safe departure, maybe later than the earliest
    feasible one) instead of nothing; None: never.

    ``clock``: ``"wall"`` (the steps on the wall clock, ``time_scale`` wall seconds a simulated
    second) or ``"sim"`` (the simulated clock: a step ends when every decision due in it is in,
    :mod:`atm4d.nm.live`; ``time_scale`` and ``lead_s`` then play no part, a grant's lead is
    ``Planning.latency_steps``); ``sim_wait_s``: under ``"sim"``, the wall seconds a step may wait
    for what is due in it before it ends anyway (a process that hangs), the session then marked
    not deterministic with the reason; longer than any turn's grant deadline (a slow turn is not
    a dead process, and a process that dies takes its liveliness token with it).
    """

    time_scale: float = 1.0
    lead_s: float = 1.0
    max_late: int = 3
    conformance_steps: int = 1
    step_tolerance: int = 1
    parallel_turns: int = 1  # turns open at once (> 1: optimistic; a stale plan is re-validated)
    turn_budget_s: float | None = None
    max_undecided: int = 3
    fallback_after: int | None = 0
    clock: str = "wall"
    sim_wait_s: float = 900.0

    @property
    def simulated(self) -> bool:
        return self.clock == "sim"

    def fallback_at(self, undecided: int) -> bool:
        """Whether a turn of a request that has had ``undecided`` undecided turns may fall back."""
        if self.fallback_after is None:
            return False
        return self.turn_budget_s is None or undecided >= min(self.fallback_after, self.max_undecided)

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ConfigError(f"live.clock must be one of {CLOCKS}, got {self.clock!r}")
        for name in ("time_scale", "lead_s", "sim_wait_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"live.{name} must be a finite number > 0, got {v!r}")
        v = self.turn_budget_s
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                              or not 1e-3 <= v <= 1e6):
            raise ConfigError(f"live.turn_budget_s must be a number in [0.001, 1e6] s or None, got {v!r}")
        if self.fallback_after is not None and (isinstance(self.fallback_after, bool)
                                                or not isinstance(self.fallback_after, int) or self.fallback_after < 0):
            raise ConfigError(f"live.fallback_after must be an int >= 0 or None, got {self.fallback_after!r}")
        for name, lo in (("max_late", 0), ("conformance_steps", 1), ("step_tolerance", 0), ("parallel_turns", 1),
                         ("max_undecided", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ConfigError(f"live.{name} must be an int >= {lo}, got {v!r}")


@dataclass(frozen=True)
class NmConfig:
    """How the NM runs. ``grant_timeout_s=None``: 2 x the solver time limit + 15 s."""

    params: Params
    mode: str = MODES[0]
    order: str = ORDERS[0]
    seed: int = 0
    choice: PlanChoice = PlanChoice()
    expect: int | None = None
    window_s: float = 0.0
    collect_timeout_s: float = 300.0
    grant_timeout_s: float | None = None
    on_deadline: str = ON_DEADLINE[0]
    max_requeues: int = 1
    sync_min_interval_s: float = 0.05
    grant_retry_s: float = 5.0  # re-send the open grant this often until its submission arrives (0 = never)
    registry: Registry | None = None  # the registered vehicles (and rank) of every admissible uav id
    index_hint: bool = True  # without a registry: order a batch by the requests' own `index` (never when secure)
    intake: IntakeLimits = field(default_factory=IntakeLimits)  # queue bound and rate limits (nm/intake.py)
    live: LiveConfig | None = None  # the live service on the airspace clock (nm/live.py); None: a batch run
    vertiports: tuple[Vertiport, ...] = ()  # the pads whose occupancy every commit respects (common/vertiports.py)

    def __post_init__(self) -> None:
        if not isinstance(self.params, Params):
            raise ConfigError("NmConfig.params must be a Params")
        for name, choices in (("mode", MODES), ("order", ORDERS), ("on_deadline", ON_DEADLINE)):
            if getattr(self, name) not in choices:
                raise ConfigError(f"NmConfig.{name} must be one of {choices}, got {getattr(self, name)!r}")
        if not isinstance(self.choice, PlanChoice):
            raise ConfigError(f"NmConfig.choice must be a PlanChoice, got {self.choice!r}")
        if self.expect is not None and (isinstance(self.expect, bool) or not isinstance(self.expect, int)
                                        or self.expect < 1):
            raise ConfigError(f"NmConfig.expect must be a positive int or None, got {self.expect!r}")
        for name in ("window_s", "collect_timeout_s"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"NmConfig.{name} must be a finite number >= 0, got {v!r}")
        if self.registry is not None and not isinstance(self.registry, Registry):
            raise ConfigError("NmConfig.registry must be a Registry or None")
        if self.grant_timeout_s is not None and not (self.grant_timeout_s > 0):
            raise ConfigError(f"NmConfig.grant_timeout_s must be > 0, got {self.grant_timeout_s!r}")
        if self.live is not None:
            if not isinstance(self.live, LiveConfig):
                raise ConfigError("NmConfig.live must be a LiveConfig or None")
            if self.mode != "distributed" or self.expect is not None:
                raise ConfigError("the live service runs in mode distributed without expect (it serves traffic "
                                  "until stopped; a centralized slot search is not built)")
        object.__setattr__(self, "vertiports", check_vertiports(self.vertiports))
        if not all(isinstance(v, Vertiport) for v in self.vertiports):
            raise ConfigError("NmConfig.vertiports must be Vertiport values")
        if not isinstance(self.grant_retry_s, (int, float)) or not math.isfinite(self.grant_retry_s) \
                or self.grant_retry_s < 0:
            raise ConfigError(f"NmConfig.grant_retry_s must be a finite number >= 0, got {self.grant_retry_s!r}")

    @property
    def grant_deadline_s(self) -> float:
        if self.grant_timeout_s is not None:
            return float(self.grant_timeout_s)
        return 2.0 * call_wall_s(self.params.planning) + 15.0

    @property
    def turn_wait_s(self) -> float:
        """Wall seconds the NM waits for a turn's submission before it ends the turn. On the
        simulated clock a slow machine must not decide a turn, so only the lockstep's own safety
        wait ends one (a hung agent whose liveliness token stays); on the wall clock it is the
        deadline the grant states."""
        if self.live is not None and self.live.simulated:
            return max(self.grant_deadline_s, float(self.live.sim_wait_s))
        return self.grant_deadline_s


@dataclass
class QueuedRequest:
    """A request the NM holds: the message, the request it describes, its arrival rank and time."""

    msg: P.Request
    request: UavRequest
    arrival: int  # arrival rank at the NM
    received_at: float


@dataclass
class OpenTurn:
    """The turn a UAV holds (distributed mode): until its deadline, re-sent from ``resend_at``."""

    uav_id: str
    turn: int
    deadline: float
    granted_at: float
    resend_at: float = math.inf
    granted_step: int = -1  # live: the clock's step when it was granted (-1: not known)


@dataclass
class NmStats:
    """Counters for the summary: decisions, and the codec's message counters."""

    counters: P.Counters = field(default_factory=P.Counters)
    grants: int = 0
    commits: int = 0
    refusals: int = 0  # non-final rejects
    duplicates: int = 0
    deadlines: int = 0
    agents_lost: int = 0
    grant_resends: int = 0
    rejects_by_code: dict[str, int] = field(default_factory=dict)  # final rejects per code
    refusals_by_code: dict[str, int] = field(default_factory=dict)  # non-final rejects per code


def status_code(status: SolveStatus) -> str:
    """The reject code of a solve status without a plan: a stopped solve's is ``time_limit``
    (no plan within the solve's limits; the outcome's ``solve_status`` says which stopped it)."""
    if status is SolveStatus.INFEASIBLE:
        return "infeasible"
    return "time_limit" if status.stopped else "error"


def reason_code(reason: str) -> str:
    """The reject code of an outcome's reason text (``status: message``), as the planner writes it."""
    head = reason.split(":", 1)[0].strip()
    try:
        return status_code(SolveStatus(head))
    except ValueError:
        return "error"
