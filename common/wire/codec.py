"""The msgpack codec of the protocol: :func:`encode` / :func:`decode`, which dispatch on type to
one small pure ``encode_<type>(msg) -> bytes`` and ``_decode_<type>(map) -> msg`` per message,
plus typed decoders for payloads that can only be of one type (:func:`decode_request`,
:func:`decode_commit`, :func:`decode_status`: a journal's records, the NM's status).

Decoding is strict because payloads come from the network:

* a total payload cap (:data:`MAX_PAYLOAD_BYTES`) checked before msgpack sees the bytes;
* ``msgpack.unpackb`` with explicit limits on string, binary, array and map sizes, no ext types,
  string map keys only;
* every field is type-, range- and shape-checked; unknown fields are refused
  (the readers of :mod:`atm4d.common.wire.fields`);
* numpy arrays travel as ``{"dtype", "shape", "data"}`` maps with an allow-list of dtypes and
  size checks before ``numpy.frombuffer``.

Anything wrong raises :class:`~atm4d.common.errors.ProtocolError` (a ``ValueError``) with a
``code`` saying which kind of refusal it is; nothing here uses ``assert`` on input. Callers log,
count and drop such messages.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from atm4d.common.choices import (CONFORMANCE_STATUSES, FORMULATIONS, MODES, PHASES, POLYHEDRA, REJECT_CODES, VARIANTS,
                                  PlanChoice)
from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.params import Params, Vehicle, section_from_dict, vehicle_to_dict
from atm4d.common.types import MAX_AGE_STEPS, MAX_ID_LEN, SolveStatus, UavPlan

from atm4d.common.wire.fields import (MAX_CLOCK_STEP, _bool, _fields, _float, _id, _int, _opt_int, _opt_vec,
                                      _packb, _str, _vec, decode_array, encode_array, unpack)
from atm4d.common.wire.bounds import InboundBounds, TypeBounds, bounds_of
from atm4d.common.obstacles import MAX_POLYGON_VERTICES, circumscribed_polygon, zone_obstacles
from atm4d.common.wire.counters import clean_text
from atm4d.common.wire.messages import (MAX_PLANS, MAX_ZONE_AUTHORISED, MAX_ZONE_WINDOWS, MAX_REASON_LEN, MAX_SEQ, MAX_STEPS, NM_INBOUND, PROTOCOL_VERSION, Ack,
                                        Arrivals, Clock, Commit, Conformance, Grant, Message, Reject, Request, Status, Submission, Sync,
                                        Telemetry, Zone, parse_key)


# --------------------------------------------------------------------------- shared pieces


def _vehicle_from(obj: Any, what: str) -> Vehicle:
    if not isinstance(obj, dict):
        raise ProtocolError(f"{what}: vehicle must be a map", code="bad_field")
    try:
        return section_from_dict(Vehicle, obj, what)
    except (ConfigError, TypeError) as exc:
        raise ProtocolError(f"{what}: {exc}", code="bad_field") from None


def _params_from(obj: Any) -> Params:
    try:
        return Params.from_dict(obj)
    except (ConfigError, TypeError) as exc:
        raise ProtocolError(f"params: {exc}", code="bad_field") from None


def plan_to_wire(plan: UavPlan) -> dict[str, Any]:
    """A committed plan as a plain map (everything an agent needs to avoid it)."""
    return {
        "uav_id": plan.uav_id,
        "vehicle": vehicle_to_dict(plan.vehicle),
        "start": list(plan.start_state),
        "target": list(plan.target_m),
        "controls": encode_array(plan.controls_n),
        "means": encode_array(plan.mean_states),
        "radii": encode_array(plan.radii_m),
        "arrival": int(plan.arrival_step),
        # the airspace clock, additive: absent (every batch) means departure at step 0
        **({"start_step": int(plan.start_step)} if plan.start_step else {}),
        # a start predicted with this many steps of error (a re-plan in flight); absent: exact
        **({"age": int(plan.start_age_steps)} if plan.start_age_steps else {}),
    }


_PLAN_FIELDS = {"uav_id", "vehicle", "start", "target", "controls", "means", "radii", "arrival"}
_PLAN_OPTIONAL = {"start_step", "age"}


def plan_from_wire(obj: Any, what: str = "plan") -> UavPlan:
    """Inverse of :func:`plan_to_wire`, with shape checks (T = len(controls))."""
    if not isinstance(obj, dict):
        raise ProtocolError(f"{what} must be a map", code="bad_field")
    keys = set(obj)
    if not _PLAN_FIELDS <= keys <= _PLAN_FIELDS | _PLAN_OPTIONAL:
        raise ProtocolError(f"{what}: fields {sorted(keys)[:12]} != {sorted(_PLAN_FIELDS)} (+ optional "
                            f"{sorted(_PLAN_OPTIONAL)})", code="bad_field")
    uav_id = _id(obj)
    controls = decode_array(obj["controls"], f"{what}.controls", (None, 3))
    t = controls.shape[0]
    if not 1 <= t <= MAX_STEPS:
        raise ProtocolError(f"{what}: horizon {t} not in [1, {MAX_STEPS}]", code="bad_field")
    means = decode_array(obj["means"], f"{what}.means", (t + 1, 6))
    radii = decode_array(obj["radii"], f"{what}.radii", (t + 1,))
    if np.any(radii < 0):
        raise ProtocolError(f"{what}: negative radii", code="bad_field")
    arrival = _int(obj, "arrival", 0, t + 1)
    try:
        return UavPlan(
            uav_id=uav_id,
            vehicle=_vehicle_from(obj["vehicle"], f"{what}.vehicle"),
            start_state=_vec(obj, "start", 6),
            target_m=_vec(obj, "target", 3),
            controls_n=controls,
            mean_states=means,
            radii_m=radii,
            arrival_step=arrival,
            start_step=_int(obj, "start_step", 0, MAX_CLOCK_STEP) if "start_step" in obj else 0,
            start_age_steps=_int(obj, "age", 0, MAX_AGE_STEPS) if "age" in obj else 0,
        )
    except ConfigError as exc:
        raise ProtocolError(f"{what}: {exc}", code="bad_field") from None


def _plans_from(obj: Any, what: str) -> tuple[UavPlan, ...]:
    if not isinstance(obj, list) or len(obj) > MAX_PLANS:
        raise ProtocolError(f"{what} must be a list of at most {MAX_PLANS} plans", code="bad_field")
    plans = tuple(plan_from_wire(p, f"{what}[{i}]") for i, p in enumerate(obj))
    ids = [p.uav_id for p in plans]
    if len(set(ids)) != len(ids):
        raise ProtocolError(f"{what}: duplicate uav ids", code="bad_id")
    return plans


def _head(mtype: str, seq: int) -> dict[str, Any]:
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= MAX_SEQ:
        raise ProtocolError(f"seq must be an int in [0, {MAX_SEQ}], got {seq!r}", code="bad_field")
    return {"v": PROTOCOL_VERSION, "type": mtype, "seq": int(seq)}


# --------------------------------------------------------------------------- request


def encode_request(m: Request) -> bytes:
    d = _head("request", m.seq)
    d.update(
        uav_id=m.uav_id,
        start=[float(x) for x in m.start_state],
        target=[float(x) for x in m.target_m],
        vehicle=None if m.vehicle is None else vehicle_to_dict(m.vehicle),
        prev_control=None if m.prev_control_n is None else [float(x) for x in m.prev_control_n],
        earliest_step=int(m.earliest_step),
        **({"latest_step": int(m.latest_step)} if m.latest_step is not None else {}),
        index=None if m.index is None else int(m.index),
        pid=None if m.pid is None else int(m.pid),
        sent_s=float(m.sent_s),
    )
    return _packb(d)


def _decode_request(o: dict[str, Any]) -> Request:
    _fields(o, "request", {"seq", "uav_id", "start", "target"},
            {"vehicle", "prev_control", "earliest_step", "latest_step", "index", "pid", "sent_s"})
    vehicle = None if o.get("vehicle") is None else _vehicle_from(o["vehicle"], "request.vehicle")
    return Request(
        uav_id=_id(o),
        seq=_int(o, "seq"),
        start_state=_vec(o, "start", 6),
        target_m=_vec(o, "target", 3),
        vehicle=vehicle,
        prev_control_n=_opt_vec(o, "prev_control", 3),
        earliest_step=_int(o, "earliest_step", 0, MAX_CLOCK_STEP) if "earliest_step" in o else 0,
        latest_step=_opt_int(o, "latest_step", 0, MAX_CLOCK_STEP),
        index=_opt_int(o, "index", 0, 1 << 31),
        pid=_opt_int(o, "pid", 0, 1 << 31),
        sent_s=_float(o, "sent_s") if "sent_s" in o else 0.0,
    )


def decode_request(payload: bytes) -> Request:
    return _decode_request(unpack(payload))


# --------------------------------------------------------------------------- ack


def encode_ack(m: Ack) -> bytes:
    d = _head("ack", m.seq)
    d.update(uav_id=m.uav_id, ref_seq=int(m.ref_seq), position=None if m.position is None else int(m.position))
    return _packb(d)


def _decode_ack(o: dict[str, Any]) -> Ack:
    _fields(o, "ack", {"seq", "uav_id", "ref_seq"}, {"position"})
    return Ack(uav_id=_id(o), seq=_int(o, "seq"), ref_seq=_int(o, "ref_seq"),
               position=_opt_int(o, "position", 0, MAX_PLANS * 16))


# --------------------------------------------------------------------------- grant



def encode_grant(m: Grant) -> bytes:
    d = _head("grant", m.seq)
    d.update(
        uav_id=m.uav_id,
        turn=int(m.turn),
        version=int(m.version),
        committed=[plan_to_wire(p) for p in m.committed],
        deadline_s=float(m.deadline_s),
        params=m.params.to_dict(),
        variant=m.choice.variant,
        polyhedron=m.choice.polyhedron,
        formulation=m.choice.formulation,
    )
    if m.window is not None:  # live service only: a batch grant is sent as before
        d.update(window=[int(m.window[0]), int(m.window[1])], clock_step=int(m.clock_step),
                 step_wall_s=float(m.step_wall_s))
        if m.replan_state is not None:
            d.update(replan_state=[float(x) for x in m.replan_state],
                     replan_prev=[float(x) for x in m.replan_prev_n])
            if m.replan_age_steps:
                d.update(replan_age=int(m.replan_age_steps))
        if m.budget_s is not None:
            d.update(budget_s=float(m.budget_s))
        if m.fallback:
            d.update(fallback=True)
    return _packb(d)


def _live_grant(o: dict[str, Any]) -> dict[str, Any]:
    """The live fields of a grant (all three or none)."""
    present = {"window", "clock_step", "step_wall_s"} & set(o)
    if not present:
        if "replan_state" in o or "replan_prev" in o or "replan_age" in o or "budget_s" in o or "fallback" in o:
            raise ProtocolError("grant: a re-plan, a turn budget or a fallback needs a window", code="missing_field")
        return {}
    if len(present) != 3:
        raise ProtocolError("grant: window, clock_step and step_wall_s come together", code="missing_field")
    w = o["window"]
    if not isinstance(w, list) or len(w) != 2:
        raise ProtocolError("grant: window must be [first, last]", code="bad_field")
    first, last = (_int({"w": x}, "w", 0, MAX_CLOCK_STEP) for x in w)
    if last < first:
        raise ProtocolError(f"grant: window [{first}, {last}] ends before it starts", code="bad_field")
    out = {"window": (first, last), "clock_step": _int(o, "clock_step", 0, MAX_CLOCK_STEP),
           "step_wall_s": _float(o, "step_wall_s", 1e-4, 3600.0)}
    if "budget_s" in o:
        out["budget_s"] = _float(o, "budget_s", 1e-3, 1e6)
    if "fallback" in o:
        out["fallback"] = _bool(o, "fallback")
    if ("replan_state" in o) != ("replan_prev" in o):
        raise ProtocolError("grant: replan_state and replan_prev come together", code="missing_field")
    if "replan_age" in o and "replan_state" not in o:
        raise ProtocolError("grant: replan_age needs replan_state", code="missing_field")
    if "replan_state" in o:
        out.update(replan_state=_vec(o, "replan_state", 6), replan_prev_n=_vec(o, "replan_prev", 3))
        if "replan_age" in o:
            out.update(replan_age_steps=_int(o, "replan_age", 0, MAX_AGE_STEPS))
    return out


def _decode_grant(o: dict[str, Any]) -> Grant:
    _fields(o, "grant", {"seq", "uav_id", "turn", "version", "committed", "deadline_s", "params",
                         "variant", "polyhedron", "formulation"},
            {"window", "clock_step", "step_wall_s", "replan_state", "replan_prev", "replan_age", "budget_s",
             "fallback"})
    params = _params_from(o["params"])
    committed = _plans_from(o["committed"], "grant.committed")
    for p in committed:
        if p.horizon_steps != params.planning.horizon_steps:
            raise ProtocolError(f"grant: committed plan {p.uav_id} has horizon {p.horizon_steps}, "
                                f"params say {params.planning.horizon_steps}", code="bad_field")
    return Grant(
        uav_id=_id(o),
        seq=_int(o, "seq"),
        turn=_int(o, "turn", 1),
        version=_int(o, "version"),
        committed=committed,
        deadline_s=_float(o, "deadline_s", 0.0, 1e6),
        params=params,
        choice=PlanChoice(_str(o, "variant", 32, VARIANTS), _str(o, "polyhedron", 32, POLYHEDRA),
                          _str(o, "formulation", 32, FORMULATIONS)),
        **_live_grant(o),
    )


# --------------------------------------------------------------------------- submission

STATUSES = tuple(s.value for s in SolveStatus)


def encode_submission(m: Submission) -> bytes:
    d = _head("submission", m.seq)
    has = m.controls_n is not None
    d.update(
        uav_id=m.uav_id,
        turn=int(m.turn),
        version=int(m.version),
        status=SolveStatus(m.status).value,
        controls=encode_array(m.controls_n) if has else None,
        means=encode_array(m.mean_states) if has else None,
        radii=encode_array(m.radii_m) if has else None,
        arrival=int(m.arrival_step) if has and m.arrival_step is not None else None,
        solve_time_s=float(m.solve_time_s),
        message=str(m.message)[:MAX_REASON_LEN],
    )
    if has and m.start_step:  # additive: a plan departing at step 0 is sent as before
        d["start_step"] = int(m.start_step)
    return _packb(d)


def _decode_submission(o: dict[str, Any]) -> Submission:
    _fields(o, "submission", {"seq", "uav_id", "turn", "version", "status", "solve_time_s"},
            {"controls", "means", "radii", "arrival", "message", "start_step"})
    status = SolveStatus(_str(o, "status", 32, STATUSES))
    parts = [o.get(k) for k in ("controls", "means", "radii", "arrival")]
    has_plan = any(p is not None for p in parts) if status.stopped else status is SolveStatus.OPTIMAL
    if has_plan:
        if any(p is None for p in parts):
            raise ProtocolError("submission: a plan needs controls, means, radii and arrival", code="bad_field")
        controls = decode_array(o["controls"], "submission.controls", (None, 3))
        t = controls.shape[0]
        if not 1 <= t <= MAX_STEPS:
            raise ProtocolError(f"submission: horizon {t} not in [1, {MAX_STEPS}]", code="bad_field")
        means = decode_array(o["means"], "submission.means", (t + 1, 6))
        radii = decode_array(o["radii"], "submission.radii", (t + 1,))
        arrival = _int(o, "arrival", 0, t + 1)
        start_step = _int(o, "start_step", 0, MAX_CLOCK_STEP) if "start_step" in o else 0
    else:
        if any(p is not None for p in parts) or "start_step" in o:
            raise ProtocolError(f"submission: status {status.value} must not carry a plan", code="bad_field")
        controls = means = radii = arrival = None
        start_step = 0
    return Submission(
        uav_id=_id(o),
        seq=_int(o, "seq"),
        turn=_int(o, "turn", 1),
        version=_int(o, "version"),
        status=status,
        controls_n=controls,
        mean_states=means,
        radii_m=radii,
        arrival_step=arrival,
        start_step=start_step,
        solve_time_s=_float(o, "solve_time_s", 0.0),
        message=_str(o, "message", MAX_REASON_LEN) if "message" in o else "",
    )


def submission_from_result(uav_id: str, seq: int, turn: int, version: int, result: Any) -> Submission:
    """Build a submission from a :class:`~atm4d.common.types.SolveResult` of ``plan_distributed``."""
    if result.plans:
        p = result.plans[0]
        return Submission(uav_id, seq, turn, version, result.status, p.controls_n, p.mean_states, p.radii_m,
                          int(p.arrival_step), float(result.solve_time_s), str(result.message)[:MAX_REASON_LEN],
                          start_step=int(p.start_step))
    status = SolveStatus.ERROR if result.status is SolveStatus.OPTIMAL else result.status  # (an optimum without its plan)
    return Submission(uav_id, seq, turn, version, status, solve_time_s=float(result.solve_time_s),
                      message=str(result.message)[:MAX_REASON_LEN])


# --------------------------------------------------------------------------- commit


def encode_commit(m: Commit) -> bytes:
    if m.kind not in ("delta", "full"):
        raise ProtocolError(f"commit kind must be delta or full, got {m.kind!r}", code="bad_field")
    d = _head("commit", m.seq)
    times = list(m.solve_times_s) or [0.0] * len(m.plans)
    d.update(version=int(m.version), kind=m.kind, plans=[plan_to_wire(p) for p in m.plans], count=int(m.count),
             solve_times_s=[float(x) for x in times])
    return _packb(d)


def _decode_commit(o: dict[str, Any]) -> Commit:
    _fields(o, "commit", {"seq", "version", "kind", "plans", "count"}, {"solve_times_s"})
    kind = _str(o, "kind", 8, ("delta", "full"))
    plans = _plans_from(o["plans"], "commit.plans")
    version = _int(o, "version")
    count = _int(o, "count", 0, MAX_PLANS)
    if kind == "full" and count != len(plans):
        raise ProtocolError(f"commit: full set of {len(plans)} plans but count {count}", code="bad_field")
    if kind == "delta" and (version < 1 or count < len(plans)):
        raise ProtocolError(f"commit: delta version {version} with {len(plans)} plans and count {count}", code="bad_field")
    times: tuple[float, ...] = ()
    if o.get("solve_times_s") is not None:
        times = _vec(o, "solve_times_s", len(plans))
    return Commit(seq=_int(o, "seq"), version=version, kind=kind, plans=plans, count=count, solve_times_s=times)


def decode_commit(payload: bytes) -> Commit:
    return _decode_commit(unpack(payload))


# --------------------------------------------------------------------------- reject


def encode_reject(m: Reject) -> bytes:
    if m.code not in REJECT_CODES:
        raise ProtocolError(f"unknown reject code {m.code!r}", code="bad_field")
    d = _head("reject", m.seq)
    d.update(uav_id=m.uav_id, code=m.code, reason=str(m.reason)[:MAX_REASON_LEN], final=bool(m.final),
             turn=int(m.turn), ref_seq=int(m.ref_seq), solve_time_s=float(m.solve_time_s))
    return _packb(d)


def _decode_reject(o: dict[str, Any]) -> Reject:
    _fields(o, "reject", {"seq", "uav_id", "code", "reason", "final"}, {"turn", "ref_seq", "solve_time_s"})
    return Reject(
        uav_id=_id(o),
        seq=_int(o, "seq"),
        code=_str(o, "code", 32, REJECT_CODES),
        reason=_str(o, "reason", MAX_REASON_LEN),
        final=_bool(o, "final"),
        turn=_int(o, "turn") if "turn" in o else 0,
        ref_seq=_int(o, "ref_seq") if "ref_seq" in o else 0,
        solve_time_s=_float(o, "solve_time_s", 0.0) if "solve_time_s" in o else 0.0,
    )


# --------------------------------------------------------------------------- telemetry


def encode_telemetry(m: Telemetry) -> bytes:
    d = _head("telemetry", m.seq)
    d.update(uav_id=m.uav_id, step=int(m.step), time_s=float(m.time_s), state=[float(x) for x in m.state],
             planned=[float(x) for x in m.planned], done=bool(m.done))
    if m.force_n is not None:  # closed-loop flights only: open-loop telemetry is unchanged
        d.update(force=[float(x) for x in m.force_n], saturated=bool(m.saturated))
    return _packb(d)


def _decode_telemetry(o: dict[str, Any]) -> Telemetry:
    _fields(o, "telemetry", {"seq", "uav_id", "step", "time_s", "state", "planned", "done"}, {"force", "saturated"})
    if ("force" in o) != ("saturated" in o):
        raise ProtocolError("telemetry: force and saturated come together", code="missing_field")
    closed = {"force_n": _vec(o, "force", 3), "saturated": _bool(o, "saturated")} if "force" in o else {}
    return Telemetry(uav_id=_id(o), seq=_int(o, "seq"), step=_int(o, "step", 0, MAX_STEPS),
                     time_s=_float(o, "time_s", 0.0), state=_vec(o, "state", 6), planned=_vec(o, "planned", 6),
                     done=_bool(o, "done"), **closed)


# --------------------------------------------------------------------------- sync


def encode_sync(m: Sync) -> bytes:
    d = _head("sync", m.seq)
    d.update(uav_id=m.uav_id, have_version=int(m.have_version))
    return _packb(d)


def _decode_sync(o: dict[str, Any]) -> Sync:
    _fields(o, "sync", {"seq", "uav_id", "have_version"})
    return Sync(uav_id=_id(o), seq=_int(o, "seq"), have_version=_int(o, "have_version"))


# --------------------------------------------------------------------------- status



def encode_status(m: Status) -> bytes:
    d = _head("status", m.seq)
    d.update(phase=m.phase, mode=m.mode, version=int(m.version),
             expected=None if m.expected is None else int(m.expected), received=int(m.received),
             admitted=int(m.admitted), rejected=int(m.rejected), turn=int(m.turn), holder=m.holder)
    if m.clock_step is not None:  # live service only
        d["clock_step"] = int(m.clock_step)
    return _packb(d)


def _decode_status(o: dict[str, Any]) -> Status:
    _fields(o, "status", {"seq", "phase", "mode", "version", "expected", "received", "admitted", "rejected",
                          "turn", "holder"}, {"clock_step"})
    holder = _str(o, "holder", MAX_ID_LEN)
    if holder:
        holder = _id(o, "holder")
    return Status(seq=_int(o, "seq"), phase=_str(o, "phase", 16, PHASES), mode=_str(o, "mode", 16, MODES),
                  version=_int(o, "version"), expected=_opt_int(o, "expected", 0, 1 << 31),
                  received=_int(o, "received"), admitted=_int(o, "admitted"), rejected=_int(o, "rejected"),
                  turn=_int(o, "turn"), holder=holder, clock_step=_opt_int(o, "clock_step", 0, MAX_CLOCK_STEP))


def decode_status(payload: bytes) -> Status:
    return _decode_status(unpack(payload))


# --------------------------------------------------------------------------- conformance


def encode_conformance(m: Conformance) -> bytes:
    d = _head("conformance", m.seq)
    d.update(uav_id=m.uav_id, step=int(m.step), state=[float(x) for x in m.state],
             deviation_m=float(m.deviation_m), radius_m=float(m.radius_m), samples=int(m.samples), status=m.status)
    return _packb(d)


def _decode_conformance(o: dict[str, Any]) -> Conformance:
    _fields(o, "conformance", {"seq", "uav_id", "step", "state", "deviation_m", "radius_m", "samples", "status"})
    return Conformance(uav_id=_id(o), seq=_int(o, "seq"), step=_int(o, "step", 0, MAX_CLOCK_STEP),
                       state=_vec(o, "state", 6), deviation_m=_float(o, "deviation_m", 0.0, 1e9),
                       radius_m=_float(o, "radius_m", 0.0, 1e9), samples=_int(o, "samples", 1, MAX_STEPS),
                       status=_str(o, "status", 32, CONFORMANCE_STATUSES))


# --------------------------------------------------------------------------- the simulated clock

#: UAV ids one Clock or Arrivals message may name
MAX_IDS_PER_STEP = 4096


def _ids(o: dict[str, Any], name: str) -> tuple[str, ...]:
    x = o[name]
    if not isinstance(x, list) or len(x) > MAX_IDS_PER_STEP:
        raise ProtocolError(f"field {name!r} must be a list of at most {MAX_IDS_PER_STEP} uav ids", code="bad_field")
    out = tuple(_id({name: v}, name) for v in x)
    if len(set(out)) != len(out):
        raise ProtocolError(f"field {name!r} names a uav id twice", code="bad_field")
    return out


def encode_clock(m: Clock) -> bytes:
    d = _head("clock", m.seq)
    d.update(step=int(m.step), gone=list(m.gone))
    return _packb(d)


def _decode_clock(o: dict[str, Any]) -> Clock:
    _fields(o, "clock", {"seq", "step", "gone"})
    return Clock(seq=_int(o, "seq"), step=_int(o, "step", 0, MAX_CLOCK_STEP), gone=_ids(o, "gone"))


def encode_arrivals(m: Arrivals) -> bytes:
    d = _head("arrivals", m.seq)
    d.update(step=int(m.step), uav_ids=list(m.uav_ids))
    if m.zone_ids:
        d["zone_ids"] = list(m.zone_ids)
    return _packb(d)


def _decode_arrivals(o: dict[str, Any]) -> Arrivals:
    _fields(o, "arrivals", {"seq", "step", "uav_ids"}, {"zone_ids"})
    return Arrivals(seq=_int(o, "seq"), step=_int(o, "step", 0, MAX_CLOCK_STEP), uav_ids=_ids(o, "uav_ids"),
                    zone_ids=_ids(o, "zone_ids") if "zone_ids" in o else ())


# --------------------------------------------------------------------------- a published zone


def encode_zone(m: Zone) -> bytes:
    d = _head("zone", m.seq)
    d["zone"] = dict(m.zone)
    if m.step is not None:
        d["step"] = int(m.step)
    return _packb(d)


def _decode_zone(o: dict[str, Any]) -> Zone:
    _fields(o, "zone", {"seq", "zone"}, {"step"})
    table = o["zone"]
    if not isinstance(table, dict):
        raise ProtocolError("field 'zone' must be a map", code="bad_field")
    windows, authorised = table.get("active_steps", []), table.get("authorised", [])
    if (isinstance(windows, list) and len(windows) > MAX_ZONE_WINDOWS) or \
            (isinstance(authorised, list) and len(authorised) > MAX_ZONE_AUTHORISED):
        raise ProtocolError(f"zone: at most {MAX_ZONE_WINDOWS} windows and {MAX_ZONE_AUTHORISED} authorised UAVs",
                            code="bad_field")
    try:  # the scenario's recipe: a zone that decodes is one the NM can plan against
        zone_obstacles(table, "zone")
    except (ConfigError, TypeError, ValueError) as exc:
        raise ProtocolError(f"zone: {clean_text(exc)}", code="bad_field") from None
    return Zone(seq=_int(o, "seq"), zone=table, step=_opt_int(o, "step", 0, MAX_CLOCK_STEP))


# --------------------------------------------------------------------------- dispatch


def check_key_id(key_expr: str, msg: Message) -> None:
    """Refuse (``wrong_id``) a message whose body's ``uav_id`` is not the id of the per-UAV key it
    came on: a UAV may publish only under its own key, so a body naming another UAV is a forgery
    whatever the router let through."""
    _, key_id = parse_key(key_expr)
    body_id = getattr(msg, "uav_id", key_id)
    if body_id != key_id:
        raise ProtocolError(f"body id {body_id!r} differs from the key id {key_id!r}", code="wrong_id")


def decode_inbound(key_expr: str, payload: bytes, bounds: InboundBounds | None = None) -> Message:
    """A message the NM takes (:data:`NM_INBOUND`) on ``key_expr``: the key's channel names the one
    type it may carry, decoded under that type's ``bounds`` (the caller checks :func:`check_key_id`)."""
    channel, _ = parse_key(key_expr)
    mtype = NM_INBOUND.get(channel)
    if mtype is None:
        raise ProtocolError(f"the NM does not take {channel!r} messages", code="bad_key")
    return decode(payload, expect=mtype, bounds=None if bounds is None else bounds.of(mtype))

