"""The live service: one airspace clock, windows served on it, never a
late commit, landed plans that stop constraining, conformance monitoring on telemetry, and a
restart that resumes the clock and the queue."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning import planner
from atm4d.common.planning.timeline import constraining
from atm4d.common.types import UavRequest
from atm4d.common.validator import check_plans
from atm4d.common.wire import protocol as P
from atm4d.common.wire.transport import InMemoryBus
from atm4d.nm import live, state
from atm4d.nm.conformance import ConformanceMonitor, FlownSeparation
from atm4d.nm.config import LiveConfig
from atm4d.nm.core import NmConfig, NmCore
from atm4d.nm.journal import Journal
from conftest import SIGNER, Spy, start_agents

DWELL = Params().replace(airspace={"edge_m": 40.0}, safety={"scope": "dwell", "dwell_steps": 2})
A = UavRequest("a", (-20, 0, 0, 0, 0, 0), (16, 0, 0), latest_step=60)
B = UavRequest("b", (0, 6, 0, 0, 0, 0), (0, -18, 0), latest_step=60)


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _live_nm(clock=None, journal=None, **lc):
    bus = InMemoryBus()
    spy = Spy(bus)
    cfg = NmConfig(DWELL, live=LiveConfig(**{"time_scale": 1.0, "lead_s": 2.0, **lc}))
    nm = NmCore(bus.transport("nm"), cfg, signer=SIGNER, clock=clock or FakeClock(), journal=journal)
    return bus, spy, nm


def _driven(nm):
    """Start the NM (journal, clock, subscriptions) and halt its loop: the test drives it."""
    nm.start()
    nm._stop.set()
    nm._thread.join(5)
    return nm


def _driven_nm(clock, **kw):
    bus, spy, nm = _live_nm(clock, **kw)
    return bus, spy, _driven(nm)


def _send(bus, nm, kind, uid, msg):
    nm.handle_data(P.key(kind, uid), P.encode(msg))
    nm._tick()
    bus.wait_idle()


def _at(nm, clock, step):
    clock.t = nm.live.clock.begins(step) + 1e-3
    nm._tick()


# ------------------------------------------------------------------ wire and pure rules


def test_live_fields_round_trip_and_batch_messages_are_unchanged():
    g = P.Grant("a", 1, 1, 0, (), 10.0, DWELL, window=(5, 9), clock_step=3, step_wall_s=0.05)
    assert P.decode(P.encode(g)) == g
    batch = P.Grant("a", 1, 1, 0, (), 10.0, DWELL)
    assert not {"window", "clock_step", "step_wall_s"} & set(P.unpack(P.encode(batch)))
    st = P.Status(1, "planning", "distributed", 0, None, 0, 0, 0, clock_step=42)
    assert P.decode(P.encode(st)).clock_step == 42
    assert "clock_step" not in P.unpack(P.encode(dataclasses.replace(st, clock_step=None)))
    c = P.Conformance("a", 2, 17, (1.0, 2.0, 3.0, 0.0, 0.0, 0.0), 5.5, 3.75, 2)
    assert P.decode(P.encode(c)) == c


@pytest.mark.parametrize("bad", [{"window": [5, 9]}, {"window": [9, 5], "clock_step": 1, "step_wall_s": 1.0},
                                 {"window": [1, 2, 3], "clock_step": 1, "step_wall_s": 1.0},
                                 {"window": [1, 2], "clock_step": 1, "step_wall_s": 0.0}])
def test_malformed_live_grants_are_refused(bad):
    d = P.unpack(P.encode(P.Grant("a", 1, 1, 0, (), 10.0, DWELL)))
    d.update(bad)
    import msgpack

    with pytest.raises(P.ProtocolError):
        P.decode(msgpack.packb(d))


def test_windows_on_the_clock():
    assert live.served_window(10, 20, 4) == (10, 20)  # ahead: as asked
    assert live.served_window(0, 30, 12) == (12, 42)  # asked for step 0 at step 12: same 30 steps of delay
    assert live.served_window(0, None, 12) == (12, 12)
    e = state.LiveEntry(12, 12, 42, 0.0)
    assert live.turn_window(e, 12, 2) == (14, 42)
    e.lates = 2
    assert live.turn_window(e, 12, 2) == (20, 42)  # lead doubled per late commit
    assert live.turn_window(e, 40, 2) is None


def test_landed_plans_stop_constraining():
    p = dataclasses.replace(planner.plan_distributed(A, [], DWELL).plans[0], start_step=10)
    last = 10 + p.arrival_step + 2
    assert constraining([p], last, DWELL.safety) == [p]
    assert constraining([p], last + 1, DWELL.safety) == []


def test_config_refuses_live_batches_and_centralized():
    with pytest.raises(ConfigError):
        NmConfig(DWELL, live=LiveConfig(), expect=2)
    with pytest.raises(ConfigError):
        NmConfig(DWELL, live=LiveConfig(), mode="centralized")
    with pytest.raises(ConfigError):
        LiveConfig(time_scale=0)


# ------------------------------------------------------------------ the NM on the clock


def test_a_grant_allows_no_departure_before_the_lead_and_a_late_plan_is_planned_again():
    clock = FakeClock()
    bus, spy, nm = _driven_nm(clock)
    try:
        _at(nm, clock, 7)
        _send(bus, nm, "req", "a", P.Request.from_uav_request(dataclasses.replace(A, start_step=0, latest_step=30), 1))
        g = spy.of(P.Grant, "a")[-1]
        assert g.clock_step == 7 and g.window == (9, 37)  # arrived at 7: [7, 37], lead 2 steps
        res = planner.plan_distributed(dataclasses.replace(A, start_step=9), list(g.committed), DWELL)
        _at(nm, clock, 9)  # the submission arrives when its departure step has begun
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, res))
        assert nm.version == 0 and "a" not in nm.outcomes
        assert [r.code for r in spy.of(P.Reject, "a")] == ["late"]
        g2 = spy.of(P.Grant, "a")[-1]
        # the turn took 2 s: the lead becomes 1.5 x 2 s = 3 steps, doubled for the late plan
        assert g2.turn == g.turn + 1 and g2.window == (9 + 2 * 3, 37)
        res = planner.plan_distributed(dataclasses.replace(A, start_step=15), list(g2.committed), DWELL)
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 3, g2.turn, nm.version, res))
        assert nm.outcomes["a"].admitted and nm.outcomes["a"].plan.start_step == 15
        snap = nm.snapshot()["live"]
        assert snap["admitted"] == 1 and snap["late_regrants"] == 1 and snap["delay_s"]["max"] == 8.0
        assert snap["turn_s"]["max"] == 2.0
    finally:
        nm.stop()


def test_a_window_that_has_passed_is_rejected_as_late():
    clock = FakeClock()
    bus, spy, nm = _driven_nm(clock)
    try:
        _at(nm, clock, 50)
        _send(bus, nm, "req", "b", P.Request.from_uav_request(dataclasses.replace(B, start_step=51,
                                                                                   latest_step=51), 1))
        assert not nm.outcomes["b"].admitted and spy.of(P.Reject, "b")[-1].code == "late"
    finally:
        nm.stop()


def test_a_turn_that_ends_undecided_is_granted_again_later_and_rejected_only_after_max_undecided():
    """--turn-budget: the grant carries the budget; a time-limit submission (no plan, no proof)
    queues the request again with a later window -- behind the requests that came meanwhile --
    and only the (max_undecided + 1)-th such turn rejects it ``time_limit``."""
    from atm4d.common.types import SolveResult, SolveStatus

    clock = FakeClock()
    bus, spy, nm = _driven_nm(clock, turn_budget_s=0.9, max_undecided=2)
    undecided = SolveResult.no_plan()
    try:
        _at(nm, clock, 3)
        _send(bus, nm, "req", "a", P.Request.from_uav_request(dataclasses.replace(A, start_step=0, latest_step=40), 1))
        g = spy.of(P.Grant, "a")[-1]
        assert g.budget_s == 0.9 and g.window == (5, 43)
        _send(bus, nm, "req", "b", P.Request.from_uav_request(dataclasses.replace(B, start_step=0, latest_step=40), 1))
        _at(nm, clock, 4)
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, undecided))
        assert "a" not in nm.outcomes and [r.code for r in spy.of(P.Reject, "a")] == ["time_limit"]
        assert not spy.of(P.Reject, "a")[-1].final
        gb = spy.of(P.Grant, "b")[-1]  # b, which waited meanwhile, is served first
        assert gb.turn == g.turn + 1 and nm.queue == ["a"]
        res = planner.plan_distributed(dataclasses.replace(B, start_step=gb.window[0]), list(gb.committed), DWELL)
        _send(bus, nm, "plan", "b", P.submission_from_result("b", 2, gb.turn, nm.version, res))
        assert nm.outcomes["b"].admitted
        g2 = spy.of(P.Grant, "a")[-1]
        assert g2.turn == gb.turn + 1 and g2.window[0] > g.window[0] and g2.window[1] == 43
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 3, g2.turn, nm.version, undecided))
        g3 = spy.of(P.Grant, "a")[-1]
        assert g3.turn == g2.turn + 1 and "a" not in nm.outcomes
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 4, g3.turn, nm.version, undecided))
        final = spy.of(P.Reject, "a")[-1]
        assert final.final and final.code == "time_limit" and not nm.outcomes["a"].admitted
        assert nm.snapshot()["live"]["undecided_regrants"] == 2
    finally:
        nm.stop()


def test_grants_carry_the_fallback_of_the_policy_and_a_fallback_plan_counts_as_unproven():
    """--fallback-after N: the first N undecided turns of a request search without the anytime
    answer, later ones (and always the last allowed one) with it; the grant says which. A plan
    committed with status feasible (the fallback's, or a gap) is counted as not proven."""
    from atm4d.common.planning.slots import plan_first_slot
    from atm4d.common.types import SolveResult, SolveStatus

    lc = LiveConfig(turn_budget_s=0.9, max_undecided=3, fallback_after=2)
    assert [lc.fallback_at(k) for k in range(4)] == [False, False, True, True]
    assert LiveConfig(turn_budget_s=0.9, max_undecided=1, fallback_after=5).fallback_at(1)  # the last turn
    assert not LiveConfig(turn_budget_s=0.9, fallback_after=None).fallback_at(9)
    assert LiveConfig().fallback_at(0)  # no budget: a time limit would be final
    with pytest.raises(ConfigError):
        LiveConfig(fallback_after=-1)
    clock = FakeClock()
    bus, spy, nm = _driven_nm(clock, turn_budget_s=0.9, max_undecided=3, fallback_after=2)
    undecided = SolveResult.no_plan()
    try:
        _at(nm, clock, 3)
        _send(bus, nm, "req", "a", P.Request.from_uav_request(dataclasses.replace(A, start_step=0, latest_step=40), 1))
        flags = []
        for seq in (2, 3):
            g = spy.of(P.Grant, "a")[-1]
            flags.append(g.fallback)
            _send(bus, nm, "plan", "a", P.submission_from_result("a", seq, g.turn, nm.version, undecided))
        g = spy.of(P.Grant, "a")[-1]
        assert flags + [g.fallback] == [False, False, True]
        # what the agent's slot search answers in that turn when it decides nothing
        stuck = (lambda req, committed, params, **kw: SolveResult(SolveStatus.TIME_LIMIT))
        sr = plan_first_slot(A, list(g.committed), g.params, *g.window, solve_one=stuck, budget_s=0.2,
                             fallback=g.fallback)
        assert sr.fallback and sr.start_step == g.window[0]
        # nothing to avoid: the lone optimum at the window's first slot is proven the earliest
        assert sr.result.status is SolveStatus.OPTIMAL
        unproven = dataclasses.replace(sr.result, status=SolveStatus.TIME_LIMIT)  # as with earlier slots undecided
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 4, g.turn, nm.version, unproven))
        assert nm.outcomes["a"].admitted and nm.outcomes["a"].plan.start_step == sr.start_step
        live = nm.snapshot()["live"]
        assert live["admitted_unproven"] == 1 and live["undecided_regrants"] == 2
    finally:
        nm.stop()


