"""Bad input on a live swarm: >= 10 000 random and mutated messages to each NM and agent endpoint,
over Zenoh, while the NM and agent processes plan and fly the scenario."""

from __future__ import annotations

import dataclasses
import random
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from atm4d.common.wire import protocol as P
from atm4d.common.planning.run import run_scenario
from atm4d.common.validator import validate_run
from atm4d.common.wire.zenoh_transport import ZenohTransport, free_port, loopback_endpoint, make_config
from fuzzlib import agent_refuses, corpus, messages_for, nm_refuses
from atm4d.swarm import run_swarm
from atm4d.scenarios.loader import load_scenario
from conftest import no_leftovers

pytestmark = pytest.mark.slow

N_PER_ENDPOINT = 10_000
SC = load_scenario("toy_6_2")
SC2 = dataclasses.replace(SC, requests=SC.requests[:2])


def test_fuzzed_live_swarm_keeps_serving_and_finishes_correctly(tmp_path: Path) -> None:
    ids = [r.uav_id for r in SC2.requests]
    ep = loopback_endpoint(free_port())
    wd = tmp_path / "wd"
    out: dict = {}
    # flights of 20 steps x 1.5 s keep the agents alive while they are fuzzed
    th = threading.Thread(target=lambda: out.update(res=run_swarm(
        SC2, listen=[ep], time_scale=1.5, secure=False, timeout_s=150, workdir=wd, out=tmp_path / "plans.json")), daemon=True)
    th.start()
    rng = random.Random(20240601)
    seeds = corpus(ids[0]) + corpus(ids[1]) + corpus("fz1")
    nm_eps = {ch: [f"atm4d/{ch}/{u}" for u in ids + ["fz1", "x" * 65]] for ch in ("req", "sync")}
    # a malformed submission on the key of the UAV holding the turn ends that turn at once
    # (tests/test_trust.py), so the NM's plan keys are fuzzed under ids that hold no turn
    nm_eps["plan"] = [f"atm4d/plan/{u}" for u in ["fz1", "fz2", "x" * 65]]
    agent_eps = {(u, ch): [f"atm4d/{ch}/{u}"] for u in ids for ch in ("grant", "ack", "reject")}
    batches: list[tuple[str, list[tuple[str, bytes]]]] = []
    skipped = 0
    for (u, ch), keys in agent_eps.items():
        msgs, s = messages_for(keys, lambda k, p, u=u: agent_refuses(u, k, p), N_PER_ENDPOINT, rng, seeds)
        batches.append((f"{ch}/{u}", msgs))
        skipped += s
    msgs, s = messages_for(["atm4d/commit"], lambda k, p: all(agent_refuses(u, k, p) for u in ids),
                           N_PER_ENDPOINT, rng, seeds)
    batches.append(("commit", msgs))
    skipped += s
    for ch, keys in nm_eps.items():
        msgs, s = messages_for(keys, nm_refuses, N_PER_ENDPOINT, rng, seeds)
        batches.append((ch, msgs))
        skipped += s
    kinds = Counter()
    for _, msgs in batches:
        for _, p in msgs[:2000]:
            try:
                P.unpack(p)
                kinds["unpackable"] += 1
            except Exception as exc:
                kinds[P.classify_rejection(exc)] += 1
    assert len(kinds) >= 3  # not all of one kind

    fuzzer = None
    telemetry: list[tuple[float, str]] = []
    live: set[str] = set()
    try:
        fuzzer = ZenohTransport.open(make_config("client", connect=[ep]), retry_s=30)
        fuzzer.subscribe_liveliness("atm4d/alive/*", lambda k, a: live.add(k.rsplit("/", 1)[1]) if a else None)
        fuzzer.subscribe("atm4d/telemetry/*", lambda k, p: telemetry.append((time.monotonic(), P.decode(p))))
        t0 = time.monotonic()
        while not set(ids) <= live and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        assert set(ids) <= live, live
        t_fuzz = time.monotonic()
        sent = Counter()
        for name, msgs in batches:  # agent endpoints first: the NM outlives the agents
            for key, payload in msgs:
                fuzzer.publish(key, payload)
            sent[name] = len(msgs)
        fuzz_s = time.monotonic() - t_fuzz
        th.join(200)
        assert not th.is_alive()
    finally:
        if fuzzer is not None:
            fuzzer.close()
    res = out["res"]
    assert res.ok, "\n".join(res.summary_lines())

    # every message was refused, counted and classified; the processes kept going
    nm_msgs = res.nm_summary["messages"]
    decoded_refused = sum(nm_msgs["dropped"].get(k, 0) for k in ("malformed", "wrong_id", "sync_rate"))
    # a burst this fast meets the NM's intake first: unregistered ids are dropped before
    # decoding, a registered id's burst beyond its token bucket is dropped as rate_limit; what the
    # buckets let through is decoded and refused by class
    intake = res.nm_summary["intake"]
    nm_refused = decoded_refused + sum(intake.values())
    # (Zenoh may drop a sample of a 100 000-message burst under congestion: seen once, 1 of 30 000)
    assert nm_refused >= 0.999 * 3 * N_PER_ENDPOINT, (nm_msgs, intake)
    assert intake.get("unregistered", 0) >= N_PER_ENDPOINT and intake.get("rate_limit", 0) > 0, intake
    assert sum(nm_msgs["rejected"].values()) == decoded_refused and len(nm_msgs["rejected"]) >= 3
    assert all(n >= N_PER_ENDPOINT for n in sent.values()), sent
    for a in res.agents:
        # an agent that has flown and exited misses the tail of its burst (seen: 96 of 40 000
        # under load), so ask for 95 % of it counted, not all
        assert a.messages["dropped"]["malformed"] >= 0.95 * 4 * N_PER_ENDPOINT, (a.uav_id, a.messages)
        assert sum(a.messages["rejected"].values()) >= 0.95 * 4 * N_PER_ENDPOINT
        assert a.status == "flown" and a.returncode == 0
    nm_log = (wd / "nm.log").read_text() if (wd / "nm.log").exists() else ""
    assert nm_log == "" or "rejections so far" in nm_log or "refused a message" in nm_log

    # the scenario finished exactly as without the fuzzer, and the plan file validates
    ref = run_scenario(SC2.requests, SC2.params, mode="distributed")
    run = res.run
    assert validate_run(run) == []
    assert [o.request.uav_id for o in run.admitted] == [o.request.uav_id for o in ref.admitted] == ids
    for a, b in zip(run.outcomes, ref.outcomes):
        np.testing.assert_allclose(a.plan.mean_states, b.plan.mean_states, atol=1e-6)
    # valid traffic kept flowing: from the first step the fuzzer's client saw, every telemetry step of
    # both flights reached it, in order, during and after the fuzzing
    t = SC2.params.planning.horizon_steps
    for u in ids:
        steps = [m.step for _, m in telemetry if m.uav_id == u]
        assert steps and steps == list(range(steps[0], t + 1)), steps
    during = [m for ts, m in telemetry if t_fuzz <= ts <= t_fuzz + fuzz_s]
    assert during or fuzz_s < 1.5  # flights (1.5 s a step) went on while the fuzz was being sent
    no_leftovers([res.nm_pid] + [a.pid for a in res.agents], str(wd))
    print(f"fuzz: {sum(sent.values())} messages in {fuzz_s:.1f} s to {len(sent)} endpoints "
          f"({skipped} accepted candidates skipped); NM refused {nm_refused} {dict(nm_msgs['rejected'])}")
