"""Rogue agents over real Zenoh, and ``--secure``: authentication and per-UAV access control."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from atm4d.common.wire import protocol as P
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.wire.security import access_control, generate_credentials, read_auth_file
from atm4d.common.types import SolveResult, SolveStatus, UavPlan, UavRequest
from atm4d.common.validator import validate_run
from atm4d.common.wire.zenoh_transport import ZenohTransport, free_port, loopback_endpoint, make_config
from atm4d.nm.core import NmConfig, NmCore
from conftest import PARAMS, REQS, shifted, NM_KEY, SIGNER, wait_for
from atm4d.uav_agent.core import AgentCore

zenoh = pytest.importorskip("zenoh")


class Client:
    """A raw Zenoh client that records what it receives."""

    def __init__(self, ep: str, extra=None) -> None:
        self.t = ZenohTransport.open(make_config("client", connect=[ep], extra=extra), retry_s=5.0,
                                     declared_publishers=extra is None)
        self.got: list[tuple[str, object]] = []
        self.lock = threading.Lock()

    def listen(self, keyexpr: str) -> None:
        self.t.subscribe(keyexpr, self._on)

    def _on(self, key: str, payload: bytes) -> None:
        try:
            m = P.decode(payload)
        except Exception:
            m = payload
        with self.lock:
            self.got.append((key, m))

    def of(self, cls, uav_id=None) -> list:
        with self.lock:
            return [m for _, m in self.got if isinstance(m, cls) and (uav_id is None or getattr(m, "uav_id", "") == uav_id)]


def run_agent(transport, req, index, results) -> threading.Thread:
    core = AgentCore(transport, req, index=index, params=PARAMS, fly=False, request_retry_s=0.5, nm_key=NM_KEY)
    th = threading.Thread(target=lambda: results.__setitem__(req.uav_id, core.run(60)), daemon=True)
    th.start()
    return th


def test_rogue_agents_over_zenoh_are_refused_and_the_others_unaffected() -> None:
    a, b = REQS[0], REQS[1]
    ra = a.start_state
    r1 = UavRequest("r1", (ra[0], ra[1] + 3, ra[2], 0, 0, 0), (a.target_m[0], a.target_m[1] + 3, a.target_m[2]))
    r2 = UavRequest("r2", (20, 14, 14, 0, 0, 0), (-20, 14, 14))
    res_a = plan_distributed(a, [], PARAMS)
    unsafe = shifted(res_a, r1, 3.0)  # every single-plan check passes; 3 m from a's committed plan
    p = shifted(plan_distributed(r2, [res_a.plans[0]], PARAMS), r2, 0.0).plans[0]
    moved = p.mean_states.copy()
    moved[:, 1] -= 1.0
    wrong_start = SolveResult(SolveStatus.OPTIMAL, plans=(UavPlan("r2", p.vehicle, (20, 13, 14, 0, 0, 0), r2.target_m,
                                                                  p.controls_n, moved, p.radii_m, p.arrival_step),))
    ep = loopback_endpoint(free_port())
    router = ZenohTransport.open(make_config("router", [ep]))
    nm = NmCore(router, NmConfig(PARAMS, expect=4), signer=SIGNER)
    clients = []
    try:
        nm.start()
        rogue = Client(ep)
        clients.append(rogue)
        rogue.listen("atm4d/**")
        results: dict = {}
        ths = []
        for req, idx in ((a, 0), (b, 3)):
            c = ZenohTransport.open(make_config("client", connect=[ep]), retry_s=5.0)
            clients.append(c)
            ths.append(run_agent(c, req, idx, results))
        for r, idx in ((r1, 1), (r2, 2)):
            rogue.t.declare_token(f"atm4d/alive/{r.uav_id}")
            rogue.t.publish(f"atm4d/req/{r.uav_id}", P.encode(P.Request.from_uav_request(r, 100 + idx, index=idx)))
        # out of turn: r1 submits for turn 1 (a's) -> refused, not final
        assert wait_for(lambda: any(g.uav_id == "a" for g in rogue.of(P.Grant)))
        rogue.t.publish("atm4d/plan/r1", P.encode(P.submission_from_result("r1", 201, 1, 0, unsafe)))
        # under another UAV's id: body "a" on r2's key -> refused (wrong_id), nothing committed for a
        rogue.t.publish("atm4d/plan/r2", P.encode(P.submission_from_result("a", 202, 1, 0, res_a)))
        assert wait_for(lambda: len(rogue.of(P.Reject, "r1")) >= 1 and len(rogue.of(P.Reject, "r2")) >= 1)
        assert [(j.code, j.final) for j in rogue.of(P.Reject, "r1")][:1] == [("out_of_turn", False)]
        assert [(j.code, j.final) for j in rogue.of(P.Reject, "r2")][:1] == [("wrong_id", False)]
        # r1's turn: a plan that violates separation with a -> final "unsafe"
        assert wait_for(lambda: any(g.uav_id == "r1" for g in rogue.of(P.Grant)), 30)
        g = next(g for g in rogue.of(P.Grant) if g.uav_id == "r1")
        assert [p.uav_id for p in g.committed] == ["a"]
        rogue.t.publish("atm4d/plan/r1", P.encode(P.submission_from_result("r1", 203, g.turn, g.version, unsafe)))
        # r2's turn: a plan that does not start from r2's requested state -> final "invalid_plan"
        assert wait_for(lambda: any(g.uav_id == "r2" for g in rogue.of(P.Grant)), 30)
        g = next(g for g in rogue.of(P.Grant) if g.uav_id == "r2")
        rogue.t.publish("atm4d/plan/r2", P.encode(P.submission_from_result("r2", 204, g.turn, g.version, wrong_start)))
        for th in ths:
            th.join(90)
        assert nm.wait(10)
        final = {u: [j for j in rogue.of(P.Reject, u) if j.final] for u in ("r1", "r2")}
        assert final["r1"][0].code == "unsafe" and "separation" in final["r1"][0].reason
        assert final["r2"][0].code == "invalid_plan" and "start" in final["r2"][0].reason
        run = nm.result()
        assert [o.request.uav_id for o in run.admitted] == ["a", "b"] and validate_run(run) == []
        assert results["a"].status == "admitted" and results["b"].status == "admitted"
        # b planned against a only: the rogues changed nothing for the others
        gb = next(g for g in rogue.of(P.Grant) if g.uav_id == "b")
        assert [p.uav_id for p in gb.committed] == ["a"]
        ref_b = plan_distributed(b, [run.outcomes[0].plan], PARAMS).plans[0]
        out_b = {o.request.uav_id: o for o in run.outcomes}["b"].plan
        np.testing.assert_allclose(out_b.mean_states, ref_b.mean_states, atol=1e-6)
        assert nm.stats.refusals_by_code.get("out_of_turn", 0) >= 1 and nm.stats.refusals_by_code.get("wrong_id", 0) >= 1
    finally:
        nm.stop()
        for c in clients:
            (c.t if isinstance(c, Client) else c).close()
        router.close()


def test_acl_covers_exactly_the_agents_keys() -> None:
    acl = access_control(["uav1", "uav2"])
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["uav1_out"]["key_exprs"] == ["atm4d/req/uav1", "atm4d/plan/uav1", "atm4d/telemetry/uav1",
                                              "atm4d/sync/uav1"]
    assert all("atm4d/commit" not in r["key_exprs"] for r in acl["rules"] if r["id"].startswith("uav")
               and "put" in r["messages"] and r["flows"] == ["ingress"])
    assert acl["default_permission"] == "deny"
    with pytest.raises(Exception):
        access_control(["nm"])


def test_secure_router_refuses_strangers_and_forgeries(tmp_path: Path) -> None:
    """Auth + ACL on a real router running the NM: an unauthenticated client, a wrong password and
    an unknown user are refused; uav2 cannot publish uav1's plan, a grant, a commit or uav1's
    token; the honest uav1 is planned and committed as usual."""
    creds = generate_credentials(tmp_path / "secrets", ["uav1", "uav2"])
    assert (tmp_path / "secrets").stat().st_mode & 0o077 == 0
    assert all(p.stat().st_mode & 0o077 == 0 for p in (tmp_path / "secrets").iterdir())
    ep = loopback_endpoint(free_port())
    router = ZenohTransport.open(make_config("router", [ep], extra=read_auth_file(creds.router_auth)),
                                 declared_publishers=False)
    nm = NmCore(router, NmConfig(PARAMS, expect=1), signer=SIGNER)
    opened = []
    try:
        nm.start()
        for extra in (None, {"transport/auth/usrpwd": {"user": "uav1", "password": "wrong"}},
                      {"transport/auth/usrpwd": {"user": "mallory", "password": "x"}}):
            with pytest.raises(ConnectionError):
                ZenohTransport.open(make_config("client", connect=[ep], extra=extra), retry_s=0.0)
        u1 = ZenohTransport.open(make_config("client", connect=[ep], extra=read_auth_file(creds.for_user("uav1"))),
                                 retry_s=5.0, declared_publishers=False)
        opened.append(u1)
        rogue = Client(ep, read_auth_file(creds.for_user("uav2")))
        opened.append(rogue)
        rogue.listen("atm4d/grant/*")  # another UAV's grants are not delivered to it
        rogue.listen("atm4d/plan/*")
        observer = Client(ep, read_auth_file(creds.for_user("observer")))
        opened.append(observer)
        observer.listen("atm4d/**")
        req = UavRequest("uav1", REQS[0].start_state, REQS[0].target_m)
        res_a = plan_distributed(req, [], PARAMS)
        forged_plan = P.encode(P.submission_from_result("uav1", 900, 1, 0, shifted(res_a, req, 5.0)))
        forged_commit = P.encode(P.Commit(901, 1, "delta", (shifted(res_a, req, 5.0).plans[0],), 1))
        forged_grant = P.encode(P.Grant("uav1", 902, 7, 0, (), 5.0, PARAMS))
        rogue.t.declare_token("atm4d/alive/uav1")
        for _ in range(3):
            rogue.t.publish("atm4d/plan/uav1", forged_plan)
            rogue.t.publish("atm4d/commit", forged_commit)
            rogue.t.publish("atm4d/grant/uav1", forged_grant)
            rogue.t.publish("atm4d/req/uav1", P.encode(P.Request("uav1", 903, (0, 0, 0, 0, 0, 0), (1, 1, 1))))
        time.sleep(0.5)
        assert nm.requests == {} and nm.stats.counters.received == {} and "uav1" not in nm.alive
        results: dict = {}
        th = run_agent(u1, req, 0, results)
        th.join(60)
        assert nm.wait(10)
        assert results["uav1"].status == "admitted"
        run = nm.result()
        np.testing.assert_array_equal(run.outcomes[0].plan.controls_n, results["uav1"].plan.controls_n)
        np.testing.assert_allclose(run.outcomes[0].plan.mean_states, res_a.plans[0].mean_states, atol=1e-6)
        # (and the agent's one position report before its request: the NM checks the start against it)
        assert nm.stats.counters.received == {"telemetry": 1, "request": 1, "submission": 1}
        assert nm.stats.refusals == 0
        # no snooping either (a session sees its own publications locally: the forgeries, seq 900/902)
        assert all(g.seq == 902 for g in rogue.of(P.Grant)) and all(s.seq == 900 for s in rogue.of(P.Submission))
        # the observer saw the honest exchange and none of the forgeries (the NM is done once the
        # commit is on its journal; the broadcast may still be on its way to the observer)
        assert wait_for(lambda: len(observer.of(P.Commit)) >= 1)
        time.sleep(0.3)  # a forged commit, had it been let through, would have come long before
        assert [m.seq for m in observer.of(P.Commit)] != [901] and len(observer.of(P.Commit)) == 1
        assert all(g.seq != 902 for g in observer.of(P.Grant)) and len(observer.of(P.Grant)) >= 1
        assert all(s.seq != 900 for s in observer.of(P.Submission))
        # telemetry on uav2's own key whose body says uav1: dropped and counted, never uav1's position
        far = (10.0, 10.0, 10.0, 0.0, 0.0, 0.0)
        rogue.t.publish("atm4d/telemetry/uav2", P.encode(P.Telemetry("uav1", 904, 0, 0.0, far, far)))
        assert wait_for(lambda: nm.stats.counters.dropped.get("wrong_id", 0) == 1)
        assert nm.stats.counters.rejected.get("wrong_id") == 1
        assert nm.positions.latest["uav1"] == tuple(req.start_state) and "uav2" not in nm.positions.latest
    finally:
        nm.stop()
        for c in opened:
            (c.t if isinstance(c, Client) else c).close()
        router.close()


@pytest.mark.slow
def test_secure_swarm_cli(tmp_path: Path) -> None:
    from atm4d.scenarios.loader import load_scenario

    sc = load_scenario("toy_6_2")
    toml = Path(str(sc.source)).read_text()
    two = toml.split("[[uav]]")
    (tmp_path / "toy2.toml").write_text("[[uav]]".join(two[:3]))  # the first two UAVs
    summary = tmp_path / "s.json"
    out = subprocess.run([sys.executable, "-m", "atm4d.cli", "swarm", str(tmp_path / "toy2.toml"), "--secure",
                          "--out", str(tmp_path / "p.json"), "--summary-json", str(summary), "--timeout", "120",
                          "--workdir", str(tmp_path / "wd")],
                         capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "secure: user/password authentication" in out.stdout
    s = json.loads(summary.read_text())
    assert s["secure"] and s["admitted"] == ["uav1", "uav2"]
    assert s["messages"]["dropped"] == {}
    for pid_cmd in (tmp_path / "wd").glob("agent_*.log"):
        assert "password" not in pid_cmd.read_text()
    v = subprocess.run([sys.executable, "-m", "atm4d.cli", "validate", str(tmp_path / "p.json")],
                       capture_output=True, text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