def test_without_a_turn_budget_a_time_limit_stays_final():
    from atm4d.common.types import SolveResult, SolveStatus

    clock = FakeClock()
    bus, spy, nm = _driven_nm(clock)
    try:
        _at(nm, clock, 3)
        _send(bus, nm, "req", "a", P.Request.from_uav_request(dataclasses.replace(A, start_step=0, latest_step=40), 1))
        g = spy.of(P.Grant, "a")[-1]
        assert g.budget_s is None
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version,
                                                             SolveResult(SolveStatus.TIME_LIMIT, message="x")))
        r = spy.of(P.Reject, "a")[-1]
        assert r.final and r.code == "time_limit" and not nm.outcomes["a"].admitted
    finally:
        nm.stop()


def test_turn_budget_is_checked_and_sent_only_with_a_window():
    with pytest.raises(ConfigError):
        LiveConfig(turn_budget_s=0.0)
    with pytest.raises(ConfigError):
        LiveConfig(max_undecided=-1)
    g = P.Grant("a", 1, 1, 0, (), 10.0, DWELL, window=(5, 9), clock_step=3, step_wall_s=1.0, budget_s=0.75)
    assert P.decode(P.encode(g)) == g
    gf = dataclasses.replace(g, fallback=True)
    assert P.decode(P.encode(gf)) == gf and "fallback" not in P.unpack(P.encode(g))
    import msgpack

    for bad in ({"fallback": 1}, {"fallback": "yes"}):  # a bool, nothing else
        d = P.unpack(P.encode(gf))
        d.update(bad)
        with pytest.raises(P.ProtocolError):
            P.decode(msgpack.packb(d))
    d = P.unpack(P.encode(P.Grant("a", 1, 1, 0, (), 10.0, DWELL)))
    d["fallback"] = True  # a fallback without a window: not a live grant
    with pytest.raises(P.ProtocolError):
        P.decode(msgpack.packb(d))

    d = P.unpack(P.encode(P.Grant("a", 1, 1, 0, (), 10.0, DWELL)))
    d["budget_s"] = 1.0  # a budget without a window: not a live grant
    with pytest.raises(P.ProtocolError):
        P.decode(msgpack.packb(d))
    d = P.unpack(P.encode(g))
    d["budget_s"] = -1.0
    with pytest.raises(P.ProtocolError):
        P.decode(msgpack.packb(d))


