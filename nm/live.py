"""The NM as a live service: one step clock for the airspace, requests at any time, departure
windows on that clock, never a late commit, and landed UAVs that stop constraining anyone.

A batch run is the special case in which every request arrives at step 0 and nothing has a
clock; ``NmConfig.live`` (a :class:`atm4d.nm.config.LiveConfig`) switches the NM to this module's rules:

* **The clock.** On the wall clock (``LiveConfig.clock = "wall"``) step ``k`` of the airspace
  begins ``k * dt_s * time_scale`` wall seconds after the NM's epoch
  (:class:`~atm4d.nm.state.AirspaceClock`). On the simulated clock (``"sim"``,
  :class:`~atm4d.nm.state.SimClock`) step ``k + 1`` begins when every decision due at step ``k`` is
  in (:func:`sim_waits_for`): the step's arrivals (announced by the launcher, :class:`P.Arrivals`)
  have requested, every turn is answered, every UAV in the air has sent its sample of step ``k``;
  the NM then publishes :class:`P.Clock` and the agents fly and report that step. A grant's lead
  is then ``Planning.latency_steps``, so no outcome depends on how fast the machine is. The NM publishes it with every status (one per step)
  and in every grant, so an agent departs at the step its plan says, measured on its own
  monotonic clock from the grant's receipt (no wall-clock agreement between hosts is needed,
  only the message latency, a few ms here, which is far below a step).
* **Windows.** A request asks for departure in ``[earliest, latest]`` on that clock. One that
  arrives after its ``earliest`` keeps the length of its window from the step it arrived at
  (it asked for "as soon as possible, at most this much delay"). At a grant the window starts no
  earlier than ``lead`` steps after the clock (:func:`turn_window`): the plan must be committed
  before its departure, and planning takes wall time. A window that has passed is rejected as
  ``late``; a submission that arrives when its departure step has begun is never committed: the
  turn is granted again with a later window (:func:`too_late`), up to ``max_late`` times.
* **Presence.** Only plans still in the air at or after the window's first step constrain a
  grant or a validation (:func:`constraining`): under the ``dwell`` scope a UAV has landed
  ``dwell_steps`` after its arrival and its cube is free again.

The per-request record of when it arrived, which window it was granted and when it was decided
is :class:`~atm4d.nm.state.LiveEntry` (kept in the core's
:class:`~atm4d.nm.state.LiveState`); the session summary comes from them (:func:`summary`).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import resource
import time
from typing import Any, Sequence

import numpy as np

from atm4d.common.planning.timeline import constraining, last_present_step
from atm4d.common.types import SolveStatus, UavPlan
from atm4d.common.wire import protocol as P
from atm4d.nm import replan, zones
from atm4d.nm.admission import pad_book
from atm4d.nm.conformance import ConformanceMonitor, FlownSeparation
from atm4d.nm.state import AirspaceClock, LiveEntry, NmContext, SimClock, SimState, percentile

log = logging.getLogger("atm4d.nm")

#: steps behind the clock at which the flown positions of a step are compared (late samples count)
FOLD_LAG_STEPS = 3


def served_window(earliest: int, latest: int | None, arrived_step: int) -> tuple[int, int]:
    """The departure window of a request that arrived at ``arrived_step``: as asked if its
    earliest departure is still ahead, else shifted to the arrival with the same length (the UAV
    asked for a departure with at most that delay)."""
    last = earliest if latest is None else latest
    if earliest >= arrived_step:
        return earliest, last
    return arrived_step, arrived_step + (last - earliest)


def turn_window(entry: LiveEntry, clock_step: int, lead: int) -> tuple[int, int] | None:
    """The window a grant at ``clock_step`` allows: no departure before ``lead`` steps from now
    (doubled for each late commit of this request), None if nothing of the window is left."""
    first = max(entry.first_step, clock_step + lead * (2 ** entry.lates))
    return (first, entry.last_step) if first <= entry.last_step else None


def too_late(plan: UavPlan, clock_step: int) -> bool:
    """A plan whose departure step has begun can no longer be committed."""
    return plan.start_step <= clock_step


def summary(entries: dict[str, LiveEntry], outcomes: dict[str, Any], dt_s: float, step_wall_s: float) -> dict:
    """Figures of a live session from its per-request entries and the NM's outcomes."""
    admitted = [u for u, o in outcomes.items() if o.admitted and u in entries]
    delays = [(entries[u].start_step - entries[u].first_step) * dt_s for u in admitted
              if entries[u].start_step is not None]
    latency = [entries[u].decided_at - entries[u].received_at for u in entries
               if entries[u].decided_at is not None]
    rejected: dict[str, int] = {}
    for u, o in outcomes.items():
        if not o.admitted and u in entries:
            code = o.reason_code or o.reason.split(":", 1)[0]
            rejected[code] = rejected.get(code, 0) + 1
    return {"requests": len(entries), "admitted": len(admitted),
            "admitted_after_delay": sum(1 for d in delays if d > 0),
            "admitted_unproven": sum(1 for u in admitted if entries[u].unproven),
            "delay_s": {"p50": percentile(delays, 0.5), "p95": percentile(delays, 0.95),
                        "max": max(delays, default=math.nan)},
            "rejected": rejected, "late_regrants": sum(e.lates for e in entries.values()),
            "undecided_regrants": sum(e.undecided for e in entries.values()),
            "decision_latency_s": {"p50": percentile(latency, 0.5), "p95": percentile(latency, 0.95),
                                   "max": max(latency, default=math.nan)},
            "step_wall_s": step_wall_s}


