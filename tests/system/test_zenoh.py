"""Real Zenoh on loopback, in-process: the transport binding, config safety, NM + agent over it."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time

import pytest

from atm4d.common.wire import protocol as P
from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.types import SolveStatus, UavRequest
from conftest import NM_KEY, SIGNER, wait_for
from atm4d.common.wire.zenoh_transport import (
    ZenohTransport,
    add_connection_args,
    check_endpoint,
    config_from_args,
    free_port,
    loopback_endpoint,
    make_config,
)

zenoh = pytest.importorskip("zenoh")


@pytest.fixture
def pair():
    """A router session and a client session connected to it over 127.0.0.1."""
    ep = loopback_endpoint(free_port())
    router = ZenohTransport.open(make_config("router", [ep]))
    try:
        client = ZenohTransport.open(make_config("client", connect=[ep]), retry_s=5.0)
    except BaseException:
        router.close()
        raise
    try:
        yield router, client
    finally:
        client.close()
        router.close()


def test_pub_sub_and_liveliness(pair) -> None:
    router, client = pair
    got: list[tuple[str, bytes]] = []
    live: list[tuple[str, bool]] = []
    router.subscribe("atm4d/req/*", lambda k, p: got.append((k, p)))
    router.subscribe_liveliness("atm4d/alive/*", lambda k, a: live.append((k, a)))
    back: list[bytes] = []
    client.subscribe("atm4d/grant/uav1", lambda k, p: back.append(p))
    tok = client.declare_token("atm4d/alive/uav1")
    assert wait_for(lambda: ("atm4d/alive/uav1", True) in live)
    payload = P.encode(P.Request("uav1", 1, (1, 2, 3, 0, 0, 0), (0, 0, 0)))
    assert wait_for(lambda: (client.publish("atm4d/req/uav1", payload) or True) and bool(got), 5)
    assert got[0] == ("atm4d/req/uav1", payload) and P.decode(got[0][1]).uav_id == "uav1"
    client.publish("atm4d/req/other/deeper", b"x")  # does not match atm4d/req/*
    assert wait_for(lambda: (router.publish("atm4d/grant/uav1", b"g") or True) and bool(back), 5)
    tok.undeclare()
    assert wait_for(lambda: ("atm4d/alive/uav1", False) in live)
    assert all(k == "atm4d/req/uav1" for k, _ in got)


def test_liveliness_history_and_session_close(pair) -> None:
    router, client = pair
    client.declare_token("atm4d/alive/uav9")
    time.sleep(0.2)
    live: list[tuple[str, bool]] = []
    router.subscribe_liveliness("atm4d/alive/**", lambda k, a: live.append((k, a)), history=True)
    assert wait_for(lambda: ("atm4d/alive/uav9", True) in live)  # a token that existed before
    client.close()  # a closed (or dead) session drops its tokens
    assert wait_for(lambda: ("atm4d/alive/uav9", False) in live)
    client.close()  # idempotent
    with pytest.raises(Exception):
        client.publish("atm4d/req/uav9", b"x")


def test_config_is_loopback_only() -> None:
    # every address below is an input to the pure validator check_endpoint, which opens nothing:
    # the wildcard and remote ones must be refused (or, 192.0.2.10, a documentation-only address,
    # accepted as a string only with --allow-remote); the configs made at the end are read back
    # to listen on 127.0.0.1 only, with multicast scouting off
    for bad in ("tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/:7447", "udp/127.0.0.1:7447", "tcp/127.0.0.1",
                "tcp/127.0.0.1:0", "tcp/127.0.0.1:70000"):
        with pytest.raises(ConfigError):
            check_endpoint(bad)
    with pytest.raises(ConfigError, match="allow-remote"):
        check_endpoint("tcp/192.0.2.10:7447")
    assert check_endpoint("tcp/192.0.2.10:7447", allow_remote=True) == "tcp/192.0.2.10:7447"
    with pytest.raises(ConfigError, match="wildcard"):
        check_endpoint("tcp/0.0.0.0:7447", allow_remote=True)
    with pytest.raises(ConfigError, match="needs at least one"):
        make_config("client")
    with pytest.raises(ConfigError):
        make_config("warp")
    for lease in (0, -5, 3_600_001, 1.5):  # (0 was passed on to Zenoh as it was)
        with pytest.raises(ConfigError, match="--lease-ms must be an int"):
            make_config("router", ["tcp/127.0.0.1:7447"], lease_ms=lease)
    cfg = make_config("router", ["tcp/127.0.0.1:7447"])
    # read the settings back (the old substring check passed on any "false" in the config)
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    cfg = make_config("client", connect=["tcp/127.0.0.1:7447"])
    assert cfg.get_json("scouting/multicast/enabled") == "false"

    p = argparse.ArgumentParser()
    add_connection_args(p, role="nm")
    args = p.parse_args([])
    assert args.zenoh_mode == "router" and args.listen == []
    cfg = config_from_args(args, role="nm")  # defaults to tcp/127.0.0.1:7447, never all-interface
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert cfg.get_json("scouting/multicast/enabled") == "false"
    p = argparse.ArgumentParser()
    add_connection_args(p, role="agent")
    config_from_args(p.parse_args([]), role="agent")
    with pytest.raises(ConfigError):
        config_from_args(p.parse_args(["--connect", "tcp/10.1.2.3:7447"]), role="agent")


def test_client_without_router_fails_fast() -> None:
    t0 = time.monotonic()
    with pytest.raises(ConnectionError):
        ZenohTransport.open(make_config("client", connect=[loopback_endpoint(free_port())]), retry_s=0.5)
    assert time.monotonic() - t0 < 10


def test_nm_and_agent_over_zenoh(pair) -> None:
    """The same state machines as the in-memory tests, over a real router/client pair."""
    from atm4d.common.planning.planner import plan_distributed
    from atm4d.nm.core import NmConfig, NmCore
    from atm4d.uav_agent.core import AgentCore

    router, client = pair
    params = Params().replace(airspace={"edge_m": 40.0})
    req = UavRequest("a", (20, -14, -14, 0, 0, 0), (-20, -14, -14))
    nm = NmCore(router, NmConfig(params, expect=1), signer=SIGNER)
    telemetry: list[P.Telemetry] = []
    router.subscribe("atm4d/telemetry/*", lambda k, p: telemetry.append(P.decode(p)))
    try:
        nm.start()
        res = AgentCore(client, req, index=0, params=params, nm_key=NM_KEY).run(timeout_s=60)
        assert nm.wait(10)
        assert res.status == "flown" and res.exit_code == 0 and res.solves == 1
        run = nm.result()
        assert run.outcomes[0].admitted
        ref = plan_distributed(req, [], params)
        assert run.outcomes[0].plan.arrival_step == ref.plans[0].arrival_step
        # the position report before the request (the NM's start check), then the flight
        assert wait_for(lambda: len(telemetry) == params.planning.horizon_steps + 2)
        assert telemetry[0].state == tuple(float(x) for x in req.start_state) and telemetry[1].step == 0
        assert telemetry[-1].done and nm.stats.counters.dropped == {}
    finally:
        nm.stop()


def test_process_with_subscriptions_exits_promptly() -> None:
    """A process with callback subscribers and liveliness would hang at exit without close()."""
    code = (
        "from atm4d.common.wire.zenoh_transport import *\n"
        "ep = loopback_endpoint(free_port())\n"
        "t = ZenohTransport.open(make_config('router', [ep]))\n"
        "try:\n"
        "    t.subscribe('atm4d/**', lambda k, p: None)\n"
        "    t.subscribe_liveliness('atm4d/alive/*', lambda k, a: None)\n"
        "    t.declare_token('atm4d/alive/x')\n"
        "    t.publish('atm4d/req/x', b'1')\n"
        "finally:\n"
        "    t.close()\n"
        "print('bye')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0 and out.stdout.strip() == "bye"


def test_callbacks_are_not_stalled_by_a_solve(pair) -> None:
    """A SCIP solve (optimizeNogil in the planner) in a worker thread leaves callbacks running:
    no telemetry message waits anywhere near as long as the solve takes (a solve holding the GIL
    would delay some message by about its whole length). Relative, so a loaded machine that
    slows both does not fail it. The `fast` formulation: SCIP's MIQCP solves alone, the solves
    this is about (the default one adds Python work between them, such as its local NLP)."""
    from atm4d.common.choices import PlanChoice
    from atm4d.common.planning.planner import plan_distributed
    from atm4d.scenarios.loader import load_scenario

    router, client = pair
    sc = load_scenario("paper_6_1", seed=19)  # uav2 against uav1: a solve of about a second
    params = sc.params
    miqcp = PlanChoice(formulation="fast")
    first = plan_distributed(sc.requests[0], [], params, choice=miqcp)
    assert first.status is SolveStatus.OPTIMAL
    stamps: list[float] = []
    router.subscribe("atm4d/telemetry/x", lambda k, p: stamps.append(time.monotonic()))
    done = threading.Event()
    solve_s: list[float] = []

    def solve() -> None:
        try:
            res = plan_distributed(sc.requests[1], [first.plans[0]], params, choice=miqcp)
            solve_s.append(res.solve_time_s)
        finally:
            done.set()

    th = threading.Thread(target=solve)
    th.start()
    sent = []
    while not done.is_set() and len(sent) < 2000:
        sent.append(time.monotonic())
        client.publish("atm4d/telemetry/x", b"t")
        time.sleep(0.005)
    th.join(60)
    assert solve_s and solve_s[0] >= 0.3, solve_s  # long enough for a stall to show
    assert wait_for(lambda: len(stamps) >= len(sent), 5)
    lags = [r - s for s, r in zip(sent, stamps)]
    assert max(lags) < 0.25 * solve_s[0], (max(lags), solve_s[0])
