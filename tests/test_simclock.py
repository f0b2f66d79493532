"""The simulated clock of the live airspace: a step ends only when every decision due in it is in
(the launcher's arrivals, their requests, every turn, every sample of a UAV in the air), a grant's
lead is ``Planning.latency_steps``, and a session in lockstep gives the same outcome twice."""

from __future__ import annotations

import dataclasses
import threading
import time

import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning import planner
from atm4d.common.types import UavRequest
from atm4d.common.wire import protocol as P
from atm4d.common.wire.faults import FaultInjector, SimFaults, parse_fault_spec
from atm4d.common.wire.signing import NmSigner
from atm4d.common.wire.transport import InMemoryBus
from atm4d.nm import live
from atm4d.nm.config import LiveConfig, NmConfig
from atm4d.nm.core import NmCore
from atm4d.traffic.simclock import ClockFollower
from atm4d.uav_agent.core import AgentCore
from conftest import NM_KEY, SIGNER, Spy

DWELL = Params().replace(airspace={"edge_m": 40.0}, safety={"scope": "dwell", "dwell_steps": 2})
A = UavRequest("a", (-20, 0, 0, 0, 0, 0), (16, 0, 0), latest_step=60)
B = UavRequest("b", (0, 6, 0, 0, 0, 0), (0, -18, 0), latest_step=60)
C = UavRequest("c", (20, 10, 5, 0, 0, 0), (-16, 10, 5), latest_step=60)


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _driven_sim_nm(params=DWELL, sim_faults=None, **lc):
    """A live NM on the simulated clock whose loop is halted: the test drives it."""
    bus = InMemoryBus()
    spy = Spy(bus)
    clock = FakeClock()
    nm = NmCore(bus.transport("nm"), NmConfig(params, live=LiveConfig(clock="sim", **lc)), signer=SIGNER,
                clock=clock, sim_faults=sim_faults)
    nm.start()
    nm._stop.set()
    nm._thread.join(5)
    return bus, spy, nm, clock


def _announce(nm, step, ids, signer=SIGNER):
    """The launcher's announcement, through the NM's subscription callback (signature checked)."""
    body = P.encode(P.Arrivals(1, step, tuple(ids)))
    nm._on_arrivals(P.KEY_NM_ARRIVALS, signer.sign(P.KEY_NM_ARRIVALS, body))
    while not nm._events.empty():
        nm._handle(nm._events.get_nowait())
    nm._tick()


def _send(bus, nm, kind, uid, msg):
    nm.handle_data(P.key(kind, uid), P.encode(msg))
    nm._tick()
    bus.wait_idle()


def test_clock_and_arrivals_round_trip_and_malformed_ones_are_refused():
    c = P.Clock(3, 17, ("a", "b"))
    assert P.decode(P.encode(c)) == c
    a = P.Arrivals(4, 17, ("c",))
    assert P.decode(P.encode(a)) == a
    import msgpack

    for bad in ({"step": -1}, {"gone": ["a", "a"]}, {"gone": ["no/slash"]}, {"gone": "a"}):
        d = P.unpack(P.encode(c))
        d.update(bad)
        with pytest.raises(P.ProtocolError):
            P.decode(msgpack.packb(d))


def test_latency_steps_is_a_checked_planning_field():
    assert Params().planning.latency_steps == 1
    assert "latency_steps" not in Params().to_dict()["planning"]  # plan files stay what they were
    three = Params().replace(planning={"latency_steps": 3})
    assert Params.from_dict(three.to_dict()) == three
    for bad in (0, 1.5, True, 1001):
        with pytest.raises(ConfigError):
            Params().replace(planning={"latency_steps": bad})
    with pytest.raises(ConfigError):
        LiveConfig(clock="lunar")


