"""Over real Zenoh: registered vehicles and the NM's order enforced against a UAV with its
own credentials (secure mode), agent processes that drop forged NM messages and commits for
another start, and the NM under a flood of fake requests."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from atm4d.common.params import Vehicle
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.process.contract import AGENT_SUMMARY, read_summary
from atm4d.common.registry import Registry
from atm4d.common.types import UavRequest
from atm4d.common.wire import protocol as P
from atm4d.common.wire.security import generate_credentials, read_auth_file
from atm4d.common.wire.signing import NmSigner, public_key_path
from atm4d.common.wire.zenoh_transport import ZenohTransport, free_port, loopback_endpoint, make_config
from atm4d.nm.core import NmConfig, NmCore
from conftest import PARAMS, REQS, SIGNER
from proclib import default_signals
from test_security import Client, run_agent, wait_for

pytest.importorskip("zenoh")

IDS = ("uav1", "uav2", "uav3")
U1, U2, U3 = (dataclasses.replace(r, uav_id=u) for r, u in zip(REQS, IDS))


def test_secure_nm_enforces_registered_vehicles_and_its_own_order(tmp_path: Path) -> None:
    """uav2 and uav3 hold their own valid credentials: uav2 declares a vehicle with huge limits and
    no noise, uav3 claims index 0 and a start 0.8 m from uav1's. Both are refused with a reason;
    the honest uav1 is planned first and admitted with the registered vehicle."""
    creds = generate_credentials(tmp_path / "secrets", IDS)
    ep = loopback_endpoint(free_port())
    router = ZenohTransport.open(make_config("router", [ep], extra=read_auth_file(creds.router_auth)),
                                 declared_publishers=False)
    reg = Registry.from_requests([U1, U2, U3], PARAMS.vehicle)
    nm = NmCore(router, NmConfig(PARAMS, expect=3, registry=reg, index_hint=False), signer=SIGNER)
    opened = []
    try:
        nm.start()
        u1 = ZenohTransport.open(make_config("client", connect=[ep], extra=read_auth_file(creds.for_user("uav1"))),
                                 retry_s=5.0, declared_publishers=False)
        opened.append(u1)
        results: dict = {}
        th = run_agent(u1, U1, 2, results)  # claims rank 2: the NM's rank (registry) is 0 anyway
        assert wait_for(lambda: "uav1" in nm.requests)
        r2 = Client(ep, read_auth_file(creds.for_user("uav2")))
        r3 = Client(ep, read_auth_file(creds.for_user("uav3")))
        opened += [r2, r3]
        r2.listen("atm4d/reject/uav2")
        r3.listen("atm4d/reject/uav3")
        time.sleep(0.3)
        greedy = Vehicle(u_max_n=1000.0, du_max_n=1000.0, v_max_m_s=1000.0, sigma_alpha_m_s2=(0.0, 0.0, 0.0))
        r2.t.publish("atm4d/req/uav2", P.encode(P.Request.from_uav_request(dataclasses.replace(U2, vehicle=greedy),
                                                                           1, index=0)))
        squat = UavRequest("uav3", (U1.start_state[0] - 0.8, *U1.start_state[1:]), (0.0, 0.0, 0.0))
        r3.t.publish("atm4d/req/uav3", P.encode(P.Request.from_uav_request(squat, 1, index=0)))
        th.join(60)
        assert nm.wait(10)
        (rej2,) = [m for m in r2.of(P.Reject, "uav2") if m.final]
        assert rej2.code == "bad_request" and "registered vehicle of uav2" in rej2.reason
        (rej3,) = [m for m in r3.of(P.Reject, "uav3") if m.final]
        assert rej3.code == "conflict" and "uav1, whose request arrived first" in rej3.reason
        assert results["uav1"].status == "admitted"
        run = nm.result()
        assert [o.request.uav_id for o in run.admitted] == ["uav1"]
        assert run.admitted[0].plan.vehicle == PARAMS.vehicle and nm.planning_order[0] == "uav1"
    finally:
        nm.stop()
        for c in opened:
            (c.t if isinstance(c, Client) else c).close()
        router.close()


def _agent_process(tmp_path: Path, ep: str, req: UavRequest, key: Path) -> subprocess.Popen:
    from atm4d.uav_agent.request_json import request_to_json

    params = tmp_path / "params.json"
    params.write_text(json.dumps(PARAMS.to_dict()))
    out = open(tmp_path / f"{req.uav_id}.out", "w")
    return subprocess.Popen([sys.executable, "-m", "atm4d.uav_agent.main", "--request", request_to_json(req),
                             "--params", str(params), "--connect", ep, "--nm-key", str(key), "--no-fly",
                             "--timeout", "60"], stdout=out, stderr=subprocess.STDOUT)


def test_an_agent_process_drops_forged_nm_messages_and_commits_for_another_start(tmp_path: Path) -> None:
    """A real agent process and the NM's router; an anonymous client forges an unsigned commit of
    the agent's own plan flown from 560 m away, a commit signed by an earlier run's key, and the NM
    itself (correct key) commits a plan for the agent's id that starts elsewhere (a squatter's).
    The agent flies none of them; it takes the honest commit that follows."""
    signer = NmSigner.generate()
    key = tmp_path / "nm.key"
    signer.save(key)
    ep = loopback_endpoint(free_port())
    router = ZenohTransport.open(make_config("router", [ep]))
    router.declare_token(P.KEY_NM_ALIVE)
    got: list = []
    router.subscribe("atm4d/req/*", lambda k, p: got.append(k))
    proc = _agent_process(tmp_path, ep, U1, public_key_path(key))
    forger = None
    try:
        assert wait_for(lambda: got, 30)
        forger = ZenohTransport.open(make_config("client", connect=[ep]), retry_s=5.0)
        far = UavRequest("uav1", (U1.start_state[0] + 540.0, *U1.start_state[1:]), U1.target_m)
        far_plan = dataclasses.replace(plan_distributed(U1, [], PARAMS).plans[0], start_state=far.start_state)
        forger.publish(P.KEY_COMMIT, P.encode(P.Commit(1, 1, "delta", (far_plan,), 1)))
        old = NmSigner.generate()  # an earlier run's NM
        honest = plan_distributed(U1, [], PARAMS).plans[0]
        forger.publish(P.KEY_COMMIT, old.sign(P.KEY_COMMIT, P.encode(P.Commit(1, 1, "delta", (honest,), 1))))
        squat = plan_distributed(UavRequest("uav1", (0.0, 0.0, 3.0, 0, 0, 0), U1.target_m), [], PARAMS).plans[0]
        router.publish(P.KEY_COMMIT, signer.sign(P.KEY_COMMIT, P.encode(P.Commit(2, 1, "delta", (squat,), 1))))
        time.sleep(1.0)
        assert proc.poll() is None  # none of them was taken
        router.publish(P.KEY_COMMIT, signer.sign(P.KEY_COMMIT, P.encode(P.Commit(3, 2, "full", (honest,), 1))))
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        if forger is not None:
            forger.close()
        router.close()
    s = read_summary(tmp_path / "uav1.out", AGENT_SUMMARY)
    assert s["status"] == "admitted" and s["version"] == 2
    assert s["messages"]["rejected"] == {"unsigned": 1, "bad_signature": 1, "wrong_start": 1}


def test_nm_under_a_flood_serves_honest_uavs_and_stops_within_2_s_of_sigterm(tmp_path: Path) -> None:
    """An NM process of the toy scenario (registry: its 4 UAVs; expecting 3) flooded with 10 000
    fake requests/s: the honest uav1 and uav2 are admitted as usual, every fake request is counted
    and dropped, and SIGTERM mid-flood (the NM still waits for its third UAV) ends the NM within 2 s with the plan
    file of what was committed."""
    from atm4d.swarm.flood import Flooder

    ep = loopback_endpoint(free_port())
    key = tmp_path / "nm.key"
    out_file, summary = tmp_path / "plans.json", tmp_path / "nm_summary.json"
    nm = subprocess.Popen([sys.executable, "-m", "atm4d.nm.main", "--scenario", "toy_6_2", "--expect", "3", "--collect-timeout", "2",
                           "--listen", ep, "--signing-key", str(key), "--out", str(out_file), "--summary",
                           str(summary), "--ready-file", str(tmp_path / "ready.json")],
                          stdout=open(tmp_path / "nm.out", "w"), stderr=open(tmp_path / "nm.log", "w"),
                          preexec_fn=default_signals)
    flood = None
    agent = agent2 = None
    try:
        assert wait_for(lambda: (tmp_path / "ready.json").exists(), 30)
        flood = Flooder(ep, rate_hz=10_000, duration_s=30.0).start()
        time.sleep(2.0)
        from atm4d.scenarios.loader import load_scenario

        t_agent = time.monotonic()
        toy = load_scenario("toy_6_2").requests
        agent = _agent_process(tmp_path, ep, toy[0], public_key_path(key))
        agent2 = _agent_process(tmp_path, ep, toy[1], public_key_path(key))
        assert agent.wait(40) == 0 and agent2.wait(40) == 0
        honest_s = time.monotonic() - t_agent
        time.sleep(0.5)
        t_term = time.monotonic()
        nm.send_signal(signal.SIGTERM)
        rc = nm.wait(10)
        stop_s = time.monotonic() - t_term
    finally:
        for p in (nm, agent, agent2):
            if p is not None and p.poll() is None:
                p.kill()
        if flood is not None:
            flood.stop()
            flood.join(10)
    assert rc == 143 and stop_s < 2.0, (rc, stop_s)
    s = json.loads(summary.read_text())
    assert s["admitted"] == 2 and s["requests"] == 2  # the fake ids hold no state
    assert s["intake"]["unregistered"] >= 0.9 * flood.stats.sent - 20_000, (s["intake"], flood.stats.as_dict())
    assert flood.stats.rate_hz > 5_000
    plans = json.loads(out_file.read_text())
    assert sorted(u["id"] for u in plans["uavs"]) == ["uav1", "uav2"]
    print(f"honest uav1 and uav2 admitted in {honest_s:.2f} s under {flood.stats.rate_hz:.0f} fake requests/s; "
          f"NM stopped {stop_s:.2f} s after SIGTERM; peak RSS {s['peak_rss_mib']:.0f} MiB; intake {s['intake']}")


def test_secure_nm_process_over_tls_refuses_a_uavs_own_false_claims(tmp_path: Path) -> None:
    """The same attacks on real processes: an `atm4d nm` router with credentials, ACL and TLS, the
    honest uav1 as an `atm4d agent` process, and clients holding uav2's and uav3's own credentials
    (over TLS). uav2 declares another vehicle, uav3 claims index 0 and squats next to uav1's
    start: both are refused with their reasons, uav1 is admitted, and the plan file passes
    `atm4d validate --scenario toy_6_2`."""
    from atm4d.common.wire.tls import tls_endpoint
    from atm4d.scenarios.loader import load_scenario
    from atm4d.uav_agent.request_json import request_to_json

    toy = load_scenario("toy_6_2")
    creds = generate_credentials(tmp_path / "secrets", [r.uav_id for r in toy.requests], tls=True)
    port = free_port()
    listen, connect = f"tls/127.0.0.1:{port}", tls_endpoint(f"tcp/127.0.0.1:{port}", client=True)
    key = tmp_path / "nm.key"
    plans = tmp_path / "plans.json"
    nm = subprocess.Popen([sys.executable, "-m", "atm4d.nm.main", "--scenario", "toy_6_2", "--expect", "3",
                           "--listen", listen, "--auth-file", str(creds.router_auth), "--signing-key", str(key),
                           "--out", str(plans), "--ready-file", str(tmp_path / "ready.json"), "--linger", "5"],
                          stdout=open(tmp_path / "nm.out", "w"), stderr=open(tmp_path / "nm.log", "w"))
    agent = None
    opened = []
    try:
        assert wait_for(lambda: (tmp_path / "ready.json").exists(), 30)
        agent = subprocess.Popen([sys.executable, "-m", "atm4d.uav_agent.main", "--request",
                                  request_to_json(toy.requests[0]), "--index", "2", "--connect", connect,
                                  "--auth-file", str(creds.for_user("uav1")), "--nm-key", str(public_key_path(key)),
                                  "--no-fly", "--timeout", "60"], stdout=open(tmp_path / "uav1.out", "w"),
                                 stderr=open(tmp_path / "uav1.log", "w"))
        r2 = Client(connect, read_auth_file(creds.for_user("uav2")))
        r3 = Client(connect, read_auth_file(creds.for_user("uav3")))
        opened += [r2, r3]
        r2.listen("atm4d/reject/uav2")
        r3.listen("atm4d/reject/uav3")
        with pytest.raises(ConnectionError):  # TLS only: a plain-tcp client gets nowhere
            ZenohTransport.open(make_config("client", connect=[f"tcp/127.0.0.1:{port}"],
                                            extra=read_auth_file(creds.for_user("uav2"))), retry_s=0.0)
        time.sleep(2.5)  # uav1's request first (its agent process has started by then)
        greedy = Vehicle(u_max_n=1000.0, du_max_n=1000.0, v_max_m_s=1000.0, sigma_alpha_m_s2=(0.0, 0.0, 0.0))
        u2 = dataclasses.replace(toy.requests[1], vehicle=greedy)
        r2.t.publish("atm4d/req/uav2", P.encode(P.Request.from_uav_request(u2, 1, index=0)))
        s1 = toy.requests[0].start_state
        squat = UavRequest("uav3", (s1[0] - 0.8, *s1[1:]), (0.0, 0.0, 0.0))
        r3.t.publish("atm4d/req/uav3", P.encode(P.Request.from_uav_request(squat, 1, index=0)))
        assert agent.wait(60) == 0
        assert nm.wait(30) == 0
    finally:
        for p in (nm, agent):
            if p is not None and p.poll() is None:
                p.kill()
        for c in opened:
            c.t.close()
    (rej2,) = [m for m in r2.of(P.Reject, "uav2") if m.final]
    assert rej2.code == "bad_request" and "registered vehicle of uav2" in rej2.reason
    (rej3,) = [m for m in r3.of(P.Reject, "uav3") if m.final]
    assert rej3.code == "conflict" and "uav1, whose request arrived first" in rej3.reason
    assert read_summary(tmp_path / "uav1.out", AGENT_SUMMARY)["status"] == "admitted"
    v = subprocess.run([sys.executable, "-m", "atm4d.cli", "validate", "--scenario", "toy_6_2", str(plans)],
                       capture_output=True, text=True, timeout=60)
    assert v.returncode == 0, v.stdout + v.stderr
