"""The NM's state, declared: the live service's (:class:`LiveState`, with the airspace clock, the
requests' time lines and the re-plan tickets) and :class:`NmContext`, what the helper modules
(:mod:`~atm4d.nm.scheduling`, :mod:`~atm4d.nm.submissions`, :mod:`~atm4d.nm.live`,
:mod:`~atm4d.nm.replan`, :mod:`~atm4d.nm.centralized`, :mod:`~atm4d.nm.recovery`) may use of the
:class:`~atm4d.nm.core.NmCore` they are called with, on its loop thread, which owns all of it.

The rules of the live service are in :mod:`atm4d.nm.live`, those of re-planning in
:mod:`atm4d.nm.replan`; this module holds only what they keep between two events, so that the
core declares every attribute it has in its ``__init__``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

from atm4d.common.obstacles import Obstacle
from atm4d.common.params import Params
from atm4d.common.types import UavOutcome, UavPlan, UavRequest
from atm4d.common.wire import protocol as P
from atm4d.nm.config import NmConfig, NmStats, OpenTurn, QueuedRequest
from atm4d.nm.conformance import ConformanceMonitor, FlownSeparation
from atm4d.nm.recording import NmRecorder

#: turns the adaptive lead looks back on (:func:`atm4d.nm.live.turn_took`)
TURN_WINDOW = 20


@dataclass
class AirspaceClock:
    """Steps of the airspace on a monotonic clock: step k begins at ``t0 + k * step_wall_s``.

    ``epoch_wall`` is the same instant as ``time.time()``, kept so that a restarted NM resumes the
    clock where it was (the journal stores it).
    """

    step_wall_s: float
    t0: float
    epoch_wall: float

    @classmethod
    def started(cls, dt_s: float, time_scale: float, clock: Callable[[], float],
                epoch_wall: float | None = None) -> "AirspaceClock":
        """A clock whose step 0 began now, or at the wall time ``epoch_wall`` (recovery)."""
        now, wall = clock(), time.time()
        epoch = wall if epoch_wall is None else float(epoch_wall)
        return cls(float(dt_s) * float(time_scale), now - (wall - epoch), epoch)

    def step(self, now: float) -> int:
        """The step in progress at monotonic time ``now`` (0 before the epoch)."""
        return max(0, math.floor((now - self.t0) / self.step_wall_s + 1e-9))

    def begins(self, step: int) -> float:
        """Monotonic time at which ``step`` begins."""
        return self.t0 + step * self.step_wall_s

    def lead_steps(self, lead_s: float) -> int:
        """Whole steps covering ``lead_s`` wall seconds (at least 1)."""
        return max(1, math.ceil(lead_s / self.step_wall_s - 1e-9))


@dataclass
class SimClock:
    """The simulated step clock of the live airspace (``LiveConfig.clock = "sim"``): it advances
    only when :func:`atm4d.nm.live.sim_waits_for` finds nothing due at the current step, so the
    step at which anything happens depends on the seed and the scenario, never on wall time.

    It answers the questions :class:`AirspaceClock` answers, in steps: ``step(now)`` is the step
    in progress whatever ``now``, and a grant's lead is the declared planning latency
    (``Planning.latency_steps``), not wall time. ``step_wall_s`` (the wall time a step takes) is
    0: a step takes whatever the decisions due in it take.
    """

    latency_steps: int
    current: int = 0
    epoch_wall: float = field(default_factory=time.time)
    step_wall_s: float = 0.0

    def step(self, now: float) -> int:
        return self.current

    def lead_steps(self, lead_s: float) -> int:
        return self.latency_steps


@dataclass
class SimState:
    """What the simulated clock's lockstep keeps between two events (:mod:`atm4d.nm.live`)."""

    arrivals: dict[int, tuple[str, ...]] = field(default_factory=dict)  # step -> ids announced (launcher)
    zones: dict[int, tuple[str, ...]] = field(default_factory=dict)  # step -> zone ids announced (launcher)
    sampled: dict[str, int] = field(default_factory=dict)  # uav id -> the last step its telemetry was taken for
    gone: set[str] = field(default_factory=set)  # UAVs announced gone in a Clock message
    last_gone: tuple[str, ...] = ()  # the gone of the current step's Clock message (its copies say the same)
    waiting_since: float | None = None  # wall (monotonic) time the current step began to wait
    republish_at: float = 0.0  # monotonic time of the next copy of the current step's Clock message
    clock_sent_at: float = -math.inf  # monotonic time the current step's Clock message was last sent
    forced: list[dict[str, Any]] = field(default_factory=list)  # steps ended by the safety timeout (why)
    wall_t0: float | None = None  # monotonic time of step 0, for the real-time factor


