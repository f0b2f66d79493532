"""What the NM makes of a request before it queues it: the request as the NM will plan it
(registered vehicle, the NM's own rank) and the conflicts that refuse it.

Nothing a UAV says about itself is taken on trust: its vehicle must be the registered one (the
NM then uses the registry's copy), its self-declared ``index`` is at most a hint (ignored when
the NM has a registry, whose order is the rank, or when hints are off), and a start within
d_min of the start of a request that arrived first is a conflict: the first request wins. Each
agent publishes its state as telemetry before it requests; a request whose start is not where
that latest telemetry puts the UAV is refused (``bad_start``, :class:`PositionReports`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable

from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.params import Params, Vehicle
from atm4d.common.planning.slots import MAX_SLOTS
from atm4d.common.registry import Registry
from atm4d.common.types import UavOutcome, UavPlan, UavRequest
from atm4d.common.vertiports import PadBook, Vertiport
from atm4d.common.wire import protocol as P


def pad_book(vertiports: tuple[Vertiport, ...], outcomes: Iterable[UavOutcome]) -> PadBook:
    """The pads booked by the admitted outcomes, in the order they were decided (the one
    occupancy rule, :mod:`atm4d.common.vertiports`)."""
    book = PadBook(vertiports)
    for o in outcomes:
        if o.admitted and o.plan is not None:
            book = book.booked(o.request, o.plan)
    return book


def normalize_request(msg: P.Request, params: Params, registry: Registry | None,
                      index_hint: bool) -> tuple[P.Request, tuple[str, str] | None]:
    """The request as the NM records it, and a ``(code, reason)`` refusal or None.

    With a registry the id must be registered and the declared vehicle (None = the run's
    default) must equal the registered one; the recorded request carries the registered vehicle
    and the registry rank as its ``index``. Without one, ``index`` survives only as a hint
    (``index_hint``).
    """
    if registry is None:
        return (msg if index_hint else dataclasses.replace(msg, index=None)), None
    if msg.uav_id not in registry:
        return msg, ("unregistered", f"unregistered: {msg.uav_id} is not a registered uav id")
    why = registry.mismatch(msg.uav_id, msg.vehicle, params.vehicle)
    if why:
        return msg, ("bad_request", f"bad_request: {why}")
    return dataclasses.replace(msg, vehicle=registry.vehicle(msg.uav_id), index=registry.rank(msg.uav_id)), None


def window_problem(msg: P.Request, mode: str) -> tuple[str, str] | None:
    """A ``(code, reason)`` refusal of the request's departure window, or None.

    Distributed mode serves any window: the agent plans at the earliest feasible slot
    (:func:`atm4d.common.planning.slots.plan_request`) and the NM checks the slot it submits.
    A joint (centralized) solve plans each UAV at its ``earliest_step``, so there a window
    (a ``latest_step`` after it) is ``unsupported``.
    """
    latest = msg.earliest_step if msg.latest_step is None else msg.latest_step
    if latest < msg.earliest_step:
        return "bad_request", f"bad_request: latest_step {latest} is before earliest_step {msg.earliest_step}"
    if latest - msg.earliest_step + 1 > MAX_SLOTS:
        return "bad_request", f"bad_request: a departure window of more than {MAX_SLOTS} steps"
    if mode != "distributed" and latest != msg.earliest_step:
        return "unsupported", (f"unsupported: departure window [{msg.earliest_step}, {latest}] in {mode} mode "
                               "(a joint solve plans each UAV at its earliest_step; windows need mode distributed)")
    return None


def submitted_plan(req: UavRequest, sub: P.Submission, vehicle: Vehicle) -> UavPlan:
    """The plan a submission proposes for ``req`` (ConfigError if it cannot be one, or if it
    departs outside the request's window)."""
    if not req.start_step <= sub.start_step <= req.last_departure_step:
        raise ConfigError(f"departs at step {sub.start_step}, outside the requested window "
                          f"[{req.start_step}, {req.last_departure_step}]")
    return UavPlan(uav_id=req.uav_id, vehicle=vehicle, start_state=req.start_state, target_m=req.target_m,
                   controls_n=sub.controls_n, mean_states=sub.mean_states, radii_m=sub.radii_m,
                   arrival_step=int(sub.arrival_step), start_step=sub.start_step, start_age_steps=req.start_age_steps)


def start_conflict(req: UavRequest, earlier: Iterable[UavRequest], params: Params) -> str | None:
    """The reason ``req`` conflicts with a request that arrived before it (None if it does not):
    two requests departing at the same single step of the airspace clock from starts closer than
    d_min = d_i + d_j + s can never both be admitted; the first request wins. (Requests with a
    departure window, or departing at different steps, are left to the planner's start check,
    which sees each committed plan where it is at the newcomer's departure.)"""
    mine = req.vehicle or params.vehicle
    for other in earlier:
        if not (req.latest_step is None and other.latest_step is None and req.start_step == other.start_step):
            continue
        theirs = other.vehicle or params.vehicle
        d_min = mine.chassis_radius_m + theirs.chassis_radius_m + params.safety.separation_m
        dist = math.dist(req.start_state[:3], other.start_state[:3])
        if dist < d_min:
            return (f"conflict: start {dist:.3g} m from the start of {other.uav_id}, whose request arrived first "
                    f"(d_min {d_min:g} m); the first request wins")
    return None


def submission_for_turn(payload: bytes, uav_id: str, turn: int) -> int | None:
    """The ``seq`` of a payload the codec refused if its header still says it is ``uav_id``'s
    submission for ``turn`` (0 for a bad seq), else None: such a submission ends that turn at once
    with the codec's reason instead of leaving it open until its deadline."""
    try:
        head = P.unpack(payload)
    except ProtocolError:
        return None  # not even a message: nothing says it is this turn's submission
    t, seq = head.get("turn"), head.get("seq")
    if head.get("type") != "submission" or head.get("uav_id") != uav_id or type(t) is not int or t != turn:
        return None
    return seq if type(seq) is int and 0 <= seq <= P.MAX_SEQ else 0


#: how far a request's start may be from the UAV's own latest telemetry (position, velocity)
START_TOLERANCE_M = 0.1
START_TOLERANCE_M_S = 0.1


class PositionReports:
    """The latest telemetry state of each UAV id (bounded: ``max_ids``; with a registry only its ids)."""

    def __init__(self, registry: Registry | None, max_ids: int) -> None:
        self.registry = registry
        self.max_ids = max_ids
        self.latest: dict[str, tuple[float, ...]] = {}

    def report(self, msg: P.Telemetry) -> None:
        uid = msg.uav_id
        if (self.registry is not None and uid not in self.registry) or \
                (uid not in self.latest and len(self.latest) >= self.max_ids):
            return
        self.latest[uid] = tuple(msg.state)

    def start_problem(self, msg: P.Request) -> tuple[str, str] | None:
        """A final ``bad_start`` when the request's start is not where the UAV's own latest telemetry
        puts it; None when it is, or when the UAV has sent no telemetry (nothing to compare with)."""
        state = self.latest.get(msg.uav_id)
        if state is None:
            return None
        dp = math.dist(msg.start_state[:3], state[:3])
        dv = math.dist(msg.start_state[3:], state[3:])
        if dp <= START_TOLERANCE_M and dv <= START_TOLERANCE_M_S:
            return None
        return "bad_start", (f"bad_start: the requested start is {dp:.3g} m and {dv:.3g} m/s from where this UAV's "
                             f"own telemetry puts it (tolerance {START_TOLERANCE_M:g} m, {START_TOLERANCE_M_S:g} m/s)")