# --------------------------------------------------------------------------- the NmCore hooks
# Each takes the NmCore (``core``, seen as an NmContext) and is called from its loop thread only.


def start(core: NmContext) -> None:
    """Start the clock (or resume the journaled one) and the monitors; the core subscribes to
    the telemetry they watch."""
    lc = core.cfg.live
    ls = core.live
    ls.monitor = ConformanceMonitor(lc.conformance_steps)
    ls.flown = FlownSeparation(lambda a, b: _d_min(core, a, b), core.params.airspace.obstacles,
                               lambda a: _vehicle(core, a).chassis_radius_m)
    if lc.simulated:
        ls.clock = SimClock(core.params.planning.latency_steps)
        ls.sim = SimState(wall_t0=core.clock())
        ls.step = 0
        log.info("live airspace on the simulated clock: step 0, a grant's lead %d step(s)", ls.clock.latency_steps)
        return
    ls.clock = AirspaceClock.started(core.params.planning.dt_s, lc.time_scale, core.clock, ls.recovered_epoch)
    ls.step = ls.clock.step(core.clock())
    log.info("live airspace: step %d, %.4g s of wall time per %g s step", core.live.step,
             core.live.clock.step_wall_s, core.params.planning.dt_s)


def _vehicle(core: NmContext, uav_id: str):
    return (core.requests[uav_id].request.vehicle if uav_id in core.requests else None) or core.params.vehicle


# --------------------------------------------------------------------------- the simulated clock

#: wall seconds between two copies of the current step's Clock message while the step waits
CLOCK_REPUBLISH_S = 0.25

#: wall seconds at least between two copies when faults lose messages (:func:`lost_in_step`): a
#: fault that loses every copy must not make the NM and an agent answer each other as fast as they can
CLOCK_AGAIN_S = 0.01


def sim_waits_for(core: NmContext) -> str | None:
    """What the current step of the simulated clock still waits for (None: nothing, it may end):
    the launcher's announcement of its arrivals, their requests, the batch they form, every open
    or queued turn, and the sample of this step of every UAV in the air. An agent that is gone
    (its liveliness token) owes nothing."""
    k = core.live.step
    sim = core.live.sim
    ids = sim.arrivals.get(k)
    if ids is None:
        return f"the arrivals of step {k}"
    if (zone := zones.waits_for(core)) is not None:
        return zone
    held = core.held
    for uid in ids:
        if uid not in core.requests and uid not in core.lost and not (held and held.holds_request(uid)):
            return f"the request of {uid}"
    open_turns = ([core.holder] if core.holder is not None else []) + [core.extra[u] for u in sorted(core.extra)]
    for h in open_turns:  # (a submission held for a later step is in)
        if not (held and held.holds_submission(h.uav_id, h.turn)):
            return f"the turn of {h.uav_id}"
    if not open_turns:  # (behind a turn whose submission is held, the batch and the queue wait for it)
        if core.pending:
            return "the batch of the step's requests"
        if core.queue:
            return f"the turn of {core.queue[0]}"
    if core.solving:
        return "a centralized solve"
    return samples_due(core)