@pytest.mark.slow
def test_live_session_end_to_end_plans_depart_in_their_slots_and_land():
    """Three UAVs request at different times on a fast clock; each departs at a committed step
    after its request and after the commit, flies on the clock and lands; the committed set is
    safe on the absolute time line and the NM saw every flight conform."""
    bus = InMemoryBus()
    lc = LiveConfig(time_scale=0.05, lead_s=1.5)  # a 1 s step in 50 ms
    nm = NmCore(bus.transport("nm"), NmConfig(DWELL, live=lc, grant_timeout_s=30), signer=SIGNER)
    nm.start()
    import time

    try:
        reqs = [dataclasses.replace(A, start_step=0, latest_step=80),
                dataclasses.replace(B, start_step=0, latest_step=80),
                UavRequest("c", (20, 10, 5, 0, 0, 0), (-16, 10, 5), start_step=0, latest_step=80)]
        parts, threads = [], []
        for r in reqs:
            res, th = start_agents(bus, [r], params=DWELL)
            parts.append(res)
            threads += th
            time.sleep(0.3)  # requests at different steps of the clock
        for th in threads:
            th.join(60)
        results = {u: a for part in parts for u, a in part.items()}
        assert all(results[r.uav_id].status == "flown" for r in reqs), {u: r.reason for u, r in results.items()}
        plans = [nm.outcomes[r.uav_id].plan for r in reqs]
        for r in reqs:
            e = nm.live.entries[r.uav_id]
            assert e.start_step >= e.arrived_step + 1 and e.decided_at is not None
            # never committed late: the commit came before its departure step began
            assert nm.live.clock.step(e.decided_at) < e.start_step
            # the agent landed after its dwell: its telemetry stopped at the end of its presence
            assert results[r.uav_id].telemetry_steps == nm.outcomes[r.uav_id].plan.arrival_step + 2 + 1
        assert check_plans(plans, DWELL) == []
        snap = nm.snapshot()["live"]
        assert snap["requests"] == 3 and snap["admitted"] == 3 and snap["flown"]["collisions"] == 0
        assert snap["flown"]["landed"] == 3 and snap["non_conforming"] == []
        assert snap["conformance_samples"] >= 3 * 10
        assert snap["flown"]["min_flown_distance_m"] is not None or snap["flown"]["pair_steps"] == 0
    finally:
        nm.stop()


