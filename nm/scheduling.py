"""The NM's scheduling: when a batch of requests closes and what it becomes, which queued UAV
gets the next turn, how a turn opens, and what happens when a turn's holder goes quiet.

A batch closes on ``expect`` (the first batch), on ``collect_timeout_s`` or ``window_s``; in
Distributed mode it becomes a planning order of turns (:func:`atm4d.common.planning.run.order_requests`),
in Centralized mode a joint solve in a worker thread (:mod:`atm4d.nm.centralized`). A turn is
journaled before its grant is sent; its grant is re-sent every ``grant_retry_s`` (either message
may be lost), and a turn past its deadline is re-queued or decided. The functions take the
:class:`~atm4d.nm.core.NmCore` (as an :class:`~atm4d.nm.state.NmContext`) and run on its loop
thread, which owns all of its state.
"""

from __future__ import annotations

import logging
import math
import time

from atm4d.common.wire import protocol as P
from atm4d.nm import live, replan, zones
from atm4d.nm.config import OpenTurn
from atm4d.nm.state import NmContext

log = logging.getLogger("atm4d.nm")


def tick(core: NmContext, now: float) -> None:
    """The loop's periodic step for batches and turns: close a batch that is due, re-send an
    open grant, end a turn restored from the journal whose agent never came back, and end a
    turn past its deadline."""
    if core.pending and not core.solving and batch_ready(core, now):
        close_batch(core)
    h = core.holder
    if h is not None and now >= h.resend_at and now <= h.deadline:
        # the grant (or the submission) may have been lost: the agent ignores a duplicate
        # grant while planning and answers it with its submission once submitted
        core.stats.grant_resends += 1
        core.resend(h.uav_id)
        h.resend_at = now + core.cfg.grant_retry_s
    if (h is not None and core.recovered_at is not None and h.granted_at <= core.recovered_at
            and h.uav_id not in core.alive and now - core.recovered_at > core.recover_grace_s):
        core.holder = None  # the turn restored from the journal belongs to an agent that never came back
        core.stats.agents_lost += 1
        core.lose(h.uav_id, f"agent_lost: not back {core.recover_grace_s:g} s after the NM restarted", h.turn)
        grant_next(core)
        core.maybe_done()
        h = None
    if h is not None and now > h.deadline:
        core.stats.deadlines += 1
        core.events.append({"kind": "deadline", "uav_id": h.uav_id, "turn": h.turn, "wall": time.time()})
        core.holder = None
        n = core.requeues.get(h.uav_id, 0)
        if core.cfg.on_deadline == "requeue" and n < core.cfg.max_requeues:
            core.requeues[h.uav_id] = n + 1
            core.queue.append(h.uav_id)
            core.refuse(h.uav_id, "deadline", f"deadline: turn {h.turn} expired; re-queued", turn=h.turn)
        else:
            core.reject(h.uav_id, "deadline", f"deadline: no submission for turn {h.turn} within "
                        f"{core.cfg.turn_wait_s:g} s", turn=h.turn)
        grant_next(core)
        core.maybe_done()


def batch_ready(core: NmContext, now: float) -> bool:
    """Whether the pending requests' batch closes now."""
    if core.batches == 0 and core.cfg.expect is not None:
        if len(core.pending) + len(core.outcomes) >= core.cfg.expect:
            return True
        return core.batch_opened_at is not None and now - core.batch_opened_at >= core.cfg.collect_timeout_s
    if core.cfg.mode == "distributed" and (core.holder is not None or core.queue) and not live.room(core):
        return False  # let the current batch finish first
    if core.live.sim is not None:
        return live.sim_batch_ready(core)
    return core.batch_opened_at is not None and now - core.batch_opened_at >= core.cfg.window_s


