"""Geofences published in a live session by an airspace authority.

An authority is a process with its own Ed25519 key pair
(:class:`~atm4d.common.wire.signing.AuthoritySigner`); the NM is given its public half
(``atm4d nm --authority-key FILE.pub``) and takes a :class:`~atm4d.common.wire.messages.Zone`
on :data:`~atm4d.common.wire.messages.KEY_AUTHORITY_ZONE` only if it is no larger than the
type's bounds, verifies with that key, is signed for this NM's run and after the NM started,
and is newer than the last zone taken (:class:`~atm4d.common.wire.signing.StampGuard`); anything
else is refused and counted like any refused input. The zone is read by the scenario's own
recipe (:func:`~atm4d.common.obstacles.zone_obstacles`).

A copy of a zone taken (the same id and table, signed anew) changes nothing; another zone under
a taken id is refused. A zone taken at step ``s`` (its ``step``, held until the clock reaches it, or the clock's step
when it came) **takes effect at** ``e = s + lead``, the first step a re-plan granted now can
depart at (the grants' lead, :meth:`~atm4d.nm.state.LiveState.lead_steps`): before ``e`` nothing already
committed can be changed. Its obstacles' windows are clipped to start at ``e`` and added to the
airspace the NM plans and validates against (``core.params``, which every later grant carries),
so the plan file's ``airspace.obstacles`` lists them as they bind and the committed plans can
be checked on their own. Every committed plan still in the air at ``e`` whose mean the validator
finds inside the new zone (:func:`atm4d.common.validator.check_plans`, the obstacle check) gets
a re-plan ticket, as a non-conforming UAV does (:mod:`atm4d.nm.replan`), from its expected state
(the plan's mean at the clock's step, or its start if it has not departed), departing no
earlier than ``e`` and not before its own departure; a re-plan that cannot be made is a
contingency, as for non-conformance.

On the simulated clock the traffic launcher names the zones it publishes at a step in that
step's :class:`~atm4d.common.wire.messages.Arrivals`: the step does not end, and no turn of it
is granted, before they are in, so a session with a zone is the same in every run.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any

from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.obstacles import Obstacle, zone_obstacles
from atm4d.common.planning.timeline import last_present_step
from atm4d.common.types import MAX_STEP
from atm4d.common.validator import check_plans
from atm4d.common.wire import protocol as P
from atm4d.nm.state import NmContext, Ticket

log = logging.getLogger("atm4d.nm")


def effective(zone: P.Zone, step: int) -> int:
    """The step at which ``zone`` is taken: its own, or ``step`` (the clock) if that is later."""
    return step if zone.step is None else max(step, zone.step)


def clipped(obstacles: tuple[Obstacle, ...], from_step: int) -> tuple[Obstacle, ...]:
    """The obstacles binding from ``from_step`` on: each window starts there at the earliest
    (an always-active one runs from there to the clock's last step); a window over before it goes."""
    out = []
    for ob in obstacles:
        first, last = ob.active_steps if ob.active_steps is not None else (0, MAX_STEP - 1)
        if max(first, from_step) <= last:
            out.append(dataclasses.replace(ob, active_steps=(max(first, from_step), last)))
    return tuple(out)


def entering(core: NmContext, obstacles: tuple[Obstacle, ...]) -> list[str]:
    """The UAVs whose committed plan (the one they fly) the validator finds inside ``obstacles``
    (sorted: the order of their re-plans is the same in every run)."""
    params = core.params.replace(airspace={"obstacles": obstacles, "floor_m": None, "ceiling_m": None})
    out = []
    for uid, o in sorted(core.outcomes.items()):
        if not o.admitted or uid in core.lost:
            continue
        if any(v.kind == "obstacle" for v in check_plans([o.plan], params, separation=False)):
            out.append(uid)
    return out


def take(core: NmContext, zone: P.Zone) -> None:
    """A verified zone on the loop thread: held if it names a later step, else applied now."""
    if zone.step is not None and zone.step > core.live.step:
        core.live.zones_held.append(zone)
        log.info("zone %r held for step %d (clock at %d)", zone.zone_id, zone.step, core.live.step)
        return
    apply(core, zone)


def release(core: NmContext) -> None:
    """At a new step: the held zones whose step has come."""
    due = [z for z in core.live.zones_held if z.step is not None and z.step <= core.live.step]
    core.live.zones_held = [z for z in core.live.zones_held if z not in due]
    for zone in due:
        apply(core, zone)


def apply(core: NmContext, zone: P.Zone) -> None:
    """Add the zone to the airspace from the step it takes effect, and re-plan the committed
    plans that enter it (module docstring); recorded as a ``zone_published`` event."""
    step = core.live.step
    if core.live.zones_taken.get(zone.zone_id) == dict(zone.zone):
        core.stats.counters.count_dropped("zone_copy")  # the launcher's copy of a step's zone: in already
        return
    lead = core.live.lead_steps(core.cfg.live.lead_s)
    start = effective(zone, step) + lead
    try:
        obstacles = clipped(zone_obstacles(dict(zone.zone), f"zone {zone.zone_id!r}"), start)
        taken = {ob.id for ob in core.params.airspace.obstacles}
        clash = sorted(taken & {ob.id for ob in obstacles})
        if clash:
            raise ConfigError(f"zone {zone.zone_id!r}: obstacle id(s) {clash} already in the airspace")
        params = core.params.replace(airspace={"obstacles": core.params.airspace.obstacles + obstacles})
    except ConfigError as exc:
        core.rejections.reject(P.KEY_AUTHORITY_ZONE, 0, ProtocolError(str(exc), code="bad_field"))
        return
    core.params = params
    core.live.zones_taken[zone.zone_id] = dict(zone.zone)
    core.live.zones_added += obstacles
    core.live.flown.add_obstacles(obstacles)
    core.journal_state()  # a restarted NM keeps it
    replans = []
    for uid in entering(core, obstacles) if obstacles else []:
        plan = core.outcomes[uid].plan
        at = max(step, plan.start_step)  # its expected state now, or its start if it has not departed
        if at > plan.start_step + last_present_step(plan, core.params.safety):
            continue
        replans.append(uid)
        if uid in core.live.replans:
            continue  # re-planned already (non-conforming): that re-plan is planned against the zone too
        core.live.replans[uid] = Ticket(uid, at, tuple(float(x) for x in plan.mean_states[min(at - plan.start_step, plan.horizon_steps)]),
                                        cause=f"zone {zone.zone_id}",
                                        age_steps=plan.start_age_steps + at - plan.start_step)
    binds = min((ob.active_steps[0] for ob in obstacles), default=start)  # (a window may open later)
    event: dict[str, Any] = {"kind": "zone_published", "zone_id": zone.zone_id, "step": step,
                             "effective_step": binds, "obstacles": [ob.id for ob in obstacles],
                             "replans": replans, "wall": time.time()}
    core.events.append(event)
    text = (f"zone {zone.zone_id!r} published at step {step}: binding from step {binds} "
            f"({len(obstacles)} obstacle(s)); {len(replans)} committed plan(s) enter it"
            + (f", re-planned: {', '.join(replans)}" if replans else ""))
    log.warning("%s", text)
    core.rec.decision(text, "WARN")
    core.grant_next()


def waits_for(core: NmContext) -> str | None:
    """On the simulated clock: the zones the launcher announced for the current step not yet in."""
    sim = core.live.sim
    due = [z for z in sim.zones.get(core.live.step, ()) if z not in core.live.zones_taken]
    return f"the zone {due[0]!r}" if due else None


def gate(core: NmContext) -> bool:
    """Whether a turn may open now: on the simulated clock with an authority, not before the
    current step's arrivals are announced and the zones they name are in (a turn granted before
    a zone of its step would plan without it in one run and with it in another)."""
    sim = core.live.sim
    if sim is None or core.authority is None:
        return True
    return core.live.step in sim.arrivals and waits_for(core) is None


def journal_meta(core: NmContext) -> dict[str, Any]:
    """The zones added so far (as they bind), for a restarted NM."""
    return {"zones": [ob.to_dict() for ob in core.live.zones_added]} if core.live.zones_added else {}


def recover(core: NmContext, meta: dict[str, Any]) -> None:
    """Before the clock starts: the journaled zones back in the airspace (their re-plans were
    committed, or are re-planned as the restarted NM finds them)."""
    from atm4d.common.obstacles import obstacle_from_dict

    rows = meta.get("zones", [])
    if not isinstance(rows, list) or not rows:
        return
    obstacles = tuple(obstacle_from_dict(r, f"journaled zone {k}") for k, r in enumerate(rows))
    core.params = core.params.replace(airspace={"obstacles": core.params.airspace.obstacles + obstacles})
    core.live.zones_added += obstacles


def snapshot(core: NmContext) -> list[dict[str, Any]]:
    """The zones published in the session, each with how the re-plans it caused ended
    (``replanned``, ``contingency``, ``lands``; None while one is open)."""
    out = []
    for e in core.events:
        if e["kind"] != "zone_published":
            continue
        ended = {r["uav_id"]: r["kind"].removeprefix("replan_") for r in core.events
                 if r["kind"].startswith("replan_") and r.get("cause") == f"zone {e['zone_id']}"}
        out.append({**{k: v for k, v in e.items() if k != "wall"},
                    "replan_outcomes": {u: ended.get(u) for u in e["replans"]}})
    return out
