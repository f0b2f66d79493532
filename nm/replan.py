"""Re-planning a non-conforming UAV in the live service, with priority over new requests (and,
by the same path, a UAV whose committed plan enters a zone published later: :mod:`atm4d.nm.zones`).

When :mod:`atm4d.nm.conformance` flags a UAV at absolute step ``s`` with the measured state
``x_s``, the NM (not the UAV: it knows the clock, the committed plan and the telemetry) predicts
where the UAV will be at ``s1 = clock + lead`` (the grants' lead,
:meth:`~atm4d.nm.state.LiveState.lead_steps`, doubled for each late try) if it keeps flying its
policy -- the noise-free closed loop (or open loop) from ``x_s`` (:func:`predict`) -- and grants
the UAV a priority turn:
plan from that state, departing at ``s1``, against every *other* plan still in the air. The
submission is rebuilt from the NM's own start state and re-validated like any other; committed,
it *replaces* the UAV's plan from ``s1`` on (the agent switches at ``s1``, from wherever it
actually is, and its feedback then tracks the new plan). A re-plan that cannot be committed
before ``s1`` is tried again with a later ``s1``; after :data:`MAX_TRIES`, or if no plan exists,
the UAV is told to land (``contingency``), which is recorded.

What is guaranteed in between (from the first sample outside to ``s1``): nothing more than the
others' own spheres and d_min -- the non-conforming UAV's old tube no longer holds. The new plan
starts from a prediction: its error at ``s1`` is that of the steps flown since the last exact
state (the measured sample, or the old plan's own start), so the re-plan is made with
``start_age_steps`` = those steps and its radii are r_{age + t} -- the tube the UAV is actually
in, not one that starts at 0 and that the next sample would leave. The flown telemetry measures
what this gives (the smallest flown distance, further non-conformance).
"""

from __future__ import annotations

import logging
import math
from typing import Sequence

import numpy as np

from atm4d.common.errors import ConfigError
from atm4d.common.planning.motion import system_matrices
from atm4d.common.planning.timeline import constraining
from atm4d.common.types import MAX_AGE_STEPS, UavPlan, UavRequest
from atm4d.common.wire import protocol as P
from atm4d.nm.config import OpenTurn
from atm4d.nm.state import NmContext, Ticket

log = logging.getLogger("atm4d.nm")

MAX_TRIES = 3  # re-plan turns per non-conformance before the UAV is told to land


def predict(plan: UavPlan, dt_s: float, from_step: int, state: Sequence[float],
            to_step: int) -> tuple[np.ndarray, np.ndarray]:
    """The noise-free state at local ``to_step`` of a UAV at ``state`` at local ``from_step`` that
    keeps flying ``plan``'s policy, and the force it applies in the step before (N)."""
    from atm4d.common.planning.tracking import applied_force

    phi, gamma, _ = system_matrices(plan.vehicle, dt_s)
    x = np.asarray(state, dtype=float).copy()
    u = np.asarray(plan.controls_n[max(0, min(from_step, len(plan.controls_n) - 1))], dtype=float)
    for t in range(from_step, to_step):
        row = min(t, len(plan.controls_n) - 1)
        u = np.asarray(plan.controls_n[row], dtype=float)
        if plan.uncertainty == "closed_loop":
            u, _ = applied_force(u, -plan.feedback_gain @ (x - plan.mean_states[min(t, plan.horizon_steps)]), None,
                                 plan.vehicle, False)
        x = phi @ x + gamma @ u
    return x, u


def open_ticket(core: NmContext, uid: str, step: int, state: Sequence[float]) -> None:
    """A UAV has just been found non-conforming: queue its re-plan (first of all turns)."""
    core.live.replans[uid] = Ticket(uid, int(step), tuple(float(x) for x in state))
    core.grant_next()


def grant_next(core: NmContext) -> bool:
    """Open the next re-plan turn if one waits (True: a turn was opened or a ticket closed)."""
    while core.live.replans:
        if any(t.turn for t in core.live.replans.values()):
            return False  # a re-plan turn is open
        # (on the simulated clock by id, the same order in every run; else as they were found)
        uid = min(core.live.replans) if core.live.sim is not None else next(iter(core.live.replans))
        ticket = core.live.replans[uid]
        o = core.outcomes.get(uid)
        if o is None or not o.admitted:
            core.live.replans.pop(uid)
            continue
        plan = o.plan
        lead = core.live.lead_steps(core.cfg.live.lead_s) * (2 ** ticket.tries)
        s1 = max(core.live.step + lead, ticket.step)  # (a UAV not yet flown keeps its departure)
        from atm4d.common.planning.timeline import last_present_step

        if s1 > plan.start_step + last_present_step(plan, core.params.safety):
            close(core, uid, "lands", f"{uid}: its plan ends before a re-plan could start (step {s1})")
            continue
        x1, prev = predict(plan, core.params.planning.dt_s, ticket.step - plan.start_step, ticket.state,
                           s1 - plan.start_step)
        half = core.params.airspace.half_edge_m
        if not np.all(np.isfinite(x1)) or np.max(np.abs(x1[:3])) > half:
            close(core, uid, "contingency", f"{uid}: predicted to leave the airspace; told to land")
            continue
        age = ticket.age_steps + s1 - ticket.step  # the prediction's error at s1
        if age > MAX_AGE_STEPS:
            close(core, uid, "contingency", f"{uid}: its predicted state is {age} steps of error old; told to land")
            continue
        req = UavRequest(uid, tuple(float(v) for v in x1), plan.target_m, plan.vehicle,
                         tuple(float(v) for v in prev), start_step=s1, start_age_steps=age)
        ticket.request = req
        core.turn += 1
        ticket.turn = core.turn
        now = core.clock()
        core.holder = OpenTurn(uid, core.turn, now + core.cfg.turn_wait_s, now, math.inf, core.live.step)
        others = [p for p in core.committed if p.uav_id != uid]
        g = P.Grant(uid, core.next_seq(), core.turn, core.version, tuple(constraining(others, s1, core.params.safety)),
                    core.cfg.grant_deadline_s, core.params, core.cfg.choice, window=(s1, s1), clock_step=core.live.step,
                    step_wall_s=core.live.clock.step_wall_s or core.params.planning.dt_s, replan_state=req.start_state,
                    replan_prev_n=req.prev_control_n, replan_age_steps=age)
        core.send(P.key("grant", uid), g, remember_for=uid)
        core.stats.grants += 1
        core.rec.decision(f"turn {core.turn}: RE-PLAN of {uid} from step {s1} (priority)", "WARN")
        log.warning("turn %d: re-plan of %s from step %d", core.turn, uid, s1)
        return True
    return False