def close_batch(core: NmContext) -> None:
    """Close the pending batch: in scenario order, then queued as turns (Distributed) or solved
    jointly in a worker thread (Centralized)."""
    from atm4d.common.planning.run import order_requests

    ids = sorted(core.pending, key=lambda u: (core.requests[u].msg.index is None,
                                              core.requests[u].msg.index or 0, core.requests[u].arrival))
    core.pending = []
    core.batch_opened_at = None
    if core.first_batch_wall is None:
        core.first_batch_wall = time.time()
    seed = core.cfg.seed + core.batches
    core.batches += 1
    reqs = [core.requests[u].request for u in ids]
    log.info("batch %d closed with %d request(s): %s", core.batches, len(ids), ", ".join(ids))
    core.phase = "planning"
    if core.cfg.mode == "distributed":
        ordered = [r.uav_id for r in order_requests(reqs, core.cfg.order, seed)]
        core.planning_order.extend(ordered)
        core.queue.extend(ordered)
        core.journal_state()
        core.rec.decision(f"batch {core.batches}: planning order {', '.join(ordered)}")
        grant_next(core)
    else:
        core.journal_state()
        core.solving = True
        core.solving_ids = set(ids)
        committed = list(core.committed)
        core.rec.decision(f"batch {core.batches}: centralized solve of {len(reqs)} UAVs")
        core.publish_status()
        core.solve_in_background(core.batches, reqs, committed, seed)


def grant_next(core: NmContext) -> None:
    """Open the next turn if none is open (a re-plan first), and more in a live service with
    ``parallel_turns`` > 1. On the simulated clock with an authority, none before the step's
    zones are in (:func:`atm4d.nm.zones.gate`)."""
    if core.live.clock is not None and not zones.gate(core):
        return
    _grant_primary(core)
    if core.live.clock is not None:
        _grant_extra(core)  # LiveConfig.parallel_turns > 1: more turns at once


def _grant_primary(core: NmContext) -> None:
    if core.cfg.mode != "distributed" or core.holder is not None:
        return
    if core.live.clock is not None and live.replans_may_open(core) and replan.grant_next(core):
        return  # a non-conforming UAV's re-plan goes first
    uid = next_grantable(core)
    if uid is None:
        return
    core.holder = open_turn(core, uid)
    core.rec.decision(f"turn {core.turn}: granted to {uid} (committed version {core.version})", "DEBUG")
    core.publish_status()


def _grant_extra(core: NmContext) -> None:
    """Open more turns while fewer than ``parallel_turns`` are (the primary one counts, and a
    re-plan waiting goes through the primary turn first)."""
    k = core.cfg.live.parallel_turns
    if k <= 1 or core.cfg.mode != "distributed" or core.live.replans:
        return
    while core.queue and (core.holder is not None) + len(core.extra) < k:
        uid = next_grantable(core)
        if uid is None:
            return
        core.extra[uid] = open_turn(core, uid)


def next_grantable(core: NmContext) -> str | None:
    """The first queued UAV that can be granted a turn now (popped), deciding on the way those
    that cannot: lost agents, and (live) windows that have passed."""
    while core.queue:
        uid = core.queue.pop(0)
        if uid in core.outcomes or uid in core.extra or (core.holder is not None and core.holder.uav_id == uid):
            continue
        if uid in core.lost or (core.recovered_at is not None and uid not in core.alive
                                and core.clock() - core.recovered_at > core.recover_grace_s):
            core.lose(uid, "agent_lost: liveliness token gone before its turn")
            continue
        if core.live.clock is not None and not live.open_window(core, uid):
            continue  # its window has passed: rejected as late
        return uid
    return None


def open_turn(core: NmContext, uid: str) -> OpenTurn:
    """A new turn for ``uid``: journaled, its grant sent (and kept for re-sends)."""
    core.turn += 1
    now = core.clock()
    if core.journal is not None:
        try:
            core.journal.record_grant(core.turn, uid, core.version, **core.journal_meta())
        except Exception as exc:
            log.error("journal: could not record turn %d: %s", core.turn, exc)
            core.stats.counters.count_dropped("journal_failed")
    turn = OpenTurn(uid, core.turn, now + core.cfg.turn_wait_s, now,
                    now + core.cfg.grant_retry_s if core.cfg.grant_retry_s > 0 else math.inf, core.live.step)
    grant = grant_msg(core, uid)
    core.send(P.key("grant", uid), grant, remember_for=uid)
    core.stats.grants += 1
    log.info("turn %d granted to %s against %d committed plan(s) (%d turn(s) open)", core.turn, uid,
             len(grant.committed), (core.holder is not None) + len(core.extra) + 1)
    return turn


def grant_msg(core: NmContext, uid: str) -> P.Grant:
    """The grant of ``uid``'s turn: the committed set, the deadline, the parameters and choices
    (a live grant: the plans in the air during its window, the window and the clock)."""
    if core.live.clock is not None:
        return live.grant_msg(core, uid)
    return P.Grant(uid, core.next_seq(), core.turn, core.version, tuple(core.committed), core.cfg.grant_deadline_s,
                   core.params, core.cfg.choice)