def samples_due(core: NmContext) -> str | None:
    """On the simulated clock: the first UAV in the air whose sample of the current step is not
    in yet (a sample held by a fault for a later step counts as in)."""
    k, sim, held = core.live.step, core.live.sim, core.held
    for uid, o in core.outcomes.items():
        if not o.admitted or uid in core.lost or uid in core.live.flown.landed:
            continue
        plan = replan.telemetry_plan(core, uid, o.plan, k)
        if (plan.start_step <= k and sim.sampled.get(uid, -1) < k
                and not (held and held.held_sample_step(uid, plan.start_step) >= k)):
            return f"the telemetry of {uid} for step {k}"
    return None


def replans_may_open(core: NmContext) -> bool:
    """Whether a re-plan turn may open now: on the simulated clock only once every sample of the
    step is in, so the step's re-plan tickets (a non-conformance is found in a sample) are all
    there and are granted in the same order in every run, whatever order the samples came in."""
    return core.live.sim is None or samples_due(core) is None


def sim_batch_ready(core: NmContext) -> bool:
    """On the simulated clock a step's requests form one batch once all of them are in (their order
    is then the scenario's, not the order the network delivered them in)."""
    sim = core.live.sim
    ids = sim.arrivals.get(core.live.step)
    held = core.held
    return ids is not None and zones.waits_for(core) is None and all(
        u in core.requests or u in core.lost or (held and held.holds_request(u)) for u in ids)


def on_arrivals(core: NmContext, msg: P.Arrivals) -> None:
    """The launcher's announcement of the current step's arrivals (a copy, or one for another step,
    changes nothing)."""
    sim = core.live.sim
    if sim is None or msg.step != core.live.step or msg.step in sim.arrivals:
        return
    sim.arrivals[msg.step] = tuple(msg.uav_ids)
    if msg.zone_ids:
        sim.zones[msg.step] = tuple(msg.zone_ids)
    log.debug("step %d: %d arrival(s) announced", msg.step, len(msg.uav_ids))
    if core.authority is not None:  # the step's turns waited for its announcement (zones.gate)
        core.grant_next()


def _gone(core: NmContext) -> list[str]:
    """The UAVs that left the airspace since the last Clock message: rejected, landed, or lost
    after their decision (sorted: the order of a step's events is not the network's). One with a
    sample held by a fault is not gone before that sample's step: an agent leaves the step after
    its landing sample, which a fault may hold, and whether its token is gone before the sample's
    step is the machine's (the session could then end without the sample)."""
    sim, held = core.live.sim, core.held
    out = [u for u in core.requests if u not in sim.gone and u in core.outcomes
           and (not core.outcomes[u].admitted or u in core.live.flown.landed or u in core.lost)
           and not (held is not None and held.holds_telemetry_of(u))]
    return sorted(out)


def lost_in_step(core: NmContext) -> None:
    """A fault of the simulated clock lost a message: the step's Clock message goes out again at
    once (not :data:`CLOCK_REPUBLISH_S` after the last copy, but at least :data:`CLOCK_AGAIN_S`
    after it), as the sender of a lost message sends it again on it."""
    sim = core.live.sim
    sim.republish_at = min(sim.republish_at, sim.clock_sent_at + CLOCK_AGAIN_S)


def publish_clock(core: NmContext, gone: Sequence[str] = ()) -> None:
    core.live.sim.clock_sent_at = core.clock()
    core.send(P.KEY_NM_CLOCK, P.Clock(core.next_seq(), core.live.clock.current, tuple(gone)))