# ------------------------------------------------------------------ conformance


def _committed_nm(journal=None):
    clock = FakeClock()
    bus, spy, nm = _driven_nm(clock, conformance_steps=2, journal=journal)
    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
    g = spy.of(P.Grant, "a")[-1]
    res = planner.plan_distributed(dataclasses.replace(A, start_step=g.window[0]), [], DWELL)
    _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, res))
    return clock, bus, spy, nm, nm.outcomes["a"].plan


def _telemetry(bus, nm, plan, k, offset_m, seq):
    x = plan.mean_states[k].copy()
    x[0] += offset_m
    _send(bus, nm, "telemetry", "a", P.Telemetry("a", seq, k, float(k), tuple(x), tuple(plan.mean_states[k])))


def test_conformance_is_detected_after_the_configured_samples_and_reported_once():
    clock, bus, spy, nm, plan = _committed_nm()
    try:
        for k in range(1, 4):  # inside the sphere
            _at(nm, clock, plan.start_step + k)
            _telemetry(bus, nm, plan, k, 0.5 * plan.radii_m[k], k)
        assert spy.of(P.Conformance) == []
        for k in range(4, 8):  # outside from step 4 on
            _at(nm, clock, plan.start_step + k)
            _telemetry(bus, nm, plan, k, 1.5 * plan.radii_m[k], k)
        notes = [c for c in spy.of(P.Conformance, "a") if c.status == "non_conforming"]
        assert len(notes) == 1 and notes[0].step == plan.start_step + 5 and notes[0].samples == 2
        ev = nm.snapshot()["live"]["non_conforming"][0]
        assert ev["first_outside"] == plan.start_step + 4 and ev["detected_after_steps"] == 1
    finally:
        nm.stop()