def is_open(core: NmContext, uid: str, turn: int) -> bool:
    t = core.live.replans.get(uid)
    return t is not None and t.turn == turn and core.holder is not None and core.holder.uav_id == uid


def on_submission(core: NmContext, msg: P.Submission) -> None:
    """The re-plan's submission: rebuilt from the NM's start, validated against the others,
    committed as the UAV's plan from its start step on; else tried again or a contingency."""
    from atm4d.common.planning.tracking import with_policy
    from atm4d.nm.admission import submitted_plan

    uid = msg.uav_id
    ticket = core.live.replans[uid]
    core.holder = None
    if not msg.has_plan:
        close(core, uid, "contingency", f"{uid}: no re-plan ({msg.status.value}); told to land")
        return
    try:
        plan = with_policy(submitted_plan(ticket.request, msg, ticket.request.vehicle), core.params)
    except ConfigError as exc:
        close(core, uid, "contingency", f"{uid}: invalid re-plan ({exc}); told to land")
        return
    if plan.start_step <= core.live.clock.step(core.clock()):  # never committed late
        ticket.tries += 1
        ticket.turn = 0
        if ticket.tries >= MAX_TRIES:
            close(core, uid, "contingency", f"{uid}: {ticket.tries} re-plans arrived late; told to land")
        return
    others = [p for p in core.committed if p.uav_id != uid]
    violations = core.validate([plan], constraining(others, plan.start_step, core.params.safety))
    if violations:
        close(core, uid, "contingency", f"{uid}: re-plan refused by the validator ({violations[0]}); told to land")
        return
    old = core.outcomes[uid].plan
    old_request = core.requests[uid].request
    core.requests[uid].request = ticket.request  # the outcome's request is the re-plan's (its start, its step)
    i = next(i for i, p in enumerate(core.committed) if p.uav_id == uid)
    core.committed.pop(i)
    old_time = core.commit_times.pop(i)
    if not core.commit([plan], [msg.solve_time_s], turn=msg.turn, statuses=[(msg.status.value, msg.status.known_gap)]):
        core.committed.insert(i, old)
        core.commit_times.insert(i, old_time)
        core.requests[uid].request = old_request
        close(core, uid, "contingency", f"{uid}: re-plan could not be journaled; told to land")
        return
    core.live.superseded[uid] = old  # telemetry before the switch still follows the old plan
    core.live.replans.pop(uid)
    core.live.monitor.tracks.pop(uid, None)  # the new plan is monitored afresh
    _event(core, uid, "replanned", f"{uid} re-planned: new plan from step {plan.start_step}, arrival step "
           f"{plan.arrival_step}", ticket)
    core.send(P.key("conformance", uid), P.Conformance(uid, core.next_seq(), plan.start_step, ticket.state, 0.0,
                                                       0.0, 1, "replanned"))


def close(core: NmContext, uid: str, outcome: str, text: str) -> None:
    ticket = core.live.replans.pop(uid, None)
    _event(core, uid, outcome, text, ticket)
    if outcome == "contingency":
        core.send(P.key("conformance", uid), P.Conformance(uid, core.next_seq(), core.live.step,
                                                           ticket.state if ticket else (0.0,) * 6, 0.0, 0.0, 1,
                                                           "contingency"))


def _event(core: NmContext, uid: str, outcome: str, text: str, ticket: Ticket | None) -> None:
    core.events.append({"kind": f"replan_{outcome}", "uav_id": uid, "detected_step": ticket.step if ticket else None,
                        "clock_step": core.live.step, "reason": text,
                        "cause": ticket.cause if ticket else "non_conforming"})
    core.rec.decision(text, "WARN")
    log.warning("%s", text)


def telemetry_plan(core: NmContext, uid: str, plan: UavPlan, clock: int) -> UavPlan:
    """The plan a telemetry sample follows: a superseded plan until its replacement starts."""
    old = core.live.superseded.get(uid)
    if old is not None and clock < plan.start_step:
        return old
    if old is not None and clock >= plan.start_step:
        core.live.superseded.pop(uid)
    return plan
