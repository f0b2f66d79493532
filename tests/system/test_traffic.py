"""``atm4d traffic`` on the real command line (issue 13, item 4): the live NM and one agent
process per arriving UAV, a short session on a fast clock, its figures, no process left behind,
bad input refused before anything starts."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import no_leftovers

pytestmark = pytest.mark.slow

ATM4D = [sys.executable, "-m", "atm4d"]
LIVE = ["--set", "safety.uncertainty=closed_loop", "--set", "safety.scope=dwell", "--set", "safety.dwell_steps=2"]


def test_a_short_traffic_session_lands_everyone_safely(tmp_path):
    wd = tmp_path / "wd"
    out = tmp_path / "session.json"
    plans = tmp_path / "plans.json"
    proc = subprocess.run([*ATM4D, "traffic", "paper_6_1", *LIVE, "--times", "0,1,2,6,9", "--duration", "12s",
                           "--time-scale", "0.25", "--lead", "0.75", "--workdir", str(wd), "--summary-json", str(out),
                           "--out", str(plans), "--plant", "drag=0.3,gust=3m/s", "--plant-share", "0.4"],
                          capture_output=True, text=True, timeout=300)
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
    no_leftovers([], str(wd))


@pytest.mark.parametrize("argv, fragment", [
    (["--rate", "fast"], "not a rate"),
    (["--duration=-3s"], "not a duration"),
    (["--time-scale", "0"], "--time-scale"),
    (["--plant", "gusty"], "--plant"),
    (["--times", "5", "--duration", "2s"], "request time"),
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
