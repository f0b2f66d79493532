"""A geofence published mid-session by an airspace authority (nm/zones.py): taken only signed by
the authority for the NM's run, never replayed, bounded; the committed plans that enter it are
re-planned clear of it, and a plan submitted after it that enters it is refused by its id."""

from __future__ import annotations

import dataclasses
import os

import msgpack
import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning import planner
from atm4d.common.types import UavRequest
from atm4d.common.validator import check_plans
from atm4d.common.wire import protocol as P
from atm4d.common.wire.signing import AuthoritySigner, NmSigner
from atm4d.common.wire.transport import InMemoryBus
from atm4d.nm.config import LiveConfig
from atm4d.nm.core import NmConfig, NmCore
from conftest import SIGNER, Spy

DWELL = Params().replace(airspace={"edge_m": 40.0}, safety={"scope": "dwell", "dwell_steps": 2})
A = UavRequest("a", (-20, 0, 0, 0, 0, 0), (16, 0, 0), latest_step=60)
AUTHORITY = AuthoritySigner.generate()
#: a tower of 8 m x 8 m across a's straight path (x from -20 to 16 at y = z = 0)
TOWER = {"id": "TWR", "name": "crane lift", "restriction": "PROHIBITED", "polygon_m": [[-4, -4], [4, -4], [4, 4], [-4, 4]],
         "z_min_m": -20.0, "z_max_m": 20.0}


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _nm(authority=AUTHORITY, journal=None):
    bus = InMemoryBus()
    spy = Spy(bus)
    clock = FakeClock()
    cfg = NmConfig(DWELL, live=LiveConfig(time_scale=1.0, lead_s=2.0, conformance_steps=2))
    nm = NmCore(bus.transport("nm"), cfg, signer=SIGNER, clock=clock, journal=journal,
                authority=None if authority is None else authority.verifier())
    nm.start()
    nm._stop.set()  # the test drives the loop
    nm._thread.join(5)
    return bus, spy, clock, nm


def _drain(nm, bus):
    while not nm._events.empty():
        nm._step(nm._events.get_nowait())
    nm._tick()
    bus.wait_idle()


def _send(bus, nm, kind, uid, msg):
    nm.handle_data(P.key(kind, uid), P.encode(msg))
    nm._tick()
    bus.wait_idle()


def _publish(bus, nm, zone, *, signer=None, seq=1, step=None, key=P.KEY_AUTHORITY_ZONE):
    signer = signer or AUTHORITY.for_run(nm.signer.run_id)
    nm._on_zone(key, signer.sign(key, P.encode(P.Zone(seq, zone, step))))
    _drain(nm, bus)


def _commit_a(bus, spy, nm):
    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
    g = spy.of(P.Grant, "a")[-1]
    res = planner.plan_distributed(dataclasses.replace(A, start_step=g.window[0]), [], g.params)
    _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, res))
    return nm.outcomes["a"].plan


def test_a_zone_over_a_committed_path_re_plans_it_clear_and_the_plan_file_holds_the_zone():
    bus, spy, clock, nm = _nm()
    try:
        old = _commit_a(bus, spy, nm)
        assert nm.validate([old], []) == []
        _publish(bus, nm, TOWER)
        ev = [e for e in nm.events if e["kind"] == "zone_published"]
        assert len(ev) == 1 and ev[0]["replans"] == ["a"] and ev[0]["obstacles"] == ["TWR"]
        start = ev[0]["effective_step"]
        assert start == nm.live.step + nm.live.lead_steps(nm.cfg.live.lead_s)
        tower = next(ob for ob in nm.params.airspace.obstacles if ob.id == "TWR")
        assert tower.active_steps[0] == start and tower.source == "zone PROHIBITED"
        assert any(v.kind == "obstacle" and "'TWR'" in v.detail for v in nm.validate([old], []))
        g = spy.of(P.Grant, "a")[-1]  # the re-plan turn, as for a non-conforming UAV
        assert g.replan_state is not None and g.window == (max(start, old.start_step),) * 2
        assert any(ob.id == "TWR" for ob in g.params.airspace.obstacles)  # planned against the zone
        req = UavRequest("a", g.replan_state, A.target_m, prev_control_n=g.replan_prev_n, start_step=g.window[0],
                     start_age_steps=g.replan_age_steps)
        res = planner.plan_distributed(req, list(g.committed), g.params)
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 3, g.turn, nm.version, res))
        new = nm.outcomes["a"].plan
        assert new.start_step == g.window[0] and [p.uav_id for p in nm.committed] == ["a"]
        # planned from the old plan's mean there, with the old tube's error: the new tube starts
        # where the old one is, not at radius 0
        age = g.window[0] - old.start_step
        assert g.replan_age_steps == age and new.start_age_steps == age
        assert new.radii_m[0] == pytest.approx(old.radii_m[age], rel=1e-12)
        run = nm.result()  # what the plan file records: the zone among the obstacles, the plans clear of it
        assert any(ob.id == "TWR" for ob in run.params.airspace.obstacles)
        assert check_plans(list(nm.committed), run.params) == []
        replans = [e for e in nm.events if e["kind"] == "replan_replanned"]
        assert [(e["uav_id"], e["cause"]) for e in replans] == [("a", "zone TWR")]
        assert nm.snapshot()["live"]["zones"][0]["zone_id"] == "TWR"
    finally:
        nm.stop()


