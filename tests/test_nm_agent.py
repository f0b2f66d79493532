"""NM and agent state machines over the in-memory transport (no Zenoh)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from atm4d.common.wire import protocol as P
from atm4d.common.params import Vehicle
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.planning.run import run_scenario
from atm4d.common.wire.transport import InMemoryBus
from atm4d.common.types import SolveResult, SolveStatus, UavRequest
from atm4d.nm.core import NmConfig, NmCore
from atm4d.uav_agent.core import AgentCore, noise_rng, simulate_flight
from atm4d.uav_agent.result import EXIT_ERROR, EXIT_OK, EXIT_REJECTED
from conftest import NM_KEY, PARAMS, REQS, SIGNER, Driver, Spy, run_nm_with_agents, same_run, shifted, start_agents

@pytest.fixture(scope="module")
def reference():
    return run_scenario(REQS, PARAMS, mode="distributed")


def test_distributed_admission_equals_in_process_run() -> None:
    bus = InMemoryBus()
    spy = Spy(bus)
    nm_t = bus.transport("nm")
    nm = NmCore(nm_t, NmConfig(PARAMS, expect=3), signer=SIGNER)
    try:
        nm.start()
        results, threads = start_agents(bus, list(reversed(REQS)))  # start order != scenario order
        for th in threads:
            th.join(120)
        assert nm.wait(10)
        run = nm.result()
    finally:
        nm.stop()
        nm_t.close()
    # the agents were given indices 0..2 in reversed order, so the NM's "arrival" order is c, b, a
    ref = run_scenario(list(reversed(REQS)), PARAMS, mode="distributed")
    same_run(run, ref)
    assert [o.admitted for o in run.outcomes] == [True, True, True]
    # a submission says its outcome only: a proven optimum's gap is 0 (as in-process), others unknown
    assert [(o.solve_status, o.solve_gap) for o in run.outcomes] == [
        (o.solve_status, 0.0 if o.solve_status == "optimal" else o.solve_gap) for o in ref.outcomes]
    assert all(o.solve_status == "optimal" and o.solve_gap == 0.0 for o in run.outcomes)
    for r in REQS:
        res = results[r.uav_id]
        assert res.status == "flown" and res.exit_code == EXIT_OK
        assert res.telemetry_steps == PARAMS.planning.horizon_steps + 1
        assert res.plan is not None and res.solves == 1
    commits = spy.of(P.Commit)
    assert [c.version for c in commits] == [1, 2, 3]
    assert [c.plans[0].uav_id for c in commits] == ["c", "b", "a"]
    grants = spy.of(P.Grant)
    assert [(g.uav_id, g.turn, len(g.committed)) for g in grants] == [("c", 1, 0), ("b", 2, 1), ("a", 3, 2)]
    assert len(spy.of(P.Ack)) == 3 and len(spy.of(P.Request)) == 3  # acked: no retransmissions
    tel = spy.of(P.Telemetry, "a")
    # one position report before its one request (its start, for the NM's start check), then the flight
    assert tel[0].step == 0 and tel[0].state == tel[0].planned == tuple(REQS[0].start_state)
    assert [t.step for t in tel[1:]] == list(range(PARAMS.planning.horizon_steps + 1)) and tel[-1].done
    assert nm.stats.counters.dropped == {}
    spy.close()


def test_distributed_scenario_order_follows_index(reference) -> None:
    """Agents started in any order: the NM orders by the request index (scenario order)."""
    bus = InMemoryBus()
    nm_t = bus.transport("nm")
    nm = NmCore(nm_t, NmConfig(PARAMS, expect=3), signer=SIGNER)
    try:
        nm.start()
        results = {}
        threads = []
        for i in (2, 0, 1):
            t = bus.transport(REQS[i].uav_id)
            core = AgentCore(t, REQS[i], index=i, seed=1, params=PARAMS, fly=False, nm_key=NM_KEY)
            th = threading.Thread(target=lambda c=core, t=t: (results.__setitem__(c.uav_id, c.run(60)), t.close()))
            th.start()
            threads.append(th)
        for th in threads:
            th.join(120)
        assert nm.wait(10)
        run = nm.result()
    finally:
        nm.stop()
        nm_t.close()
    same_run(run, reference)
    assert all(results[r.uav_id].status == "admitted" for r in REQS)


def test_centralized_in_memory_equals_in_process_run() -> None:
    reqs = REQS[:2]
    ref = run_scenario(reqs, PARAMS, mode="centralized")
    bus = InMemoryBus()
    spy = Spy(bus)
    run, results = run_nm_with_agents(reqs, PARAMS, bus=bus, expect=2, mode="centralized")
    same_run(run, ref)
    assert spy.of(P.Grant) == []  # the NM plans; agents only request
    commits = spy.of(P.Commit)
    assert len(commits) == 1 and commits[0].version == 1 and {p.uav_id for p in commits[0].plans} == {"a", "b"}
    assert all(results[r.uav_id].status == "flown" for r in reqs)
    spy.close()


# --------------------------------------------------------------------------- driven by hand


def test_rogue_plans_are_refused_and_others_unaffected() -> None:
    a, b = REQS[0], REQS[1]
    ra = a.start_state
    # rogue 1 flies right next to a (3 m away): unsafe once the radii grow
    r1 = UavRequest("r1", (ra[0], ra[1] + 3, ra[2], 0, 0, 0), (a.target_m[0], a.target_m[1] + 3, a.target_m[2]))
    # rogue 2 submits a plan that does not start where it said it was
    r2 = UavRequest("r2", (20, 14, 14, 0, 0, 0), (-20, 14, 14))
    d = Driver(expect=4)
    for i, r in enumerate((a, r1, r2, b)):
        d.request(r, i)
    g = d.last_grant()
    assert (g.uav_id, g.turn, g.version) == ("a", 1, 0)

    # out of turn: r1 submits while a holds the turn -> refused, not final
    res_a = plan_distributed(a, [], PARAMS)
    d.submit("r1", 1, shifted(res_a, r1, 0.0))
    rj = d.rejects("r1")[-1]
    assert rj.code == "out_of_turn" and not rj.final and "belongs to a" in rj.reason
    assert d.nm.holder.uav_id == "a" and "r1" not in d.nm.outcomes

    # a submission under another UAV's key -> refused (body id != key id)
    d.submit("a", 1, res_a, key_id="r2")
    rj = d.rejects("r2")[-1]
    assert rj.code == "wrong_id" and not rj.final
    assert d.nm.version == 0

    d.submit("a", 1, res_a)  # the real one
    assert d.nm.version == 1 and d.nm.outcomes["a"].admitted
    g = d.last_grant()
    assert (g.uav_id, g.turn, g.version, [p.uav_id for p in g.committed]) == ("r1", 2, 1, ["a"])

    # unsafe: r1's plan passes every single-plan check but violates separation against a
    d.submit("r1", 2, shifted(res_a, r1, 3.0))
    rj = d.rejects("r1")[-1]
    assert rj.final and rj.code == "unsafe" and "separation" in rj.reason
    assert not d.nm.outcomes["r1"].admitted and d.nm.version == 1

    # r2: a plan from the wrong start (the NM rebuilds it from r2's request)
    g = d.last_grant()
    assert g.uav_id == "r2"
    wrong = shifted(plan_distributed(r2, list(g.committed), PARAMS), r2, 0.0)
    p = wrong.plans[0]
    moved = p.mean_states.copy()
    moved[:, 1] -= 1.0  # means claim a start 1 m off
    from atm4d.common.types import UavPlan

    bad = SolveResult(SolveStatus.OPTIMAL, plans=(UavPlan("r2", p.vehicle, (20, 13, 14, 0, 0, 0), r2.target_m,
                                                          p.controls_n, moved, p.radii_m, p.arrival_step),))
    d.submit("r2", g.turn, bad)
    rj = d.rejects("r2")[-1]
    assert rj.final and rj.code == "invalid_plan" and "start" in rj.reason

    # b is unaffected: planned against a only, admitted as version 2
    g = d.last_grant()
    assert g.uav_id == "b" and [p.uav_id for p in g.committed] == ["a"]
    d.submit("b", g.turn, plan_distributed(b, list(g.committed), PARAMS))
    assert d.nm.version == 2 and d.nm.outcomes["b"].admitted and d.nm.done.is_set()
    run = d.nm.result()
    assert [o.request.uav_id for o in run.outcomes if o.admitted] == ["a", "b"]
    from atm4d.common.validator import validate_run

    assert validate_run(run) == []
    d.spy.close()


def test_duplicates_are_idempotent_and_garbage_is_dropped() -> None:
    a = REQS[0]
    d = Driver(expect=1)
    d.request(a, 0)
    d.request(a, 0)  # retransmission: the grant is re-sent, no second turn
    grants = d.spy.of(P.Grant)
    assert len(grants) == 2 and grants[0].turn == grants[1].turn == 1 and d.nm.turn == 1
    # a different request under the same id is refused
    d.send("req", "a", P.Request("a", 99, (0, 0, 0, 0, 0, 0), (1, 1, 1)))
    assert d.rejects("a")[-1].code == "duplicate"
    res = plan_distributed(a, [], PARAMS)
    d.submit("a", 1, res)
    d.submit("a", 1, res)  # duplicate submission: commit re-sent, nothing new committed
    commits = d.spy.of(P.Commit)
    assert d.nm.version == 1 and len(commits) == 2 and commits[0].version == commits[1].version == 1
    for key, payload in [("atm4d/req/a", b"\xc1garbage"), ("atm4d/plan/a", b""), ("atm4d/plan/x", b"\x80"),
                         ("atm4d/grant/a", P.encode(d.spy.of(P.Grant)[0])), ("weird/key", b"x"),
                         ("atm4d/req/a", P.encode(P.Sync("a", 1, 0)))]:
        d.raw(key, payload)
    assert d.nm.stats.counters.dropped.get("malformed", 0) == 6
    # late joiner: a sync gets the full committed set
    d.send("sync", "observer", P.Sync("observer", 1, 0))
    full = [c for c in d.spy.of(P.Commit) if c.kind == "full"]
    assert len(full) == 1 and full[0].version == 1 and [p.uav_id for p in full[0].plans] == ["a"]
    d.spy.close()


def test_departure_window_in_centralized_mode_and_out_of_airspace_are_rejected() -> None:
    d = Driver(expect=2, mode="centralized")  # (distributed mode serves departure windows: test_nm_slots)
    d.send("req", "e", P.Request("e", 1, (0, 0, 0, 0, 0, 0), (5, 5, 5), earliest_step=3, latest_step=5))
    d.send("req", "f", P.Request("f", 2, (100, 0, 0, 0, 0, 0), (5, 5, 5)))
    assert d.rejects("e")[-1].code == "unsupported" and d.rejects("f")[-1].code == "bad_request"
    assert d.nm.done.is_set() and d.nm.result().admitted == ()
    d.spy.close()


def _stuck_planner(release: threading.Event):
    def planner(request, committed, params, **kw):
        release.wait(30)
        return SolveResult(SolveStatus.ERROR, message="released")
    return planner


def _slow_planner(delay: float):
    def planner(request, committed, params, **kw):
        time.sleep(delay)
        return plan_distributed(request, committed, params, **kw)
    return planner


def test_agent_lost_during_its_turn_releases_it() -> None:
    bus = InMemoryBus()
    nm_t = bus.transport("nm")
    nm = NmCore(nm_t, NmConfig(PARAMS, expect=2), signer=SIGNER)
    never = threading.Event()
    try:
        nm.start()
        tx = bus.transport("a")
        stuck = AgentCore(tx, REQS[0], index=0, params=PARAMS, planner=_stuck_planner(never), nm_key=NM_KEY)
        th = threading.Thread(target=lambda: stuck.run(30), daemon=True)
        th.start()
        results, threads = start_agents(bus, [REQS[1]], fly=False)
        t0 = time.monotonic()
        while not (nm.holder and nm.holder.uav_id == "a") and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        assert nm.holder.uav_id == "a"
        tx.close()  # the agent "dies": its token goes
        for t in threads:
            t.join(60)
        assert nm.wait(10)
        assert results["b"].status == "admitted"
        run = nm.result()
        out = {o.request.uav_id: o for o in run.outcomes}
        assert not out["a"].admitted and out["a"].reason.startswith("agent_lost")
        assert out["b"].admitted and nm.stats.agents_lost == 1
    finally:
        never.set()
        stuck.stop()
        th.join(10)
        nm.stop()
        nm_t.close()


def test_missed_deadline_rejects_and_late_submission_is_refused() -> None:
    bus = InMemoryBus()
    spy = Spy(bus)
    nm_t = bus.transport("nm")
    nm = NmCore(nm_t, NmConfig(PARAMS, expect=1, grant_timeout_s=0.3), signer=SIGNER)
    late = bus.transport("late")
    try:
        nm.start()
        results, threads = start_agents(bus, [REQS[0]], planner=_slow_planner(1.0))
        for t in threads:
            t.join(30)
        assert nm.wait(5)
        res = results["a"]
        assert res.status == "rejected" and res.exit_code == EXIT_REJECTED and res.reason.startswith("deadline")
        assert not nm.result().outcomes[0].admitted and nm.version == 0
        # the submission that comes too late gets the final rejection again, nothing is committed
        sub = P.submission_from_result("a", 50, 1, 0, plan_distributed(REQS[0], [], PARAMS))
        late.publish("atm4d/plan/a", P.encode(sub))
        t0 = time.monotonic()
        while len(spy.of(P.Reject, "a")) < 2 and time.monotonic() - t0 < 5:
            time.sleep(0.01)
        first, second = spy.of(P.Reject, "a")[:2]
        assert first.final and first.code == "deadline"
        assert second == first and nm.version == 0 and nm.stats.duplicates == 1
    finally:
        late.close()
        nm.stop()
        nm_t.close()
        spy.close()


@pytest.mark.slow
def test_requeue_on_deadline_gives_a_second_turn() -> None:
    bus = InMemoryBus()
    nm_t = bus.transport("nm")
    nm = NmCore(nm_t, NmConfig(PARAMS, expect=1, grant_timeout_s=0.5, on_deadline="requeue", max_requeues=1), signer=SIGNER)
    calls = []

    def planner(request, committed, params, **kw):
        calls.append(time.monotonic())
        if len(calls) == 1:
            time.sleep(1.0)  # misses the first deadline
        return plan_distributed(request, committed, params, **kw)

    try:
        nm.start()
        results, threads = start_agents(bus, [REQS[0]], planner=planner, fly=False)
        for t in threads:
            t.join(30)
        assert nm.wait(5)
        assert results["a"].status == "admitted" and results["a"].turn == 2 and len(calls) == 2
        assert nm.stats.deadlines == 1 and nm.version == 1
    finally:
        nm.stop()
        nm_t.close()


def test_agent_without_nm_times_out_with_error() -> None:
    bus = InMemoryBus()
    t = bus.transport("a")
    try:
        res = AgentCore(t, REQS[0], params=PARAMS, nm_key=NM_KEY).run(timeout_s=0.3)
    finally:
        t.close()
    assert res.status == "error" and res.exit_code == EXIT_ERROR and "wait_nm" in res.reason


def test_agent_drops_malformed_and_foreign_messages() -> None:
    """Junk on the agent's keys after its request: the agent drops it and is admitted. Its solve
    waits until the junk is counted, so no run can end before the junk is handled."""
    bus = InMemoryBus()
    nm_t = bus.transport("nm")
    nm = NmCore(nm_t, NmConfig(PARAMS, expect=1), signer=SIGNER)
    junk = bus.transport("junk")
    core = None

    def after_the_junk(req, committed, params, choice=None, **kw):
        deadline = time.monotonic() + 10
        while (core.counters.rejected.get("foreign"), core.counters.rejected.get("unsigned")) != (1, 2) \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        return plan_distributed(req, committed, params, choice=choice)

    try:
        nm.start()
        tx = bus.transport("a")
        core = AgentCore(tx, REQS[0], params=PARAMS, fly=False, nm_key=NM_KEY, planner=after_the_junk)
        out: dict = {}
        th = threading.Thread(target=lambda: out.setdefault("res", core.run(60)), daemon=True)
        th.start()
        deadline = time.monotonic() + 10
        while not core.counters.sent.get("request") and time.monotonic() < deadline:  # NM messages follow it
            time.sleep(0.01)
        junk.publish("atm4d/grant/a", b"\xc1")
        # signed by the NM, but a body for someone else
        junk.publish("atm4d/reject/a", SIGNER.sign("atm4d/reject/a", P.encode(P.Reject("b", 1, "error", "not for you"))))
        junk.publish("atm4d/commit", b"\x00\x01")
        th.join(60)
        res = out["res"]
        tx.close()
        assert res.status == "admitted"
        assert res.counters["dropped"].get("malformed", 0) >= 3
        assert res.counters["rejected"].get("foreign") == 1 and res.counters["rejected"].get("unsigned") == 2
    finally:
        nm.stop()
        nm_t.close()
        junk.close()


def test_simulated_flight_is_seeded_and_noise_free_without_noise() -> None:
    quiet = Vehicle(sigma_alpha_m_s2=(0.0, 0.0, 0.0))
    res = plan_distributed(REQS[0], [], PARAMS)
    p = res.plans[0]
    from atm4d.common.types import UavPlan

    qp = UavPlan(p.uav_id, quiet, p.start_state, p.target_m, p.controls_n, p.mean_states, p.radii_m, p.arrival_step)
    np.testing.assert_allclose(simulate_flight(qp, 1.0, noise_rng(0, "a")), p.mean_states, atol=1e-9)
    x1 = simulate_flight(p, 1.0, noise_rng(5, "a"))
    x2 = simulate_flight(p, 1.0, noise_rng(5, "a"))
    x3 = simulate_flight(p, 1.0, noise_rng(5, "b"))
    np.testing.assert_array_equal(x1, x2)
    assert not np.array_equal(x1, x3)
    dev = np.linalg.norm(x1[:, :3] - p.mean_states[:, :3], axis=1)
    assert dev[0] == 0 and 0 < dev.max() < 5


def test_closed_loop_run_over_the_bus_flies_the_feedback() -> None:
    """safety.uncertainty = closed_loop end to end: the agents plan with the closed-loop radii and
    tightened limits, the NM derives the policy itself and re-validates, the agents fly
    u_bar - K e with saturation counted, telemetry carries the applied force."""
    from atm4d.common.planning.tracking import tracking_model
    from atm4d.common.validator import validate_run

    params = PARAMS.replace(safety={"uncertainty": "closed_loop"})
    bus = InMemoryBus()
    spy = Spy(bus)
    run, results = run_nm_with_agents(REQS, params, bus=bus, expect=3)
    assert [o.admitted for o in run.outcomes] == [True, True, True]
    assert validate_run(run) == []
    model = tracking_model(params.vehicle, params)
    for o in run.admitted:
        assert o.plan.uncertainty == "closed_loop"
        np.testing.assert_array_equal(o.plan.feedback_gain, model.gain)
        np.testing.assert_array_equal(o.plan.radii_m, model.radii_m)
    for r in REQS:
        res = results[r.uav_id]
        assert res.status == "flown" and res.plan.uncertainty == "closed_loop"
        assert 0 < res.max_deviation_ratio < 1.5 and res.saturated_steps == 0
        tel = [t for t in spy.of(P.Telemetry, r.uav_id)][-(params.planning.horizon_steps + 1):]  # the flight
        assert all(t.force_n is not None and t.saturated is False for t in tel[:-1])
        assert tel[-1].force_n is None  # no force after the last step
        # the applied force is the nominal one plus the feedback -K e of that step's deviation
        k = 5
        e = np.array(tel[k].state) - np.array(tel[k].planned)
        want = res.plan.controls_n[k] - model.gain @ e
        np.testing.assert_allclose(tel[k].force_n, want, atol=1e-9)
    spy.close()


def test_open_loop_flight_is_unchanged_by_the_closed_loop_code() -> None:
    """The open-loop flight draws the same noise in the same order as Eq. 1 written out."""
    from atm4d.common.planning.motion import system_matrices

    p = plan_distributed(REQS[0], [], PARAMS).plans[0]
    rng = noise_rng(3, "a")
    phi, gamma, g = system_matrices(p.vehicle, 1.0)
    std = np.sqrt(p.vehicle.noise_variances_m2_s4)
    x = np.array(p.start_state)
    ref = [x]
    for u in p.controls_n:
        x = phi @ x + gamma @ u + g @ (rng.normal(0.0, 1.0, 3) * std)
        ref.append(x)
    np.testing.assert_array_equal(simulate_flight(p, 1.0, noise_rng(3, "a")), np.array(ref))


def test_closed_loop_nm_refuses_a_plan_made_under_the_open_loop_model() -> None:
    """The NM derives the tracking policy from its own params: a submission planned with the
    open-loop radii (or any other radii) is refused, the closed-loop one is committed."""
    from conftest import Driver

    params = PARAMS.replace(safety={"uncertainty": "closed_loop"})
    import dataclasses

    d = Driver(expect=3, params=params)
    a, b, c = REQS
    for i, r in enumerate(REQS):
        d.request(r, i)
    d.submit("a", 1, plan_distributed(a, [], PARAMS))  # the open-loop plan uses the whole u_max
    rj = d.rejects("a")[-1]
    assert rj.final and rj.code == "invalid_plan" and "less the feedback margin" in rj.reason
    res_b = plan_distributed(b, [], params)
    claimed = dataclasses.replace(res_b.plans[0], radii_m=0.5 * res_b.plans[0].radii_m)  # smaller spheres
    d.submit("b", 2, dataclasses.replace(res_b, plans=(claimed,)))
    rj = d.rejects("b")[-1]
    assert rj.final and rj.code == "invalid_plan" and "radii" in rj.reason
    d.submit("c", 3, plan_distributed(c, [], params))
    assert d.nm.outcomes["c"].admitted
    committed = d.nm.outcomes["c"].plan
    assert committed.uncertainty == "closed_loop" and committed.feedback_gain is not None


def test_closed_loop_nm_refuses_a_vehicle_it_cannot_track() -> None:
    """A request whose own vehicle leaves the feedback no force is refused on arrival, before it
    can take part in (and fail) a solve."""
    params = PARAMS.replace(safety={"uncertainty": "closed_loop"})
    d = Driver(expect=2, params=params)
    noisy = Vehicle(sigma_alpha_m_s2=(10.0, 10.0, 10.0))
    a = REQS[0]
    d.request(UavRequest(a.uav_id, a.start_state, a.target_m, vehicle=noisy), 0)
    rj = d.rejects("a")[-1]
    assert rj.final and rj.code == "bad_request" and "no force" in rj.reason


def test_the_agent_solves_its_obstacle_free_optimum_before_its_turn() -> None:
    """With local parameters the agent's warm-up solves the lone UAV's optimum while it waits
    for the grant, and the turn's solve takes it from the planner's cache (one solve, not
    two); with local parameters other than the NM's it only misses the cache."""
    from atm4d.common.planning.bounds import free_arrival
    from atm4d.common.planning.support import reach_supports

    free_arrival.cache_clear()
    reach_supports.cache_clear()
    run, results = run_nm_with_agents(REQS[:2], PARAMS)
    info = free_arrival.cache_info()
    assert reach_supports.cache_info().misses == 4  # each warm-up: the face and the axis supports
    assert [o.admitted for o in run.outcomes] == [True, True]
    assert all(results[u].pre_turn_solve_s > 0 and results[u].summary()["pre_turn_solve_s"] > 0 for u in "ab")
    # the warm-ups' two solves and nothing else: b's turn (against a's plan) took its bound from
    # the cache (a's turn, with nothing committed, is the lone model itself)
    assert info.misses == 2 and info.hits >= 1

    free_arrival.cache_clear()
    other = PARAMS.replace(planning={"time_limit_s": 7.0})
    run, results = run_nm_with_agents(REQS[:2], PARAMS, agent_kw={"params": other})
    assert [o.admitted for o in run.outcomes] == [True, True] and results["b"].status == "flown"
    # the two guesses, and each turn under the grant's parameters (a's too: the default
    # formulation bounds even a lone UAV's solve by its obstacle-free arrival)
    assert free_arrival.cache_info().misses == 4
