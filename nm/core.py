"""The Network Manager as a state machine over a :class:`~atm4d.common.wire.transport.Transport`.

The NM admits UAVs into the airspace. It never trusts a message: each payload is decoded with
the strict codec of :mod:`atm4d.common.wire.protocol`; a malformed one is logged, counted and dropped.

Distributed mode (Distributed Dodecahedron, one UAV at a time)::

    agent --request--> NM            (atm4d/req/<id>)
    NM    --grant----> agent         (atm4d/grant/<id>: turn, committed set, deadline, params)
    agent --submission--> NM         (atm4d/plan/<id>: controls, means, radii, arrival)
    NM    --commit---> all           (atm4d/commit: version v+1, the new plan)
       or --reject---> agent         (atm4d/reject/<id>: code, reason)

Before committing, the NM checks that the submission is for the current turn and comes from the
UAV holding it, rebuilds the plan from the *request's* start, target and vehicle, and runs the
independent validator (:func:`atm4d.common.validator.check_plans`) against every committed plan.

Centralized mode: the NM collects a batch of requests and solves it itself
with the one admission loop, :func:`atm4d.common.planning.run.admit` (joint first, then one by one
against the committed set), in a worker thread, then
commits every admitted plan in one version and rejects the others with the planner's reason.

Batches and turns (:mod:`atm4d.nm.scheduling`): with ``expect=N`` the first batch closes when N
requests have arrived (or ``collect_timeout_s`` after the first one); requests are then put in scenario order (their
``index``, else arrival) and ordered by :func:`atm4d.common.planning.run.order_requests`, which makes the
result equal to an in-process :func:`atm4d.common.planning.run.run_scenario`. Without ``expect`` a batch
closes ``window_s`` after its first request (0 = at once).

Threads: transport callbacks only enqueue; one loop thread owns all state (so no locks on it);
solves (centralized) run in a worker thread that enqueues its result. Agents solve in their own
processes.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import queue
import threading
import time
from typing import Any, Callable, Sequence

from atm4d.common.wire import protocol as P
from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.wire.faults import SimFaults
from atm4d.common.wire.signing import AuthorityVerifier, NmSigner, StampGuard
from atm4d.common.wire.transport import Handle, Transport
from atm4d.common.types import RunResult, UavOutcome, UavPlan, UavRequest, check_uav_id
from atm4d.common.vertiports import PadBook

from atm4d.nm import centralized, live, recovery, scheduling, submissions, zones
from atm4d.nm.admission import (PositionReports, normalize_request, start_conflict, submission_for_turn,
                                window_problem)
from atm4d.nm.decoding import DecodeWorker, decode_event
from atm4d.nm.intake import Intake, TokenBucket
from atm4d.nm.outbox import Outbox
from atm4d.nm.recording import NmRecorder
from atm4d.nm.config import NmConfig, NmStats, OpenTurn, QueuedRequest
from atm4d.nm.simfaults import FaultHold
from atm4d.nm.state import LiveState

log = logging.getLogger("atm4d.nm")

#: events handled in one drain of the loop queue (one journal transaction, then the publications)
DRAIN_MAX = 256

#: the largest announcement of a step's arrivals the NM decodes
ARRIVALS_MAX_BYTES = 1 << 16

#: status publishes a second before they coalesce (a burst of changes costs one status per 1/STATUS_HZ s)
STATUS_HZ = 20.0


class NmCore:
    """The NM. ``start()`` subscribes and starts the loop; ``done`` is set when every expected
    request is decided; ``result()`` gives the :class:`~atm4d.common.types.RunResult` so far.

    ``records``: an object with ``write(record)`` (a :class:`atm4d.common.outputs.records.RecordWriter`) for
    the Rerun recording; ``batch_solver``: override of the centralized batch solver (tests).

    The helper modules (scheduling, submissions, live, replan, centralized, recovery) see it as
    an :class:`~atm4d.nm.state.NmContext`: its public attributes and methods, nothing private.
    """

    def __init__(self, transport: Transport, config: NmConfig, *, records: Any = None,
                 clock: Callable[[], float] = time.monotonic,
                 batch_solver: centralized.BatchSolver | None = None,
                 journal: Any = None, after_journal_commit: Callable[[int], None] | None = None,
                 recover_grace_s: float = 5.0, signer: NmSigner | None = None,
                 sim_faults: SimFaults | None = None, authority: AuthorityVerifier | None = None) -> None:
        self.t = transport
        self.signer = signer or NmSigner.generate()  # signs everything the NM publishes (signing.py)
        # the airspace authority whose zones the NM takes (nm/zones.py), and what it took of them
        self.authority = authority
        self.zone_stamps = StampGuard()
        if authority is not None and config.live is None:
            raise ConfigError("an airspace authority publishes zones into a live session (--live)")
        self.journal = journal  # atm4d.nm.journal.Journal or None
        self._after_journal_commit = after_journal_commit  # fault testing: called between write and broadcast
        self.recover_grace_s = float(recover_grace_s)
        self.recovered: dict[str, int] | None = None  # what recover() restored
        self.recovered_at: float | None = None  # the clock when recover() ran
        self.events: list[dict[str, Any]] = []  # agent losses and deadlines, with wall times
        self.cfg = config
        self.params = config.params
        self.records = records
        self.rec = NmRecorder(records, self.params)
        self.clock = clock
        self._batch_solver = batch_solver or functools.partial(centralized.solve_batch, config)
        self.stats = NmStats()
        self.rejections = P.RejectionLog(log, self.stats.counters)
        self.done = threading.Event()
        # what the NM takes is decoded under its type's bounds for this horizon (common/wire/bounds.py)
        self.bounds = P.inbound_bounds(self.params.planning.horizon_steps)
        self.intake = Intake(config.intake, config.registry, clock,  # bounded, rate-limited (intake.py)
                             {ch: self.bounds.of(t).max_bytes for ch, t in P.NM_INBOUND.items()})
        self._events: queue.Queue = queue.Queue(maxsize=config.intake.max_queue)
        self.decoder = DecodeWorker(self.bounds, self._events, self.intake.overloaded)  # off the loop (decoding.py)
        self.positions = PositionReports(config.registry, config.intake.max_ids)  # latest telemetry per id
        self._status_bucket = TokenBucket(STATUS_HZ, STATUS_HZ, clock())  # status publishes coalesce in a burst
        self._status_dirty = False
        self.out = Outbox(transport, journal, self.stats.counters)  # publications, after the journal's group commit
        self._handles: list[Handle] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._seq = 0
        self._t0 = clock()
        self._wall0 = time.time()
        # state (owned by the loop thread)
        self.requests: dict[str, QueuedRequest] = {}
        self.pending: list[str] = []  # arrived, batch not closed
        self.queue: list[str] = []  # distributed: ordered, waiting for a grant
        self.planning_order: list[str] = []
        self.outcomes: dict[str, UavOutcome] = {}
        self.committed: list[UavPlan] = []
        self.commit_times: list[float] = []
        self.version = 0
        self.turn = 0
        self.holder: OpenTurn | None = None
        self.extra: dict[str, OpenTurn] = {}  # live, parallel_turns > 1: the other open turns
        self.decided_turn: dict[str, int] = {}
        self.requeues: dict[str, int] = {}
        self.lost: set[str] = set()
        self.alive: set[str] = set()
        self.last_reply: dict[str, tuple[str, bytes]] = {}
        self.batches = 0
        self.solving = False
        self.solving_ids: set[str] = set()
        self.batch_opened_at: float | None = None
        self.first_batch_wall: float | None = None  # time.time() when the first batch closed
        self.done_wall: float | None = None
        self.phase = "collecting"
        self._last_sync = -math.inf
        self.arrivals = 0  # requests recorded so far (each one's arrival number)
        self.live = LiveState()  # the live service's (nm/live.py); its clock stays None in a batch run
        # the simulated clock's faults (nm/simfaults.py): what the NM receives, held for later steps
        self.held = FaultHold(sim_faults) if sim_faults is not None else None
        if self.held is not None and (config.live is None or not config.live.simulated):
            raise ConfigError("faults in simulated time need the live service on the simulated clock")

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Recover from the journal (if any), subscribe, announce the NM's liveliness token, start
        the loop thread; a recovered NM re-broadcasts the full committed set."""
        if self.journal is not None:
            self.journal.check_config(self.config_fingerprint())
            state = self.journal.load()
            if not state.empty:
                self.recover(state)
            self._keep_run(state.meta.get("run_id"))
        if self.cfg.live is not None:
            live.start(self)  # the clock (resumed if recovered), the conformance monitors
        # telemetry in every mode: position reports for the start check (and conformance, live)
        for kind in ("req", "plan", "sync", "telemetry"):
            self._handles.append(self.t.subscribe(P.key_all(kind), self._on_data))
        self._handles.append(self.t.subscribe_liveliness(P.key_all("alive"), self._on_live, history=True))
        if self.live.sim is not None:  # the launcher's announcements of each step's arrivals
            self._handles.append(self.t.subscribe(P.KEY_NM_ARRIVALS, self._on_arrivals))
        if self.authority is not None:  # zones signed for this run, from now on (nm/zones.py)
            self.zone_stamps = StampGuard(self.signer.run_id, time.time_ns())
            self._handles.append(self.t.subscribe(P.KEY_AUTHORITY_ZONE, self._on_zone))
        self.rec.airspace()
        self.decoder.start()
        self._thread = threading.Thread(target=self._loop, name="nm-loop", daemon=True)
        self._thread.start()
        self._handles.append(self.t.declare_token(P.KEY_NM_ALIVE))
        if self.recovered is not None:
            self._events.put(("recovered",))  # the loop re-broadcasts and re-grants
        self.publish_status()
        log.info("NM up: mode=%s order=%s seed=%s expect=%s", self.cfg.mode, self.cfg.order, self.cfg.seed,
                 self.cfg.expect)

    def _keep_run(self, journaled: Any) -> None:
        """An NM on a journal serves the journal's run: it signs with the run id journaled first
        (agents bound to it follow the restarted NM), else journals its own before it signs anything."""
        try:
            run_id = bytes.fromhex(journaled) if isinstance(journaled, str) else None
            if run_id is not None:
                self.signer = self.signer.for_run(run_id)
        except (ValueError, ConfigError):
            run_id = None
        if run_id is None:
            self.journal.record_state(run_id=self.signer.run_id.hex())
        log.info("NM run id %s", self.signer.run_id.hex())

    def config_fingerprint(self) -> dict[str, Any]:
        """What a journal must have been written under to be recovered by this NM."""
        c = self.cfg
        return {"mode": c.mode, "order": c.order, "seed": c.seed, "variant": c.choice.variant,
                "polyhedron": c.choice.polyhedron, "formulation": c.choice.formulation, "expect": c.expect,
                "params": self.params.to_dict(),
                "registry": None if c.registry is None else c.registry.to_dict(),
                **({} if c.live is None else {"live": dataclasses.asdict(c.live)})}

    # ------------------------------------------------------------------ journal

    def journal_meta(self) -> dict[str, Any]:
        meta = {"planning_order": list(self.planning_order), "queue": list(self.queue), "batches": self.batches,
                "requeues": dict(self.requeues), "turn": self.turn, "first_batch_wall": self.first_batch_wall}
        return meta if self.live.clock is None else {**meta, **live.journal_meta(self)}

    def recover(self, state: Any) -> None:
        """Rebuild the NM from a :class:`atm4d.nm.journal.JournalState` (before ``start`` subscribes)."""
        recovery.recover(self, state)

    def _on_recovered(self) -> None:
        """First loop step of a recovered NM: re-broadcast the committed set, re-send the open grant."""
        if self.version > 0:
            self.send(P.KEY_COMMIT, P.Commit(self.next_seq(), self.version, "full", tuple(self.committed),
                                             len(self.committed), tuple(self.commit_times)))
        if self.holder is not None:
            self.resend(self.holder.uav_id)
        self.rec.decision(f"recovered from the journal: {self.recovered}", "WARN")
        self.grant_next()
        self.maybe_done()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the loop and undeclare this NM's subscriptions and token (not the transport)."""
        self._stop.set()
        self.decoder.stop()
        try:
            self._events.put_nowait(("stop",))
        except queue.Full:
            pass  # the loop checks _stop at every event anyway
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        for h in reversed(self._handles):
            h.undeclare()
        self._handles.clear()

    def wait(self, timeout: float | None = None) -> bool:
        return self.done.wait(timeout)

    # ------------------------------------------------------------------ callbacks (any thread)

    def _on_data(self, key: str, payload: bytes) -> None:
        # O(1), before any decoding: unregistered ids, size caps, rate limits; then the decoder's thread
        if self.intake.check(key, len(payload)) is None:
            self.decoder.submit(("data", key, payload))

    def _on_arrivals(self, key: str, payload: bytes) -> None:
        """An announcement of a step's arrivals: taken only signed with this NM's own key (the
        launcher that made the key holds it; no agent does)."""
        try:
            if len(payload) > ARRIVALS_MAX_BYTES:
                raise ProtocolError(f"arrivals of {len(payload)} bytes exceed {ARRIVALS_MAX_BYTES}", code="too_large")
            msg = P.decode(self.signer.verifier().open(key, payload).body, expect="arrivals")
        except ProtocolError as exc:
            self.rejections.reject(key, len(payload), exc)
            return
        self._enqueue(("arrivals", msg))

    def _on_zone(self, key: str, payload: bytes) -> None:
        """A zone: taken only within its type's bounds, signed by the authority for this run,
        after the NM started and newer than the last one (nm/zones.py)."""
        bounds = self.bounds.of("zone")
        try:
            if len(payload) > bounds.max_bytes + P.SIGNED_HEAD_LEN:
                raise ProtocolError(f"zone of {len(payload)} bytes exceeds {bounds.max_bytes}", code="too_large")
            signed = self.authority.open(key, payload)
            self.zone_stamps.check(key, signed)
            msg = P.decode(signed.body, expect="zone", bounds=bounds)
        except ProtocolError as exc:
            self.rejections.reject(key, len(payload), exc)
            return
        self.stats.counters.count_received("zone", len(payload))
        self._enqueue(("zone", msg))

    def _on_live(self, key: str, alive: bool) -> None:
        uid = key.rsplit("/", 1)[-1]
        if self.cfg.registry is not None and uid not in self.cfg.registry:
            return  # a token of an id the NM does not serve changes nothing
        self.decoder.submit(("live", key, alive))  # in order with the data that arrived before it

    def _enqueue(self, ev: tuple) -> None:
        try:
            self._events.put_nowait(ev)
        except queue.Full:
            self.intake.overloaded()

    # ------------------------------------------------------------------ loop

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                ev = self._events.get(timeout=0.05)
            except queue.Empty:
                ev = None
            self.out.begin()  # one journal transaction (and fsync) per drain of the queue (outbox.py)
            try:
                for _ in range(DRAIN_MAX):
                    self._step(ev)
                    if self._stop.is_set():
                        break
                    try:
                        ev = self._events.get_nowait()
                    except queue.Empty:
                        break
            finally:
                self.out.flush(reopen=False)

    def _step(self, ev: tuple | None) -> None:
        try:
            if ev is not None:
                self._handle(ev)
            self._tick()
            self._notify_refused()
        except Exception:  # never let one event kill the NM
            log.exception("NM internal error handling %r", ev[0] if ev else "tick")
            self.stats.counters.count_dropped("internal_error")

    def _handle(self, ev: tuple) -> None:
        kind = ev[0]
        if kind == "decoded":
            self.handle_decoded(ev[1], ev[2], ev[3])
        elif kind == "live":
            self.handle_liveliness(ev[1], ev[2])
        elif kind == "solved":
            centralized.on_solved(self, *ev[1:])
        elif kind == "recovered":
            self._on_recovered()
        elif kind == "arrivals":
            live.on_arrivals(self, ev[1])
        elif kind == "zone":
            zones.take(self, ev[1])

    # ------------------------------------------------------------------ publishing

    def next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def send(self, key: str, msg: P.Message, remember_for: str | None = None) -> bytes:
        body = P.encode(msg)
        data = self.signer.sign(key, body)
        self.out.publish(key, data)
        self.stats.counters.count_sent(type(msg).__name__.lower(), len(data))
        if remember_for is not None:
            self.last_reply[remember_for] = (key, body)
        return data

    def resend(self, uav_id: str) -> bool:
        """Re-send the last reply to ``uav_id``: the same body, signed anew (a new sequence number
        on its key, so an agent that refuses replays takes it)."""
        last = self.last_reply.get(uav_id)
        if last is None:
            return False
        data = self.signer.sign(*last)
        self.out.publish(last[0], data)
        self.stats.counters.count_sent("resend", len(data))
        return True

    def refuse(self, uav_id: str, code: str, reason: str, *, turn: int = 0, ref_seq: int = 0) -> None:
        """Non-final reject: this message is refused, the request (if any) stays pending."""
        self.stats.refusals += 1
        n = self.stats.refusals_by_code[code] = self.stats.refusals_by_code.get(code, 0) + 1
        if n <= 20 or n % 1000 == 0:  # every refusal is counted; a flood is not logged line by line
            log.warning("refused message from %s: %s (%s)%s", uav_id, code, reason,
                        f" [{n} {code} refusals so far]" if n > 1 else "")
        else:
            log.debug("refused message from %s: %s (%s)", uav_id, code, reason)
        self.rec.decision(f"refused a message from {uav_id}: {code}: {reason}", "WARN")
        self.send(P.key("reject", uav_id), P.Reject(uav_id, self.next_seq(), code, reason, False, turn, ref_seq))

    def reject(self, uav_id: str, code: str, reason: str, *, turn: int = 0, ref_seq: int = 0,
               solve_time_s: float = 0.0, why: str = "", solve_status: str = "") -> None:
        entry = self.requests.get(uav_id)
        if entry is not None and uav_id not in self.outcomes:
            self.outcomes[uav_id] = UavOutcome(entry.request, False, reason=reason, solve_time_s=solve_time_s,
                                               reason_code=why or code, solve_status=solve_status)
            live.decided(self, uav_id)
            if self.journal is not None:  # on disk before the agent hears of it
                try:
                    self.journal.record_reject({"uav_id": uav_id, "admitted": False, "turn": turn, "code": code,
                                                "reason": reason, "solve_time_s": solve_time_s},
                                               **self.journal_meta())
                except Exception as exc:
                    log.error("journal: could not record the rejection of %s: %s", uav_id, exc)
                    self.stats.counters.count_dropped("journal_failed")
        self.stats.rejects_by_code[code] = self.stats.rejects_by_code.get(code, 0) + 1
        self.decided_turn[uav_id] = turn
        log.info("rejected %s: %s", uav_id, reason)
        self.rec.decision(f"{uav_id} rejected ({code}): {reason}", "WARN")
        self.rec.solve(uav_id, solve_time_s, code)
        self.send(P.key("reject", uav_id),
                  P.Reject(uav_id, self.next_seq(), code, reason, True, turn, ref_seq, solve_time_s),
                  remember_for=uav_id)
        self.publish_status()

    def _notify_refused(self) -> None:
        """Tell the senders the intake refused why (bounded: :meth:`Intake.notices`)."""
        for uid, code, reason in self.intake.notices():
            try:
                check_uav_id(uid)
            except ConfigError:
                continue  # no key to answer on
            self.refuse(uid, code, reason)

    def publish_status(self, force: bool = False) -> None:
        """Publish the status now, or (in a burst of changes) at the next tick the bucket allows."""
        if force or self._status_bucket.take(self.clock()):
            self._status_dirty = False
            self._send_status()
        else:
            self._status_dirty = True

    def _send_status(self) -> None:
        admitted = sum(1 for o in self.outcomes.values() if o.admitted)
        st = P.Status(self.next_seq(), self.phase, self.cfg.mode, self.version, self.cfg.expect,
                      len(self.requests), admitted, len(self.outcomes) - admitted, self.turn,
                      self.holder.uav_id if self.holder else "", None if self.live.step < 0 else self.live.step)
        self.send(P.KEY_NM_STATUS, st)

    # ------------------------------------------------------------------ incoming

    def handle_data(self, key: str, payload: bytes) -> None:
        """Decode and dispatch one message on this thread (public for tests that drive the machine
        directly; the running NM decodes on its decoder's thread)."""
        self.handle_decoded(*decode_event(key, payload, self.bounds)[1:])

    def handle_decoded(self, key: str, payload: bytes, msg: P.Message | ProtocolError) -> None:
        """Dispatch one message the decoder made of ``payload``, or count its refusal."""
        if isinstance(msg, ProtocolError):
            self.rejections.reject(key, len(payload), msg)
            parts = key.split("/")
            if len(parts) == 3 and parts[1] == "plan":
                self._on_bad_submission(parts[2], payload, msg)
            return
        self.stats.counters.count_received(type(msg).__name__.lower(), len(payload))
        try:  # a body under another id than its key's (telemetry included) is dropped, counted and refused
            P.check_key_id(key, msg)
        except ProtocolError as exc:
            self.rejections.reject(key, len(payload), exc, dropped_as="wrong_id")
            self.refuse(P.parse_key(key)[1], "wrong_id", str(exc), ref_seq=msg.seq)
            return
        if self.held is not None and not self.held.take_now(key, msg, self.live.step):
            if not self.held.holds(msg):  # lost: its sender sends it again on the step's Clock message
                live.lost_in_step(self)
            return  # (or held for a later step of the simulated clock)
        self._dispatch(msg)

    def release_held(self) -> None:
        """A new step of the simulated clock: take the messages held for it (nm/simfaults.py)."""
        if self.held is not None:
            for _, msg in self.held.due(self.live.step):
                self._dispatch(msg)

    def _dispatch(self, msg: P.Message) -> None:
        if isinstance(msg, P.Request):
            self._on_request(msg)
        elif isinstance(msg, P.Submission):
            submissions.on_submission(self, msg)
        elif isinstance(msg, P.Sync):
            self._on_sync(msg)
        elif isinstance(msg, P.Telemetry):
            self.positions.report(msg)  # where the UAV is, for the start check of its request (admission.py)
            if self.cfg.live is not None and (msg.step > 0 or msg.uav_id in self.outcomes):
                live.on_telemetry(self, msg)  # (step 0 of an undecided UAV is its report before it requests)

    def _on_bad_submission(self, uid: str, payload: bytes, exc: ProtocolError) -> None:
        """A submission for the open turn that the codec refuses (NaN controls, bad shapes, ...)
        ends that turn at once with the reason, instead of leaving it open until its deadline."""
        h = self.holder
        ref = submission_for_turn(payload, uid, h.turn) if h is not None and h.uav_id == uid else None
        if ref is None:
            return
        self.holder = None
        self.reject(uid, "invalid_plan", f"invalid_plan: undecodable submission: {P.clean_text(exc)}",
                    turn=h.turn, ref_seq=ref)
        self.grant_next()
        self.maybe_done()

    def handle_liveliness(self, key: str, alive: bool) -> None:
        try:
            _, uav_id = P.parse_key(key)
        except ProtocolError as exc:
            self.rejections.reject(key, 0, exc, dropped_as="bad_token", cls="bad_token")
            return
        if alive:
            self.alive.add(uav_id)
            self.lost.discard(uav_id)
            if self.recovered_at is not None and uav_id in self.outcomes:
                self.resend(uav_id)  # back after an NM restart: its decision may never have reached it
            return
        self.alive.discard(uav_id)
        self.lost.add(uav_id)
        if uav_id in self.outcomes or uav_id not in self.requests:
            return
        self.stats.agents_lost += 1
        log.warning("agent %s lost (liveliness token gone)", uav_id)
        extra = self.extra.pop(uav_id, None)  # live: one of several open turns
        if extra is not None or (self.holder is not None and self.holder.uav_id == uav_id):
            turn = extra.turn if extra is not None else self.holder.turn
            if extra is None:
                self.holder = None
            self.lose(uav_id, "agent_lost: liveliness token gone during its turn", turn)
            self.grant_next()
        else:
            if uav_id in self.pending:
                self.pending.remove(uav_id)
            if uav_id in self.queue:
                self.queue.remove(uav_id)
            if uav_id not in self.solving_ids:  # a running joint solve decides the others
                self.lose(uav_id, "agent_lost: liveliness token gone before its turn")
        self.maybe_done()

    def _same_request(self, a: P.Request, b: P.Request) -> bool:
        return (a.start_state, a.target_m, a.vehicle, a.prev_control_n, a.earliest_step, a.latest_step, a.index) == (
            b.start_state, b.target_m, b.vehicle, b.prev_control_n, b.earliest_step, b.latest_step, b.index)

    def _on_request(self, msg: P.Request) -> None:
        uid = msg.uav_id
        msg, problem = normalize_request(msg, self.params, self.cfg.registry, self.cfg.index_hint)
        if problem is not None and problem[0] == "unregistered":  # no state for ids the NM does not know
            self.refuse(uid, "unregistered", problem[1], ref_seq=msg.seq)
            return
        self.lost.discard(uid)
        old = self.requests.get(uid)
        if old is not None:
            if not self._same_request(old.msg, msg):
                self.refuse(uid, "duplicate", "this uav id already has a request with different content",
                            ref_seq=msg.seq)
                return
            self.stats.duplicates += 1
            if not self.resend(uid):  # a retransmission: the agent may have missed our answer
                self._ack(uid, msg.seq)
            return
        try:
            request = msg.to_uav_request()
        except ConfigError as exc:
            self.refuse(uid, "bad_request", str(exc), ref_seq=msg.seq)
            return
        self.arrivals += 1
        now = self.clock()
        if self.journal is not None:
            try:
                self.journal.record_request(uid, self.arrivals, P.encode(msg))
            except Exception as exc:
                log.error("journal: could not record the request of %s: %s", uid, exc)
                self.stats.counters.count_dropped("journal_failed")
                self.arrivals -= 1
                return  # not acknowledged: the agent re-sends it
        self.requests[uid] = QueuedRequest(msg, request, self.arrivals, now)
        log.info("request from %s (index %s, pid %s)", uid, msg.index, msg.pid)
        problem = (problem or self._request_problem(msg) or self.positions.start_problem(msg) or self._conflict(uid)
                   or live.on_request(self, uid))
        if problem is not None:
            code, reason = problem
            self.reject(uid, code, reason, ref_seq=msg.seq)
            self.maybe_done()
            return
        self.pending.append(uid)
        if self.batch_opened_at is None:
            self.batch_opened_at = now
        self._ack(uid, msg.seq)
        self.publish_status()

    def _ack(self, uid: str, ref_seq: int) -> None:
        pos = self.queue.index(uid) if uid in self.queue else None
        self.send(P.key("ack", uid), P.Ack(uid, self.next_seq(), ref_seq, pos))

    def _request_problem(self, msg: P.Request) -> tuple[str, str] | None:
        if (problem := window_problem(msg, self.cfg.mode)) is not None:
            return problem
        half = self.params.airspace.half_edge_m + 1e-9
        if max(abs(x) for x in msg.start_state[:3]) > half:
            return "bad_request", "bad_request: start outside the airspace"
        if max(abs(x) for x in msg.target_m) > half:
            return "bad_request", "bad_request: target outside the airspace"
        if self.cfg.mode == "centralized" and PadBook(self.cfg.vertiports).involves(msg.to_uav_request()):
            return "unsupported", ("unsupported: a UAV that departs from or lands on a vertiport is planned in mode "
                                   "distributed (its slots against the pads booked before it)")
        if self.params.safety.uncertainty == "closed_loop":  # else its vehicle would fail a whole batch's solve
            from atm4d.common.planning.tracking import tracking_model

            try:
                tracking_model(msg.vehicle or self.params.vehicle, self.params)
            except ConfigError as exc:
                return "bad_request", f"bad_request: {exc}"
        return None

    def _conflict(self, uid: str) -> tuple[str, str] | None:
        """A start within d_min of a live request that arrived first: the first request wins."""
        earlier = [q.request for u, q in self.requests.items()
                   if u != uid and (u not in self.outcomes or self.outcomes[u].admitted)]
        why = start_conflict(self.requests[uid].request, earlier, self.params)
        return None if why is None else ("conflict", why)

    def _on_sync(self, msg: P.Sync) -> None:
        now = self.clock()
        if now - self._last_sync < self.cfg.sync_min_interval_s:
            self.rejections.reject(P.key("sync", msg.uav_id), 0, f"sync from {msg.uav_id} within "
                                   f"{self.cfg.sync_min_interval_s:g} s of the last one", dropped_as="sync_rate",
                                   cls="sync_rate")
            return
        self._last_sync = now
        plans, times = live.present(self)
        self.send(P.KEY_COMMIT, P.Commit(self.next_seq(), self.version, "full", plans, len(plans), times))

    def validate(self, plans: Sequence[UavPlan], against: Sequence[UavPlan]) -> list:
        """The independent validator on ``plans`` against ``against``, under the NM's params."""
        from atm4d.common.validator import check_plans

        prev = {p.uav_id: self.requests[p.uav_id].request.prev_control_n for p in plans if p.uav_id in self.requests}
        return check_plans(plans, self.params, against=against, separation=(self.cfg.choice.variant != "bound"),
                           prev_controls=prev)

    def commit(self, plans: Sequence[UavPlan], solve_times: Sequence[float], *, turn: int = 0,
               statuses: Sequence[tuple[str, float]] = ()) -> bool:
        """Commit ``plans`` as the next version: journal (on disk), then broadcast."""
        version = self.version + 1
        times = tuple(float(s) for s in solve_times)
        msg = P.Commit(self.next_seq(), version, "delta", tuple(plans), len(self.committed) + len(plans), times)
        data = P.encode(msg)
        if self.journal is not None:
            try:
                self.journal.record_commit(version, data, [
                    {"uav_id": p.uav_id, "admitted": True, "version": version, "turn": turn, "code": "admitted",
                     "reason": "", "solve_time_s": st} for p, st in zip(plans, times)], **self.journal_meta())
            except Exception as exc:  # never broadcast what is not on disk
                log.error("journal: commit of version %d failed, not committed: %s", version, exc)
                self.stats.counters.count_dropped("journal_failed")
                for p, st in zip(plans, times):
                    self.reject(p.uav_id, "error", f"error: the NM could not journal the commit: {exc}",
                                turn=turn, solve_time_s=st)
                return False
            if self.out.grouping:
                self.out.flush()  # the commit is on disk now (and what waited before it is out)
            if self._after_journal_commit is not None:
                self._after_journal_commit(version)  # fault testing: a crash between the write and the broadcast
        self.version = version
        self.committed.extend(plans)
        self.commit_times.extend(times)
        body, data = data, self.signer.sign(P.KEY_COMMIT, data)  # journaled as the plain body, broadcast signed
        self.out.publish(P.KEY_COMMIT, data)
        self.stats.counters.count_sent("commit", len(data))
        self.stats.commits += 1
        how = dict(zip((p.uav_id for p in plans), statuses))
        for plan, st in zip(plans, solve_times):
            uid = plan.uav_id
            status, gap = how.get(uid, ("", math.nan))
            self.outcomes[uid] = UavOutcome(self.requests[uid].request, True, plan, solve_time_s=float(st),
                                            solve_status=status, solve_gap=gap)
            self.decided_turn[uid] = turn
            self.last_reply[uid] = (P.KEY_COMMIT, body)
            log.info("committed %s as version %d (arrival step %d, solve %.3f s)", uid, self.version,
                     plan.arrival_step, st)
            self.rec.plan(plan, "committed", self.version)
            self.rec.solve(uid, float(st), "admitted", float(plan.arrival_step))
            self.rec.decision(f"{uid} admitted: version {self.version}, arrival step {plan.arrival_step} "
                           f"(flying time {plan.arrival_step * self.params.planning.dt_s:g} s), solve {st:.3f} s")
        self.publish_status()
        return True

    # ------------------------------------------------------------------ the loop's periodic step

    def _tick(self) -> None:
        now = self.clock()
        if self.live.clock is not None:
            live.tick(self, now)  # a new step: status with the clock; old telemetry folded
        if self._status_dirty and self._status_bucket.take(now):
            self._status_dirty = False
            self._send_status()
        scheduling.tick(self, now)

    def journal_state(self) -> None:
        if self.journal is None:
            return
        try:
            self.journal.record_state(**self.journal_meta())
        except Exception as exc:
            log.error("journal: could not record the state: %s", exc)
            self.stats.counters.count_dropped("journal_failed")

    # ------------------------------------------------------------------ batches and turns (nm/scheduling.py)

    def grant_next(self) -> None:
        """Open the next turn if none is open (:func:`atm4d.nm.scheduling.grant_next`)."""
        scheduling.grant_next(self)

    def solve_in_background(self, batch: int, reqs: list[UavRequest], committed: list[UavPlan], seed: int) -> None:
        """Solve a closed batch in a worker thread; its result comes back as a ``solved`` event."""
        threading.Thread(target=centralized.solver_thread,
                         args=(self._batch_solver, self._events.put, batch, reqs, committed, seed),
                         name=f"nm-solve-{batch}", daemon=True).start()

    def lose(self, uid: str, reason: str, turn: int = 0) -> None:
        self.events.append({"kind": "agent_lost", "uav_id": uid, "turn": turn, "wall": time.time(),
                            "during_turn": bool(turn)})
        self.reject(uid, "agent_lost", reason, turn=turn)

    def maybe_done(self) -> None:
        if self.done.is_set() or self.cfg.expect is None:
            return
        if (len(self.outcomes) >= self.cfg.expect and not self.pending and not self.queue and self.holder is None
                and not self.solving):
            self.phase = "done"
            self.done_wall = time.time()
            log.info("all %d expected requests decided: %d admitted", self.cfg.expect,
                     sum(1 for o in self.outcomes.values() if o.admitted))
            self.rec.decision(f"done: {sum(1 for o in self.outcomes.values() if o.admitted)} of "
                           f"{len(self.outcomes)} admitted")
            self.publish_status(force=True)
            self.done.set()

    # ------------------------------------------------------------------ results

    def result(self) -> RunResult:
        """The committed result in planning order (UAVs not yet decided are left out)."""
        order = [u for u in self.planning_order if u in self.outcomes]
        order += [u for u in self.outcomes if u not in order]  # decided before planning (bad requests, lost)
        return RunResult(params=self.params, mode=self.cfg.mode, order=tuple(order),
                         outcomes=tuple(self.outcomes[u] for u in order), choice=self.cfg.choice,
                         wall_time_s=self.clock() - self._t0, vertiports=self.cfg.vertiports)

    def undecided(self) -> list[str]:
        return [u for u in self.requests if u not in self.outcomes]

    def snapshot(self) -> dict[str, Any]:
        s = self.stats
        admitted = sum(1 for o in self.outcomes.values() if o.admitted)
        return {"phase": self.phase, "version": self.version, "requests": len(self.requests), "admitted": admitted,
                "rejected": len(self.outcomes) - admitted, "grants": s.grants, "commits": s.commits,
                "refusals": s.refusals, "duplicates": s.duplicates, "deadlines": s.deadlines,
                "agents_lost": s.agents_lost, "grant_resends": s.grant_resends,
                "rejects_by_code": dict(s.rejects_by_code), "refusals_by_code": dict(s.refusals_by_code),
                "recovered": self.recovered, "events": list(self.events),
                "journal_writes": getattr(self.journal, "writes", 0),
                "journal_transactions": getattr(self.journal, "transactions", 0), "start_wall": self._wall0, "first_batch_wall": self.first_batch_wall,
                "done_wall": self.done_wall, "messages": s.counters.as_dict(), "intake": self.intake.as_dict(),
                **({"live": live.snapshot(self)} if self.live.clock is not None else {})}
