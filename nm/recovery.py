"""Rebuilding an NM from its journal after a restart: the requests, the committed set, the final
decisions, the open turn and the queue, exactly as they were journaled."""

from __future__ import annotations

import dataclasses
import logging

from atm4d.common.choices import REJECT_CODES
from atm4d.common.errors import ConfigError
from atm4d.common.types import UavOutcome
from atm4d.common.wire import protocol as P
from atm4d.nm import scheduling
from atm4d.nm.config import OpenTurn, QueuedRequest
from atm4d.nm.journal import JournalState
from atm4d.nm.state import NmContext

log = logging.getLogger("atm4d.nm")


def recover(core: NmContext, state: JournalState) -> None:
    """Rebuild ``core`` (an :class:`atm4d.nm.core.NmCore` before ``start``) from a
    :class:`atm4d.nm.journal.JournalState`; ConfigError if the journal contradicts itself."""
    meta = state.meta
    for uid, arrival, payload in state.requests:
        msg = P.decode_request(payload)
        core.requests[uid] = QueuedRequest(msg, msg.to_uav_request(), arrival, core.clock())
        core.arrivals = max(core.arrivals, arrival)
    counts: dict[str, int] = {}
    from atm4d.common.planning.tracking import with_policy

    for version, payload in state.commits:
        c = P.decode_commit(payload)
        if version != core.version + 1:
            raise ConfigError(f"journal: commit version {version} after {core.version}")
        core.version = version
        # a commit message carries no tracking policy: it follows from the NM's params
        plans = [with_policy(p, core.params) for p in c.plans]
        times = list(c.solve_times_s) or [0.0] * len(c.plans)
        for p in plans:
            if p.uav_id in counts and core.cfg.live is not None:  # a re-plan (nm/replan.py) replaced it
                i = next(i for i, q in enumerate(core.committed) if q.uav_id == p.uav_id)
                core.committed.pop(i)
                core.commit_times.pop(i)
                counts.pop(p.uav_id)
                # the outcome's request is the re-plan's, as nm/replan.py makes it: the plan's own
                # start, step and age (its previous force is not journaled: left out)
                q = core.requests[p.uav_id]
                q.request = dataclasses.replace(q.request, start_state=p.start_state, vehicle=p.vehicle,
                                                prev_control_n=None, start_step=p.start_step, latest_step=None,
                                                start_age_steps=p.start_age_steps)
        core.committed.extend(plans)
        core.commit_times.extend(times)
        for p, st in zip(plans, times):
            if p.uav_id in counts or p.uav_id not in core.requests:
                raise ConfigError(f"journal: plan of {p.uav_id} committed twice or without a request")
            counts[p.uav_id] = version
            core.outcomes[p.uav_id] = UavOutcome(core.requests[p.uav_id].request, True, p, solve_time_s=st)
            core.last_reply[p.uav_id] = (P.KEY_COMMIT, payload)
    for d in state.decisions:
        uid = d["uav_id"]
        core.decided_turn[uid] = int(d["turn"])
        if d["admitted"]:
            if counts.get(uid) != d["version"]:
                raise ConfigError(f"journal: decision of {uid} does not match its commit")
            continue
        if uid in core.requests:
            core.outcomes[uid] = UavOutcome(core.requests[uid].request, False, reason=d["reason"],
                                            solve_time_s=float(d["solve_time_s"]))
        core.last_reply[uid] = (P.key("reject", uid), P.encode(P.Reject(
            uid, core.next_seq(), d["code"] if d["code"] in REJECT_CODES else "error", d["reason"], True,
            int(d["turn"]), 0, float(d["solve_time_s"]))))
    core.batches = int(meta.get("batches", 0))
    fb = meta.get("first_batch_wall")
    core.first_batch_wall = float(fb) if isinstance(fb, (int, float)) else None
    core.turn = max([int(meta.get("turn", 0))] + [t for t, _, _ in state.grants])
    core.requeues = {str(k): int(v) for k, v in dict(meta.get("requeues", {})).items()}
    core.planning_order = [u for u in meta.get("planning_order", []) if u in core.requests]
    decided = set(core.outcomes)
    in_batch = set(core.planning_order)
    now = core.clock()
    if core.cfg.mode == "distributed":
        core.queue = [u for u in meta.get("queue", []) if u in core.requests and u not in decided]
        last = state.grants[-1] if state.grants else None
        if last is not None and last[0] == core.turn and last[1] not in decided and last[1] in core.requests:
            uid = last[1]
            if uid in core.queue:
                core.queue.remove(uid)
            core.holder = OpenTurn(uid, core.turn, now + core.cfg.grant_deadline_s, now, now)
            core.last_reply[uid] = (P.key("grant", uid), P.encode(scheduling.grant_msg(core, uid)))
        for u in core.planning_order:  # batch members neither decided, queued nor holding
            if u not in decided and u not in core.queue and (core.holder is None or core.holder.uav_id != u):
                core.queue.append(u)
    else:  # centralized: a batch that was being solved is solved again
        core.planning_order = [u for u in core.planning_order if u in decided]
        in_batch = set(core.planning_order)
    core.pending = [u for u, _ in sorted(((u, r.arrival) for u, r in core.requests.items()), key=lambda x: x[1])
                    if u not in decided and u not in in_batch]
    if core.pending:
        core.batch_opened_at = now
    core.phase = "planning" if core.batches else "collecting"
    core.stats.commits = 0
    if core.cfg.live is not None:
        from atm4d.nm import live

        live.recover(core, meta)
    core.recovered = {"commits": len(state.commits), "version": core.version, "decisions": len(state.decisions),
                      "requests": len(state.requests), "turn": core.turn,
                      "holder": core.holder.uav_id if core.holder else "", "queue": len(core.queue)}
    core.recovered_at = now
    log.warning("recovered from the journal %s: %s", getattr(core.journal, "path", "?"), core.recovered)