def sim_tick(core: NmContext, now: float) -> bool:
    """The simulated clock: end the current step if nothing is due in it (or the safety timeout
    ``LiveConfig.sim_wait_s`` passed: recorded as a forced step); while it waits, its Clock
    message again every :data:`CLOCK_REPUBLISH_S` (a lost copy must not stall the airspace).
    True if a new step began."""
    sim = core.live.sim
    why = sim_waits_for(core)
    if why is not None:
        if sim.waiting_since is None:
            sim.waiting_since = now
        if now - sim.waiting_since < core.cfg.live.sim_wait_s:
            if now >= sim.republish_at:
                sim.republish_at = now + CLOCK_REPUBLISH_S
                publish_clock(core, sim.last_gone)
            return False
        sim.forced.append({"step": core.live.step, "waiting_for": why, "waited_s": now - sim.waiting_since})
        log.warning("step %d ended by the safety timeout (%g s) waiting for %s: the session is not deterministic",
                    core.live.step, core.cfg.live.sim_wait_s, why)
    gone = _gone(core)
    sim.gone.update(gone)
    sim.last_gone = tuple(gone)
    sim.waiting_since = None
    sim.republish_at = now + CLOCK_REPUBLISH_S
    core.live.clock.current += 1
    core.live.step = core.live.clock.current
    publish_clock(core, gone)
    return True


def real_time_factor(core: NmContext) -> float:
    """Simulated seconds per wall second since step 0."""
    ls = core.live
    t0 = ls.sim.wall_t0 if ls.sim is not None else ls.clock.t0
    wall = core.clock() - t0
    return ls.step * core.params.planning.dt_s / wall if wall > 0 else math.nan


def determinism(core: NmContext) -> dict[str, Any]:
    """Whether the session's outcome depends only on its seed and scenario: on the simulated clock
    unless a step was ended by the safety timeout, a turn by its wall-clock deadline, or a solve by
    its budget in seconds (a plan committed unproven from a solve a time limit stopped, a turn that
    ended undecided); a plan committed from a solve its work limit stopped is the same in every run."""
    if core.live.sim is None:
        return {"deterministic": False, "why": ["the wall clock"]}
    why = [f"step {f['step']} ended after {f['waited_s']:.0f} s waiting for {f['waiting_for']}"
           for f in core.live.sim.forced]
    if core.stats.deadlines:
        why.append(f"{core.stats.deadlines} turn(s) ended by their wall-clock deadline")
    entries = core.live.entries.values()
    if (unproven := sum(1 for e in entries if e.unproven and e.stopped_by_time)):
        why.append(f"{unproven} plan(s) committed from a solve its time budget stopped")
    if (undecided := sum(e.undecided_by_time for e in entries)):
        why.append(f"{undecided} turn(s) ended undecided by their time budget")
    return {"deterministic": not why, "why": why}


def _d_min(core: NmContext, a: str, b: str) -> float:
    va, vb = _vehicle(core, a), _vehicle(core, b)
    return va.chassis_radius_m + vb.chassis_radius_m + core.params.safety.separation_m


def journal_meta(core: NmContext) -> dict[str, Any]:
    """What a restarted NM needs of the clock and the requests' time lines."""
    return {"clock_epoch_wall": core.live.clock.epoch_wall,
            "live": {u: [e.arrived_step, e.first_step, e.last_step, e.lates, e.undecided]
                     for u, e in core.live.entries.items()}, **zones.journal_meta(core)}


def recover(core: NmContext, meta: dict[str, Any]) -> None:
    """Before :func:`start`: the journaled clock epoch, time lines and published zones (recovery.py)."""
    zones.recover(core, meta)
    epoch = meta.get("clock_epoch_wall")
    if isinstance(epoch, (int, float)) and math.isfinite(epoch):
        core.live.recovered_epoch = float(epoch)
    now = core.clock()
    for uid, row in dict(meta.get("live", {})).items():
        if uid in core.requests and isinstance(row, list) and len(row) in (4, 5):  # 4: before undecided
            core.live.entries[uid] = LiveEntry(int(row[0]), int(row[1]), int(row[2]), now, lates=int(row[3]),
                                               undecided=int(row[4]) if len(row) == 5 else 0)
    if core.holder is not None:  # its grant's window is stale: granted again on the resumed clock
        core.queue.insert(0, core.holder.uav_id)
        core.holder = None
    for uid, o in core.outcomes.items():
        if uid in core.live.entries:
            core.live.entries[uid].decided_at = now
            if o.admitted:
                core.live.entries[uid].start_step = o.plan.start_step


