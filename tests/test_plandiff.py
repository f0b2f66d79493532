"""``atm4d diff`` and :mod:`atm4d.common.outputs.plandiff`: two plan files compared field by field,
the wall times left out."""

from __future__ import annotations

import copy
import json

import pytest

from atm4d.cli import main
from atm4d.common.outputs.plandiff import TIMING_FIELDS, plan_differences


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    import atm4d

    path = tmp_path_factory.mktemp("diff") / "a.json"
    atm4d.plan("two_uav_demo").to_plan_file(path)
    return path


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_timings_alone_make_no_difference_and_everything_else_does(plan_file):
    a = json.loads(plan_file.read_text())
    b = copy.deepcopy(a)
    b["wall_time_s"] += 10.0
    for u in b["uavs"]:
        u["solve_time_s"] = 99.0
    assert plan_differences(a, b) == []
    assert set(TIMING_FIELDS["run"]) | set(TIMING_FIELDS["uav"]) == {"wall_time_s", "solve_time_s"}

    uid = b["uavs"][0]["id"]
    b["uavs"][0]["arrival_step"] += 1
    b["uavs"][0]["controls"][2][1] += 0.5
    b["order"] = list(reversed(b["order"]))
    lines = plan_differences(a, b)
    assert f"uavs[{uid}].arrival_step: {a['uavs'][0]['arrival_step']} != {a['uavs'][0]['arrival_step'] + 1}" in lines
    assert f"uavs[{uid}].controls: 1 of {3 * len(a['uavs'][0]['controls'])} numbers differ, by up to 0.5" in lines
    assert any(line.startswith("order") for line in lines), lines
    assert len(lines) == 3, lines
    # within a tolerance the control is equal; the arrival and the order are not numbers near each other
    assert len(plan_differences(a, b, tolerance=0.6)) == 2


def test_a_uav_in_one_file_only_is_named(plan_file):
    a = json.loads(plan_file.read_text())
    b = copy.deepcopy(a)
    gone = b["uavs"].pop()
    assert plan_differences(a, b) == [f"uavs[{gone['id']}]: only in the first file"]
    assert plan_differences(b, a) == [f"uavs[{gone['id']}]: only in the second file"]


def test_the_command_exits_0_when_equal_1_with_the_differences_and_2_on_bad_input(plan_file, tmp_path, capsys):
    a = json.loads(plan_file.read_text())
    b = copy.deepcopy(a)
    b["wall_time_s"] = 0.0
    same = _write(tmp_path, "same.json", b)
    assert main(["diff", str(plan_file), str(same)]) == 0
    assert capsys.readouterr().out.startswith("equal (timings left out: wall_time_s, solve_time_s)")
    b["params"]["planning"]["time_limit_s"] /= 2
    other = _write(tmp_path, "other.json", b)
    assert main(["diff", str(plan_file), str(other)]) == 1
    out = capsys.readouterr().out
    assert "params.planning.time_limit_s:" in out and "1 difference(s)" in out
    assert main(["diff", str(plan_file), str(tmp_path / "missing.json")]) == 2
    assert main(["diff", str(plan_file), str(_write(tmp_path, "bad.json", {"format": "nope"}))]) == 2
    assert main(["diff", str(plan_file), str(same), "--tolerance", "-1"]) == 2


def test_a_reader_that_leaves_ends_the_command_with_141_and_no_traceback(plan_file, tmp_path, monkeypatch):
    import io
    import sys

    class LeftReader(io.TextIOBase):  # as stdout is when ``| head`` has exited
        def __init__(self, fd: int) -> None:
            self.fd = fd

        def write(self, s: str) -> int:
            raise BrokenPipeError(32, "Broken pipe")

        def fileno(self) -> int:
            return self.fd

    b = json.loads(plan_file.read_text())
    b["params"]["planning"]["time_limit_s"] /= 2
    other = _write(tmp_path, "other.json", b)
    with open(tmp_path / "stdout", "w") as sink:
        monkeypatch.setattr(sys, "stdout", LeftReader(sink.fileno()))
        assert main(["diff", str(plan_file), str(other)]) == 141