def test_the_clock_advances_only_when_the_steps_decisions_are_in():
    bus, spy, nm, clock = _driven_sim_nm()
    nm._tick()
    assert nm.live.step == 0 and live.sim_waits_for(nm) == "the arrivals of step 0"
    bus.wait_idle()
    assert [c.step for c in spy.of(P.Clock)][-1] == 0  # the step is announced (again while it waits)

    _announce(nm, 0, ["a"], signer=NmSigner.generate())  # not signed with the NM's key: not taken
    assert live.sim_waits_for(nm) == "the arrivals of step 0"
    _announce(nm, 0, ["a"])
    assert live.sim_waits_for(nm) == "the request of a"
    clock.t += 100.0  # wall time alone ends no step
    nm._tick()
    assert nm.live.step == 0

    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
    g = spy.of(P.Grant, "a")[-1]
    assert g.window[0] == 0 + DWELL.planning.latency_steps  # the declared latency, not the wall time taken
    assert live.sim_waits_for(nm) == "the turn of a" and nm.live.step == 0
    res = planner.plan_distributed(dataclasses.replace(A, start_step=g.window[0]), [], DWELL)
    _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, res))
    assert nm.outcomes["a"].admitted and nm.live.step == 1  # the turn answered: step 1 began
    plan = nm.outcomes["a"].plan
    assert plan.start_step == 1

    assert live.sim_waits_for(nm) == "the arrivals of step 1"
    _announce(nm, 1, [])
    assert live.sim_waits_for(nm) == "the telemetry of a for step 1"  # a departs at step 1: its sample is due
    x = tuple(plan.mean_states[0])
    _send(bus, nm, "telemetry", "a", P.Telemetry("a", 3, 0, 0.0, x, x))
    assert nm.live.step == 2  # the sample was the last thing step 1 waited for
    _announce(nm, 2, [])
    assert live.sim_waits_for(nm) == "the telemetry of a for step 2"
    _send(bus, nm, "telemetry", "a", P.Telemetry("a", 4, 0, 0.0, x, x))  # a copy of step 1's sample: not step 2's
    assert nm.live.step == 2 and nm.live.sim.sampled["a"] == 1
    x1 = tuple(plan.mean_states[1])
    _send(bus, nm, "telemetry", "a", P.Telemetry("a", 5, 1, 1.0, x1, x1))
    assert nm.live.step == 3
    snap = nm.snapshot()["live"]
    assert snap["clock"] == "sim" and snap["deterministic"] and snap["why"] == []
    # a sample after the landing one is owed to no step: it never counts (it may or may not come)
    _announce(nm, 3, [])
    x2 = tuple(plan.mean_states[2])
    _send(bus, nm, "telemetry", "a", P.Telemetry("a", 6, 2, 2.0, x2, x2, done=True))
    assert nm.live.flown.landed == {"a": 3}
    _announce(nm, 4, [])
    _send(bus, nm, "telemetry", "a", P.Telemetry("a", 7, 3, 3.0, x2, x2))
    assert nm.stats.counters.dropped.get("telemetry_after_landing") == 1 and nm.live.sim.sampled["a"] == 3


def test_a_step_that_waits_for_a_dead_process_ends_after_the_safety_timeout_and_says_so():
    bus, spy, nm, clock = _driven_sim_nm(sim_wait_s=30.0)
    _announce(nm, 0, ["a"])  # whose agent never requests
    clock.t += 29.0
    nm._tick()
    assert nm.live.step == 0
    clock.t += 2.0
    nm._tick()
    assert nm.live.step == 1
    snap = nm.snapshot()["live"]
    assert not snap["deterministic"] and "waiting for the request of a" in snap["why"][0]


def test_a_turn_slower_than_its_grant_deadline_is_not_ended_on_the_simulated_clock():
    # a loaded machine must not decide a turn: only the lockstep's safety wait ends one
    bus, spy, nm, clock = _driven_sim_nm(sim_wait_s=600.0)
    _announce(nm, 0, ["a"])
    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
    g = spy.of(P.Grant, "a")[-1]
    assert nm.cfg.turn_wait_s == 600.0 > g.deadline_s == nm.cfg.grant_deadline_s
    clock.t += g.deadline_s + 60.0
    nm._tick()
    assert "a" not in nm.outcomes and live.sim_waits_for(nm) == "the turn of a"
    res = planner.plan_distributed(dataclasses.replace(A, start_step=g.window[0]), [], DWELL)
    _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, res))
    assert nm.outcomes["a"].admitted and nm.snapshot()["live"]["deterministic"]
    wall = NmConfig(DWELL, live=LiveConfig(time_scale=1.0))
    assert wall.turn_wait_s == wall.grant_deadline_s