def tick(core: NmContext, now: float) -> None:
    """A new step of the clock: publish it (the status), fold the flown positions of old steps."""
    if core.live.sim is not None:
        if not sim_tick(core, now):
            return
        step = core.live.step
    else:
        step = core.live.clock.step(now)
        if step == core.live.step:
            return
        core.live.step = step
    core.publish_status(force=True)
    zones.release(core)  # zones published for this step
    core.live.flown.fold(step - FOLD_LAG_STEPS)
    if core.extra:
        expire_extra(core, now)
    h = core.holder
    t = core.live.replans.get(h.uav_id) if h is not None else None
    if t is not None and t.turn == h.turn and t.request is not None and step >= t.request.start_step:
        core.holder = None  # the re-plan's departure step began without a plan: try a later one
        t.turn, t.tries = 0, t.tries + 1
        if t.tries >= replan.MAX_TRIES:
            replan.close(core, h.uav_id, "contingency", f"{h.uav_id}: no re-plan within {t.tries} tries; "
                          "told to land")
        core.grant_next()
    if core.live.sim is not None:
        core.release_held()  # what faults held for this step arrives now


def on_request(core: NmContext, uid: str) -> tuple[str, str] | None:
    """A new request in the live service: its time line, or a ``late`` refusal if its window is over."""
    if core.live.clock is None:
        return None
    msg = core.requests[uid].msg
    first, last = served_window(msg.earliest_step, msg.latest_step, core.live.step)
    core.live.entries[uid] = LiveEntry(core.live.step, first, last, core.clock())
    if turn_window(core.live.entries[uid], core.live.step, _lead(core)) is None:
        return "late", (f"late: departure window [{first}, {last}] ends within {_lead(core)} step(s) of the "
                        f"clock (step {core.live.step}); no plan can be committed before it")
    return None


def _lead(core: NmContext) -> int:
    return core.live.lead_steps(core.cfg.live.lead_s)


def turn_took(core: NmContext, seconds: float, granted_step: int = -1) -> None:
    """A turn (grant to submission) took ``seconds`` of wall time and, granted at step
    ``granted_step`` (-1: not known), the clock's steps since (live service only)."""
    if core.live.clock is None or not math.isfinite(seconds) or seconds < 0:
        return
    core.live.turn_times.append(float(seconds))
    core.live.turn_log.append(float(seconds))
    if granted_step >= 0 and core.live.step >= granted_step:
        core.live.turn_steps.append(int(core.live.step - granted_step))


def open_window(core: NmContext, uid: str) -> bool:
    """Before a grant: the window this turn allows (the request is planned in it), or a final
    ``late`` rejection (False) when none of it is left."""
    entry = core.live.entries[uid]
    window = turn_window(entry, core.live.step, _lead(core))
    if window is None:
        lead = _lead(core) * (2 ** entry.lates)
        core.reject(uid, "late", f"late: departure window [{entry.first_step}, {entry.last_step}] ends "
                    f"before the earliest departure a grant can allow now (clock at step {core.live.step}, "
                    f"lead {lead} step(s) after {entry.lates} late plan(s))")
        return False
    q = core.requests[uid]  # submitted_plan checks the slot against this window
    if core.cfg.vertiports:  # no slot after its departure pad fills up again is granted
        last, why = pad_book(core.cfg.vertiports, core.outcomes.values()).last_departure(
            dataclasses.replace(q.request, start_step=window[0], latest_step=window[1]))
        if last is None:
            core.reject(uid, "pad_full", f"pad_full: {why}", why="pad_full")
            return False
        window = (window[0], min(window[1], last))
    entry.granted_window = window
    q.request = dataclasses.replace(q.request, start_step=window[0], latest_step=window[1])
    return True


def room(core: NmContext) -> bool:
    """Whether another turn could open now (parallel turns, none queued): new requests then form
    their batch at once instead of waiting for the open turns to end."""
    lc = core.cfg.live
    return (lc is not None and lc.parallel_turns > 1 and not core.queue
            and (core.holder is not None) + len(core.extra) < lc.parallel_turns)


