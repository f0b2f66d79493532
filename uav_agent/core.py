"""A UAV agent as a state machine over a :class:`~atm4d.common.wire.transport.Transport`.

States::

    wait_nm --(NM token seen)--> requested --(grant)--> planning --(solved)--> submitted
    submitted --(commit holding our plan)--> flying --(last step)--> done (flown)
    any --(final reject)--> done (rejected);  timeout / NM lost --> done (error)

In centralized mode the NM never grants: the agent stays in ``requested`` until the commit that
holds its plan (or a final reject) arrives.

The agent solves :func:`atm4d.common.planning.slots.plan_request` (the distributed problem at its
departure step, or at the earliest feasible slot of its departure window) against the committed plans *of the
grant*, with the grant's parameters and variant, in a worker thread (SCIP runs without the GIL),
so transport callbacks and retransmission keep working during the solve.

Retransmission: the request is re-sent with exponential back-off until the NM answers, the
submission every ``submit_retry_s`` until a commit or reject arrives; re-sent messages carry the
same sequence number, and the NM answers duplicates idempotently.

Flying: the committed plan's policy (:func:`fly`: open loop its controls, closed loop its controls
plus the saturated feedback) is applied to the noisy model of Eq. 1,
``x_{t+1} = Phi x_t + Gamma u_t + G alpha_t`` with ``alpha_t ~ N(0, Sigma_alpha)`` from a seeded
generator, one step every ``dt_s * time_scale`` seconds (0 = as fast as possible); each step is
published as telemetry (step 0 = the start state). In the live airspace a step is flown when the
airspace clock reaches it: measured on the agent's monotonic clock from the grant (the wall
clock), or, with ``sim_clock``, when the NM's :class:`~atm4d.common.wire.messages.Clock` message
says the step has begun (the simulated clock: the NM ends a step only once this agent's sample of
it is in).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import queue
import threading
import time
import zlib
from typing import Any, Callable

import numpy as np

from atm4d.common.wire import protocol as P
from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.wire.signing import NmVerifier, Signed, StampGuard
from atm4d.common.params import Params
from atm4d.common.wire.transport import Handle, Transport
from atm4d.common.types import SolveResult, UavPlan, UavRequest
from atm4d.uav_agent.result import AgentResult

log = logging.getLogger("atm4d.agent")

SLOT_BUDGET_SHARE = 0.75  # share of a turn's deadline a departure-slot search may use
COMMIT_MARGIN_S = 0.2  # live: wall time a submission and the NM's checks need before the departure step

Planner = Callable[..., SolveResult]


def noise_rng(seed: int, uav_id: str) -> np.random.Generator:
    """The agent's flight-noise generator: seeded by the run seed and the UAV id."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(uav_id.encode())])


def simulate_flight(plan: UavPlan, dt_s: float, rng: np.random.Generator) -> np.ndarray:
    """Noisy states (T+1, 6) under the policy the plan states (row 0 = start): open loop its
    controls, closed loop its controls plus the saturated feedback (:func:`fly`)."""
    return fly(plan, dt_s, rng).states


def fly(plan: UavPlan, dt_s: float, rng: np.random.Generator, rate_bound: bool = False):
    """The flight (states, applied forces, saturated steps) of
    :func:`atm4d.common.planning.tracking.fly_plan`."""
    from atm4d.common.planning.tracking import fly_plan

    return fly_plan(plan, dt_s, rng, rate_bound)


@functools.cache
def load_planner() -> None:
    """The planner's first-call costs that need no request, once per process: its imports (SCIP,
    the formulation, the solver), its cached geometry and SCIP's start-up."""
    import atm4d.common.planning.planner  # noqa: F401
    import atm4d.common.validator  # noqa: F401
    from atm4d.common.choices import PlanChoice
    from atm4d.common.planning.polyhedra import polyhedron
    from atm4d.common.planning.solver import new_model

    polyhedron(PlanChoice().polyhedron, "circumscribed")
    new_model("warm-up").freeProb()


def msg_channel(msg: P.Message) -> str:
    return {P.Ack: "ack", P.Grant: "grant", P.Reject: "reject", P.Conformance: "conformance"}[type(msg)]