def test_a_uav_whose_landing_sample_a_fault_holds_is_not_gone_before_the_sample_is_in():
    """The agent leaves the step after its landing sample; a fault holds that sample two steps.
    Were the UAV gone with its token, the session could end before the sample's step (how soon the
    token goes is the machine's): it is gone only once the sample is in, and it counts as landed."""
    faults = SimFaults([parse_fault_spec("atm4d/telemetry/*:delay=2steps")], seed=0, dt_s=DWELL.planning.dt_s)
    bus, spy, nm, clock = _driven_sim_nm(sim_faults=faults)
    _announce(nm, 0, ["a"])
    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
    g = spy.of(P.Grant, "a")[-1]
    res = planner.plan_distributed(dataclasses.replace(A, start_step=g.window[0]), [], DWELL)
    _send(bus, nm, "plan", "a", P.submission_from_result("a", 2, g.turn, nm.version, res))
    plan = nm.outcomes["a"].plan
    assert plan.start_step == nm.live.step == 1
    for k in range(3):  # every sample held two steps: no step waits for it
        _announce(nm, nm.live.step, [])
        x = tuple(plan.mean_states[k])
        _send(bus, nm, "telemetry", "a", P.Telemetry("a", 3 + k, k, float(k), x, x, done=k == 2))
    assert nm.live.step == 4 and "a" not in nm.live.flown.landed and nm.held.holds_telemetry_of("a")
    nm.handle_liveliness(P.key("alive", "a"), False)  # its agent has left
    _announce(nm, 4, [])
    bus.wait_idle()
    assert nm.live.step == 5 and spy.of(P.Clock)[-1].gone == ()  # its landing sample is due at step 5
    assert nm.live.flown.landed == {"a": 3} and not nm.held.holds_telemetry_of("a")  # released at step 5
    _announce(nm, 5, [])
    bus.wait_idle()
    assert spy.of(P.Clock)[-1].step == 6 and spy.of(P.Clock)[-1].gone == ("a",)


def test_a_rejected_or_landed_uav_is_announced_gone_at_the_next_step():
    bus, spy, nm, clock = _driven_sim_nm()
    _announce(nm, 0, ["a"])
    far = dataclasses.replace(A, latest_step=0)  # a window that ends before the latency allows: late
    _send(bus, nm, "req", "a", P.Request.from_uav_request(far, 1))
    assert not nm.outcomes["a"].admitted and nm.live.step == 1
    bus.wait_idle()
    assert spy.of(P.Clock)[-1].step == 1 and spy.of(P.Clock)[-1].gone == ("a",)


# ------------------------------------------------------------------ faults in simulated time


def test_a_delay_in_steps_is_the_simulated_clocks_and_decisions_depend_on_the_message_not_the_order():
    spec = parse_fault_spec("atm4d/**:delay=1..3steps,drop=0.2")
    assert spec.delay.steps and parse_fault_spec(spec.text()) == spec
    with pytest.raises(ConfigError, match="simulated clock"):
        FaultInjector(InMemoryBus().transport(), [spec])  # the wall clock's layer takes seconds only
    assert parse_fault_spec("delay=0.5..2.0").delay.sample_steps(0.0, 1.0) == 1  # simulated seconds, rounded up
    assert parse_fault_spec("delay=0.5..2.0").delay.sample_steps(0.99, 1.0) == 2
    msgs = [("atm4d/req/a", "request|a", 0), ("atm4d/req/b", "request|b", 0), ("atm4d/plan/a", "submission|a|1", 0),
            ("atm4d/req/a", "request|a", 1)]
    one, two = SimFaults([spec], seed=5, dt_s=1.0), SimFaults([spec], seed=5, dt_s=1.0)
    first = [one.decide(*m) for m in msgs]
    assert [two.decide(*m) for m in reversed(msgs)][::-1] == first  # in any order, the same decisions
    assert {d.delay_steps for d in first if not d.drop} <= {1, 2, 3}
    seeds = {tuple(SimFaults([spec], seed=n, dt_s=1.0).decide(*m) for m in msgs) for n in range(8)}
    assert len(seeds) > 1  # and the seed draws them