@pytest.mark.slow
def test_a_non_conforming_uav_is_replanned_first_from_the_nms_prediction_and_its_plan_replaced():
    clock, bus, spy, nm, plan = _committed_nm()
    try:
        _send(bus, nm, "req", "c", P.Request.from_uav_request(dataclasses.replace(B, uav_id="c",
                                                                                   start_state=(10, 10, 10, 0, 0, 0)), 7))
        assert nm.holder.uav_id == "c"  # a new request's turn is open when "a" goes off its plan
        for k in (1, 2):  # far outside: non-conforming after 2 samples
            _at(nm, clock, plan.start_step + k)
            _telemetry(bus, nm, plan, k, 3.0 * plan.radii_m[k] + 1.0, k)
        assert spy.of(P.Conformance, "a")[-1].status == "non_conforming"
        gc = spy.of(P.Grant, "c")[-1]
        _send(bus, nm, "plan", "c", P.submission_from_result("c", 8, gc.turn, nm.version, planner.plan_distributed(
            dataclasses.replace(nm.requests["c"].request, start_step=gc.window[0]), list(gc.committed), DWELL)))
        g = spy.of(P.Grant, "a")[-1]  # the re-plan turn comes next, before anything else waiting
        assert g.replan_state is not None and g.window[0] == g.window[1] > nm.live.step
        assert "a" not in [p.uav_id for p in g.committed]  # planned against the others only
        req = UavRequest("a", g.replan_state, A.target_m, prev_control_n=g.replan_prev_n, start_step=g.window[0],
                     start_age_steps=g.replan_age_steps)
        res = planner.plan_distributed(req, list(g.committed), DWELL)
        version = nm.version
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 9, g.turn, nm.version, res))
        new = nm.outcomes["a"].plan
        assert nm.version == version + 1 and new.start_step == g.window[0]
        assert [p.uav_id for p in nm.committed].count("a") == 1
        np.testing.assert_allclose(new.start_state, g.replan_state)
        # the prediction's error: the steps from the measured sample (flagged at start + 2) to s1
        assert g.replan_age_steps == new.start_age_steps == g.window[0] - (plan.start_step + 2) >= 1
        assert new.radii_m[0] == pytest.approx(plan.radii_m[g.replan_age_steps], rel=1e-12)
        assert spy.of(P.Conformance, "a")[-1].status == "replanned"
        assert check_plans([p for p in nm.committed], DWELL) == []
        assert nm.snapshot()["live"]["replans"]["replanned"] == 1
    finally:
        nm.stop()


def test_telemetry_that_claims_another_step_or_comes_without_a_plan_is_not_believed():
    clock, bus, spy, nm, plan = _committed_nm()
    try:
        _at(nm, clock, plan.start_step + 3)
        _telemetry(bus, nm, plan, 9, 100.0, 1)  # says step 9 at clock step 3: off the clock
        _telemetry(bus, nm, plan, 9, 100.0, 2)
        _send(bus, nm, "telemetry", "zz", P.Telemetry("zz", 1, 3, 3.0, (0,) * 6, (0,) * 6))
        assert spy.of(P.Conformance) == []
        dropped = nm.stats.counters.as_dict()["dropped"]
        assert dropped.get("off_clock") == 2 and dropped.get("telemetry_no_plan") == 1
    finally:
        nm.stop()