_DECODERS: dict[str, Callable[[dict[str, Any]], Message]] = {
    "request": _decode_request,
    "ack": _decode_ack,
    "grant": _decode_grant,
    "submission": _decode_submission,
    "commit": _decode_commit,
    "reject": _decode_reject,
    "telemetry": _decode_telemetry,
    "sync": _decode_sync,
    "status": _decode_status,
    "conformance": _decode_conformance,
    "clock": _decode_clock,
    "arrivals": _decode_arrivals,
    "zone": _decode_zone,
}

_ENCODERS: dict[type, Callable[[Any], bytes]] = {
    Request: encode_request,
    Ack: encode_ack,
    Grant: encode_grant,
    Submission: encode_submission,
    Commit: encode_commit,
    Reject: encode_reject,
    Telemetry: encode_telemetry,
    Sync: encode_sync,
    Status: encode_status,
    Conformance: encode_conformance,
    Clock: encode_clock,
    Arrivals: encode_arrivals,
    Zone: encode_zone,
}


def encode(m: Message) -> bytes:
    """Encode any message dataclass of this module."""
    try:
        enc = _ENCODERS[type(m)]
    except KeyError:
        raise ProtocolError(f"not a protocol message: {type(m).__name__}", code="bad_field") from None
    return enc(m)