def test_a_request_held_by_a_fault_arrives_steps_later_and_the_clock_does_not_wait_for_it():
    faults = SimFaults([parse_fault_spec("atm4d/req/*:delay=2steps")], seed=0, dt_s=DWELL.planning.dt_s)
    bus, spy, nm, clock = _driven_sim_nm(sim_faults=faults)
    _announce(nm, 0, ["a"])
    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
    assert "a" not in nm.requests and nm.live.step == 1  # held for step 2: step 0 had nothing left to wait for
    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))  # a copy of the held request changes nothing
    _announce(nm, 1, [])
    assert nm.live.step == 2 and nm.live.entries["a"].arrived_step == 2
    _announce(nm, 2, [])  # (the batch of step 2: its own arrivals and the held request)
    bus.wait_idle()
    assert spy.of(P.Grant, "a")[-1].window[0] == 2 + DWELL.planning.latency_steps
    with pytest.raises(ConfigError):
        NmCore(bus.transport("x"), NmConfig(DWELL, live=LiveConfig()), signer=SIGNER, sim_faults=faults)


def _deliver(bus, nm, agent, until=lambda: True):
    """What is on the bus, until nothing moves and ``until()``: the driven NM's events and the agent's."""
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        bus.wait_idle()
        time.sleep(0.01)  # (the NM's decoder thread and the agent's solve hand their events on)
        moved = False
        while not nm._events.empty():
            nm._handle(nm._events.get_nowait())
            moved = True
        nm._tick()
        while not agent._events.empty():
            agent._handle(agent._events.get_nowait())
            moved = True
        if not moved and until() and bus.wait_idle() and nm._events.empty() and agent._events.empty():
            return
    raise AssertionError("the NM and the agent did not settle")


def _agent_a_under(fault: str):
    """The driven NM with every message on ``fault``'s keys lost, and agent a started and announced."""
    faults = SimFaults([parse_fault_spec(fault)], seed=0, dt_s=DWELL.planning.dt_s)
    bus, spy, nm, clock = _driven_sim_nm(sim_faults=faults)
    agent = AgentCore(bus.transport("a"), A, index=0, seed=3, params=DWELL, nm_key=NM_KEY, sim_clock=True,
                      planner=lambda req, committed, params, **kw: planner.plan_distributed(req, committed, params),
                      clock=clock)
    agent.start()
    _announce(nm, 0, ["a"])
    return faults, bus, spy, nm, clock, agent


def test_a_message_a_fault_lost_is_sent_again_on_the_clock_message_the_nm_sends_again_at_once():
    # no retransmission timer paces the lockstep: the wall clock moves by CLOCK_AGAIN_S only here
    faults, bus, spy, nm, clock, agent = _agent_a_under("atm4d/req/*:drop=1")
    _deliver(bus, nm, agent)
    assert len(spy.of(P.Request, "a")) == 1 and faults.stats.dropped == 1
    assert live.sim_waits_for(nm) == "the request of a"
    for n in (2, 3):  # (a fault that loses every copy: one Clock message per CLOCK_AGAIN_S, no faster)
        clock.t += live.CLOCK_AGAIN_S
        _deliver(bus, nm, agent)
        assert len(spy.of(P.Request, "a")) == n and faults.stats.dropped == n
    assert clock.t - 1000.0 < live.CLOCK_REPUBLISH_S < agent.request_retry_s  # every copy came on a Clock message


def test_an_agent_sends_its_unanswered_submission_again_on_a_clock_message_but_not_its_acknowledged_request():
    faults, bus, spy, nm, clock, agent = _agent_a_under("atm4d/plan/*:drop=1")
    _deliver(bus, nm, agent, until=lambda: faults.stats.dropped == 1)  # requested, granted, planned: lost
    assert agent.state == "submitted" and live.sim_waits_for(nm) == "the turn of a"
    requests, submissions = len(spy.of(P.Request, "a")), len(spy.of(P.Submission, "a"))
    assert submissions == 1
    clock.t += live.CLOCK_AGAIN_S
    _deliver(bus, nm, agent)
    assert len(spy.of(P.Submission, "a")) == 2 and faults.stats.dropped == 2
    assert len(spy.of(P.Request, "a")) == requests  # acknowledged: the NM has it