def expire_extra(core: NmContext, now: float) -> None:
    """The other open turns: re-send a grant that may be lost, end one past its deadline."""
    for uid, h in list(core.extra.items()):
        if now > h.deadline:
            core.extra.pop(uid)
            core.stats.deadlines += 1
            core.events.append({"kind": "deadline", "uav_id": uid, "turn": h.turn, "wall": time.time()})
            core.reject(uid, "deadline", f"deadline: no submission for turn {h.turn} within "
                        f"{core.cfg.turn_wait_s:g} s", turn=h.turn)
        elif now >= h.resend_at:
            core.stats.grant_resends += 1
            core.resend(uid)
            h.resend_at = now + core.cfg.grant_retry_s
    core.grant_next()


def grant_msg(core: NmContext, uid: str) -> P.Grant:
    """A live grant: the plans still in the air during its window, the window, the clock."""
    window = core.live.entries[uid].granted_window
    against = constraining(core.committed, window[0], core.params.safety)
    return P.Grant(uid, core.next_seq(), core.turn, core.version, tuple(against), core.cfg.grant_deadline_s,
                   core.params, core.cfg.choice,
                   window=window, clock_step=core.live.step,
                   # the simulated clock has no wall time per step: its grant names the simulated one
                   step_wall_s=core.live.clock.step_wall_s or core.params.planning.dt_s,
                   budget_s=core.cfg.live.turn_budget_s,
                   fallback=core.cfg.live.fallback_at(core.live.entries[uid].undecided))


def validation_set(core: NmContext, plan: UavPlan) -> list[UavPlan]:
    """What a submitted plan is validated against: every committed plan in a batch run, the ones
    still in the air at its departure in the live service."""
    if core.live.clock is None:
        return list(core.committed)
    return constraining(core.committed, plan.start_step, core.params.safety)


def late(core: NmContext, uid: str, plan: UavPlan, msg: P.Submission) -> bool:
    """True (and the turn granted again, first in the queue, with a later window) if ``plan``'s
    departure has begun: a plan is never committed late."""
    if core.live.clock is None:
        return False
    step = core.live.clock.step(core.clock())
    if not too_late(plan, step):
        return False
    entry = core.live.entries[uid]
    entry.lates += 1
    core.stats.counters.count_dropped("late_submission")
    core.rec.decision(f"{uid}: plan for step {plan.start_step} arrived at step {step}; planned again", "WARN")
    if entry.lates > core.cfg.live.max_late:
        core.reject(uid, "late", f"late: {entry.lates} plans arrived after their departure step "
                    f"(last: step {plan.start_step}, clock at {step})", turn=msg.turn, ref_seq=msg.seq,
                    solve_time_s=msg.solve_time_s)
        return True
    core.refuse(uid, "late", f"late: the plan departs at step {plan.start_step}, the clock is at step {step}; "
                "a new turn follows with a later window", turn=msg.turn, ref_seq=msg.seq)
    core.queue.insert(0, uid)
    return True


def undecided(core: NmContext, uid: str, msg: P.Submission) -> bool:
    """With a turn budget (``LiveConfig.turn_budget_s``): True (and the caller queues the request
    again, its next window later) if its turn ended with no plan and no proof that none exists -- the
    budget ran out -- and it has turns left: a request is not rejected for the time a turn
    allows, only once ``max_undecided`` of its turns have ended so (or its window has passed,
    checked at the next grant). Without a budget a time limit is final, as before."""
    if (core.live.clock is None or core.cfg.live.turn_budget_s is None
            or not msg.status.stopped):
        return False
    entry = core.live.entries.get(uid)
    if entry is None or entry.undecided >= core.cfg.live.max_undecided:
        return False
    entry.undecided += 1
    if msg.status is not SolveStatus.WORK_LIMIT:  # (a work limit ends the same turn on any machine)
        entry.undecided_by_time += 1
    core.stats.counters.count_dropped("undecided_turn")
    core.rec.decision(f"{uid}: turn {msg.turn} ended undecided ({entry.undecided} of "
                      f"{core.cfg.live.max_undecided}); queued again", "WARN")
    core.refuse(uid, "time_limit", f"time_limit: turn {msg.turn} ended with no plan and no proof; a new turn "
                "follows with a later window", turn=msg.turn, ref_seq=msg.seq)
    return True


