"""The messages of the NM <-> UAV agent protocol: version, size limits, key expressions, and one
frozen dataclass per message type (``docs/protocol.md``; the names its fields take -- reject
codes, NM phases, conformance statuses -- are in :mod:`atm4d.common.choices`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from atm4d.common.choices import CONFORMANCE_STATUSES, PlanChoice
from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.params import Params, Vehicle
from atm4d.common.types import SolveStatus, UavPlan, UavRequest, check_uav_id

PROTOCOL_VERSION = 1

# --------------------------------------------------------------------------- limits

MAX_PAYLOAD_BYTES = 8 << 20  # a whole message
MAX_STR_LEN = 4096
MAX_BIN_LEN = 1 << 20  # one array's bytes
MAX_ARRAY_LEN = 10_000  # list items (e.g. committed plans in a grant)
MAX_MAP_LEN = 64
MAX_REASON_LEN = 1024
MAX_PLANS = 4096  # committed plans in one grant / commit
MAX_STEPS = 1000  # = Planning.horizon_steps upper bound
MAX_SEQ = (1 << 63) - 1

#: start of a signed NM message (``common/wire/signing.py``): 0xc1 is the one byte msgpack never
#: uses, so no plain message starts like this; then the 64-byte Ed25519 signature, the NM's run id,
#: the message's sequence number on its key (8 bytes, big-endian), then the body
SIGNED_MAGIC = b"\xc1atm4d-sig2"
SIG_LEN = 64
RUN_ID_LEN = 16
STAMP_SEQ_LEN = 8
SIGNED_HEAD_LEN = len(SIGNED_MAGIC) + SIG_LEN + RUN_ID_LEN + STAMP_SEQ_LEN

UNPACK_LIMITS: dict[str, Any] = dict(
    max_str_len=MAX_STR_LEN,
    max_bin_len=MAX_BIN_LEN,
    max_array_len=MAX_ARRAY_LEN,
    max_map_len=MAX_MAP_LEN,
    max_ext_len=0,
    strict_map_key=True,
    raw=False,
    use_list=True,
)

#: dtypes accepted for arrays on the wire (little-endian numbers only; never objects).
ALLOWED_DTYPES = frozenset({"<f8", "<f4", "<i8", "<i4"})

# --------------------------------------------------------------------------- key expressions

PREFIX = "atm4d"
KEY_COMMIT = f"{PREFIX}/commit"
KEY_NM_ALIVE = f"{PREFIX}/nm/alive"
KEY_NM_STATUS = f"{PREFIX}/nm/status"
KEY_NM_CLOCK = f"{PREFIX}/nm/clock"  # the simulated clock of the live airspace, NM -> all
KEY_NM_ARRIVALS = f"{PREFIX}/nm/arrivals"  # the simulated clock's arrivals of a step, launcher -> NM
KEY_AUTHORITY_ZONE = f"{PREFIX}/authority/zone"  # a geofence published in a live session, authority -> NM

#: a published zone's limits on the wire (its polygon's vertices are the obstacles' own limit)
MAX_ZONE_WINDOWS = 64
MAX_ZONE_AUTHORISED = 256

#: per-UAV channels: kind -> who publishes it
CHANNELS = {
    "req": "agent",  # admission request
    "ack": "nm",  # request received and queued
    "grant": "nm",  # turn grant
    "plan": "agent",  # plan submission
    "reject": "nm",  # rejection / refusal
    "telemetry": "agent",  # actual state while flying
    "alive": "agent",  # liveliness token
    "sync": "any",  # ask the NM to re-broadcast the full committed set
    "conformance": "nm",  # live: a UAV found outside its plan's sphere (non-conforming)
}


#: the per-UAV channels the NM takes and the one message type each carries
NM_INBOUND = {"req": "request", "plan": "submission", "sync": "sync", "telemetry": "telemetry"}


def key(kind: str, uav_id: str) -> str:
    """``atm4d/<kind>/<uav_id>`` for one of :data:`CHANNELS`."""
    if kind not in CHANNELS:
        raise ConfigError(f"unknown channel {kind!r}")
    return f"{PREFIX}/{kind}/{check_uav_id(uav_id)}"


def key_all(kind: str) -> str:
    """Key expression matching ``kind`` for every UAV: ``atm4d/<kind>/*``."""
    if kind not in CHANNELS:
        raise ConfigError(f"unknown channel {kind!r}")
    return f"{PREFIX}/{kind}/*"


def parse_key(key_expr: str) -> tuple[str, str]:
    """``"atm4d/plan/uav3"`` -> ``("plan", "uav3")``; ProtocolError for anything else."""
    parts = str(key_expr).split("/")
    if len(parts) != 3 or parts[0] != PREFIX or parts[1] not in CHANNELS:
        raise ProtocolError(f"not a per-UAV key: {str(key_expr)[:200]!r}", code="bad_key")
    try:
        return parts[1], check_uav_id(parts[2])
    except ConfigError as exc:
        raise ProtocolError(f"bad uav id in key {str(key_expr)[:200]!r}: {exc}", code="bad_key") from None


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class Request:
    """Admission request, agent -> NM on ``atm4d/req/<id>``."""

    uav_id: str
    seq: int
    start_state: tuple[float, ...]
    target_m: tuple[float, ...]
    vehicle: Vehicle | None = None
    prev_control_n: tuple[float, ...] | None = None
    earliest_step: int = 0  # earliest departure, a step of the airspace clock
    index: int | None = None  # rank in the scenario file (deterministic "arrival" order)
    pid: int | None = None
    sent_s: float = 0.0
    latest_step: int | None = None  # latest acceptable departure (None: earliest_step only)

    def to_uav_request(self) -> UavRequest:
        return UavRequest(self.uav_id, self.start_state, self.target_m, self.vehicle, self.prev_control_n,
                          start_step=self.earliest_step, latest_step=self.latest_step)

    @classmethod
    def from_uav_request(cls, req: UavRequest, seq: int, **kw: Any) -> "Request":
        return cls(req.uav_id, seq, req.start_state, req.target_m, req.vehicle, req.prev_control_n,
                   earliest_step=req.start_step, latest_step=req.latest_step, **kw)


@dataclass(frozen=True)
class Ack:
    """Request received, NM -> agent on ``atm4d/ack/<id>``: stop retransmitting, wait for a
    grant (distributed) or the commit/reject (centralized). ``position``: place in the queue
    (0 = next), None while the batch is still being collected."""

    uav_id: str
    seq: int
    ref_seq: int
    position: int | None = None


@dataclass(frozen=True)
class Grant:
    """Turn grant, NM -> agent on ``atm4d/grant/<id>``: plan now against ``committed``."""

    uav_id: str
    seq: int
    turn: int
    version: int  # committed-set version the grant was built from
    committed: tuple[UavPlan, ...]
    deadline_s: float  # seconds from receipt to submit
    params: Params
    choice: PlanChoice = PlanChoice()  # on the wire as its three names
    # live service only (additive; None in a batch run): the departure window this turn allows,
    # the airspace clock when the grant was sent and the wall seconds of one of its steps
    window: tuple[int, int] | None = None
    clock_step: int | None = None
    step_wall_s: float | None = None
    # a re-plan of a flying (non-conforming) UAV: plan from this state (the NM's prediction of
    # where it will be at the window's step), with this force applied in the step before
    replan_state: tuple[float, ...] | None = None
    replan_prev_n: tuple[float, ...] | None = None
    # the prediction's error: that of this many steps of flight (UavRequest.start_age_steps)
    replan_age_steps: int = 0
    # live: wall seconds the agent's planning may take in this turn (None: a share of the deadline);
    # a turn that ends undecided within it is granted again with a later window
    budget_s: float | None = None
    # live: a slot search that decides no slot within the turn answers with the first slot at which
    # the UAV's obstacle-free plan keeps clear (common.planning.slots.free_slot) instead of nothing
    fallback: bool = False


@dataclass(frozen=True)
class Submission:
    """Plan submission, agent -> NM on ``atm4d/plan/<id>``.

    ``controls_n``/``mean_states``/``radii_m``/``arrival_step`` are set iff the agent found a
    plan (:attr:`has_plan`): always with ``optimal``, never with ``infeasible`` or ``error``,
    either way with a stopped solve (``time_limit``, ``work_limit``, ``interrupted``); otherwise
    the agent reports that it found none (``message`` says why).
    """

    uav_id: str
    seq: int
    turn: int
    version: int
    status: SolveStatus
    controls_n: np.ndarray | None = None
    mean_states: np.ndarray | None = None
    radii_m: np.ndarray | None = None
    arrival_step: int | None = None
    solve_time_s: float = 0.0
    message: str = ""
    start_step: int = 0  # the plan's departure on the airspace clock (a slot of the request's window)

    @property
    def has_plan(self) -> bool:
        return self.controls_n is not None


@dataclass(frozen=True)
class Commit:
    """Commit broadcast, NM -> all on ``atm4d/commit``.

    ``kind="delta"``: ``plans`` were committed by this ``version`` (version - 1 was the previous
    set). ``kind="full"``: ``plans`` is the whole committed set at ``version`` (late joiners,
    resynchronisation). ``count`` is the size of the committed set at ``version``.
    """

    seq: int
    version: int
    kind: str
    plans: tuple[UavPlan, ...]
    count: int
    solve_times_s: tuple[float, ...] = ()  # per plan in ``plans`` (0 if unknown)


@dataclass(frozen=True)
class Reject:
    """Rejection, NM -> agent on ``atm4d/reject/<id>``.

    ``final=True``: the request is rejected for good. ``final=False``: only the referenced
    message (``ref_seq``) was refused; the request stays pending (e.g. an out-of-turn duplicate).
    """

    uav_id: str
    seq: int
    code: str
    reason: str
    final: bool = True
    turn: int = 0
    ref_seq: int = 0
    solve_time_s: float = 0.0


@dataclass(frozen=True)
class Telemetry:
    """Actual (simulated) state while flying, agent -> all on ``atm4d/telemetry/<id>``."""

    uav_id: str
    seq: int
    step: int
    time_s: float
    state: tuple[float, ...]  # actual p, v
    planned: tuple[float, ...]  # mean state of the plan at this step
    done: bool = False
    # closed-loop flights only (optional, additive): the force applied at this step (N) and
    # whether the feedback was cut by the limits; the deviation is state - planned
    force_n: tuple[float, ...] | None = None
    saturated: bool | None = None


@dataclass(frozen=True)
class Sync:
    """Ask the NM for the full committed set, anyone -> NM on ``atm4d/sync/<id>``."""

    uav_id: str
    seq: int
    have_version: int = 0


@dataclass(frozen=True)
class Status:
    """NM status, NM -> all on ``atm4d/nm/status``."""

    seq: int
    phase: str
    mode: str
    version: int
    expected: int | None
    received: int
    admitted: int
    rejected: int
    turn: int = 0
    holder: str = ""
    clock_step: int | None = None  # live service only: the step of the airspace clock


@dataclass(frozen=True)
class Conformance:
    """Live service, NM -> all on ``atm4d/conformance/<id>``: the NM found the UAV's telemetry
    outside its committed plan's 1-eps sphere for ``samples`` consecutive steps (non-conforming).

    ``step`` is the absolute step of the airspace clock, ``state`` the measured state there,
    ``deviation_m`` / ``radius_m`` the distance from the plan's mean and the sphere's radius.
    """

    uav_id: str
    seq: int
    step: int
    state: tuple[float, ...]
    deviation_m: float
    radius_m: float
    samples: int = 1
    status: str = CONFORMANCE_STATUSES[0]

@dataclass(frozen=True)
class Clock:
    """Live airspace on the simulated clock, NM -> all on ``atm4d/nm/clock``: step ``step`` has
    begun (every decision due at the step before is in). ``gone`` names the UAVs that left the
    airspace during the step before (rejected, landed or lost), so that whoever hands out pads
    frees theirs at the same step in every run. The NM publishes it again at a wall-clock interval
    while it waits, for a copy that was lost."""

    seq: int
    step: int
    gone: tuple[str, ...] = ()


@dataclass(frozen=True)
class Arrivals:
    """Live airspace on the simulated clock, the launcher -> NM on ``atm4d/nm/arrivals``, signed
    with the NM's own key (the launcher made it): the UAVs whose requests arrive at ``step``. The
    NM does not advance past ``step`` before it has this message and each of their requests."""

    seq: int
    step: int
    uav_ids: tuple[str, ...] = ()
    # the ids of the zones the launcher publishes at ``step`` (:class:`Zone`): the step waits for them too
    zone_ids: tuple[str, ...] = ()


@dataclass(frozen=True)
class Zone:
    """A geofence published in a live session, an airspace authority -> NM on
    ``atm4d/authority/zone``, signed with the authority's key for the NM's run
    (:class:`~atm4d.common.wire.signing.AuthoritySigner`): ``zone`` is one ED-269-like zone in
    local metres, a scenario's ``[[zone]]`` table (keys
    :data:`~atm4d.common.obstacles.ZONE_KEYS`, read by the one recipe
    :func:`~atm4d.common.obstacles.zone_obstacles`), and ``step`` the step of the airspace clock
    it is published at (None: when the NM takes it; a later step: the NM holds it until then)."""

    seq: int
    zone: Mapping[str, Any]
    step: int | None = None

    @property
    def zone_id(self) -> str:
        return str(self.zone["id"])


Message = Request | Ack | Grant | Submission | Commit | Reject | Telemetry | Sync | Status | Conformance | Clock | Arrivals | Zone