@dataclass
class LiveEntry:
    """What the live NM knows about one request's time line (steps of the airspace clock)."""

    arrived_step: int  # the clock when the NM received the request
    first_step: int  # the window as the NM serves it: [first_step, last_step]
    last_step: int
    received_at: float  # monotonic
    granted_window: tuple[int, int] | None = None
    lates: int = 0
    undecided: int = 0  # turns that ended with no plan and no proof (granted again)
    undecided_by_time: int = 0  # ... of them, those the wall clock ended (not a work limit)
    decided_at: float | None = None
    start_step: int | None = None  # the committed departure
    unproven: bool = False  # committed on a plan not proven the earliest (a stopped solve: a gap, or the
    # obstacle-free slot of a turn whose budget decided no earlier one)
    stopped_by_time: bool = False  # ... and what stopped it was the wall clock (not a work limit)
    non_conforming: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Ticket:
    """A UAV waiting for (or holding) its re-plan turn (:mod:`atm4d.nm.replan`): non-conforming,
    or its plan enters a zone published after it was committed (:mod:`atm4d.nm.zones`). ``step``
    is no earlier than the re-plan may depart (the plan's own departure, for one not yet flown)."""

    uav_id: str
    step: int  # absolute step of the measured state
    state: tuple[float, ...]
    tries: int = 0
    request: UavRequest | None = None  # the re-plan as the NM planned it (start, window, previous force)
    turn: int = 0
    cause: str = "non_conforming"  # or "zone <id>": a zone published over its plan (nm/zones.py)
    # the error of ``state``: that of this many steps of flight from an exact state (0: a measured
    # sample; a committed plan's mean at ``step``: the steps it has flown, plus its own start's)
    age_steps: int = 0