def committed(core: NmContext, plan: UavPlan, status: SolveStatus = SolveStatus.OPTIMAL) -> None:
    if plan.uav_id in core.live.entries:
        core.live.entries[plan.uav_id].start_step = plan.start_step
        core.live.entries[plan.uav_id].unproven = status is not SolveStatus.OPTIMAL
        # a work limit stops a solve at the same point on any machine; a time limit does not
        core.live.entries[plan.uav_id].stopped_by_time = status in (SolveStatus.TIME_LIMIT, SolveStatus.INTERRUPTED)
        core.live.entries[plan.uav_id].decided_at = core.clock()


def decided(core: NmContext, uid: str) -> None:
    if uid in core.live.entries and core.live.entries[uid].decided_at is None:
        core.live.entries[uid].decided_at = core.clock()


def present(core: NmContext) -> tuple[tuple[UavPlan, ...], tuple[float, ...]]:
    """The committed set a full re-broadcast carries: all of it in a batch run, the plans not yet
    landed in the live service (a session's history would outgrow any message)."""
    if core.live.clock is None:
        return tuple(core.committed), tuple(core.commit_times)
    keep = [i for i, p in enumerate(core.committed)
            if p.start_step + last_present_step(p, core.params.safety) >= core.live.step]
    return tuple(core.committed[i] for i in keep), tuple(core.commit_times[i] for i in keep)


def on_telemetry(core: NmContext, msg: P.Telemetry) -> None:
    """One telemetry sample: checked against the NM's clock, then against the committed plan."""
    uid = msg.uav_id
    o = core.outcomes.get(uid)
    if o is None or not o.admitted or core.live.clock is None:
        core.rejections.reject(P.key("telemetry", uid), 0, f"telemetry from {uid}, which has no committed plan",
                               dropped_as="telemetry_no_plan", cls="telemetry_no_plan")
        return
    plan = replan.telemetry_plan(core, uid, o.plan, core.live.clock.step(core.clock()))
    absolute = plan.start_step + msg.step
    clock = core.live.clock.step(core.clock())
    # (on the simulated clock a sample may come steps late, held by a fault: never early)
    off = absolute > clock if core.live.sim is not None else abs(absolute - clock) > core.cfg.live.step_tolerance
    if off or msg.step > plan.horizon_steps:
        # the NM knows the clock: a sample that claims another step is not believed
        core.rejections.reject(P.key("telemetry", uid), 0, f"telemetry of {uid} for step {absolute} "
                               f"(local {msg.step}) at clock step {clock}", dropped_as="off_clock", cls="off_clock")
        return
    sim = core.live.sim
    if sim is not None:  # lockstep: one sample per step, the one of the step in progress
        if sim.sampled.get(uid, -1) >= absolute:
            core.stats.counters.count_dropped("telemetry_copy")
            return
        landed = core.live.flown.landed.get(uid)
        if landed is not None and absolute > landed:
            # no step waits for a sample after the landing one: whether it comes before the NM
            # stops is the machine's, so it must not count in the flown figures
            core.stats.counters.count_dropped("telemetry_after_landing")
            return
        if not np.allclose(msg.planned, plan.mean_states[msg.step], rtol=0.0, atol=1e-6):
            # a sample of the plan a re-plan replaced, sent again after the switch: it would pass
            # for the new plan's sample of this step in one run and not in another
            core.rejections.reject(P.key("telemetry", uid), 0, f"telemetry of {uid} for step {absolute} follows "
                                   f"another plan than its committed one", dropped_as="off_plan", cls="off_plan")
            return
        sim.sampled[uid] = absolute
    core.live.flown.add(absolute, uid, msg.state)
    if msg.done:
        core.live.flown.landed[uid] = absolute
    if sim is not None and core.live.superseded.get(uid) is plan:
        # its replacement is committed: whether a sample of the plan it leaves comes before or
        # after that commit is the network's, so it is not monitored any more
        verdict = None
    else:
        verdict = core.live.monitor.observe(uid, plan, msg.step, msg.state)
    if verdict is None:
        if sim is not None and core.live.replans:
            core.grant_next()  # the step's re-plans wait for its samples (replans_may_open)
        return
    entry = core.live.entries.get(uid)
    event = {"kind": "non_conforming", "uav_id": uid, "step": verdict.step, "first_outside": verdict.first_outside,
             "deviation_m": verdict.deviation_m, "radius_m": verdict.radius_m, "samples": verdict.samples,
             "detected_after_steps": verdict.step - verdict.first_outside, "wall": time.time()}
    core.events.append(event)
    if entry is not None:
        entry.non_conforming.append(event)
    log.warning("%s non-conforming at step %d: %.2f m from its plan's mean, radius %.2f m", uid, verdict.step,
                verdict.deviation_m, verdict.radius_m)
    core.rec.decision(f"{uid} NON-CONFORMING at step {verdict.step}: {verdict.deviation_m:.2f} m from the "
                      f"plan's mean (radius {verdict.radius_m:.2f} m)", "WARN")
    core.send(P.key("conformance", uid), P.Conformance(uid, core.next_seq(), verdict.step, tuple(msg.state),
                                                       verdict.deviation_m, verdict.radius_m, verdict.samples))
    replan.open_ticket(core, uid, verdict.step, msg.state)