def test_a_zone_binds_and_its_re_plans_are_granted_at_the_lead_the_turns_have_taught():
    """Turns that took 4 s teach the NM a 6 s lead (1.5 x their 90th percentile); a zone
    published then binds from the step a re-plan granted now can depart at, that lead away, and
    the re-plan's grant allows no earlier departure (the base lead, 2 s, would make it late)."""
    bus, spy, clock, nm = _nm()
    try:
        old = _commit_a(bus, spy, nm)
        nm.live.turn_times.extend([4.0] * 5)
        base = nm.live.clock.lead_steps(nm.cfg.live.lead_s)
        learned = nm.live.lead_steps(nm.cfg.live.lead_s)
        assert (base, learned) == (2, 6)
        _publish(bus, nm, TOWER)
        ev = [e for e in nm.events if e["kind"] == "zone_published"]
        assert len(ev) == 1 and ev[0]["replans"] == ["a"]
        start = ev[0]["effective_step"]
        assert start == nm.live.step + learned
        g = spy.of(P.Grant, "a")[-1]
        assert g.replan_state is not None and g.window == (max(start, old.start_step),) * 2
        assert g.window[0] >= nm.live.step + learned
    finally:
        nm.stop()


def test_a_plan_submitted_after_the_zone_that_enters_it_is_refused_with_the_zones_id():
    bus, spy, clock, nm = _nm()
    try:
        _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
        g = spy.of(P.Grant, "a")[-1]  # granted before the zone: planned without it
        res = planner.plan_distributed(dataclasses.replace(A, start_step=g.window[0]), [], g.params)
        _publish(bus, nm, TOWER)
        assert [e["replans"] for e in nm.events if e["kind"] == "zone_published"] == [[]]  # nothing committed
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, res))
        assert not nm.outcomes["a"].admitted
        rej = spy.of(P.Reject, "a")[-1]
        assert rej.final and "obstacle 'TWR'" in rej.reason
    finally:
        nm.stop()


def _refused(nm):
    return nm.stats.counters.rejected


@pytest.mark.parametrize("why, make", [
    ("unsigned", lambda nm: P.encode(P.Zone(1, TOWER))),
    ("bad_signature", lambda nm: AuthoritySigner.generate().for_run(nm.signer.run_id).sign(
        P.KEY_AUTHORITY_ZONE, P.encode(P.Zone(1, TOWER)))),
    # the NM's own key is not the authority's (another signing context): no NM message passes as a zone
    ("bad_signature", lambda nm: NmSigner(AUTHORITY._key, nm.signer.run_id).sign(
        P.KEY_AUTHORITY_ZONE, P.encode(P.Zone(1, TOWER)))),
    ("other_run", lambda nm: AUTHORITY.for_run(os.urandom(16)).sign(P.KEY_AUTHORITY_ZONE, P.encode(P.Zone(1, TOWER)))),
    ("too_large", lambda nm: AUTHORITY.for_run(nm.signer.run_id).sign(
        P.KEY_AUTHORITY_ZONE, P.encode(P.Zone(1, {**TOWER, "name": "x" * 40_000})))),
    ("bad_field", lambda nm: AUTHORITY.for_run(nm.signer.run_id).sign(
        P.KEY_AUTHORITY_ZONE, P.encode(P.Zone(1, {**TOWER, "polygon_m": [[0, 0], [1, 1], [2, 2]]})))),
    ("unknown_field", lambda nm: AUTHORITY.for_run(nm.signer.run_id).sign(P.KEY_AUTHORITY_ZONE, msgpack.packb(
        {"v": P.PROTOCOL_VERSION, "type": "zone", "seq": 1, "zone": TOWER, "priority": 1}))),
    ("undecodable", lambda nm: AUTHORITY.for_run(nm.signer.run_id).sign(P.KEY_AUTHORITY_ZONE, b"\x82\xa4type")),
])
def test_zones_not_signed_by_the_authority_for_this_run_or_malformed_are_refused_and_counted(why, make):
    bus, spy, clock, nm = _nm()
    try:
        nm._on_zone(P.KEY_AUTHORITY_ZONE, make(nm))
        _drain(nm, bus)
        assert _refused(nm).get(why) == 1, _refused(nm)
        assert all(ob.id != "TWR" for ob in nm.params.airspace.obstacles)
        assert not [e for e in nm.events if e["kind"] == "zone_published"]
    finally:
        nm.stop()