# ------------------------------------------------------------------ a session in lockstep, twice


def _lockstep_session(arrivals: dict[int, list[UavRequest]], last_step: int, faults: str | None = None) -> dict:
    """The NM's loop, agents on the simulated clock and a launcher that follows it (in memory)."""
    bus = InMemoryBus()
    sim_faults = SimFaults([parse_fault_spec(faults)], seed=1, dt_s=DWELL.planning.dt_s) if faults else None
    nm = NmCore(bus.transport("nm"), NmConfig(DWELL, live=LiveConfig(clock="sim"), grant_timeout_s=60),
                signer=SIGNER, sim_faults=sim_faults)
    follower = ClockFollower(bus.transport("launcher"), SIGNER)
    threads, results = [], {}
    nm.start()
    try:
        in_air: set[str] = set()
        index = 0
        while True:
            c = follower.next_step(120.0)
            assert c is not None, f"the clock stood at step {follower.step}: {live.sim_waits_for(nm)}"
            in_air.difference_update(c.gone)
            if c.step >= last_step and not in_air:
                break  # not announced: the NM stays at this step
            came = []
            for r in arrivals.get(c.step, []):
                core = AgentCore(bus.transport(r.uav_id), r, index=index, seed=3, params=DWELL, nm_key=NM_KEY,
                                 sim_clock=True)
                index += 1
                th = threading.Thread(target=lambda core=core: results.__setitem__(core.uav_id, core.run(90)),
                                      daemon=True)
                th.start()
                threads.append(th)
                came.append(r.uav_id)
            in_air.update(came)
            follower.announce(c.step, tuple(came))
        for th in threads:
            th.join(30)
        snap = nm.snapshot()["live"]
        return {"plans": {u: (o.plan.start_step, o.plan.arrival_step, o.plan.controls_n.round(9).tolist())
                          for u, o in nm.outcomes.items() if o.admitted},
                "rejected": {u: o.reason for u, o in nm.outcomes.items() if not o.admitted},
                "entries": {u: (e.arrived_step, e.granted_window, e.start_step) for u, e in nm.live.entries.items()},
                "agents": {u: (r.status, r.telemetry_steps) for u, r in results.items()},
                "steps": nm.live.step, "flown": snap["flown"]["uav_steps"], "deterministic": snap["deterministic"], "why": snap["why"],
                "faults": None if nm.held is None else nm.held.faults.stats.delayed}
    finally:
        follower.close()
        nm.stop()


def test_a_lockstep_session_gives_the_same_outcome_twice():
    arrivals = {0: [A, B], 3: [C]}
    first = _lockstep_session(arrivals, 4)
    assert set(first["plans"]) == {"a", "b", "c"} and first["deterministic"]
    assert all(status == "flown" for status, _ in first["agents"].values()), first["agents"]
    for u, (arrived, window, start) in first["entries"].items():
        assert window[0] == arrived + DWELL.planning.latency_steps and start >= window[0]
    assert first == _lockstep_session(arrivals, 4)


def test_a_lockstep_session_under_faults_in_simulated_time_gives_the_same_outcome_twice():
    arrivals = {0: [A, B], 3: [C]}
    spec = "atm4d/**:delay=0.5..2.0,drop=0.1"
    first = _lockstep_session(arrivals, 4, spec)
    assert first["faults"] > 0 and first["deterministic"] and set(first["plans"]) == {"a", "b", "c"}
    assert first == _lockstep_session(arrivals, 4, spec)


