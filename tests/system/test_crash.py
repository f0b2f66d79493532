"""Crashes with real processes over Zenoh: an agent SIGKILLed or SIGSTOPped mid-solve, the NM
SIGKILLed (after a broadcast, or between its journal write and the broadcast) and restarted."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from atm4d.common.planning.run import run_scenario
from atm4d.common.validator import validate_run
from atm4d.swarm import Chaos, run_swarm
from atm4d.scenarios.loader import load_scenario
from conftest import no_leftovers

pytestmark = pytest.mark.slow

SC = load_scenario("toy_6_2")
SC3 = dataclasses.replace(SC, requests=SC.requests[:3])  # the 4th toy UAV is infeasible: slow to refute


@pytest.fixture(scope="module")
def reference():
    return run_scenario(SC3.requests, SC3.params, mode="distributed")


def lost_event(res, uav_id: str) -> dict:
    ev = [e for e in res.nm_summary.get("events", []) if e["kind"] == "agent_lost" and e["uav_id"] == uav_id]
    assert len(ev) == 1, res.nm_summary.get("events")
    return ev[0]


def check_commits(res, expected_admitted: list[str]) -> None:
    """No commit lost, none duplicated, none unsafe: journal, final result and agents agree."""
    run = res.run
    assert run is not None and validate_run(run) == []
    admitted = [o.request.uav_id for o in run.admitted]
    assert admitted == expected_admitted
    journaled = [u for c in res.journal["commits"] for u in c["uav_ids"]]
    assert journaled == admitted  # every committed plan is in the result, once
    assert [c["version"] for c in res.journal["commits"]] == list(range(1, len(admitted) + 1))
    for a in res.agents:
        if a.status in ("flown", "admitted"):
            assert a.uav_id in admitted  # an agent never flies a plan the NM lost


def test_agent_killed_mid_solve_releases_its_turn_within_1s(tmp_path: Path) -> None:
    wd = tmp_path / "wd"
    res = run_swarm(SC3, chaos=[Chaos("kill_agent", "uav2", turn=2, delay_s=0.15)], timeout_s=120, workdir=wd)
    assert res.ok, "\n".join(res.summary_lines())
    kill = next(c for c in res.chaos if c["action"] == "SIGKILL")
    ev = lost_event(res, "uav2")
    assert ev["during_turn"] and ev["turn"] == 2
    assert 0 <= ev["wall"] - kill["wall"] < 1.0, ev["wall"] - kill["wall"]
    log = (wd / "agent_uav2.log").read_text()
    assert "turn 2 granted" in log and "solved" not in log  # it died while solving
    nm_log = (wd / "nm.log").read_text()
    assert re.search(r"turn 3 granted to uav3", nm_log)  # the NM moved on
    out = {o.request.uav_id: o for o in res.run.outcomes}
    assert out["uav2"].reason.startswith("agent_lost")
    check_commits(res, ["uav1", "uav3"])
    a2 = next(a for a in res.agents if a.uav_id == "uav2")
    assert a2.returncode == -9
    no_leftovers([res.nm_pid] + [a.pid for a in res.agents], str(wd))


def test_frozen_agent_is_detected_through_a_short_lease_within_3s(tmp_path: Path) -> None:
    wd = tmp_path / "wd"
    res = run_swarm(SC3, chaos=[Chaos("stop_agent", "uav2", turn=2, delay_s=0.15, resume_after_s=3.5)],
                    lease_ms=1500, agent_args=["--nm-grace", "3"], timeout_s=120, workdir=wd)
    assert res.ok, "\n".join(res.summary_lines())
    stop = next(c for c in res.chaos if c["action"] == "SIGSTOP")
    ev = lost_event(res, "uav2")
    assert ev["during_turn"] and 0 < ev["wall"] - stop["wall"] < 3.0, ev["wall"] - stop["wall"]
    check_commits(res, ["uav1", "uav3"])
    a2 = next(a for a in res.agents if a.uav_id == "uav2")
    assert a2.returncode in (1, 3) and a2.status in ("rejected", "error")  # resumed: told, or NM gone
    no_leftovers([res.nm_pid] + [a.pid for a in res.agents], str(wd))


@pytest.mark.parametrize("in_commit", [False, True], ids=["after-broadcast", "between-journal-and-broadcast"])
def test_nm_killed_and_restarted_loses_and_duplicates_nothing(tmp_path: Path, reference, in_commit: bool) -> None:
    wd = tmp_path / "wd"
    res = run_swarm(SC3, chaos=[Chaos("kill_nm", after_commit=1, delay_s=0.0, in_commit=in_commit)],
                    timeout_s=150, workdir=wd)
    assert res.ok, "\n".join(res.summary_lines())
    assert res.nm_restarts == 1 and len(res.nm_pids) == 2
    rec = res.nm_summary["recovered"]
    assert rec["version"] == 1 and rec["commits"] == 1
    check_commits(res, ["uav1", "uav2", "uav3"])
    # the committed plans equal the in-process run: the restart changed nothing
    assert res.run.order == reference.order
    for a, b in zip(res.run.outcomes, reference.outcomes):
        assert a.plan.arrival_step == b.plan.arrival_step
        np.testing.assert_allclose(a.plan.mean_states, b.plan.mean_states, atol=1e-6)
    assert all(a.returncode == 0 and a.status == "flown" for a in res.agents)
    if in_commit:  # uav1 never saw its commit from the first NM: it got it from the second
        assert "SIGKILL after journaling version 1" in (wd / "nm.log").read_text()
    no_leftovers(res.nm_pids + [a.pid for a in res.agents], str(wd))