def test_monitor_and_flown_separation_units():
    plan = planner.plan_distributed(A, [], DWELL).plans[0]
    m = ConformanceMonitor(1)
    assert m.observe("a", plan, 0, plan.mean_states[0]) is None  # at the start, radius 0
    v = m.observe("a", plan, 3, plan.mean_states[3] + np.array([0, 0, plan.radii_m[3] * 1.01, 0, 0, 0]))
    assert v is not None and v.samples == 1 and math.isclose(v.deviation_m, plan.radii_m[3] * 1.01)
    fs = FlownSeparation(lambda a, b: 2.0)
    fs.add(5, "a", (0, 0, 0))
    fs.add(5, "b", (1.5, 0, 0))
    fs.add(6, "a", (0, 0, 0))
    fs.fold(6)  # step 6 still open
    assert fs.collisions == [("a", "b", 5, 1.5)] and fs.pair_steps == 1 and fs.min_distance_m == 1.5
    assert fs.uav_steps == 2 and fs.last_flown_step == 5  # the span of the simulated clock's mean airborne
    fs.fold(40)  # empty steps after the last sample do not stretch it
    assert fs.uav_steps == 3 and fs.last_flown_step == 6


# ------------------------------------------------------------------ restart


def test_restart_resumes_the_clock_the_committed_plans_and_the_queue(tmp_path, monkeypatch):
    clock = FakeClock()
    j = Journal(tmp_path / "nm.db")
    bus, spy, nm = _driven_nm(clock, journal=j)
    _at(nm, clock, 4)
    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
    g = spy.of(P.Grant, "a")[-1]
    res = planner.plan_distributed(dataclasses.replace(A, start_step=g.window[0]), [], DWELL)
    _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, res))
    _send(bus, nm, "req", "b", P.Request.from_uav_request(B, 3))  # granted, never answered
    epoch = nm.live.clock.epoch_wall
    nm.stop()
    nm.out.flush(reopen=False)
    j.close()

    clock2 = FakeClock()
    clock2.t = 5000.0  # another monotonic clock: the epoch (wall time) carries the step over
    import types

    monkeypatch.setattr(state, "time", types.SimpleNamespace(time=lambda: epoch + 6.5))  # 6.5 s later
    bus2, spy2, nm2 = _live_nm(clock2, journal=Journal(tmp_path / "nm.db"))
    nm2.start()
    try:
        import time

        t_end = time.monotonic() + 5  # the loop thread re-grants the recovered queue
        while not spy2.of(P.Grant, "b") and time.monotonic() < t_end:
            time.sleep(0.02)
        assert nm2.live.clock.epoch_wall == epoch and nm2.live.step == 6
        assert nm2.outcomes["a"].admitted and nm2.live.entries["a"].start_step == g.window[0]
        g2 = spy2.of(P.Grant, "b")[-1]  # b's turn is granted again on the resumed clock
        assert g2.window[0] >= nm2.live.step + 1 and [p.uav_id for p in g2.committed] == ["a"]
    finally:
        nm2.stop()


def test_a_replaced_plan_survives_a_restart(tmp_path):
    clock, bus, spy, nm, plan = _committed_nm(Journal(tmp_path / "nm.db"))
    for k in (1, 2):
        _at(nm, clock, plan.start_step + k)
        _telemetry(bus, nm, plan, k, 3.0 * plan.radii_m[k] + 1.0, k)
    g = spy.of(P.Grant, "a")[-1]
    req = UavRequest("a", g.replan_state, A.target_m, prev_control_n=g.replan_prev_n, start_step=g.window[0],
                     start_age_steps=g.replan_age_steps)
    _send(bus, nm, "plan", "a", P.submission_from_result("a", 9, g.turn, nm.version,
                                                         planner.plan_distributed(req, list(g.committed), DWELL)))
    new = nm.outcomes["a"].plan
    nm.stop()
    nm.out.flush(reopen=False)
    nm.journal.close()
    bus2, spy2, nm2 = _live_nm(FakeClock(), journal=Journal(tmp_path / "nm.db"), conformance_steps=2)
    nm2.start()
    try:
        assert nm2.version == 2 and [p.uav_id for p in nm2.committed] == ["a"]
        assert nm2.committed[0].start_step == new.start_step and nm2.outcomes["a"].plan.start_step == new.start_step
        # the outcome is the re-plan's, request and plan: the restarted NM can write its plan file
        out = nm2.outcomes["a"]
        assert out.request.start_state == new.start_state and out.request.start_step == new.start_step
        assert out.request.start_age_steps == new.start_age_steps == g.replan_age_steps > 0
        from atm4d.common.outputs.planfile import run_from_dict, run_to_dict

        back = run_from_dict(run_to_dict(nm2.result()))
        assert back.outcomes[0].plan.start_age_steps == new.start_age_steps
    finally:
        nm2.stop()