def test_the_hand_off_of_an_agent_started_ahead_names_its_request_index_and_plant():
    from atm4d.uav_agent import handoff_to_json, request_to_json
    from atm4d.uav_agent.request_json import handoff_from_json, request_from_json

    line = handoff_to_json(A, 7, "a:drag=0.3")
    assert "\n" not in line  # one line on the agent's stdin
    text, index, plant = handoff_from_json(line)
    assert request_to_json(request_from_json(text)) == request_to_json(A) and (index, plant) == (7, "a:drag=0.3")
    assert handoff_from_json(handoff_to_json(A, None, None))[1:] == (None, None)
    for bad in ("not json", "[]", '{"request": {}}', '{"request": "x", "index": 1, "plant": null}',
                '{"request": {}, "index": true, "plant": null}', '{"request": {}, "index": 1, "plant": 3}'):
        with pytest.raises(ConfigError, match="hand-off"):
            handoff_from_json(bad)


def test_a_plan_its_work_limit_stopped_keeps_the_session_deterministic_and_one_its_time_limit_stopped_does_not():
    from atm4d.common.types import SolveStatus
    from atm4d.nm.state import LiveEntry

    _, _, nm, _ = _driven_sim_nm()
    nm.live.entries["a"] = LiveEntry(arrived_step=0, first_step=1, last_step=5, received_at=0.0)
    plan = planner.plan_distributed(A, [], DWELL).plans[0]
    live.committed(nm, plan, SolveStatus.WORK_LIMIT)  # stopped at the same LP iteration on any machine
    assert live.determinism(nm) == {"deterministic": True, "why": []}
    live.committed(nm, plan, SolveStatus.TIME_LIMIT)
    assert live.determinism(nm) == {"deterministic": False,
                                    "why": ["1 plan(s) committed from a solve its time budget stopped"]}


def test_the_lead_learns_in_steps_how_long_simulated_faults_hold_a_submission_back():
    """On the simulated clock a turn is timed in its steps: a submission that faults hold back
    two steps comes in after its departure (late), and the grants after it leave 1.5 x that."""
    faults = SimFaults([parse_fault_spec("atm4d/plan/*:delay=2steps")], seed=0, dt_s=DWELL.planning.dt_s)
    bus, spy, nm, clock = _driven_sim_nm(sim_faults=faults)
    _announce(nm, 0, ["a", "b"])
    for r in (A, B):
        _send(bus, nm, "req", r.uav_id, P.Request.from_uav_request(r, 1))
    assert live._lead(nm) == DWELL.planning.latency_steps == 1
    g = spy.of(P.Grant, "a")[-1]
    assert g.window[0] == g.clock_step + 1
    req = dataclasses.replace(A, start_step=g.window[0], latest_step=g.window[1])
    res = planner.plan_distributed(req, list(g.committed), DWELL)
    _send(bus, nm, "plan", "a", P.submission_from_result("a", 5, g.turn, g.version, res))
    assert "a" not in nm.outcomes and nm.live.step == g.clock_step + 1  # held: the step did not wait
    _announce(nm, nm.live.step, [])
    _announce(nm, nm.live.step, [])  # the submission arrives two steps after its grant: too late
    assert nm.live.turn_steps[-1] == 2 and live._lead(nm) == 3
    bus.wait_idle()  # (the grants that followed are delivered)
    later = [m for m in spy.of(P.Grant) if m.turn > g.turn]
    assert later and all(m.window[0] >= m.clock_step + 3 for m in later)


@pytest.mark.parametrize("status, deterministic", [("work_limit", True), ("time_limit", False)])
def test_a_turn_its_work_limit_left_undecided_keeps_the_session_deterministic(status, deterministic):
    """With a turn budget, a turn that ends undecided is granted again later; whether the session
    stays the same in every run depends on what ended it: SCIP's work limit (the same on any
    machine) or the wall clock."""
    from atm4d.common.types import SolveStatus

    bus, spy, nm, clock = _driven_sim_nm(turn_budget_s=0.9, max_undecided=2)
    _announce(nm, 0, ["a"])
    _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1))
    g = spy.of(P.Grant, "a")[-1]
    _send(bus, nm, "plan", "a", P.Submission("a", 2, g.turn, g.version, SolveStatus(status), solve_time_s=0.5))
    assert "a" not in nm.outcomes and nm.live.entries["a"].undecided == 1  # queued again, not rejected
    verdict = live.determinism(nm)
    assert verdict["deterministic"] is deterministic
    assert any("undecided" in w for w in verdict["why"]) is (not deterministic)
