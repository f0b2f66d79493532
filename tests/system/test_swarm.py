"""Subprocess swarms: an NM process and one process per UAV over Zenoh on loopback.

Checks: the plan file passes ``atm4d validate``; the committed plans equal the in-process
``run_scenario`` result (same admitted set and flying times, means within 1e-6); the Rerun
recording reads back with the expected entities; no process is left running.

The centralized run uses the first two UAVs of the toy scenario: with all four, two of the
incremental joint solves end at the 60 s time limit, which is neither fast nor deterministic.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from atm4d.common.outputs.planfile import read_plan_file
from atm4d.common.planning.run import run_scenario
from atm4d.scenarios.loader import load_scenario
from conftest import no_leftovers, same_committed

pytestmark = pytest.mark.slow

TOY = "toy_6_2"


def test_distributed_toy_swarm_cli(tmp_path: Path) -> None:
    wd = tmp_path / "wd"
    plans = tmp_path / "plans.json"
    rrd = tmp_path / "run.rrd"
    summary = tmp_path / "summary.json"
    cmd = [sys.executable, "-m", "atm4d.cli", "swarm", TOY, "--out", str(plans), "--record", str(rrd),
           "--workdir", str(wd), "--summary-json", str(summary), "--timeout", "240"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "\nOK\n" in out.stdout
    assert "granted to uav1" in out.stderr  # NM progress reaches the launcher's stderr
    s = json.loads(summary.read_text())
    pids = [s["nm_pid"]] + [a["pid"] for a in s["agents"]]
    assert len(set(pids)) == 5 and os.getpid() not in pids
    assert all(a["returncode"] in (0, 3) for a in s["agents"])
    assert all(a["peak_rss_mib"] > 10 for a in s["agents"])
    no_leftovers(pids, str(wd))

    # the plan file passes the independent validator, via the CLI
    v = subprocess.run([sys.executable, "-m", "atm4d.cli", "validate", str(plans)], capture_output=True,
                       text=True, timeout=120)
    assert v.returncode == 0 and v.stdout.startswith("OK"), v.stdout + v.stderr

    # equivalence with the in-process run
    sc = load_scenario(TOY)
    ref = run_scenario(sc.requests, sc.params, mode="distributed", order="arrival", seed=sc.seed)
    run = read_plan_file(plans)
    same_committed(run, ref)
    assert run.mode == "distributed" and len(run.admitted) >= 1
    by_id = {a["uav_id"]: a for a in s["agents"]}
    for o in run.outcomes:
        assert by_id[o.request.uav_id]["returncode"] == (0 if o.admitted else 3)
        if o.admitted:
            assert by_id[o.request.uav_id]["status"] == "flown"
    # message counts: one grant per UAV, one commit per admitted UAV, telemetry per step flown
    msgs = s["messages"]["sent"]
    t = sc.params.planning.horizon_steps
    assert msgs["grant"] == 4 and msgs["commit"] == len(run.admitted) and msgs["ack"] == 4
    assert msgs["request"] == 4  # acknowledged at once: no retransmission while waiting for a turn
    # one position report per request sent (before it: the NM's start check), then every step flown
    assert msgs["telemetry"] == msgs["request"] + (t + 1) * len(run.admitted)
    assert s["messages"]["dropped"] == {}

    # the recording: one per run, every admitted UAV's plan, safety spheres per step, telemetry
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for c in RrdReader(str(rrd)).stream().to_chunks():
        rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    assert "/world/airspace" in rows and "/log/nm" in rows
    for o in run.admitted:
        uid = o.request.uav_id
        for part in ("plan", "start", "target"):
            assert f"/world/uav/{uid}/{part}" in rows
        assert rows[f"/world/uav/{uid}/safety"] >= t + 1
        assert rows[f"/world/uav/{uid}/actual"] >= t + 1


def test_centralized_swarm_function(tmp_path: Path) -> None:
    from atm4d.swarm import run_swarm

    sc = load_scenario(TOY)
    sc2 = dataclasses.replace(sc, requests=sc.requests[:2])
    lines: list[str] = []
    res = run_swarm(sc2, mode="centralized", out=tmp_path / "c.json", timeout_s=240, progress=lines.append)
    assert res.ok, "\n".join(res.summary_lines() + lines[-30:])
    assert res.workdir is None  # removed on success
    run = read_plan_file(tmp_path / "c.json")
    ref = run_scenario(sc2.requests, sc2.params, mode="centralized", order="arrival", seed=sc2.seed)
    same_committed(run, ref)
    assert run.mode == "centralized"
    assert res.message_counts()["sent"].get("grant", 0) == 0  # the NM plans, agents only request
    assert all(a.returncode == 0 and a.status == "flown" for a in res.agents)
    no_leftovers([res.nm_pid] + [a.pid for a in res.agents], "atm4d-swarm-")
    text = "\n".join(res.summary_lines())
    assert "uav1" in text and "OK" in text


def test_timeout_stops_every_process(tmp_path: Path) -> None:
    """The full toy in centralized mode needs minutes; a 6 s limit must end it cleanly."""
    import time

    from atm4d.swarm import run_swarm

    wd = tmp_path / "wd"
    t0 = time.monotonic()
    res = run_swarm(TOY, mode="centralized", timeout_s=6, workdir=wd)
    elapsed = time.monotonic() - t0
    assert not res.ok and any("timeout" in p for p in res.problems)
    assert elapsed < 30
    assert res.nm_returncode is not None and all(a.returncode is not None for a in res.agents)
    no_leftovers([res.nm_pid] + [a.pid for a in res.agents], str(wd))
    assert res.workdir == str(wd) and (wd / "nm.log").exists()  # kept for inspection