def test_a_slot_search_on_the_clock_skips_the_slots_it_can_no_longer_commit():
    from atm4d.common.planning.slots import plan_first_slot
    from atm4d.common.types import SolveResult, SolveStatus

    probed, limits = [], []
    clock = {"step": 0}

    timed = DWELL.replace(planning={"budget": "time"})  # time_left is in wall seconds: the time budget's unit

    def one(req, committed, params, **kw):  # each probe takes one step of the clock
        probed.append(req.start_step)
        limits.append(kw["limit"])
        clock["step"] += 1
        ok = req.start_step >= 6
        return SolveResult(SolveStatus.OPTIMAL if ok else SolveStatus.INFEASIBLE,
                           plans=(planner.plan_distributed(req, [], DWELL).plans[0],) if ok else ())

    far = [dataclasses.replace(planner.plan_distributed(B, [], DWELL).plans[0], start_step=100)]  # in the air later
    res = plan_first_slot(A, far, timed, 2, 12, solve_one=one, not_before=lambda: clock["step"] + 3,
                          time_left=lambda slot: 2.5 if slot % 2 else -1.0)
    # slots 2 (before not_before = 3) and every even slot (no time left) are never probed; odd ones
    # get at most the time left; the first probed slot with a plan is chosen
    assert probed == [3, 5, 7] and res.start_step == 7 and limits == [2.5, 2.5, 2.5]
    assert dict(res.tried)[2] == "passed" and dict(res.tried)[4] == "passed"
    none = plan_first_slot(A, far, timed, 2, 4, solve_one=one, time_left=lambda slot: -1.0)
    assert none.start_step is None and none.result.status is SolveStatus.TIME_LIMIT
    assert "passed by the clock" in none.result.message


def test_the_live_benchmark_prints_what_a_session_measured():
    from benchmarks.live import COLUMNS, row

    f = {"requests": 5, "admitted": 4, "rejected": {"late": 1}, "decision_latency_s": {"p50": 0.5, "p95": 1.25,
         "max": 2.0}, "turn_s": {"p50": 0.25, "p95": math.nan, "max": 1.0}, "step_wall_s": 1.0, "lead_steps": 2,
         "mean_airborne": 3.456, "collisions": 0, "nm_cpu_s": 1.23}
    r = row(7, f)
    assert len(r) == len(COLUMNS)
    assert r == ["7", "5", "4", "1", "0.50/1.25/2.00", "0.25/n/a/1.00", "1.0", "2", "3.46", "0", "1.2"]


