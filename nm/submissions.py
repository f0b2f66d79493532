"""What the NM does with a plan submission (distributed mode): refuse it when it is not for the
open turn, diagnose a report of no plan, and otherwise rebuild the plan from the request (never
from what the UAV says about its start, target or vehicle), re-validate it with the independent
validator against every committed plan, and commit or reject it."""

from __future__ import annotations

from atm4d.common.errors import ConfigError
from atm4d.common.types import UavPlan, UavRequest
from atm4d.common.planning.diagnose import diagnose
from atm4d.common.wire import protocol as P
from atm4d.nm import live, replan, scheduling
from atm4d.nm.admission import pad_book, submitted_plan
from atm4d.nm.config import QueuedRequest, status_code
from atm4d.nm.state import NmContext


def on_submission(core: NmContext, msg: P.Submission) -> None:
    """A plan submission: for the open turn and its holder, else refused; a plan is checked and
    committed (:func:`check_and_commit`), a report of no plan is a final rejection with the NM's
    own diagnosis."""
    uid = msg.uav_id
    entry = core.requests.get(uid)
    if entry is None:
        core.refuse(uid, "wrong_id", "no request from this uav id", turn=msg.turn, ref_seq=msg.seq)
        return
    if core.live.clock is not None and replan.is_open(core, uid, msg.turn):
        replan.on_submission(core, msg)  # a non-conforming UAV's new plan
        core.grant_next()
        return
    if uid in core.outcomes:
        if core.decided_turn.get(uid) == msg.turn:
            core.stats.duplicates += 1
            core.resend(uid)
        else:
            core.refuse(uid, "out_of_turn", f"request already decided; turn {msg.turn} is not current",
                        turn=msg.turn, ref_seq=msg.seq)
        return
    h = core.holder
    extra = core.extra.get(uid)
    if extra is not None and extra.turn == msg.turn:
        h = core.extra.pop(uid)  # live: one of several open turns
    elif core.cfg.mode != "distributed" or h is None or h.uav_id != uid or h.turn != msg.turn:
        who = f"turn {h.turn} belongs to {h.uav_id}" if h is not None else "no turn is open"
        core.refuse(uid, "out_of_turn", f"out_of_turn: submission for turn {msg.turn}; {who}",
                    turn=msg.turn, ref_seq=msg.seq)
        return
    else:
        core.holder = None
    live.turn_took(core, core.clock() - h.granted_at, h.granted_step)  # the live lead learns how long turns take
    optimistic = core.cfg.live is not None and core.cfg.live.parallel_turns > 1
    if msg.version != core.version and not optimistic:
        core.reject(uid, "invalid_plan", f"invalid_plan: planned against version {msg.version}, "
                    f"committed set is at {core.version}", turn=msg.turn, ref_seq=msg.seq,
                    solve_time_s=msg.solve_time_s)
    elif not msg.has_plan and live.undecided(core, uid, msg):
        # live: the turn's budget ran out; queued again with a later window, behind the requests
        # that came meanwhile (ordered and granted first): a hard request does not hold them up
        if core.pending:
            scheduling.close_batch(core)
        core.queue.append(uid)
    elif not msg.has_plan:
        # the agent says only how its solve ended; the NM knows what it planned against
        quoted = P.clean_text(msg.message, 48) if msg.message else ""  # network text: escaped, short
        # (no solves of its own: the NM answers every message at once)
        diag = diagnose(entry.request, msg.status, quoted, core.params, fixed=core.committed,
                        choice=core.cfg.choice, obstacle_solves=False)
        reason = msg.status.value + f": {diag.text}"
        core.reject(uid, status_code(msg.status), reason, turn=msg.turn, ref_seq=msg.seq,
                    solve_time_s=msg.solve_time_s, why=diag.code, solve_status=msg.status.value)
    else:
        check_and_commit(core, entry, msg, stale=msg.version != core.version)
    core.grant_next()
    core.maybe_done()


def pad_refusal(core: NmContext, request: UavRequest, plan: UavPlan) -> str:
    """Why the vertiports cannot take ``plan`` after the plans committed so far ("" if they can):
    the one occupancy rule (:class:`atm4d.common.vertiports.PadBook`), booked in commit order."""
    if not core.cfg.vertiports:
        return ""
    return pad_book(core.cfg.vertiports, core.outcomes.values()).plan_refusal(request, plan)


def check_and_commit(core: NmContext, entry: QueuedRequest, msg: P.Submission, stale: bool = False) -> None:
    """Rebuild the submitted plan from the *request*, re-validate it against the committed set,
    commit it or reject it with the validator's findings."""
    uid = msg.uav_id
    req = entry.request
    try:
        from atm4d.common.planning.tracking import with_policy

        # on its departure slot; the policy (open/closed loop, gain, margins) comes from the
        # NM's own params, and the validator then checks the submitted radii and controls
        plan = with_policy(submitted_plan(req, msg, req.vehicle or core.params.vehicle), core.params)
    except ConfigError as exc:
        core.reject(uid, "invalid_plan", f"invalid_plan: {exc}", turn=msg.turn, ref_seq=msg.seq,
                    solve_time_s=msg.solve_time_s)
        return
    if live.late(core, uid, plan, msg):
        return  # its departure has begun: granted again with a later window, never committed late
    violations = core.validate([plan], live.validation_set(core, plan))
    if violations and stale and any(v.kind == "separation" for v in violations):
        # planned against an older set (several turns at once): plans committed meanwhile conflict
        # with it; a new turn follows against the newer set
        core.stats.counters.count_dropped("stale_conflict")
        core.refuse(uid, "unsafe", f"unsafe against plans committed since version {msg.version}: "
                    f"{violations[0]}; a new turn follows", turn=msg.turn, ref_seq=msg.seq)
        core.queue.insert(0, uid)
        return
    if violations:
        code = "unsafe" if any(v.kind == "separation" for v in violations) else "invalid_plan"
        text = "; ".join(str(v) for v in violations[:5])
        more = f" (+{len(violations) - 5} more)" if len(violations) > 5 else ""
        core.rec.plan(plan, "rejected", None)
        core.reject(uid, code, f"{code}: {text}{more}", turn=msg.turn, ref_seq=msg.seq,
                    solve_time_s=msg.solve_time_s)
        return
    why = pad_refusal(core, req, plan)
    if why:
        core.rec.plan(plan, "rejected", None)
        core.reject(uid, "pad_full", f"pad_full: {why}", turn=msg.turn, ref_seq=msg.seq,
                    solve_time_s=msg.solve_time_s, why="pad_full")
        return
    if core.commit([plan], [msg.solve_time_s], turn=msg.turn, statuses=[(msg.status.value, msg.status.known_gap)]):
        live.committed(core, plan, msg.status)
