"""The fault matrix (``atm4d faults``) on a reduced set-up: every row keeps the invariants --
no unsafe, lost or duplicated commit -- with real processes over Zenoh."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROWS = ("none", "delay", "loss", "dup+reorder", "agent-kill", "nm-restart", "flood", "bombs", "replay")


def test_reduced_fault_matrix_keeps_the_invariants(tmp_path: Path) -> None:
    out = tmp_path / "rows.json"
    proc = subprocess.run([sys.executable, "-m", "atm4d.cli", "faults", "--uavs", "2", "--rows", ",".join(ROWS),
                           "--json", str(out), "--timeout", "150"], capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    assert "invariants: unsafe = lost = duplicate = 0 in every row" in proc.stdout
    rows = {r["name"]: r for r in json.loads(out.read_text())}
    assert set(rows) == set(ROWS)
    for name, r in rows.items():
        assert r["ok"] and r["invariants_hold"], (name, r)
        assert r["unsafe"] == r["lost"] == r["duplicate"] == r["undecided"] == 0, (name, r)
        assert r["relative"] > 0
    # without a crash every UAV is admitted; the killed agent is the only one rejected
    for name in ("none", "delay", "loss", "dup+reorder", "nm-restart", "flood", "bombs", "replay"):
        assert (rows[name]["admitted"], rows[name]["rejected"]) == (2, 0), rows[name]
    assert (rows["agent-kill"]["admitted"], rows["agent-kill"]["rejected"]) == (1, 1)
    assert any("agent_lost" in n for n in rows["agent-kill"]["notes"])
    # the faults really happened
    assert rows["delay"]["faults"]["delayed"] > 0 and rows["loss"]["faults"]["dropped"] > 0
    assert rows["dup+reorder"]["faults"]["duplicated"] > 0 and rows["dup+reorder"]["faults"]["reordered"] > 0
    assert any("NM restarted 1x" in n for n in rows["nm-restart"]["notes"])
    assert rows["delay"]["relative"] > 1.5  # 0.5-2 s per message is visible in the completion time
    # the flood really happened, and the NM dropped it before decoding
    flood = next(n for n in rows["flood"]["notes"] if n.startswith("flood "))
    assert "'unregistered'" in flood and int(flood.split()[1]) > 10_000, flood
    # an insider's decode bombs: the 8 MiB ones dropped at the intake, the rest refused by the decoder
    bombs = next(n for n in rows["bombs"]["notes"] if "decode bombs under" in n)
    assert "'too_large'" in bombs and "'undecodable'" in bombs, bombs
    # an earlier run's messages under the same key: every agent refused them, none was flown
    replay = next(n for n in rows["replay"]["notes"] if n.startswith("replayed "))
    assert "'replay'" in replay and int(replay.split()[1]) > 0, replay
    for name in ("bombs", "replay"):  # honest UAVs decided within 1.5x of the no-fault time
        assert rows[name]["relative"] < 1.5, rows[name]


def test_the_checks_catch_unsafe_lost_and_duplicate_commits() -> None:
    """The matrix's zeros mean something: a doctored result is caught on each count."""
    from types import SimpleNamespace

    from atm4d.faults import evaluate
    from atm4d.common.wire import protocol as P
    from atm4d.common.planning.run import run_scenario
    from conftest import PARAMS, REQS

    run = run_scenario(REQS[:2], PARAMS, mode="distributed")
    a, b = (o.plan for o in run.outcomes)
    agents = [SimpleNamespace(uav_id="a", status="flown"), SimpleNamespace(uav_id="b", status="flown")]
    clean = SimpleNamespace(run=run, journal={"commits": [{"version": 1, "uav_ids": ["a"]},
                                                          {"version": 2, "uav_ids": ["b"]}]}, agents=agents)
    wire = [P.Commit(1, 1, "delta", (a,), 1), P.Commit(2, 2, "delta", (b,), 2), P.Commit(3, 2, "full", (a, b), 2)]
    assert evaluate(clean, wire)[:3] == (0, 0, 0)
    dup = SimpleNamespace(run=run, journal={"commits": [{"version": 1, "uav_ids": ["a"]},
                                                        {"version": 2, "uav_ids": ["a", "b"]}]}, agents=agents)
    assert evaluate(dup, wire)[2] == 1
    lost = SimpleNamespace(run=run, journal=clean.journal, agents=agents + [SimpleNamespace(uav_id="c",
                                                                                               status="flown")])
    assert evaluate(lost, wire)[1] == 1
    from atm4d.common.types import UavPlan

    near = UavPlan("g", a.vehicle, a.start_state, a.target_m, a.controls_n, a.mean_states, a.radii_m, a.arrival_step)
    unsafe, lost_n, _, notes = evaluate(clean, wire + [P.Commit(4, 3, "delta", (near,), 3)])
    assert unsafe >= 1 and lost_n == 1  # a plan broadcast on top of a's, and missing from the result