@pytest.mark.slow
def test_parallel_turns_commit_a_stale_plan_only_if_it_is_still_safe():
    clock = FakeClock()
    bus, spy, nm = _driven_nm(clock, parallel_turns=2)
    try:
        c = UavRequest("c", (0, -15, 0, 0, 0, 0), (0, 15, 0), latest_step=60)  # crosses a's path
        _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
        _send(bus, nm, "req", "c", P.Request.from_uav_request(c, 2))
        ga, gc = spy.of(P.Grant, "a")[-1], spy.of(P.Grant, "c")[-1]
        assert nm.holder.uav_id == "a" and set(nm.extra) == {"c"}  # two turns open, both against version 0
        assert ga.version == gc.version == 0
        ra = planner.plan_distributed(dataclasses.replace(A, start_step=ga.window[0]), [], DWELL)
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 3, ga.turn, 0, ra))
        assert nm.outcomes["a"].admitted and nm.version == 1
        # c planned alone (against version 0) straight through a's path: refused, planned again
        rc = planner.plan_distributed(dataclasses.replace(c, start_step=gc.window[0]), [], DWELL)
        _send(bus, nm, "plan", "c", P.submission_from_result("c", 4, gc.turn, 0, rc))
        assert "c" not in nm.outcomes and spy.of(P.Reject, "c")[-1].code == "unsafe"
        assert not spy.of(P.Reject, "c")[-1].final
        gc2 = spy.of(P.Grant, "c")[-1]
        assert gc2.turn > gc.turn and [p.uav_id for p in gc2.committed] == ["a"]
        rc2 = planner.plan_distributed(dataclasses.replace(c, start_step=gc2.window[0]), list(gc2.committed), DWELL)
        _send(bus, nm, "plan", "c", P.submission_from_result("c", 5, gc2.turn, gc2.version, rc2))
        assert nm.outcomes["c"].admitted
        assert check_plans(list(nm.committed), DWELL) == []
    finally:
        nm.stop()


def test_a_stale_plan_that_is_still_safe_is_committed():
    clock = FakeClock()
    bus, spy, nm = _driven_nm(clock, parallel_turns=2)
    try:
        far = UavRequest("f", (15, 15, 15, 0, 0, 0), (15, 15, -15), latest_step=60)
        _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
        _send(bus, nm, "req", "f", P.Request.from_uav_request(far, 2))
        ga, gf = spy.of(P.Grant, "a")[-1], spy.of(P.Grant, "f")[-1]
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 3, ga.turn, 0, planner.plan_distributed(
            dataclasses.replace(A, start_step=ga.window[0]), [], DWELL)))
        _send(bus, nm, "plan", "f", P.submission_from_result("f", 4, gf.turn, 0, planner.plan_distributed(
            dataclasses.replace(far, start_step=gf.window[0]), [], DWELL)))
        assert nm.outcomes["f"].admitted and nm.version == 2  # version 0 < 1, but still safe: committed
        assert check_plans(list(nm.committed), DWELL) == []
    finally:
        nm.stop()


def test_a_live_grant_ends_before_the_departure_pad_fills_up_and_a_full_pad_is_refused():
    from atm4d.common.vertiports import Vertiport

    pads = (Vertiport("VA", (-20.0, 0.0, 0.0), turnaround_steps=2), Vertiport("VT", (16.0, 0.0, 0.0),
                                                                                turnaround_steps=2))
    clock = FakeClock()
    bus = InMemoryBus()
    spy = Spy(bus)
    cfg = NmConfig(DWELL, live=LiveConfig(time_scale=1.0, lead_s=2.0), vertiports=pads)
    nm = _driven(NmCore(bus.transport("nm"), cfg, signer=SIGNER, clock=clock))
    try:
        _at(nm, clock, 7)
        _send(bus, nm, "req", "a", P.Request.from_uav_request(dataclasses.replace(A, latest_step=30), 1))
        g = spy.of(P.Grant, "a")[-1]
        res = planner.plan_distributed(dataclasses.replace(A, start_step=g.window[0]), list(g.committed), DWELL)
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, res))
        plan = nm.outcomes["a"].plan
        landing = plan.start_step + plan.arrival_step  # VT holds a from here to 2 steps after
        # b waits on VT: its grant ends where its departure's turnaround would meet a's landing
        b = UavRequest("b", (16, 0, 0, 0, 0, 0), (16, 16, 10), latest_step=60)
        _send(bus, nm, "req", "b", P.Request.from_uav_request(b, 2))
        gb = spy.of(P.Grant, "b")[-1]
        assert gb.window[1] == landing - 2 - 1
        # c waits on VA while a's departure turnaround holds it: refused when its turn comes
        c = UavRequest("c", (-20, 0, 0, 0, 0, 0), (0, 18, 0), latest_step=60)
        _send(bus, nm, "req", "c", P.Request.from_uav_request(c, 3))
        res = planner.plan_distributed(dataclasses.replace(b, start_step=gb.window[0]), list(gb.committed), DWELL)
        _send(bus, nm, "plan", "b", P.submission_from_result("b", 4, gb.turn, nm.version, res))
        assert nm.outcomes["b"].admitted
        assert nm.outcomes["c"].reason_code == "pad_full" and "vertiport VA is full" in nm.outcomes["c"].reason
    finally:
        nm.stop()