def test_a_replayed_zone_is_refused_and_a_zone_is_taken_once():
    bus, spy, clock, nm = _nm()
    try:
        data = AUTHORITY.for_run(nm.signer.run_id).sign(P.KEY_AUTHORITY_ZONE, P.encode(P.Zone(1, TOWER)))
        nm._on_zone(P.KEY_AUTHORITY_ZONE, data)
        nm._on_zone(P.KEY_AUTHORITY_ZONE, data)  # the same envelope again
        _drain(nm, bus)
        assert _refused(nm).get("replay") == 1
        _publish(bus, nm, TOWER, seq=2)  # signed anew: a copy, which changes nothing
        assert nm.stats.counters.as_dict()["dropped"].get("zone_copy") == 1
        _publish(bus, nm, {**TOWER, "z_max_m": 30.0}, seq=3)  # another zone under a taken id
        assert _refused(nm).get("bad_field") == 1
        assert [ob.id for ob in nm.params.airspace.obstacles].count("TWR") == 1
        assert len([e for e in nm.events if e["kind"] == "zone_published"]) == 1
    finally:
        nm.stop()


def test_a_zone_for_a_later_step_is_held_until_then_and_windows_start_where_it_binds():
    bus, spy, clock, nm = _nm()
    try:
        zone = {**TOWER, "active_steps": [[0, 3], [5, 400]]}
        _publish(bus, nm, zone, step=nm.live.step + 4)
        assert nm.live.zones_held and all(ob.id != "TWR" for ob in nm.params.airspace.obstacles)
        clock.t = nm.live.clock.begins(nm.live.step + 4) + 1e-3
        nm._tick()
        lead = nm.live.clock.lead_steps(nm.cfg.live.lead_s)
        got = {ob.id: ob.active_steps for ob in nm.params.airspace.obstacles}
        assert not nm.live.zones_held and "TWR" not in got  # its first window is over when it binds
        assert got["TWR#2"] == (max(5, nm.live.step + lead), 400)
    finally:
        nm.stop()


def test_without_an_authority_key_no_zone_is_taken_and_a_batch_nm_refuses_one():
    bus, spy, clock, nm = _nm(authority=None)
    try:
        bus.transport("x").publish(P.KEY_AUTHORITY_ZONE, AUTHORITY.for_run(nm.signer.run_id).sign(
            P.KEY_AUTHORITY_ZONE, P.encode(P.Zone(1, TOWER))))
        bus.wait_idle()
        _drain(nm, bus)
        assert all(ob.id != "TWR" for ob in nm.params.airspace.obstacles)
    finally:
        nm.stop()
    with pytest.raises(ConfigError, match="live session"):
        NmCore(InMemoryBus().transport("nm"), NmConfig(DWELL), signer=SIGNER, authority=AUTHORITY.verifier())


def test_a_restarted_nm_keeps_the_zones_it_had_taken(tmp_path):
    from atm4d.nm.journal import Journal

    bus, spy, clock, nm = _nm(journal=Journal(tmp_path / "nm.db"))
    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))  # (a journal with nothing in it is not recovered)
    _publish(bus, nm, TOWER)
    zone = next(ob for ob in nm.params.airspace.obstacles if ob.id == "TWR")
    nm.stop()
    nm.out.flush(reopen=False)
    nm.journal.close()
    bus2, spy2, clock2, nm2 = _nm(journal=Journal(tmp_path / "nm.db"))
    try:
        assert [ob for ob in nm2.params.airspace.obstacles if ob.id == "TWR"] == [zone]
    finally:
        nm2.stop()