@dataclass
class LiveState:
    """The live service's state on the NM. In a batch run ``clock`` stays None, ``step`` -1 and
    the rest empty; :func:`atm4d.nm.live.start` starts the clock and the monitors."""

    clock: AirspaceClock | SimClock | None = None
    sim: SimState | None = None  # the simulated clock's lockstep (None on the wall clock)
    step: int = -1  # the step of the airspace clock the NM last published
    entries: dict[str, LiveEntry] = field(default_factory=dict)  # uav id -> its request's time line
    monitor: ConformanceMonitor | None = None
    flown: FlownSeparation | None = None
    replans: dict[str, Ticket] = field(default_factory=dict)  # non-conforming UAVs waiting for a re-plan turn
    turn_times: deque[float] = field(default_factory=lambda: deque(maxlen=TURN_WINDOW))  # the lead's window
    turn_log: list[float] = field(default_factory=list)  # every turn (grant to submission, wall s), for the summary
    turn_steps: deque[int] = field(default_factory=lambda: deque(maxlen=TURN_WINDOW))  # the same in clock steps
    superseded: dict[str, UavPlan] = field(default_factory=dict)  # the plan a re-plan replaces, until it starts
    recovered_epoch: float | None = None  # the journaled clock epoch a restarted NM resumes
    # published zones (nm/zones.py): held for a later step, the ids taken, the obstacles added
    zones_held: list[P.Zone] = field(default_factory=list)
    zones_taken: dict[str, dict[str, Any]] = field(default_factory=dict)  # zone id -> its table
    zones_added: tuple[Obstacle, ...] = ()

    def lead_steps(self, lead_s: float) -> int:
        """Steps a grant -- a request's or a re-plan's -- leaves before its earliest departure,
        and so the step from which a zone published now binds: ``lead_s`` (on the simulated
        clock ``Planning.latency_steps``), or -- once turns have been timed -- 1.5 x the 90th
        percentile of the last :data:`TURN_WINDOW` turns (grant to submission), if that is
        longer: a lead shorter than a turn makes every plan late. On the wall clock turns are
        timed in wall seconds; on the simulated clock in its steps (a planning latency of its
        own, plus what simulated faults hold a submission back), so the lead, like everything
        there, depends on the seed and the scenario only."""
        if self.clock is None:
            raise RuntimeError("the live service's clock has not started")
        if self.sim is not None:
            lead = self.clock.latency_steps
            if self.turn_steps:
                lead = max(lead, math.ceil(1.5 * percentile(list(self.turn_steps), 0.9) - 1e-9))
            return lead
        if self.turn_times:
            lead_s = max(lead_s, 1.5 * percentile(list(self.turn_times), 0.9))
        return self.clock.lead_steps(lead_s)


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q`` quantile of ``values`` by the nearest rank (NaN for none)."""
    if not values:
        return math.nan
    v = sorted(values)
    return float(v[min(len(v) - 1, max(0, math.ceil(q * len(v)) - 1))])


class NmContext(Protocol):
    """What the NM's helper modules use of the core: its configuration and records, the state
    of admission (read and updated on the loop thread), and the NM's own actions."""

    # configuration, records, time
    cfg: NmConfig
    params: Params
    stats: NmStats
    rec: NmRecorder
    rejections: P.RejectionLog
    journal: Any  # atm4d.nm.journal.Journal or None
    clock: Callable[[], float]
    events: list[dict[str, Any]]  # agent losses, deadlines, re-plans, with wall times
    recover_grace_s: float
    recovered: dict[str, int] | None  # what recovery restored
    recovered_at: float | None  # the clock when the NM was rebuilt from its journal

    # the state of admission
    requests: dict[str, QueuedRequest]
    arrivals: int
    pending: list[str]
    queue: list[str]
    planning_order: list[str]
    batches: int
    batch_opened_at: float | None
    first_batch_wall: float | None
    phase: str
    solving: bool
    solving_ids: set[str]
    turn: int
    holder: OpenTurn | None
    extra: dict[str, OpenTurn]
    requeues: dict[str, int]
    version: int
    committed: list[UavPlan]
    commit_times: list[float]
    outcomes: dict[str, UavOutcome]
    decided_turn: dict[str, int]
    last_reply: dict[str, tuple[str, bytes]]
    lost: set[str]
    alive: set[str]
    live: LiveState
    held: Any  # atm4d.nm.simfaults.FaultHold or None: the simulated clock's faults
    authority: Any  # atm4d.common.wire.signing.AuthorityVerifier or None: who may publish zones

    # the NM's actions
    def next_seq(self) -> int: ...

    def send(self, key: str, msg: P.Message, remember_for: str | None = None) -> bytes: ...

    def resend(self, uav_id: str) -> bool: ...

    def refuse(self, uav_id: str, code: str, reason: str, *, turn: int = 0, ref_seq: int = 0) -> None: ...

    def reject(self, uav_id: str, code: str, reason: str, *, turn: int = 0, ref_seq: int = 0,
               solve_time_s: float = 0.0, why: str = "", solve_status: str = "") -> None: ...

    def lose(self, uid: str, reason: str, turn: int = 0) -> None: ...

    def validate(self, plans: Sequence[UavPlan], against: Sequence[UavPlan]) -> list: ...

    def commit(self, plans: Sequence[UavPlan], solve_times: Sequence[float], *, turn: int = 0,
               statuses: Sequence[tuple[str, float]] = ()) -> bool: ...

    def grant_next(self) -> None: ...

    def solve_in_background(self, batch: int, reqs: list[UavRequest], committed: list[UavPlan],
                            seed: int) -> None: ...

    def journal_meta(self) -> dict[str, Any]: ...

    def journal_state(self) -> None: ...

    def publish_status(self, force: bool = False) -> None: ...

    def maybe_done(self) -> None: ...

    def release_held(self) -> None: ...