class AgentCore:
    """One UAV. ``run(timeout_s)`` blocks until the agent is done and returns an AgentResult."""

    def __init__(self, transport: Transport, request: UavRequest, *, index: int | None = None, seed: int = 0,
                 time_scale: float = 0.0, fly: bool = True, request_retry_s: float = 1.0,
                 max_retry_s: float = 8.0, submit_retry_s: float = 3.0, nm_grace_s: float = 10.0,
                 acked_retry_s: float = 30.0,
                 records: Any = None, planner: Planner | None = None, params: Params | None = None,
                 clock: Callable[[], float] = time.monotonic, nm_key: NmVerifier, plant: Any = None,
                 sim_clock: bool = False) -> None:
        if not isinstance(nm_key, NmVerifier):
            raise ConfigError("AgentCore needs the NM's public key (nm_key): it takes signed NM messages only")
        self.nm_key = nm_key
        # the NM run this agent serves (bound by the first message it takes), the last sequence
        # taken on each key, and nothing signed before this agent first sent its request
        self.stamps = StampGuard()
        self.sim_clock = bool(sim_clock)  # live: fly the steps the NM's Clock messages announce
        self._sim_step = -1  # the last step a Clock message announced
        self._acked = False  # the NM acknowledged the request (it has it)
        self._last_telemetry: bytes | None = None  # sent again when the NM announces its step again
        self._landed_at: int | None = None  # simulated clock: the step of the last sample (it leaves after it)
        self.plant = plant  # a PlantSpec to fly on (common/planning/plants.py); None: the planning model
        self.t = transport
        self.request = request
        self.uav_id = request.uav_id
        self.index = index
        self.seed = seed
        self.time_scale = max(0.0, float(time_scale))
        self.fly = fly
        self.request_retry_s = request_retry_s
        self.max_retry_s = max_retry_s
        self.submit_retry_s = submit_retry_s
        self.acked_retry_s = acked_retry_s
        self.nm_grace_s = nm_grace_s
        self.records = records
        self.planner = planner
        self.clock = clock
        self.counters = P.Counters()
        self.rejections = P.RejectionLog(log, self.counters, self.uav_id)
        self.state = "wait_nm"
        self._events: queue.Queue = queue.Queue()
        self._handles: list[Handle] = []
        self._seq = 0
        self._request_bytes: bytes | None = None
        self._next_request_at = math.inf
        self._retry = request_retry_s
        self._submission: bytes | None = None
        self._next_submit_at = math.inf
        self._turn = 0
        self._version = 0
        self._nm_lost_at: float | None = None
        self._plan: UavPlan | None = None
        self._submitted_plan: tuple | None = None
        self._flight: np.ndarray | None = None
        self._step = 0
        self._next_step_at = 0.0
        self._params: Params | None = params  # local knowledge (centralized); a grant overrides it
        self._dt = float((params or Params()).planning.dt_s)
        self._solve_time = 0.0
        self._plan_wall = 0.0
        self._warm: threading.Thread | None = None  # the warm-up before the first turn (start())
        self._free_s = 0.0  # its obstacle-free solve (not in solve_time_s: before any turn)
        self._solves = 0
        self._max_dev = 0.0
        self._max_ratio = 0.0
        self._sat_steps = 0
        self._forces = self._saturated = None
        self._result: AgentResult | None = None
        self._t0 = clock()
        self._decided_at = math.nan
        self._stale_sync_at = -math.inf
        # live service: the grant's departure window and the airspace clock measured on ours
        self._window: tuple[int, int] | None = None
        self._step_wall_s: float | None = None
        self._epoch: float | None = None  # our monotonic time at which the airspace's step 0 began
        self._last_row: int | None = None  # live: the row at which it lands (the end of its presence)
        self._non_conforming: list[dict[str, Any]] = []
        self._replan_grant: P.Grant | None = None  # the open re-plan turn (flying, non-conforming)
        self._next_plan: UavPlan | None = None  # the committed re-plan, flown from its start step
        self._replans = 0
        self.done = threading.Event()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        uid = self.uav_id
        self._handles.append(self.t.subscribe(P.key("ack", uid), self._on_data))
        self._handles.append(self.t.subscribe(P.key("grant", uid), self._on_data))
        self._handles.append(self.t.subscribe(P.key("reject", uid), self._on_data))
        self._handles.append(self.t.subscribe(P.key("conformance", uid), self._on_data))
        self._handles.append(self.t.subscribe(P.KEY_COMMIT, self._on_data))
        if self.sim_clock:
            self._handles.append(self.t.subscribe(P.KEY_NM_CLOCK, self._on_data))
        self._handles.append(self.t.declare_token(P.key("alive", uid)))
        self._handles.append(self.t.subscribe_liveliness(P.KEY_NM_ALIVE, self._on_live, history=True))
        self._seq += 1
        import os

        self._request_bytes = P.encode(P.Request.from_uav_request(
            self.request, self._seq, index=self.index, pid=os.getpid(), sent_s=time.time()))
        if self.planner is None:
            self._warm = threading.Thread(target=self._warm_up, name=f"warm-{uid}", daemon=True)
            self._warm.start()

    def _warm_up(self) -> None:
        """Pay the planner's first-call costs while waiting for the turn, not inside it.

        Imports, cached geometry and SCIP's start-up are a fixed cost of every fresh process.
        With local parameters (``--scenario`` or ``--params``) the UAV's obstacle-free optimum is
        solved too: it depends on nothing the NM commits, and the turn's solve finds it in the
        planner's cache when the grant's parameters are the same
        (docs/decisions/obstacle-free-bound-before-turn.md). Different parameters only miss the
        cache. The turn's solve waits for this thread, so
        two SCIP solves never run at once in the agent.
        """
        t0 = time.perf_counter()
        try:
            from atm4d.common.planning.motion import safety_radii

            load_planner()
            p = self._params or Params()
            safety_radii(self.request.vehicle or p.vehicle, p.planning, p.safety)
            if self._params is not None:
                from atm4d.common.planning.bounds import prepare_turn

                t1 = time.perf_counter()
                step = prepare_turn(self.request, p)  # the obstacle-free optimum and the reach supports
                self._free_s = time.perf_counter() - t1
                log.debug("%s: obstacle-free arrival %d solved before the turn in %.3f s", self.uav_id, step,
                          self._free_s)
        except Exception as exc:  # only an optimisation
            log.debug("%s: warm-up failed: %s", self.uav_id, exc)
        log.debug("%s: planner warm-up took %.3f s", self.uav_id, time.perf_counter() - t0)

    def run(self, timeout_s: float | None = None) -> AgentResult:
        """Start (if needed), process events until done or ``timeout_s``, undeclare, return."""
        if not self._handles:
            self.start()
        deadline = math.inf if timeout_s is None else self.clock() + timeout_s
        try:
            while self._result is None:
                now = self.clock()
                if now >= deadline:
                    self._finish("error", f"timeout after {timeout_s:g} s in state {self.state}")
                    break
                wait = min(0.05, deadline - now)
                if self.state == "flying":  # wake for the next step on time (a live step may be 50 ms)
                    wait = max(0.0, min(wait, self._next_step_at - now))
                try:
                    ev = self._events.get(timeout=max(0.0, wait))
                except queue.Empty:
                    ev = None
                try:
                    if ev is not None:
                        self._handle(ev)
                    self._tick()
                except Exception as exc:
                    log.exception("agent %s internal error", self.uav_id)
                    self._finish("error", f"internal error: {type(exc).__name__}: {exc}")
        finally:
            for h in reversed(self._handles):
                h.undeclare()
            self._handles.clear()
        assert self._result is not None  # set by _finish on every path above
        return self._result

    def stop(self, reason: str = "stopped") -> None:
        """Ask a running agent to end (thread-safe); ``run`` returns an error result."""
        self._events.put(("stop", reason))

    # ------------------------------------------------------------------ callbacks

    def _on_data(self, key: str, payload: bytes) -> None:
        self._events.put(("data", key, payload))

    def _on_live(self, key: str, alive: bool) -> None:
        self._events.put(("live", key, alive))

    def _handle(self, ev: tuple) -> None:
        if ev[0] == "data":
            self._on_message(ev[1], ev[2])
        elif ev[0] == "live":
            self._on_nm_live(ev[2])
        elif ev[0] == "solved":
            self._on_solved(*ev[1:])
        elif ev[0] == "stop":
            self._finish("error", ev[1])

    # ------------------------------------------------------------------ helpers

    def _publish(self, key: str, data: bytes, mtype: str) -> None:
        try:
            self.t.publish(key, data)
            self.counters.count_sent(mtype, len(data))
        except Exception as exc:
            log.warning("%s: publish on %s failed: %s", self.uav_id, key, exc)
            self.counters.count_dropped("publish_failed")

    def _set_state(self, state: str) -> None:
        if state != self.state:
            log.debug("%s: %s -> %s", self.uav_id, self.state, state)
            self.state = state

    def _finish(self, status: str, reason: str = "") -> None:
        if self._result is not None:
            return
        self._set_state("done")
        self._result = AgentResult(
            uav_id=self.uav_id, status=status, reason=reason, plan=self._plan, solve_time_s=self._solve_time,
            plan_wall_s=self._plan_wall, pre_turn_solve_s=self._free_s, solves=self._solves, turn=self._turn, version=self._version,
            telemetry_steps=self._step if self._flight is not None else 0, max_deviation_m=self._max_dev,
            max_deviation_ratio=self._max_ratio, saturated_steps=self._sat_steps,
            non_conforming=tuple(self._non_conforming), replans=self._replans,
            wall_time_s=self.clock() - self._t0, counters=self.counters.as_dict(),
            decided_s=self._decided_at - self._t0 if status != "rejected" else self.clock() - self._t0)
        level = logging.INFO if status in ("flown", "admitted") else logging.WARNING
        log.log(level, "%s: %s%s", self.uav_id, status, f" ({reason})" if reason else "")
        self._decision(f"{self.uav_id} {status}" + (f": {reason}" if reason else ""),
                       "INFO" if status in ("flown", "admitted") else "WARN")
        self.done.set()

    def _send_request(self) -> None:
        assert self._request_bytes is not None  # built in start()
        # where this UAV is, first: the NM checks the request's start against it (bad_start)
        start = tuple(float(x) for x in self.request.start_state)
        self._seq += 1
        self._publish(P.key("telemetry", self.uav_id),
                      P.encode(P.Telemetry(self.uav_id, self._seq, 0, 0.0, start, start)), "telemetry")
        if self.stamps.not_before_ns is None:
            self.stamps.not_before_ns = time.time_ns()
        self._publish(P.key("req", self.uav_id), self._request_bytes, "request")
        self._next_request_at = self.clock() + self._retry
        self._retry = min(self._retry * 2.0, self.max_retry_s)

    # ------------------------------------------------------------------ incoming

    def _on_nm_live(self, alive: bool) -> None:
        if alive:
            self._nm_lost_at = None
            if self.state == "wait_nm":
                self._set_state("requested")
                self._send_request()
            elif self.state == "requested":
                self._retry = self.request_retry_s
                self._send_request()  # a (re)started NM: tell it again
            elif self.state == "submitted" and self._submission is not None:
                self._publish(P.key("plan", self.uav_id), self._submission, "submission")
        else:
            if self._nm_lost_at is None:
                self._nm_lost_at = self.clock()
            log.warning("%s: NM liveliness lost", self.uav_id)

    def _check_stamp(self, key: str, signed: Signed) -> None:
        """Refuse a verified NM message signed before this agent's first request (a replay: nothing
        the NM says to this agent can be older), one of another run than the first message taken
        (which binds the agent to its NM's run; an NM recovered from its journal keeps it), and one
        not newer than the last taken on its key (a replay within the run)."""
        bound = self.stamps.run_id is not None
        self.stamps.check(key, signed)
        if not bound:
            log.info("%s: serving NM run %s", self.uav_id, signed.run_id.hex())

    def _on_message(self, key: str, payload: bytes) -> None:
        try:  # anything unsigned, signed by another key, for another run or replayed is dropped
            signed = self.nm_key.open(key, payload)
            self._check_stamp(key, signed)
            msg = P.decode(signed.body, expect=("ack", "grant", "reject", "commit", "conformance", "clock"))
            if isinstance(msg, P.Clock) != (key == P.KEY_NM_CLOCK):
                raise ProtocolError(f"a {type(msg).__name__.lower()} message on {key!r}", code="foreign")
            if not isinstance(msg, (P.Commit, P.Clock)) and (msg.uav_id != self.uav_id or
                                                  P.parse_key(key) != (msg_channel(msg), self.uav_id)):
                raise ProtocolError(f"message for {msg.uav_id!r} on {key!r}", code="foreign")
        except ProtocolError as exc:
            self.rejections.reject(key, len(payload), exc)
            return
        self.counters.count_received(type(msg).__name__.lower(), len(payload))
        if isinstance(msg, P.Ack):
            self._on_ack(msg)
        elif isinstance(msg, P.Grant):
            self._on_grant(msg)
        elif isinstance(msg, P.Reject):
            self._on_reject(msg)
        elif isinstance(msg, P.Conformance):
            self._on_conformance(msg)
        elif isinstance(msg, P.Clock):
            self._on_clock(msg)
        else:
            self._on_commit(msg)

    def _on_clock(self, c: P.Clock) -> None:
        """The simulated clock: step ``c.step`` has begun, or the NM still waits in it (it announces
        its step again while it waits, and at once when a fault lost a message the step waits
        for). A request not yet acknowledged and a submission not yet answered are sent again:
        the NM may have lost them, and the step cannot end without them. Flying, this agent
        flies every step up to it (one, unless a Clock message was lost); the same step announced
        again means the NM still waits for its sample, whose copy may have been lost: sent again."""
        if not self.sim_clock or c.step < self._sim_step:
            return
        again = c.step == self._sim_step
        self._sim_step = c.step
        if self.state == "requested" and not self._acked:
            self._send_request()
        elif self.state == "submitted" and self._submission is not None:
            self._publish(P.key("plan", self.uav_id), self._submission, "submission")
            self._next_submit_at = self.clock() + self.submit_retry_s
        if self.state != "flying" or self._plan is None:
            return
        if self._landed_at is not None and c.step > self._landed_at:
            self._finish("flown")  # the NM has taken the last sample: it began the next step
            return
        nxt = self._next_plan
        if nxt is not None and nxt.start_step <= c.step < self._plan.start_step + self._step:
            # the re-plan's commit came after the Clock message of its first step, which was flown
            # (and refused by the NM) on the old plan: that step is flown again on the new one, from
            # where the flight was at it
            self._step = nxt.start_step - self._plan.start_step
        flew = False
        while self.state == "flying" and self._landed_at is None and self._plan.start_step + self._step <= c.step:
            self._fly_step(self.clock())
            flew = True
        if again and not flew and self._last_telemetry is not None and self._plan.start_step <= c.step:
            self._publish(P.key("telemetry", self.uav_id), self._last_telemetry, "telemetry")

    def _on_ack(self, a: P.Ack) -> None:
        self._acked = True
        if self.state == "requested":
            # received and queued: keep only a slow keep-alive retransmission
            self._next_request_at = self.clock() + self.acked_retry_s
            self._retry = self.acked_retry_s
            log.debug("%s: request acknowledged (queue position %s)", self.uav_id, a.position)

    def _on_grant(self, g: P.Grant) -> None:
        if self.state == "flying" and g.replan_state is not None and g.turn > self._turn:
            self._replan(g)  # non-conforming: the NM grants a re-plan from where it predicts us
            return
        if self.state in ("flying", "done") or g.turn < self._turn:
            return
        if g.turn == self._turn:
            if self.state == "submitted" and self._submission is not None:
                self._publish(P.key("plan", self.uav_id), self._submission, "submission")
            return  # planning already, or a duplicate
        if g.window is not None and not self._window_ok(g.window):
            self.rejections.reject(P.key("grant", self.uav_id), 0, f"grant window {list(g.window)} is not within "
                                   f"what was asked", dropped_as="wrong_slot", cls="wrong_slot")
            return
        self._turn = g.turn
        self._params = g.params
        if g.window is not None:  # live: plan in the granted window, depart on the airspace clock
            self._window = g.window
            if not self.sim_clock:  # (the simulated clock's steps are the NM's Clock messages)
                self._step_wall_s = float(g.step_wall_s)
                self._epoch = self.clock() - int(g.clock_step) * self._step_wall_s
        self._submission = None
        self._next_submit_at = math.inf
        self._next_request_at = math.inf
        self._set_state("planning")
        log.info("%s: turn %d granted against %d committed plan(s)", self.uav_id, g.turn, len(g.committed))
        threading.Thread(target=self._solve, args=(g,), name=f"solve-{self.uav_id}-{g.turn}", daemon=True).start()

    def _solve(self, g: P.Grant) -> None:
        if self._warm is not None:
            self._warm.join()  # its SCIP solve first: one solve at a time, and its result cached
        t0 = time.perf_counter()
        try:
            planner, kw = self.planner, {}
            if planner is None:
                # at the request's departure, or at the earliest feasible slot of its window; the
                # slot search must end inside the turn (a quarter of it is left for overshoot)
                from atm4d.common.planning.slots import plan_request as planner
                kw = {"budget_s": SLOT_BUDGET_SHARE * g.deadline_s if g.budget_s is None
                      else min(g.budget_s, SLOT_BUDGET_SHARE * g.deadline_s)}
                if g.window is not None and not self.sim_clock:  # live: never probe a slot the clock has (nearly) reached
                    kw["not_before"] = self._first_committable_step
                    kw["time_left"] = self._time_left
                kw["fallback"] = bool(g.fallback)  # as the NM's grant says (a batch grant: never)
            req = self.request
            if g.window is not None:
                req = dataclasses.replace(req, start_step=g.window[0], latest_step=g.window[1])
                if g.replan_state is not None:  # from the NM's predicted state, with its previous force
                    req = dataclasses.replace(req, start_state=g.replan_state, prev_control_n=g.replan_prev_n,
                                              start_age_steps=g.replan_age_steps,
                                              latest_step=None)
            res = planner(req, list(g.committed), g.params, choice=g.choice, **kw)
        except Exception as exc:  # a failed solve is reported to the NM, never a dead agent
            log.exception("%s: solve failed", self.uav_id)
            res = SolveResult.error(f"{type(exc).__name__}: {exc}").timed(time.perf_counter() - t0)
        self._events.put(("solved", g.turn, g.version, res, time.perf_counter() - t0))

    def _on_solved(self, turn: int, version: int, res: SolveResult, wall_s: float) -> None:
        self._solves += 1
        self._solve_time += float(res.solve_time_s)
        self._plan_wall += float(wall_s)
        if turn == self._turn and self._replan_grant is not None and self.state == "flying":
            self._seq += 1  # a re-plan's submission: we keep flying the current plan meanwhile
            self._publish(P.key("plan", self.uav_id), P.encode(P.submission_from_result(
                self.uav_id, self._seq, turn, version, res)), "submission")
            return
        if turn != self._turn or self.state != "planning":
            return  # a stale solve (the NM moved on)
        self._seq += 1
        sub = P.submission_from_result(self.uav_id, self._seq, turn, version, res)
        self._submission = P.encode(sub)
        if sub.controls_n is not None:
            self._submitted_plan = (sub.controls_n.copy(), sub.arrival_step)
            self._record_plan(res.plans[0], "proposed", None)
        log.info("%s: turn %d solved: %s in %.3f s (wall %.3f s)", self.uav_id, turn, res.status.value,
                 res.solve_time_s, wall_s)
        self._set_state("submitted")
        self._publish(P.key("plan", self.uav_id), self._submission, "submission")
        self._next_submit_at = self.clock() + self.submit_retry_s

    def _on_reject(self, r: P.Reject) -> None:
        if self.state in ("flying", "done"):
            return
        reason = P.clean_text(r.reason, P.MAX_REASON_LEN)  # network text: one line, bounded
        if r.final:
            self._finish("rejected", f"{r.code}: {reason}" if not reason.startswith(r.code) else reason)
            return
        log.warning("%s: NM refused a message (%s): %s", self.uav_id, r.code, reason)
        if r.code == "deadline" and r.turn == self._turn:
            self._set_state("requested")  # re-queued: wait for a new grant
            self._submission = None
            self._next_submit_at = math.inf

    def _commit_problem(self, c: P.Commit, mine: UavPlan | None) -> tuple[str, str] | None:
        """Why a commit holding a plan for this UAV cannot be flown: older than the version held
        (a replay), a plan that does not start at this UAV's own state (another's plan), or one
        that departs outside this UAV's requested window."""
        if mine is None:
            return None
        if c.version < self._version:
            return "stale", f"commit version {c.version} is older than the version {self._version} held"
        start = np.asarray(self.request.start_state, dtype=float)
        if not (np.allclose(mine.start_state, start, rtol=0, atol=1e-6)
                and np.allclose(mine.mean_states[0], start, rtol=0, atol=1e-6)):
            return "wrong_start", (f"committed plan starts at {np.round(mine.mean_states[0][:3], 3).tolist()}, "
                                   f"this UAV is at {np.round(start[:3], 3).tolist()}")
        first, last = self._window or (self.request.start_step, self.request.last_departure_step)
        if not first <= mine.start_step <= last:
            return "wrong_slot", (f"committed plan departs at step {mine.start_step}, outside this UAV's window "
                                  f"[{first}, {last}]")
        return None

    def _first_committable_step(self) -> int:
        """Live: the first slot a plan found now can still be committed for: the step after the
        one in progress, plus :data:`COMMIT_MARGIN_S` for the submission and the NM's checks."""
        ahead = (self.clock() + COMMIT_MARGIN_S - self._epoch) / self._step_wall_s
        return max(0, math.floor(ahead)) + 1

    def _time_left(self, slot: int) -> float:
        """Live: wall seconds a probe of ``slot`` may solve before its plan would come too late."""
        return self._epoch + slot * self._step_wall_s - COMMIT_MARGIN_S - self.clock()

    def _window_ok(self, window: tuple[int, int]) -> bool:
        """A live grant's window may start later than asked (the UAV requested after its earliest
        step, or planning needs a lead) but never allows a longer wait than the request's."""
        asked = self.request.last_departure_step - self.request.start_step
        return window[0] >= self.request.start_step and window[1] - window[0] <= asked

    def _on_conformance(self, c: P.Conformance) -> None:
        if c.status == "contingency" and self.state == "flying":
            self._finish("contingency", f"the NM found no safe re-plan at step {c.step}: landed")
            return
        if c.status != "non_conforming":
            return
        self._non_conforming.append({"step": c.step, "deviation_m": c.deviation_m, "radius_m": c.radius_m})
        log.warning("%s: the NM reports this UAV non-conforming at step %d (%.2f m off, radius %.2f m)",
                    self.uav_id, c.step, c.deviation_m, c.radius_m)
        self._decision(f"{self.uav_id}: non-conforming at step {c.step} (NM)", "WARN")

    def _replan(self, g: P.Grant) -> None:
        self._turn = g.turn
        self._replan_grant = g
        log.warning("%s: re-plan turn %d from step %d", self.uav_id, g.turn, g.window[0])
        threading.Thread(target=self._solve, args=(g,), name=f"replan-{self.uav_id}-{g.turn}", daemon=True).start()

    def _take_replan(self, mine: UavPlan) -> bool:
        """A committed plan that is our re-plan: flown from its start step on (True)."""
        g = self._replan_grant
        if g is None or self.state != "flying" or mine.start_step != g.window[0] or not np.allclose(
                mine.start_state, g.replan_state, rtol=0, atol=1e-6):
            return False
        from atm4d.common.planning.tracking import with_policy

        self._next_plan = with_policy(mine, self._params)
        self._replan_grant = None
        log.warning("%s: re-plan committed; switching at step %d", self.uav_id, mine.start_step)
        return True

    def _take_flight(self, plan: UavPlan, rng: np.random.Generator, rate_bound: bool) -> None:
        """Simulate the flight of ``plan`` (from its start state) on this UAV's plant: the planning
        model, or a nonlinear one (drag, gusts, thrust fault) that makes deviations on purpose."""
        if self.plant is not None:
            from atm4d.common.planning.plants import fly_plan_on

            flight = fly_plan_on(plan, self._dt, self.plant, rng, rate_bound)
        else:
            flight = fly(plan, self._dt, rng, rate_bound)
        self._flight, self._forces, self._saturated = flight.states, flight.forces_n, flight.saturated

    def _switch(self, x: np.ndarray) -> None:
        """At the re-plan's start step: fly the new plan from where we actually are."""
        plan = self._next_plan
        self._next_plan = None
        rng = np.random.default_rng([int(self.seed) & 0xFFFFFFFF, zlib.crc32(self.uav_id.encode()), self._turn])
        actual = dataclasses.replace(plan, start_state=tuple(float(v) for v in x))
        self._take_flight(actual, rng, self._params.tracking.rate_limit == "applied")
        self._plan, self._step = plan, 0
        from atm4d.common.planning.timeline import last_present_step

        self._last_row = last_present_step(plan, self._params.safety)
        self._replans += 1

    def _on_commit(self, c: P.Commit) -> None:
        mine = next((p for p in c.plans if p.uav_id == self.uav_id), None)
        if mine is not None and self._replan_grant is not None and self._take_replan(mine):
            self._version = max(self._version, c.version)
            return
        problem = self._commit_problem(c, mine) if self.state not in ("flying", "done") else None
        if problem is not None:
            self.rejections.reject(P.KEY_COMMIT, 0, problem[1], dropped_as=problem[0], cls=problem[0])
            now = self.clock()
            if problem[0] == "stale" and now - self._stale_sync_at >= 1.0:  # ours may be in a newer set: ask
                self._stale_sync_at = now  # (at most once a second: a replay flood must not become a sync flood)
                self._seq += 1
                self._publish(P.key("sync", self.uav_id), P.encode(P.Sync(self.uav_id, self._seq, self._version)),
                              "sync")
            return
        if c.kind == "delta" and c.version > self._version + 1 and self.state not in ("flying", "done"):
            self._seq += 1  # we missed a version: ask for the full set
            self._publish(P.key("sync", self.uav_id), P.encode(P.Sync(self.uav_id, self._seq, self._version)), "sync")
        if c.kind == "full" or c.version > self._version:
            self._version = max(self._version, c.version)
        if mine is None or self.state in ("flying", "done"):
            return
        if self._submitted_plan is not None:
            controls, arrival = self._submitted_plan
            if controls.shape != mine.controls_n.shape or not np.array_equal(controls, mine.controls_n) \
                    or arrival != mine.arrival_step:
                log.warning("%s: committed plan differs from the submitted one; flying the committed plan",
                            self.uav_id)
        self._plan = mine
        self._decided_at = self.clock()
        self._version = max(self._version, c.version)
        log.info("%s: committed in version %d (arrival step %d)", self.uav_id, c.version, mine.arrival_step)
        if not self.fly:
            self._finish("admitted")
            return
        rate_bound = False
        if self._params is not None:
            from atm4d.common.planning.tracking import with_policy

            self._dt = float(self._params.planning.dt_s)
            # the wire's committed plan carries no gain: the policy follows from the NM's params
            try:
                mine = self._plan = with_policy(mine, self._params)
            except ConfigError as exc:
                self._finish("error", f"cannot derive the tracking policy: {exc}")
                return
            rate_bound = self._params.tracking.rate_limit == "applied"
        self._take_flight(mine, noise_rng(self.seed, self.uav_id), rate_bound)
        self._step = 0
        self._next_step_at = self.clock()
        if self._window is not None and self._params is not None:  # live: wait on the ground for the slot
            from atm4d.common.planning.timeline import last_present_step

            self._next_step_at = (math.inf if self._epoch is None  # simulated: at the Clock message of the step
                                  else self._epoch + mine.start_step * self._step_wall_s)
            self._last_row = last_present_step(mine, self._params.safety)  # landed (gone) after it
        self._set_state("flying")

    # ------------------------------------------------------------------ timers

    def _tick(self) -> None:
        now = self.clock()
        if self.state == "requested" and now >= self._next_request_at:
            self._send_request()
        elif self.state == "submitted" and now >= self._next_submit_at and self._submission is not None:
            self._publish(P.key("plan", self.uav_id), self._submission, "submission")
            self._next_submit_at = now + self.submit_retry_s
        elif self.state == "flying" and now >= self._next_step_at and not self.sim_clock:
            self._fly_step(now)
        if (self._nm_lost_at is not None and self.state in ("requested", "planning", "submitted")
                and now - self._nm_lost_at > self.nm_grace_s):
            self._finish("error", f"NM lost for more than {self.nm_grace_s:g} s in state {self.state}")

    def _fly_step(self, now: float) -> None:
        assert self._flight is not None and self._plan is not None  # set when entering "flying"
        if self._next_plan is not None and self._plan.start_step + self._step >= self._next_plan.start_step:
            self._switch(self._flight[min(self._step, len(self._flight) - 1)])
        k = self._step
        x = self._flight[k]
        mean = self._plan.mean_states[k]
        dev = float(np.linalg.norm(x[:3] - mean[:3]))
        self._max_dev = max(self._max_dev, dev)
        if k >= 1 and self._plan.radii_m[k] > 0:
            self._max_ratio = max(self._max_ratio, dev / float(self._plan.radii_m[k]))
        last = k == (len(self._flight) - 1 if self._last_row is None else min(self._last_row, len(self._flight) - 1))
        self._seq += 1
        extra = {}
        if self._plan.uncertainty == "closed_loop" and k < len(self._forces):
            self._sat_steps += int(self._saturated[k])
            extra = {"force_n": tuple(self._forces[k]), "saturated": bool(self._saturated[k])}
        tel = P.Telemetry(self.uav_id, self._seq, k, k * self._dt, tuple(x), tuple(mean), last, **extra)
        self._last_telemetry = P.encode(tel)
        self._publish(P.key("telemetry", self.uav_id), self._last_telemetry, "telemetry")
        self._record_telemetry(k + (self._plan.start_step if self._window is not None else 0), x)
        self._step = k + 1
        if last and self.sim_clock and self._window is not None:
            # landed; leaving now could take the token away before the NM has this last sample,
            # and the step waits for a sample only while the token is there: leave at the next step
            self._landed_at = self._plan.start_step + k
            self._next_step_at = math.inf
        elif last:
            self._finish("flown")
        elif self.sim_clock and self._window is not None:
            self._next_step_at = math.inf  # the simulated clock: at the Clock message of the step
        elif self._epoch is not None:  # live: step k + 1 of the plan on the airspace clock
            self._next_step_at = self._epoch + (self._plan.start_step + k + 1) * self._step_wall_s
        else:
            self._next_step_at = now + self._dt * self.time_scale

    # ------------------------------------------------------------------ records (never fatal)

    def _write(self, make: Callable[[], Any]) -> None:
        if self.records is not None:
            self.records.write_quietly(make)

    def _decision(self, text: str, level: str) -> None:
        if self.records is None:
            return
        from atm4d.common.outputs.records import DecisionRecord

        self._write(lambda: DecisionRecord(wall_time_s=time.time(), text=text, level=level, source=self.uav_id))

    def _record_plan(self, plan: UavPlan, status: str, version: int | None) -> None:
        if self.records is None or self._params is None:
            return
        from atm4d.common.outputs.records import PlanRecord

        p = self._params
        self._write(lambda: PlanRecord.from_plan(plan, source="agent", status=status,
                                                 target_edge_m=p.airspace.target_edge_m, dt_s=p.planning.dt_s,
                                                 version=version))

    def _record_telemetry(self, k: int, x: np.ndarray) -> None:
        if self.records is None:
            return
        from atm4d.common.outputs.records import TelemetryRecord

        self._write(lambda: TelemetryRecord(self.uav_id, k, k * self._dt, tuple(x[:3]), tuple(x[3:])))