def _mean_airborne(core: NmContext) -> float:
    """UAVs in the air on average per step. On the wall clock over every step so far, folded. On the
    simulated clock over the steps up to the last one flown (the steps after it run as fast as the
    launcher takes to stop the NM: how many there are is the machine's), counting the steps whose
    samples are all in whether or not the clock has folded them yet (how far it got past the last
    landing before the NM stopped is the machine's too)."""
    flown = core.live.flown
    if core.live.sim is not None:
        complete = core.live.step if sim_waits_for(core) is None else core.live.step - 1
        samples, steps = flown.airborne(complete)
        return samples / max(1, steps)
    return flown.uav_steps / max(1, core.live.step)


def _share_within(seconds: Sequence[float], limit_s: float) -> float:
    """Share of ``seconds`` that are at most ``limit_s`` (NaN if there are none)."""
    return sum(t <= limit_s for t in seconds) / len(seconds) if seconds else math.nan


def snapshot(core: NmContext) -> dict[str, Any]:
    """The live session's figures (nm/live.py, nm/conformance.py) and the NM's own CPU and memory."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    out = summary(core.live.entries, core.outcomes, core.params.planning.dt_s, core.live.clock.step_wall_s)
    out.update(clock_step=core.live.step, time_scale=core.cfg.live.time_scale,
               mean_airborne=_mean_airborne(core),
               lead_steps=_lead(core), flown=core.live.flown.as_dict(),
               turn_s={"p50": percentile(core.live.turn_log, 0.5), "p95": percentile(core.live.turn_log, 0.95),
                       "max": max(core.live.turn_log, default=math.nan)},
               turns_within_step=(_share_within(core.live.turn_log, core.live.clock.step_wall_s)
                                  if core.live.sim is None else math.nan),  # (a simulated step has no wall length)
               non_conforming=[e for e in core.events if e["kind"] == "non_conforming"],
               replans={k: sum(1 for e in core.events if e["kind"] == f"replan_{k}")
                        for k in ("replanned", "contingency", "lands")},
               **({"zones": zs} if (zs := zones.snapshot(core)) else {}),
               conformance_samples=sum(t.samples for t in core.live.monitor.tracks.values()),
               max_deviation_ratio=max((t.max_ratio for t in core.live.monitor.tracks.values()), default=None),
               nm_cpu_s=ru.ru_utime + ru.ru_stime, nm_max_rss_mib=ru.ru_maxrss / 1024.0,
               clock=core.cfg.live.clock, real_time_factor=real_time_factor(core),
               planning_wall_share=_planning_share(core), **determinism(core))
    return out


def _planning_share(core: NmContext) -> float:
    """Share of the session's wall time some turn was open (grant to submission), NaN before any."""
    ls = core.live
    t0 = ls.sim.wall_t0 if ls.sim is not None else ls.clock.t0
    wall = core.clock() - t0
    return min(1.0, sum(ls.turn_log) / wall) if wall > 0 and ls.turn_log else math.nan
