"""Protocol robustness over the in-memory bus: loss, duplication, reordering and delay change
nothing in the committed result; lost grants and replies are retransmitted; every wait is bounded."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from atm4d.common.wire import protocol as P
from atm4d.common.wire.faults import FaultInjector, parse_fault_spec
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.planning.run import run_scenario
from atm4d.common.wire.transport import InMemoryBus
from atm4d.nm.core import NmConfig, NmCore
from conftest import PARAMS, REQS, Driver, Spy, same_run, NM_KEY, SIGNER
from atm4d.uav_agent.core import AgentCore


@pytest.fixture(scope="module")
def reference():
    return run_scenario(REQS, PARAMS, mode="distributed")


def faulty_run(spec: str, seed: int, *, timeout: float = 120.0):
    specs = [parse_fault_spec(spec)]
    bus = InMemoryBus()
    spy = Spy(bus)
    nm_t = FaultInjector(bus.transport("nm"), specs, seed=seed, name="nm")
    nm = NmCore(nm_t, NmConfig(PARAMS, expect=3, grant_retry_s=0.5), signer=SIGNER)
    results: dict = {}
    injectors = {"nm": nm_t}
    threads = []
    try:
        nm.start()
        for i, r in enumerate(REQS):
            t = FaultInjector(bus.transport(r.uav_id), specs, seed=seed, name=r.uav_id)
            injectors[r.uav_id] = t
            core = AgentCore(t, r, index=i, params=PARAMS, fly=False, request_retry_s=0.3, max_retry_s=1.0,
                             submit_retry_s=0.5, acked_retry_s=2.0, nm_key=NM_KEY)

            def body(core=core, t=t) -> None:
                try:
                    results[core.uav_id] = core.run(timeout_s=timeout)
                finally:
                    t.close()

            th = threading.Thread(target=body, daemon=True)
            th.start()
            threads.append(th)
        for th in threads:
            th.join(timeout + 10)
        assert nm.wait(10)
        run = nm.result()
    finally:
        nm.stop()
        nm_t.close()
        spy.close()
    return run, results, nm, injectors, spy


@pytest.mark.slow
def test_loss_duplication_reordering_and_delay_change_nothing(reference) -> None:
    run, results, nm, inj, spy = faulty_run("atm4d/**:delay=0.01..0.15,drop=0.25,dup=0.3,reorder=0.3,hold=0.3", 7)
    same_run(run, reference)
    assert [o.admitted for o in run.outcomes] == [True, True, True]
    assert all(results[r.uav_id].status == "admitted" for r in REQS)
    # every agent flies exactly the plan the NM committed for it
    for o in run.outcomes:
        np.testing.assert_array_equal(results[o.request.uav_id].plan.controls_n, o.plan.controls_n)
    # the faults did happen
    total = {k: sum(i.stats.as_dict()[k] for i in inj.values()) for k in ("dropped", "duplicated", "reordered")}
    assert all(v > 0 for v in total.values()), total
    # one commit per UAV, versions 1..3 in order; each UAV in exactly one version
    versions = {}
    for c in spy.of(P.Commit):
        if c.kind == "delta":
            for p in c.plans:
                versions.setdefault(p.uav_id, set()).add(c.version)
    assert versions == {"a": {1}, "b": {2}, "c": {3}}
    assert nm.version == 3 and nm.stats.commits == 3 and nm.turn == 3  # no extra turn from a duplicate
    assert nm.stats.duplicates > 0  # duplicates were seen and answered idempotently


def test_total_loss_of_the_first_grant_is_recovered_by_retransmission(reference) -> None:
    # drop=1 on grants would never deliver; instead the NM's first grant copy is lost through a
    # one-shot wrapper, and the retransmission (grant_retry_s) gets the turn going
    bus = InMemoryBus()
    spy = Spy(bus)

    class LoseFirstGrant(FaultInjector):
        lost = 0

        def publish(self, key, payload):
            if key.startswith("atm4d/grant/") and self.lost == 0:
                self.lost += 1
                return
            super().publish(key, payload)

    nm_t = LoseFirstGrant(bus.transport("nm"), [], name="nm")
    nm = NmCore(nm_t, NmConfig(PARAMS, expect=1, grant_retry_s=0.3), signer=SIGNER)
    a_t = bus.transport("a")
    try:
        nm.start()
        t0 = time.monotonic()
        res = AgentCore(a_t, REQS[0], index=0, params=PARAMS, fly=False, acked_retry_s=60.0, nm_key=NM_KEY).run(30)
        assert res.status == "admitted" and time.monotonic() - t0 < 10
        assert nm.stats.grant_resends >= 1 and nm_t.lost == 1
        assert [g.turn for g in spy.of(P.Grant)][:1] == [1]
    finally:
        a_t.close()
        nm.stop()
        nm_t.close()
        spy.close()


def test_replayed_and_reordered_messages_are_idempotent() -> None:
    """Every message an agent ever sent, re-sent twice in reverse order after the run: nothing changes."""
    a, b = REQS[0], REQS[1]
    d = Driver(expect=2)
    sent: list[tuple[str, bytes]] = []

    def send(kind, uid, msg):
        data = P.encode(msg)
        sent.append((P.key(kind, uid), data))
        d.nm.handle_data(P.key(kind, uid), data)
        d.nm._tick()
        d.bus.wait_idle()

    send("req", "b", P.Request.from_uav_request(b, 2, index=1))
    send("req", "a", P.Request.from_uav_request(a, 1, index=0))
    send("req", "a", P.Request.from_uav_request(a, 1, index=0))  # duplicate before the grant
    g = d.last_grant()
    assert g.uav_id == "a" and d.nm.turn == 1
    res_a = plan_distributed(a, [], PARAMS)
    send("plan", "a", P.submission_from_result("a", 3, 1, 0, res_a))
    g = d.last_grant()
    assert g.uav_id == "b"
    res_b = plan_distributed(b, list(g.committed), PARAMS)
    send("plan", "b", P.submission_from_result("b", 4, 2, 1, res_b))
    assert d.nm.done.is_set() and d.nm.version == 2
    before = (d.nm.version, d.nm.turn, [p.uav_id for p in d.nm.committed], dict(d.nm.decided_turn),
              {u: o.admitted for u, o in d.nm.outcomes.items()})
    n_commits = len(d.spy.of(P.Commit))
    for key, data in list(reversed(sent)) * 2:
        d.raw(key, data)
        d.nm._tick()
    after = (d.nm.version, d.nm.turn, [p.uav_id for p in d.nm.committed], dict(d.nm.decided_turn),
             {u: o.admitted for u, o in d.nm.outcomes.items()})
    assert after == before
    # answers were re-sent (the agents may have missed them), but no new version was ever made
    assert {c.version for c in d.spy.of(P.Commit)} == {1, 2} and len(d.spy.of(P.Commit)) > n_commits
    assert d.nm.stats.duplicates >= 8
    d.spy.close()


def test_agent_ignores_stale_grants_and_commits() -> None:
    """An agent fed an old grant, a duplicate grant and out-of-order commits plans once, for the
    newest turn, and asks for a full set when it sees a version gap."""
    bus = InMemoryBus()
    spy = Spy(bus)
    nm_side = bus.transport("nm")
    a_t = bus.transport("a")
    calls = []

    def planner(request, committed, params, **kw):
        calls.append(len(committed))
        return plan_distributed(request, committed, params, **kw)

    core = AgentCore(a_t, REQS[0], index=0, params=PARAMS, fly=False, planner=planner, nm_key=NM_KEY)
    try:
        nm_side.declare_token(P.KEY_NM_ALIVE)
        core.start()
        th = threading.Thread(target=lambda: core.run(30), daemon=True)
        th.start()
        t0 = time.monotonic()  # what the NM says to it is signed after its request (else a replay)
        while not core.counters.sent.get("request") and time.monotonic() - t0 < 10:
            time.sleep(0.01)
        g2 = P.Grant("a", 10, 2, 0, (), 30.0, PARAMS)
        g1 = P.Grant("a", 9, 1, 0, (), 30.0, PARAMS)
        for g in (g2, g2, g1):
            nm_side.publish("atm4d/grant/a", SIGNER.sign("atm4d/grant/a", P.encode(g)))
        t0 = time.monotonic()
        while not spy.of(P.Submission) and time.monotonic() - t0 < 20:
            time.sleep(0.01)
        subs = spy.of(P.Submission)
        assert len(calls) == 1 and subs and {s.turn for s in subs} == {2}
        other = plan_distributed(REQS[1], [], PARAMS).plans[0]
        nm_side.publish("atm4d/commit", SIGNER.sign("atm4d/commit", P.encode(P.Commit(11, 2, "delta", (other,), 2))))  # v1 never seen
        t0 = time.monotonic()
        while not spy.of(P.Sync) and time.monotonic() - t0 < 5:
            time.sleep(0.01)
        assert spy.of(P.Sync)[0].have_version == 0
        core.stop("test over")
        th.join(10)
    finally:
        a_t.close()
        nm_side.close()
        spy.close()
