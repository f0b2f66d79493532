"""The district on the real command line: ``atm4d plan`` on city_district cut down to its first
three UAVs (all its buildings, zones and vertiports) plans every one of them, and the plan file
passes ``atm4d validate`` with the obstacles."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from atm4d.scenarios.loader import scenario_path

pytestmark = pytest.mark.slow

ATM4D = [sys.executable, "-m", "atm4d"]
KEEP = 3


def _cut_down(text: str, keep: int) -> str:
    """The scenario file with its first ``keep`` [[uav]] tables only."""
    parts = re.split(r"(?m)^(?=\[)", text)
    uavs = [i for i, p in enumerate(parts) if p.startswith("[[uav]]")]
    drop = set(uavs[keep:])
    return "".join(p for i, p in enumerate(parts) if i not in drop)


def test_the_first_uavs_of_the_district_all_plan_clear_of_its_buildings(tmp_path: Path):
    scenario = tmp_path / "district3.toml"
    scenario.write_text(_cut_down(scenario_path("city_district").read_text(), KEEP))
    out = tmp_path / "p.json"
    plan = subprocess.run([*ATM4D, "plan", str(scenario), "--out", str(out)], capture_output=True, text=True,
                          cwd=tmp_path, timeout=420)
    assert plan.returncode == 0, plan.stderr[-2000:]
    data = json.loads(out.read_text())
    assert [u["status"] for u in data["uavs"]] == ["admitted"] * KEEP
    assert len(data["params"]["airspace"]["obstacles"]) > 40
    check = subprocess.run([*ATM4D, "validate", str(out)], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert check.returncode == 0, check.stdout + check.stderr
    assert "0 violations" in check.stdout + check.stderr
