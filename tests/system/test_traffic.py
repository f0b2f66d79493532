"""``atm4d traffic`` on the real command line: the live NM and one agent
process per arriving UAV, a short session on a fast clock, its figures, no process left behind,
bad input refused before anything starts."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import no_leftovers
from proclib import default_signals

pytestmark = pytest.mark.slow

ATM4D = [sys.executable, "-m", "atm4d"]
LIVE = ["--set", "safety.uncertainty=closed_loop", "--set", "safety.scope=dwell", "--set", "safety.dwell_steps=2"]


def test_a_short_traffic_session_lands_everyone_safely(tmp_path):
    wd = tmp_path / "wd"
    out = tmp_path / "session.json"
    plans = tmp_path / "plans.json"
    proc = subprocess.run([*ATM4D, "traffic", "paper_6_1", *LIVE, "--times", "0,1,2,6,9", "--duration", "12s",
                           # a relative --workdir (the NM and the agents run inside it: it must be resolved)
                           "--clock", "wall", "--time-scale", "0.25", "--lead", "0.75", "--workdir", "wd", "--summary-json", str(out),
                           "--out", str(plans), "--plant", "drag=0.3,gust=3m/s", "--plant-share", "0.4",
                           # the exact sphere on the live clock (the Dodecahedron's live path: tests/test_live.py)
                           "--variant", "optimum", "--formulation", "realtime"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, (proc.stdout, proc.stderr[-3000:])
    f = json.loads(out.read_text())["figures"]
    assert f["arrivals"] == 5 and f["agents_started"] + f["skipped_no_free_pad"] == 5
    assert f["requests"] == f["agents_started"] and f["collisions"] == 0 and f["agents_lost"] == 0
    assert f["admitted"] + sum(f["rejected"].values()) == f["requests"]
    # every deviation of a UAV on the planning model stays inside its sphere here (closed loop)
    assert f["non_conforming_not_on_plant"] == 0
    assert "traffic:" in proc.stdout and "NM:" in proc.stdout
    from atm4d.common.outputs.planfile import read_plan_file
    from atm4d.common.validator import validate_run

    assert validate_run(read_plan_file(plans)) == []  # re-verified on the absolute time line
    assert wd.stat().st_mode & 0o077 == 0  # the work directory the launcher made is private
    no_leftovers([], str(wd))


def _sim_session(tmp_path, name, *argv):
    plans, summary = tmp_path / f"{name}.json", tmp_path / f"{name}.summary.json"
    proc = subprocess.run([*ATM4D, "traffic", "paper_6_1", *LIVE, "--times", "0,0.5,1,2,2.5,6", "--duration", "8s",
                           "--seed", "4", "--out", str(plans), "--summary-json", str(summary), "-q", *argv],
                          capture_output=True, text=True, timeout=400, cwd=tmp_path)
    assert proc.returncode == 0, (proc.stdout, proc.stderr[-3000:])
    return plans, json.loads(summary.read_text())["figures"]


def _slots(plan_file):
    """Who was admitted, departing and arriving at which steps (the plan files' plans themselves may
    still differ where the planner's own budget in seconds stopped a solve: docs/live.md)."""
    from atm4d.common.outputs.planfile import read_plan_file

    run = read_plan_file(plan_file)
    return sorted((o.request.uav_id, o.admitted, o.plan.start_step if o.admitted else None,
                   o.plan.arrival_step if o.admitted else None) for o in run.outcomes)


@pytest.mark.parametrize("faults", [[], ["--fault", "atm4d/**:delay=0.5..2.0,drop=0.1"]], ids=["quiet", "faults"])
def test_a_session_on_the_simulated_clock_gives_the_same_outcome_twice(tmp_path, faults):
    """The simulated clock (the default): the same admissions, windows, slots, plans and figures in
    two runs, with faults in simulated time too (a UAV whose landing sample a fault holds stays in
    the airspace until that sample's step: docs/live.md)."""
    from atm4d.common.outputs.plandiff import plan_differences

    a, fa = _sim_session(tmp_path, "a", *faults)
    b, fb = _sim_session(tmp_path, "b", *faults)
    assert _slots(a) == _slots(b)
    assert plan_differences(json.loads(a.read_text()), json.loads(b.read_text())) == []
    same = ("requests", "admitted", "rejected", "delay_s", "late_regrants", "landed",
            "skipped_no_free_pad", "deterministic", "mean_airborne", "peak_airborne")
    assert {k: fa[k] for k in same} == {k: fb[k] for k in same}
    assert fa["deterministic"] and fa["clock"] == "sim" and fa["real_time_factor"] > 0
    assert fa["admitted"] >= 1 and fa["collisions"] == 0


def test_on_the_simulated_clock_an_agent_started_ahead_exits_when_its_uav_is_turned_away(tmp_path):
    """The agents of the next arrivals start before them and wait for their request on stdin; one
    whose UAV is turned away (here by the agent cap) is told so and exits, and nothing is left."""
    wd = tmp_path / "wd"
    plans, out = _sim_session(tmp_path, "capped", "--max-agents", "1", "--workdir", str(wd))
    assert out["skipped_agent_cap"] >= 1 and out["agents_started"] >= 1
    assert out["agents_started"] + out["skipped_agent_cap"] + out["skipped_no_free_pad"] == out["arrivals"] == 6
    assert out["requests"] == out["agents_started"] and out["landed"] == out["admitted"] >= 1
    away = [log for log in wd.glob("agent_*.log") if "did not arrive" in log.read_text()]
    assert len(away) == out["skipped_agent_cap"] + out["skipped_no_free_pad"]
    no_leftovers([], str(wd))


@pytest.mark.parametrize("argv, fragment", [
    (["--rate", "fast"], "not a rate"),
    (["--duration=-3s"], "not a duration"),
    (["--time-scale", "0"], "--time-scale"),
    (["--plant", "gusty"], "--plant"),
    (["--times", "5", "--duration", "2s"], "request time"),
    (["--variant", "bound"], "--variant"),  # not a safe plan: never flown
    (["--turn-budget", "0"], "--turn-budget"),  # the live NM's flags: refused here, not by the NM process
    (["--parallel-turns", "0"], "--parallel-turns"),
    (["--lead", "3"], "--lead is wall time"),  # the wall clock's, refused on the simulated clock (the default)
    (["--parallel-turns", "2"], "the simulated clock opens one turn at a time"),
    (["--max-undecided", "-1"], "--max-undecided"),
    (["--fallback-after", "soon"], "--fallback-after"),
])
def test_bad_traffic_input_is_refused_before_anything_starts(tmp_path, argv, fragment):
    proc = subprocess.run([*ATM4D, "traffic", "paper_6_1", *LIVE, *argv, "--workdir", str(tmp_path / "wd")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert fragment in proc.stderr.strip().splitlines()[-1]  # the one line that says why
    assert not (tmp_path / "wd" / "nm.log").exists()


def test_traffic_needs_uavs_that_land(tmp_path):
    proc = subprocess.run([*ATM4D, "traffic", "paper_6_1", "--duration", "5s", "--workdir", str(tmp_path / "wd")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "dwell" in proc.stderr


@pytest.mark.parametrize("sig, rc", [("SIGINT", 130), ("SIGTERM", 143), ("SIGHUP", 129)])
def test_a_live_nm_stops_on_a_signal_with_its_committed_plans(tmp_path, sig, rc):
    import os
    import signal
    import time

    from atm4d.common.wire.zenoh_transport import connection_argv, free_port, loopback_endpoint

    out, ready = tmp_path / "p.json", tmp_path / "ready.json"
    p = subprocess.Popen([*ATM4D, "nm", "--live", "--scenario", "live_6_1", "--out", str(out), "--ready-file",
                          str(ready), *connection_argv("router", listen=[loopback_endpoint(free_port())])],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=default_signals)
    try:
        t_end = time.monotonic() + 60
        while not ready.exists() and p.poll() is None and time.monotonic() < t_end:
            time.sleep(0.05)
        assert ready.exists(), p.communicate(timeout=5)
        time.sleep(1.5)  # a step or so of the clock
        t0 = time.monotonic()
        os.killpg(p.pid, getattr(signal, sig))
        stdout, stderr = p.communicate(timeout=20)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == rc and took < 2.0, (p.returncode, took, stderr[-2000:])
    from atm4d.common.outputs.planfile import read_plan_file

    assert read_plan_file(out).outcomes == ()  # nobody asked: an empty but complete plan file
    assert '"clock_step"' in stdout and "Traceback" not in stderr


#: a prohibited zone at the centre of paper_6_1's cube, over the UAVs' straight paths
CRANE = {"id": "CRANE", "name": "crane lift", "restriction": "PROHIBITED",
         "polygon_m": [[-5, -5], [5, -5], [5, 5], [-5, 5]], "z_min_m": -6, "z_max_m": 6, "active_steps": [[6, 1000]]}


def test_a_zone_published_mid_session_re_plans_the_same_way_twice(tmp_path):
    """``--zone-at``: the launcher's authority publishes the zone at step 2 of the simulated clock;
    the NM takes it at that step, re-plans the committed plans that enter it, and two runs give
    the same plan file, with the zone among its obstacles from the step it binds."""
    from atm4d.common.outputs.plandiff import plan_differences
    from atm4d.common.outputs.planfile import read_plan_file

    zone = tmp_path / "crane.json"
    zone.write_text(json.dumps(CRANE))
    runs = []
    for name in ("za", "zb"):
        plans, summary = tmp_path / f"{name}.json", tmp_path / f"{name}.summary.json"
        proc = subprocess.run([*ATM4D, "traffic", "paper_6_1", *LIVE, "--times", "0,0.5,1", "--duration", "4s",
                               "--seed", "4", "--zone-at", f"2:{zone}", "--out", str(plans),
                               "--summary-json", str(summary), "-q"],
                              capture_output=True, text=True, timeout=600, cwd=tmp_path)
        assert proc.returncode == 0, (proc.stdout, proc.stderr[-3000:])
        runs.append((plans, json.loads(summary.read_text())["figures"], proc.stdout))
    (a, fa, out), (b, fb, _) = runs
    assert plan_differences(json.loads(a.read_text()), json.loads(b.read_text())) == []
    assert fa["zones"] == fb["zones"] and fa["deterministic"] and fb["deterministic"]
    z = fa["zones"][0]
    assert z["zone_id"] == "CRANE" and z["step"] == 2 and z["effective_step"] == 6 and z["replans"]
    assert "zone CRANE published at step 2, binding from step 6" in out
    crane = [ob for ob in read_plan_file(a).params.airspace.obstacles if ob.id == "CRANE"]
    assert len(crane) == 1 and crane[0].active_steps[0] == 6