def decode(payload: bytes, expect: str | tuple[str, ...] | None = None, bounds: TypeBounds | None = None) -> Message:
    """Decode any message; ``expect`` restricts the accepted type(s); ``bounds`` are the tighter
    decoding bounds of the expected type (:mod:`atm4d.common.wire.bounds`)."""
    obj = unpack(payload, bounds)
    mtype = obj["type"]
    if expect is not None and mtype not in ((expect,) if isinstance(expect, str) else expect):
        raise ProtocolError(f"expected {expect!r}, got a {mtype[:32]!r} message", code="wrong_type")
    dec = _DECODERS.get(mtype)
    if dec is None:
        raise ProtocolError(f"unknown message type {mtype[:32]!r}", code="wrong_type")
    return dec(obj)


# --------------------------------------------------------------------------- bounds of what the NM takes


def largest_messages(horizon_steps: int) -> dict[str, bytes]:
    """The largest valid message of each type the NM takes, for ``horizon_steps``."""
    t = int(horizon_steps)
    uid = "u" * MAX_ID_LEN
    big = 1.0e300  # every float packs to 9 bytes
    vehicle = Vehicle(mass_kg=big, sigma_alpha_m_s2=(big, big, big), noise_reading="variance",
                      chassis_radius_m=big, u_max_n=big, du_max_n=big, v_max_m_s=big)
    widest = "\U0010ffff" * MAX_REASON_LEN  # 4 bytes a character in UTF-8
    return {
        "request": encode(Request(uid, MAX_SEQ, (big,) * 6, (big,) * 3, vehicle, (big,) * 3,
                                  earliest_step=MAX_CLOCK_STEP, index=1 << 31, pid=1 << 31, sent_s=big,
                                  latest_step=MAX_CLOCK_STEP)),
        "submission": encode(Submission(uid, MAX_SEQ, MAX_SEQ, MAX_SEQ, SolveStatus.INTERRUPTED, np.full((t, 3), big),
                                        np.full((t + 1, 6), big), np.full(t + 1, big), t + 1, big, widest,
                                        start_step=MAX_CLOCK_STEP)),
        "sync": encode(Sync(uid, MAX_SEQ, MAX_SEQ)),
        "telemetry": encode(Telemetry(uid, MAX_SEQ, MAX_STEPS, big, (big,) * 6, (big,) * 6, True, (big,) * 3, True)),
        # (a valid zone: the id leaves room for its windows' "#64", the polygon is convex)
        "zone": encode(Zone(MAX_SEQ, {
            "id": "z" * 124, "name": widest, "restriction": "REQ_AUTHORISATION",
            "authorised": [uid] * MAX_ZONE_AUTHORISED,
            "polygon_m": [list(p) for p in circumscribed_polygon((0.0, 0.0), 1e9, MAX_POLYGON_VERTICES)],
            "z_min_m": -big, "z_max_m": big,
            "active_steps": [[MAX_CLOCK_STEP, MAX_CLOCK_STEP]] * MAX_ZONE_WINDOWS}, MAX_CLOCK_STEP)),
    }


def inbound_bounds(horizon_steps: int) -> InboundBounds:
    """The decoding bounds of every type the NM takes, from its largest valid message for ``horizon_steps``."""
    return InboundBounds(int(horizon_steps), {k: bounds_of(v) for k, v in largest_messages(horizon_steps).items()})
