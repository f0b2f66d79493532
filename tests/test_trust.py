"""In memory: the NM trusts nothing a UAV says about itself (registered vehicles,
NM-assigned order, start conflicts, escaped logs, prompt refusals), agents trust only what the NM
signed and what starts where they are, and a flood is bounded."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from atm4d.common.params import Vehicle
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.planning.run import run_scenario
from atm4d.common.registry import Registry
from atm4d.common.types import SolveStatus, UavRequest
from atm4d.common.validator import validate_run
from atm4d.common.wire import protocol as P

from conftest import NM_KEY, PARAMS, REQS, SIGNER, Driver

A, B, C = REQS
REGISTRY = Registry.from_requests(REQS, PARAMS.vehicle)
GREEDY = Vehicle(u_max_n=1000.0, du_max_n=1000.0, v_max_m_s=1000.0, sigma_alpha_m_s2=(0.0, 0.0, 0.0))


# ------------------------------------------------------------------ 1. registered vehicles


def test_a_request_declaring_another_vehicle_is_refused_with_a_reason() -> None:
    d = Driver(expect=1, registry=REGISTRY)
    d.request(dataclasses.replace(A, vehicle=GREEDY), index=0)
    (rej,) = d.rejects("a")
    assert rej.final and rej.code == "bad_request"
    assert "registered vehicle of a" in rej.reason and "u_max_n 1000.0" in rej.reason
    assert not d.spy.of(P.Grant)


def test_unregistered_ids_are_refused_and_do_not_count_for_expect() -> None:
    d = Driver(expect=1, registry=REGISTRY)
    for i in range(5):
        d.request(UavRequest(f"fake{i}", A.start_state, A.target_m), index=0)
    assert [r.code for r in d.spy.of(P.Reject)] == ["unregistered"] * 5
    assert all(not r.final for r in d.spy.of(P.Reject))
    assert d.nm.requests == {} and not d.spy.of(P.Grant)  # no state, the batch is still open
    d.request(A, index=0)
    assert d.last_grant().uav_id == "a"


def test_the_nm_plans_and_commits_with_the_registered_vehicle() -> None:
    heavy = dataclasses.replace(PARAMS.vehicle, chassis_radius_m=0.5, mass_kg=4.0)
    reg = Registry(("a",), (heavy,))
    d = Driver(expect=1, registry=reg)
    d.request(A, index=0)  # vehicle None = the default vehicle, which is not a's registered one
    assert d.rejects("a")[0].code == "bad_request"
    d = Driver(expect=1, registry=reg)
    mine = dataclasses.replace(A, vehicle=heavy)
    d.request(mine, index=0)
    g = d.last_grant()
    res = plan_distributed(mine, list(g.committed), g.params)
    d.submit("a", g.turn, res)
    (commit,) = d.spy.of(P.Commit)
    assert commit.plans[0].vehicle == heavy
    run = d.nm.result()
    assert run.outcomes[0].request.vehicle == heavy  # what the plan file records
    assert validate_run(run, registry=reg) == []


def test_validate_with_a_registry_refuses_self_declared_vehicles() -> None:
    run = run_scenario([dataclasses.replace(A, vehicle=GREEDY)], PARAMS, mode="distributed")
    assert run.outcomes[0].admitted
    assert validate_run(run) == []  # consistent with itself...
    kinds = {v.kind for v in validate_run(run, registry=REGISTRY)}
    assert kinds == {"registry"}  # ...but not the registered vehicle
    other = Registry(("b",), (PARAMS.vehicle,))
    assert "not a registered uav id" in str(validate_run(run, registry=other)[0])


# ------------------------------------------------------------------ 2. NM-assigned order


def _first_grant(d: Driver) -> str:
    return d.spy.of(P.Grant)[0].uav_id


def test_a_self_declared_index_does_not_jump_the_queue() -> None:
    d = Driver(expect=2, registry=REGISTRY)
    d.request(B, index=5)
    d.request(A, index=0)
    assert _first_grant(d) == "a"  # the registry's rank
    d = Driver(expect=2, registry=REGISTRY)
    d.request(A, index=7)
    d.request(B, index=0)  # claims to be first: ignored
    assert _first_grant(d) == "a"
    d = Driver(expect=2, index_hint=False)  # no registry, hints off (secure mode): arrival
    d.request(B, index=9)
    d.request(A, index=0)
    assert _first_grant(d) == "b"


def test_start_squatting_is_a_conflict_the_first_request_wins() -> None:
    squat = UavRequest("rjump", (A.start_state[0] - 0.8, *A.start_state[1:]), (0.0, 0.0, 0.0))
    reg = Registry.from_requests([*REQS, squat], PARAMS.vehicle)
    d = Driver(expect=2, registry=reg)
    d.request(A, index=1)
    d.request(squat, index=0)
    (rej,) = d.rejects("rjump")
    assert rej.final and rej.code == "conflict" and "of a, whose request arrived first" in rej.reason
    assert _first_grant(d) == "a"
    d = Driver(expect=2, registry=reg)
    d.request(squat, index=0)
    d.request(A, index=0)
    (rej,) = d.rejects("a")  # stated rule, told at once, not a planner failure after the squatter's turn
    assert rej.code == "conflict" and "the first request wins" in rej.reason
    assert not d.spy.of(P.Commit)


def test_atm4d_validate_checks_the_scenarios_registry(tmp_path, capsys) -> None:
    from atm4d.cli import main
    from atm4d.common.outputs.planfile import write_plan_file
    from atm4d.scenarios.loader import load_scenario

    sc = load_scenario("toy_6_2")
    first = dataclasses.replace(sc.requests[0], vehicle=GREEDY)
    write_plan_file(run_scenario([first], sc.params, mode="distributed"), tmp_path / "p.json")
    assert main(["validate", str(tmp_path / "p.json")]) == 0
    assert main(["validate", "--scenario", "toy_6_2", str(tmp_path / "p.json")]) == 1
    assert "vehicle differs from the registered vehicle of uav1" in capsys.readouterr().out


# ------------------------------------------------------------------ 3. log injection


def test_network_text_cannot_forge_log_lines() -> None:
    import io
    import logging

    from atm4d.common.process.contract import OneLineFormatter
    from atm4d.common.types import SolveResult, SolveStatus

    out = io.StringIO()
    handler = logging.StreamHandler(out)
    handler.setFormatter(OneLineFormatter("%(name)s %(levelname)s %(message)s"))
    logger = logging.getLogger("atm4d")
    old_level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    forged = "no plan\n12:00:00.000 nm INFO committed uav9 as version 99\r\x1b[2J" + "x" * 5000
    try:
        d = Driver(expect=1)
        d.request(A, index=0)
        d.submit("a", d.last_grant().turn, SolveResult(SolveStatus.INFEASIBLE, message=forged[:1024]))
        logging.getLogger("atm4d.nm").info("direct: %s", forged)  # even a line that forgot to clean
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)
    lines = out.getvalue().splitlines()
    # the NM's diagnosis of the rejection quotes the agent's text, escaped
    assert any("rejected a: infeasible: " in ln and "no plan\\n12:00:00.000" in ln for ln in lines)
    assert not any(ln.startswith("12:00:00.000") for ln in lines)
    assert all("\x1b" not in ln and "\r" not in ln for ln in lines)
    (rej,) = d.rejects("a")
    assert "\n" not in rej.reason and len(rej.reason) <= 220


# ------------------------------------------------------------------ 4. agents check commits


class _FakeNm:
    """An NM stand-in on the bus that publishes exactly what a test tells it to."""

    def __init__(self, bus, signer=SIGNER) -> None:
        self.t = bus.transport("nm")
        self.token = self.t.declare_token(P.KEY_NM_ALIVE)
        self.seq = 0
        self.signer = signer

    def commit(self, version: int, plans, kind: str = "delta", count: int | None = None, key=P.KEY_COMMIT) -> None:
        self.seq += 1
        self.t.publish(key, self.encode(key, P.Commit(self.seq, version, kind, tuple(plans),
                                                      count if count is not None else len(plans))))

    def encode(self, key: str, msg) -> bytes:
        body = P.encode(msg)
        return body if self.signer is None else self.signer.sign(key, body)


def _agent(bus, req, **kw):
    import threading
    import time

    from atm4d.uav_agent.core import AgentCore

    _plan_of(A), _plan_of(B)  # solved before the agent's clock runs: its run times out after 3 s
    core = AgentCore(bus.transport(req.uav_id), req, seed=1, params=PARAMS, fly=False, **kw, nm_key=NM_KEY)
    out: dict = {}
    th = threading.Thread(target=lambda: out.setdefault("res", core.run(timeout_s=3.0)), daemon=True)
    th.start()
    deadline = time.monotonic() + 5
    while not core.counters.sent.get("request") and time.monotonic() < deadline:
        time.sleep(0.01)  # what the NM says to it is signed after its request (else a replay)
    return core, th, out


@functools.lru_cache(maxsize=None)
def _plan_of(req):
    return plan_distributed(req, [], PARAMS).plans[0]


@pytest.mark.slow
def test_an_agent_refuses_a_commit_for_another_start_and_an_older_version() -> None:
    import time

    from atm4d.common.wire.transport import InMemoryBus

    bus = InMemoryBus()
    nm = _FakeNm(bus)
    squatter = UavRequest("a", (0.0, 0.0, 3.0, 0, 0, 0), A.target_m)
    _plan_of(squatter)
    core, th, out = _agent(bus, A)
    time.sleep(0.2)
    nm.commit(1, [_plan_of(squatter)])  # "a"'s plan, from where the squatter is
    nm.commit(3, [_plan_of(B)], count=3)  # the agent now holds version 3
    nm.commit(2, [_plan_of(A)], count=2)  # its own plan, but older than what it holds (a replay)
    time.sleep(0.3)
    assert core.state == "requested"
    assert core.counters.rejected == {"wrong_start": 1, "stale": 1}
    nm.commit(3, [_plan_of(B), _plan_of(A)], kind="full")  # the set it asked for (sync)
    th.join(5)
    assert out["res"].status == "admitted"
    np.testing.assert_array_equal(out["res"].plan.start_state, A.start_state)


# ------------------------------------------------------------------ 5. prompt refusal


def test_a_nan_submission_is_rejected_at_once_with_its_reason() -> None:
    d = Driver(expect=2)
    d.request(A, index=0)
    d.request(B, index=1)
    g = d.last_grant()
    p = plan_distributed(A, [], PARAMS).plans[0]
    bad = p.controls_n.copy()
    bad[3, 1] = np.nan
    d.seq += 1
    d.raw(P.key("plan", "a"), P.encode(P.Submission("a", d.seq, g.turn, 0, SolveStatus.OPTIMAL, bad, p.mean_states,
                                                   p.radii_m, p.arrival_step)))
    (rej,) = d.rejects("a")
    assert rej.final and rej.code == "invalid_plan" and "non-finite" in rej.reason and rej.turn == g.turn
    assert d.last_grant().uav_id == "b"  # the next turn is open at once, not after a deadline
    d.raw(P.key("plan", "b"), b"\xc1garbage")  # not a message at all: counted and dropped, the turn stays
    assert d.rejects("b") == [] and d.nm.holder.uav_id == "b"


# ------------------------------------------------------------------ 6. signed NM messages


def test_an_agent_drops_unsigned_and_foreign_signed_nm_messages() -> None:
    import time

    from atm4d.common.wire.signing import NmSigner
    from atm4d.common.wire.transport import InMemoryBus

    bus = InMemoryBus()
    nm = _FakeNm(bus)
    forger = _FakeNm(bus, signer=None)
    other_run = _FakeNm(bus, signer=NmSigner.generate())  # another NM, or this scenario's previous run
    core, th, out = _agent(bus, A)
    time.sleep(0.2)
    far = dataclasses.replace(_plan_of(A))
    forger.commit(1, [far])  # unsigned: the forged commit of the issue
    other_run.commit(1, [far])  # signed, by another key: a replay of an earlier run
    grant = P.Grant("a", 1, 1, 0, (), 30.0, PARAMS)
    forger.t.publish(P.key("grant", "a"), P.encode(grant))
    # signed by this NM, but for another key: the signature binds the key expression
    forger.t.publish(P.key("reject", "a"), SIGNER.sign(P.key("reject", "b"), P.encode(P.Reject("a", 9, "error", "x"))))
    time.sleep(0.3)
    assert core.state == "requested"
    assert core.counters.rejected == {"unsigned": 2, "bad_signature": 2}
    nm.commit(1, [_plan_of(A)])
    th.join(5)
    assert out["res"].status == "admitted"


def test_every_nm_publication_is_signed() -> None:
    d = Driver(expect=1)
    seen: list[tuple[str, bytes]] = []
    d.bus.transport("raw").subscribe("atm4d/**", lambda k, p: seen.append((k, p)))
    d.request(A, index=0)
    g = d.last_grant()
    d.submit("a", g.turn, plan_distributed(A, [], PARAMS))
    d.nm.publish_status()
    d.bus.wait_idle()
    nm_keys = [(k, p) for k, p in seen if not k.startswith(("atm4d/req/", "atm4d/plan/"))]
    kinds = {P.message_type(p) for _, p in nm_keys}
    assert {"ack", "grant", "commit", "status"} <= kinds
    for k, p in nm_keys:
        NM_KEY.open(k, p)  # raises unless signed by this NM for this key


# ------------------------------------------------------------------ 7. bounded under load


@pytest.mark.slow
def test_a_flood_of_fake_and_repeated_requests_is_bounded_and_honest_uavs_are_admitted() -> None:
    import time

    from atm4d.common.wire.transport import InMemoryBus
    from atm4d.nm.core import NmConfig, NmCore
    from atm4d.nm.intake import IntakeLimits
    from conftest import Spy, start_agents

    bus = InMemoryBus()
    spy = Spy(bus)
    limits = IntakeLimits(max_queue=500, per_id_hz=20.0, per_id_burst=20.0)
    nm = NmCore(bus.transport("nm"), NmConfig(PARAMS, expect=3, registry=REGISTRY, intake=limits), signer=SIGNER)
    flood = bus.transport("flood")
    nm.start()
    try:
        fake = P.encode(P.Request("fake0", 1, A.start_state, A.target_m))
        t0 = time.monotonic()
        for i in range(20_000):  # fake ids: dropped before decoding, never journaled, never counted for expect
            flood.publish(f"atm4d/req/fake{i}", fake)
        squat = P.encode(P.Request.from_uav_request(C, 1, index=0))
        t_squat = time.monotonic()
        for _ in range(2_000):  # a registered id hammering its own key
            flood.publish("atm4d/req/c", squat)
        bus.wait_idle(30)
        # c's bucket refills while its messages are taken, so on a slow machine more than the
        # burst get through: at most per_id_hz tokens for every second between its first and last
        squat_s = time.monotonic() - t_squat
        flood_s = time.monotonic() - t0
        results, threads = start_agents(bus, [A, B])
        for th in threads:
            th.join(60)
        assert {u: r.status for u, r in results.items()} == {"a": "admitted", "b": "admitted"} or \
            {u: r.status for u, r in results.items()} == {"a": "flown", "b": "flown"}
        bus.wait_idle(10)
        intake = nm.snapshot()["intake"]
    finally:
        nm.stop()
        flood.close()
    assert intake["unregistered"] == 20_000
    passed = 2_000 - intake.get("rate_limit", 0) - intake.get("overload", 0)
    assert passed <= limits.per_id_burst + limits.per_id_hz * squat_s + 1, (passed, squat_s)
    assert set(nm.requests) <= {"a", "b", "c"}  # no fake id holds any state
    refusals = [r for r in spy.of(P.Reject) if r.code in ("unregistered", "rate_limit")]
    assert all(not r.final for r in refusals)
    assert any(r.uav_id == "c" and r.code == "rate_limit" and "messages/s from c" in r.reason for r in refusals)
    assert any(r.code == "unregistered" and "not a registered uav id" in r.reason for r in refusals)
    assert len(refusals) <= limits.notices_hz * (flood_s + 60) + limits.notices_hz  # replies are bounded too
    spy.close()


def test_status_publishes_coalesce_in_a_burst() -> None:
    d = Driver(expect=1)
    for _ in range(200):
        d.nm.publish_status()
    d.bus.wait_idle()
    n = len(d.spy.of(P.Status))
    assert n <= 25  # the bucket's burst, not one per change
    import time

    time.sleep(0.1)
    d.nm._tick()
    d.bus.wait_idle()
    assert len(d.spy.of(P.Status)) == n + 1  # the latest state still goes out


def test_a_burst_of_requests_is_journaled_in_one_transaction_before_any_ack(tmp_path) -> None:
    import sqlite3
    import time

    from atm4d.common.wire.transport import InMemoryBus
    from atm4d.nm.core import NmConfig, NmCore
    from atm4d.nm.journal import Journal

    bus = InMemoryBus()
    path = tmp_path / "j.sqlite"
    journal = Journal(path)
    on_disk_at_ack: dict[str, bool] = {}

    def on_ack(key: str, payload: bytes) -> None:  # what a reader sees the moment the ack is out
        uid = key.rsplit("/", 1)[1]
        with sqlite3.connect(str(path)) as c:
            on_disk_at_ack[uid] = c.execute("SELECT 1 FROM requests WHERE uav_id = ?", (uid,)).fetchone() is not None

    bus.transport("watch").subscribe("atm4d/ack/*", on_ack)
    nm = NmCore(bus.transport("nm"), NmConfig(PARAMS, expect=3, registry=REGISTRY), journal=journal, signer=SIGNER)
    for i, r in enumerate(REQS):  # a burst: all three are waiting when the loop starts
        nm._on_data(P.key("req", r.uav_id), P.encode(P.Request.from_uav_request(r, i + 1)))
    before = journal.transactions
    nm.start()
    try:
        deadline = time.monotonic() + 10
        while len(on_disk_at_ack) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        bus.wait_idle(5)
    finally:
        nm.stop()
        journal.close()
    assert on_disk_at_ack == {"a": True, "b": True, "c": True}
    # start() stores the configuration and the run id (two transactions); then three requests, the
    # batch's order and the first grant: one transaction (one fsync), not five
    assert journal.writes >= 5 and journal.transactions - before == 3, (journal.writes, journal.transactions)


def test_an_agent_refuses_a_commit_outside_its_departure_window() -> None:
    import dataclasses
    import time

    from atm4d.common.wire.transport import InMemoryBus

    bus = InMemoryBus()
    nm = _FakeNm(bus)
    windowed = dataclasses.replace(A, start_step=2, latest_step=6)
    core, th, out = _agent(bus, windowed)
    time.sleep(0.2)
    nm.commit(1, [dataclasses.replace(_plan_of(A), start_step=9)])  # signed, but after the window
    time.sleep(0.3)
    assert core.state == "requested" and core.counters.rejected == {"wrong_slot": 1}
    nm.commit(1, [dataclasses.replace(_plan_of(A), start_step=4)], kind="full")
    th.join(5)
    assert out["res"].status == "admitted" and out["res"].plan.start_step == 4


# ------------------------------------------------------------------ bounded decoding, telemetry ids


def _tree_bomb(fan: int, budget: int) -> bytes:
    """A map whose one value is the most empty arrays (``fan`` children each, as deep as fits) in ``budget`` bytes."""
    level = b"\x90"
    while len(bytes([0x90 | fan]) + level * fan) + 8 <= budget:
        level = bytes([0x90 | fan]) + level * fan
    return b"\x81\xa1v" + level


def _flat_bomb(nbytes: int) -> bytes:
    """Just under ``nbytes`` of empty arrays in 10 000-item lists (what the general limits let through)."""
    inner = b"\xdc\x27\x10" + b"\x90" * 10_000
    n = (nbytes - 3) // len(inner)
    return b"\xdc" + n.to_bytes(2, "big") + inner * n


def test_decode_bombs_are_refused_by_size_before_msgpack_and_cheaply_under_the_cap() -> None:
    import resource

    from atm4d.nm.intake import Intake, IntakeLimits

    bounds = P.inbound_bounds(PARAMS.planning.horizon_steps)
    caps = {ch: bounds.of(t).max_bytes for ch, t in P.NM_INBOUND.items()}
    assert caps["plan"] < 16 * 1024 and caps["req"] < 4 * 1024  # a T = 20 plan is a few KiB, not 8 MiB
    intake = Intake(IntakeLimits(), REGISTRY, lambda: 0.0, caps)
    bomb = _flat_bomb(P.MAX_PAYLOAD_BYTES - 16)
    assert intake.check("atm4d/req/a", len(bomb)) == "too_large"  # never queued, never decoded
    assert intake.check("atm4d/plan/a", caps["plan"] + 1) == "too_large"
    assert intake.check("atm4d/plan/a", caps["plan"]) is None
    assert intake.as_dict() == {"too_large": 2}
    with pytest.raises(P.ProtocolError) as exc:
        P.decode_inbound("atm4d/req/a", bomb, bounds)
    assert exc.value.code == "too_large"
    # the worst that fits under each cap: refused by msgpack's limits or the depth check, in well under 50 ms
    ru = resource.getrusage(resource.RUSAGE_SELF)
    t0 = ru.ru_utime + ru.ru_stime
    tries = 0
    for ch, mtype in P.NM_INBOUND.items():
        tb = bounds.of(mtype)
        for payload in [_tree_bomb(f, tb.max_bytes) for f in range(1, max(2, tb.max_array_len) + 1)] + \
                [b"\x91" * (tb.max_bytes - 1) + b"\x90"]:
            assert len(payload) <= tb.max_bytes
            with pytest.raises(P.ProtocolError) as exc:
                P.decode_inbound(f"atm4d/{ch}/a", payload, bounds)
            assert exc.value.code == "undecodable"
            tries += 1
    ru = resource.getrusage(resource.RUSAGE_SELF)
    assert (ru.ru_utime + ru.ru_stime - t0) / tries < 0.05
    # and every valid message still decodes under its bounds: the largest samples, and real ones
    for mtype, sample in P.largest_messages(PARAMS.planning.horizon_steps).items():
        ch = next((c for c, t in P.NM_INBOUND.items() if t == mtype), None)
        if ch is None:  # not on a per-UAV channel (a published zone): decoded under its own bounds
            assert type(P.decode(sample, expect=mtype, bounds=bounds.of(mtype))).__name__.lower() == mtype
            continue
        assert type(P.decode_inbound(f"atm4d/{ch}/{'u' * 64}", sample, bounds)).__name__.lower() == mtype
    res = plan_distributed(A, [], PARAMS)
    sub = P.encode(P.submission_from_result("a", 1, 1, 0, res))
    assert P.decode_inbound("atm4d/plan/a", sub, bounds).controls_n.shape == (PARAMS.planning.horizon_steps, 3)


def test_a_byte_bucket_limits_large_messages_next_to_the_message_bucket() -> None:
    from atm4d.common.errors import ConfigError
    from atm4d.nm.intake import Intake, IntakeLimits

    now = [0.0]
    limits = IntakeLimits(per_id_hz=1000.0, per_id_burst=1000.0, per_id_bytes_hz=1000.0, per_id_bytes_burst=10_000.0)
    intake = Intake(limits, None, lambda: now[0], {"plan": 8000})
    got = [intake.check("atm4d/plan/a", 4000) for _ in range(5)]
    assert got == [None, None, "rate_limit", "rate_limit", "rate_limit"]  # 10 000 bytes of burst, not 5 messages
    assert intake.check("atm4d/plan/b", 4000) is None  # per id: b has its own
    now[0] += 4.0  # 4000 bytes refilled
    assert intake.check("atm4d/plan/a", 4000) is None
    assert any("bytes/s from a" in text for _, _, text in intake.notices())
    with pytest.raises(ConfigError):  # a burst smaller than the largest message would never let it through
        Intake(limits, None, lambda: 0.0, {"plan": 20_000})


def test_decoding_runs_off_the_loop_and_a_full_decoder_queue_drops_as_overload() -> None:
    import queue
    import threading
    import time

    from atm4d.nm import decoding
    from atm4d.nm.decoding import DecodeWorker

    bounds = P.inbound_bounds(PARAMS.planning.horizon_steps)
    d = Driver(expect=1)
    threads: list[str] = []
    real = P.decode_inbound

    def spying(key, payload, b):
        threads.append(threading.current_thread().name)
        return real(key, payload, b)

    d.nm.decoder.stop()
    d.nm.decoder = DecodeWorker(bounds, d.nm._events, d.nm.intake.overloaded)
    orig = decoding.P.decode_inbound
    decoding.P.decode_inbound = spying
    try:
        d.nm.start()
        d.bus.transport("a").publish("atm4d/req/a", P.encode(P.Request.from_uav_request(A, 1, index=0)))
        d.bus.wait_idle(10)
        deadline = time.monotonic() + 10
        while "a" not in d.nm.requests and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        decoding.P.decode_inbound = orig
        d.nm.stop()
    assert "a" in d.nm.requests and threads == ["nm-decode"]
    # a decoder whose loop queue is full holds at most max_pending; the rest is counted overload
    full: queue.Queue = queue.Queue(maxsize=1)
    full.put(("x",))
    drops = []
    w = DecodeWorker(bounds, full, lambda: drops.append(1), max_pending=3)
    w.start()
    for i in range(10):
        w.submit(("live", f"atm4d/alive/u{i}", True))
    time.sleep(0.3)
    w.stop()
    assert 6 <= len(drops) <= 7  # one in the worker's hand, three queued


def test_telemetry_under_another_id_is_dropped_and_counted() -> None:
    d = Driver(expect=1)
    tel = P.Telemetry("b", 1, 0, 0.0, A.start_state, A.start_state)
    d.nm.handle_data("atm4d/telemetry/a", P.encode(tel))  # a's key, b's body
    c = d.nm.stats.counters
    assert c.dropped == {"wrong_id": 1} and c.rejected == {"wrong_id": 1}
    with pytest.raises(P.ProtocolError) as exc:  # the one check observers use as well
        P.check_key_id("atm4d/telemetry/a", tel)
    assert exc.value.code == "wrong_id"
    P.check_key_id("atm4d/telemetry/b", tel)


@pytest.mark.slow
def test_the_fault_matrix_observer_records_only_commits_the_nm_signed(tmp_path, monkeypatch) -> None:
    import os
    import time

    from atm4d.common.wire import signing
    from atm4d.common.wire.signing import NmSigner
    from atm4d.faults import CommitObserver

    pub = SIGNER.save(tmp_path / "nm.key")
    res = plan_distributed(A, [], PARAMS)
    commit = P.encode(P.Commit(1, 1, "delta", res.plans, 1))
    real_ns = time.time_ns
    monkeypatch.setattr(signing.time, "time_ns", lambda: real_ns() - 60 * 10**9)
    earlier = SIGNER.sign(P.KEY_COMMIT, commit)  # a minute before the observer started
    monkeypatch.setattr(signing.time, "time_ns", real_ns)
    obs = CommitObserver("tcp/127.0.0.1:9", pub)  # never connects: fed by hand
    try:
        obs._on(P.KEY_COMMIT, earlier)
        assert obs.refused == {"replay": 1}
        obs.refused.clear()
        obs._on(P.KEY_COMMIT, commit)  # an anonymous client's unsigned commit
        obs._on(P.KEY_COMMIT, NmSigner.generate().sign(P.KEY_COMMIT, commit))  # another key
        obs._on(P.KEY_COMMIT, SIGNER.sign("atm4d/grant/a", commit))  # signed for another key
        obs._on(P.KEY_COMMIT, SIGNER.sign(P.KEY_COMMIT, P.encode(P.Sync("a", 1, 0))))  # signed, not a commit
        assert obs.commits == []
        assert obs.refused == {"unsigned": 1, "bad_signature": 2, "wrong_type": 1}
        obs._on(P.KEY_COMMIT, SIGNER.sign(P.KEY_COMMIT, commit))
        assert [c.version for c in obs.commits] == [1]
        obs._on(P.KEY_COMMIT, SIGNER.for_run(os.urandom(16)).sign(P.KEY_COMMIT, commit))  # a concurrent run
        assert obs.refused["other_run"] == 1 and len(obs.commits) == 1
    finally:
        obs.close()


# ------------------------------------------------------------------ NM messages bound to their run


def test_an_agent_refuses_an_earlier_runs_messages_under_the_same_key_and_replays_within_its_run(monkeypatch) -> None:
    import os
    import time

    from atm4d.common.wire import signing
    from atm4d.common.wire.transport import InMemoryBus

    bus = InMemoryBus()
    run1 = SIGNER.for_run(os.urandom(16))  # the same key, reused: an earlier run of the scenario
    # captured in run 1, a minute ago: a's plan from a's own start (it passes every other check)
    real_ns = time.time_ns
    monkeypatch.setattr(signing.time, "time_ns", lambda: real_ns() - 60 * 10**9)
    old_commit = run1.sign(P.KEY_COMMIT, P.encode(P.Commit(1, 1, "delta", (_plan_of(A),), 1)))
    monkeypatch.setattr(signing.time, "time_ns", real_ns)
    nm = _FakeNm(bus, signer=SIGNER.for_run(os.urandom(16)))  # run 2's NM
    core, th, out = _agent(bus, A)
    time.sleep(0.2)
    replayer = bus.transport("replayer")
    replayer.publish(P.KEY_COMMIT, old_commit)  # before the agent took anything of run 2: too old
    nm.t.publish(P.key("ack", "a"), nm.encode(P.key("ack", "a"), P.Ack("a", 1, 1)))  # binds it to run 2
    # each key has its own delivery queue: the ack must be taken before run 1's commit arrives
    deadline = time.monotonic() + 5
    while core.stamps.run_id is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert core.stamps.run_id == nm.signer.run_id
    recent = run1.sign(P.KEY_COMMIT, P.encode(P.Commit(1, 1, "delta", (_plan_of(A),), 1)))
    replayer.publish(P.KEY_COMMIT, recent)  # signed just now, but for run 1
    other = nm.encode(P.KEY_COMMIT, P.Commit(5, 1, "delta", (_plan_of(B),), 1))
    nm.t.publish(P.KEY_COMMIT, other)
    replayer.publish(P.KEY_COMMIT, other)  # run 2's own message again: a replay within the run
    time.sleep(0.3)
    assert core.state == "requested" and core.stamps.run_id == nm.signer.run_id
    assert core.counters.rejected == {"replay": 2, "other_run": 1}
    nm.commit(2, [_plan_of(B), _plan_of(A)], kind="full")
    th.join(5)
    assert out["res"].status == "admitted"


def test_the_nm_journals_its_run_id_and_keeps_it_when_recovered(tmp_path) -> None:
    from atm4d.common.wire.transport import InMemoryBus
    from atm4d.nm.core import NmConfig, NmCore
    from atm4d.nm.journal import Journal

    path = tmp_path / "j.sqlite"
    bus = InMemoryBus()
    nm1 = NmCore(bus.transport("nm1"), NmConfig(PARAMS, expect=3), journal=Journal(path), signer=SIGNER)
    nm1.start()
    nm1.stop()
    nm1.journal.close()
    nm2 = NmCore(bus.transport("nm2"), NmConfig(PARAMS, expect=3), journal=Journal(path), signer=SIGNER.for_run(b"x" * 16))
    nm2.start()
    nm2.stop()
    nm2.journal.close()
    assert nm2.signer.run_id == nm1.signer.run_id != b"x" * 16
    fresh = NmCore(bus.transport("nm3"), NmConfig(PARAMS, expect=3), signer=SIGNER.for_run(b"y" * 16))
    assert fresh.signer.run_id == b"y" * 16  # without a journal, every NM is a run of its own


# ------------------------------------------------------------------ starts checked against telemetry


def test_a_start_away_from_the_uavs_own_telemetry_is_refused_bad_start_and_the_honest_uav_is_served() -> None:
    real = (0.0, 0.0, 3.0, 0.0, 0.0, 0.0)  # where the insider is
    squat = UavRequest("rjump", (A.start_state[0] - 0.5, *A.start_state[1:]), (0.0, 0.0, 0.0))
    reg = Registry.from_requests([*REQS, squat], PARAMS.vehicle)
    d = Driver(expect=2, registry=reg)
    d.send("telemetry", "rjump", P.Telemetry("rjump", 1, 0, 0.0, real, real))
    d.request(squat, index=0)  # first, with a start 0.5 m from a's: not where its own telemetry puts it
    (rej,) = d.rejects("rjump")
    assert rej.final and rej.code == "bad_start" and "own telemetry" in rej.reason
    d.send("telemetry", "a", P.Telemetry("a", 1, 0, 0.0, A.start_state, A.start_state))
    d.request(A, index=1)
    assert d.rejects("a") == [] and "a" in d.nm.requests  # not `conflict`: the squat never counted
    # a start within the tolerance of the report is taken
    d = Driver(expect=1, registry=reg)
    d.send("telemetry", "a", P.Telemetry("a", 1, 0, 0.0, (A.start_state[0] + 0.05, *A.start_state[1:]),
                                         A.start_state))
    d.request(A, index=0)
    assert d.rejects("a") == [] and d.last_grant().uav_id == "a"
    # without any telemetry the NM cannot know: the start is taken as stated (the threat model says so)
    d = Driver(expect=2, registry=reg)
    d.request(squat, index=0)
    d.request(A, index=0)
    assert d.rejects("rjump") == [] and d.rejects("a")[0].code == "conflict"


def test_an_agent_reports_its_start_as_telemetry_before_each_request() -> None:
    import time

    from atm4d.common.wire.transport import InMemoryBus
    from conftest import Spy

    bus = InMemoryBus()
    spy = Spy(bus)
    nm = _FakeNm(bus)
    core, th, out = _agent(bus, A, request_retry_s=0.1)
    deadline = time.monotonic() + 5
    while len(spy.of(P.Request)) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    with spy.lock:
        seen = [type(m).__name__ for _, m in spy.msgs if type(m) in (P.Telemetry, P.Request)]
    assert seen[:4] == ["Telemetry", "Request", "Telemetry", "Request"]
    assert all(t.state == tuple(A.start_state) and t.step == 0 for t in spy.of(P.Telemetry, "a"))
    nm.commit(1, [_plan_of(A)])
    th.join(5)
    spy.close()
