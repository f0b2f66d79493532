"""Records and their JSON-lines files (atm4d.common.outputs.records)."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.outputs.records import (
    AirspaceRecord,
    DecisionRecord,
    PlanRecord,
    RecordFormatError,
    RecordWriter,
    SolveRecord,
    TelemetryRecord,
    read_records,
    record_from_dict,
    record_to_dict,
    records_from_run,
    telemetry_records,
    write_records,
)
from atm4d.common.params import Vehicle
from atm4d.common.types import RunResult, UavOutcome, UavPlan, UavRequest

T = 10


def _plan_record(uav="uav1", status="committed", version=1, wall=100.0, offset=0.0):
    mu = np.linspace([-15.0, offset, 0.0], [15.0, offset, 0.0], T + 1)
    return PlanRecord(
        uav_id=uav, source="nm", wall_time_s=wall, version=version, means_m=mu,
        radii_m=np.linspace(0.0, 1.5, T + 1), start_m=mu[0], target_m=mu[-1],
        target_edge_m=2.0, arrival_step=8, status=status, dt_s=1.0,
    )


def _all_kinds():
    return [
        AirspaceRecord(edge_m=30.0),
        _plan_record(),
        _plan_record("uav2", status="proposed", version=None, wall=101.5, offset=3.0),
        TelemetryRecord("uav1", 3, 3.0, (1.0, 2.0, 3.0), (0.5, 0.0, -0.25)),
        DecisionRecord(102.0, "uav1 admitted", "warning", source="nm"),
        SolveRecord("uav1", 0.123, "optimal", 8.0, wall_time_s=101.0),
        SolveRecord("uav2", 2.5, "infeasible"),  # NaN objective, no wall time
    ]


def _same(a, b):
    """Equality that treats NaN == NaN (SolveRecord.objective)."""
    if type(a) is not type(b):
        return False
    da, db = record_to_dict(a), record_to_dict(b)
    return da == db


def test_round_trip_every_kind(tmp_path):
    recs = _all_kinds()
    path = write_records(tmp_path / "r.jsonl", recs)
    lines = path.read_text().splitlines()
    assert len(lines) == len(recs)
    assert [json.loads(line)["kind"] for line in lines] == [
        "airspace", "plan", "plan", "telemetry", "decision", "solve", "solve"]
    back = read_records(path)
    assert len(back) == len(recs)
    for a, b in zip(recs, back):
        assert _same(a, b), (a, b)
    assert back[1] == recs[1]  # tuples make records comparable
    assert math.isnan(back[-1].objective) and back[-1].wall_time_s is None
    assert back[4].level == "WARN"  # normalised
    assert '"objective":null' in lines[-1]  # strict JSON: no NaN literal
    np.testing.assert_allclose(back[1].means_array[-1], [15.0, 0.0, 0.0])


def test_records_are_validated():
    with pytest.raises(ConfigError, match="status"):
        _plan_record(status="accepted")
    with pytest.raises(ConfigError, match="shape"):
        PlanRecord("u", "nm", 0.0, None, np.zeros((4, 2)), np.zeros(4), (0, 0, 0), (1, 1, 1), 2.0, 1, "proposed")
    with pytest.raises(ConfigError, match="radii_m"):
        PlanRecord("u", "nm", 0.0, None, np.zeros((4, 3)), np.zeros(5), (0, 0, 0), (1, 1, 1), 2.0, 1, "proposed")
    with pytest.raises(ConfigError, match="arrival_step"):
        PlanRecord("u", "nm", 0.0, None, np.zeros((4, 3)), np.zeros(4), (0, 0, 0), (1, 1, 1), 2.0, 4, "proposed")
    with pytest.raises(ConfigError, match="finite"):
        TelemetryRecord("u", 0, 0.0, (math.nan, 0, 0), (0, 0, 0))
    with pytest.raises(ConfigError, match="level"):
        DecisionRecord(0.0, "x", "LOUD")
    with pytest.raises(ConfigError, match="uav id"):
        SolveRecord("bad id/with slash", 1.0, "optimal")
    with pytest.raises(ConfigError, match="edge_m"):
        AirspaceRecord(0.0)
    with pytest.raises(ConfigError, match="unknown record kind"):
        record_from_dict({"kind": "weather"})
    with pytest.raises(ConfigError, match="unknown key"):
        record_from_dict({"kind": "airspace", "edge_m": 3.0, "colour": "red"})
    with pytest.raises(ConfigError, match="lacks"):
        record_from_dict({"kind": "telemetry", "uav_id": "u"})


def test_truncated_last_line_is_dropped_and_repaired_on_reopen(tmp_path):
    path = tmp_path / "agent.jsonl"
    recs = _all_kinds()[:4]
    write_records(path, recs)
    full = (json.dumps(record_to_dict(_plan_record("uav3"))) + "\n").encode()
    with open(path, "ab") as fh:
        fh.write(full[: len(full) // 2])  # a writer killed mid-line
    back = read_records(path)
    assert len(back) == 4 and all(_same(a, b) for a, b in zip(recs, back))

    # Re-opening for append cuts the partial tail, so the next record does not glue onto it.
    with RecordWriter(path) as w:
        w.write(DecisionRecord(5.0, "restarted"))
    back = read_records(path)
    assert len(back) == 5 and back[-1].text == "restarted"
    assert path.read_bytes().endswith(b"\n")


def test_bad_middle_line_raises_with_location_unless_lenient(tmp_path):
    path = tmp_path / "r.jsonl"
    write_records(path, [AirspaceRecord(30.0)])
    with open(path, "ab") as fh:
        fh.write(b'{"kind": "airspace", "edge_m": \n')
        fh.write(b"\n")  # blank lines are ignored
    write_records(path, [AirspaceRecord(60.0)])
    with pytest.raises(RecordFormatError, match=r"r\.jsonl:2"):
        read_records(path)
    assert [r.edge_m for r in read_records(path, strict=False)] == [30.0, 60.0]
    # an invalid record (not just bad JSON) in the middle also names its line
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"kind":"airspace","edge_m":-1}\n{"kind":"airspace","edge_m":1}\n')
    with pytest.raises(RecordFormatError, match=r"bad\.jsonl:1: AirspaceRecord\.edge_m"):
        read_records(bad)


def test_read_several_files_in_order(tmp_path):
    a = write_records(tmp_path / "nm.jsonl", [AirspaceRecord(30.0), DecisionRecord(1.0, "a")])
    b = write_records(tmp_path / "uav1.jsonl", [DecisionRecord(2.0, "b", source="uav1")])
    back = read_records([a, b])
    assert [type(r).__name__ for r in back] == ["AirspaceRecord", "DecisionRecord", "DecisionRecord"]
    assert back[2].source == "uav1"


def test_writer_is_thread_safe(tmp_path):
    path = tmp_path / "t.jsonl"
    n_threads, n_each = 4, 200
    with RecordWriter(path) as w:
        def work(k):
            for i in range(n_each):
                w.write(TelemetryRecord(f"uav{k}", i, float(i), (k, i, 0.0), (0.0, 0.0, 0.0)))
        threads = [threading.Thread(target=work, args=(k,)) for k in range(n_threads)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert w.count == n_threads * n_each
    back = read_records(path)
    assert len(back) == n_threads * n_each
    for k in range(n_threads):
        steps = [r.step for r in back if r.uav_id == f"uav{k}"]
        assert steps == list(range(n_each))  # each thread's lines are whole and in order
    with pytest.raises(ValueError, match="closed"):
        w.write(AirspaceRecord(1.0))


@pytest.mark.slow
def test_sigkilled_writer_leaves_a_readable_file(tmp_path):
    path = tmp_path / "killed.jsonl"
    code = textwrap.dedent(f"""
        import numpy as np, sys
        from atm4d.common.outputs.records import RecordWriter, PlanRecord
        mu = np.zeros((201, 3)); r = np.ones(201)
        w = RecordWriter({str(path)!r})
        i = 0
        while True:
            w.write(PlanRecord("uav1", "agent", float(i), i, mu + i, r, (0, 0, 0), (1, 1, 1), 2.0, 5, "proposed"))
            i += 1
            if i == 20:
                print("ready", flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdout.close()
    back = read_records(path)
    assert len(back) >= 20
    assert [r.version for r in back] == list(range(len(back)))  # no record lost before the last line


def _hand_run():
    params = Params()
    veh = Vehicle()
    outcomes = []
    for k, (uav, admitted) in enumerate((("uav1", True), ("uav2", True), ("uav3", False))):
        start = (-15.0, 3.0 * k, 0.0, 1.0, 0.0, 0.0)
        target = (15.0, 3.0 * k, 0.0)
        req = UavRequest(uav, start, target)
        if admitted:
            mean_states = np.zeros((T + 1, 6))
            mean_states[:, :3] = np.linspace(start[:3], target, T + 1)
            plan = UavPlan(uav, veh, start, target, np.zeros((T, 3)), mean_states, np.linspace(0, 1, T + 1), 7 + k)
            outcomes.append(UavOutcome(req, True, plan, solve_time_s=0.5))
        else:
            outcomes.append(UavOutcome(req, False, reason="infeasible", solve_time_s=1.25))
    return RunResult(params, "distributed", ("uav1", "uav2", "uav3"), tuple(outcomes))


def test_records_from_run():
    run = _hand_run()
    recs = records_from_run(run, wall_time0_s=1000.0)
    plans = [r for r in recs if isinstance(r, PlanRecord)]
    solves = [r for r in recs if isinstance(r, SolveRecord)]
    decisions = [r for r in recs if isinstance(r, DecisionRecord)]
    assert isinstance(recs[0], AirspaceRecord) and recs[0].edge_m == 30.0
    assert [p.uav_id for p in plans] == ["uav1", "uav2"]
    assert all(p.status == "committed" and p.source == "nm" for p in plans)
    assert [p.arrival_step for p in plans] == [7, 8]
    np.testing.assert_allclose(plans[1].means_array, run.outcomes[1].plan.positions_m)
    np.testing.assert_allclose(plans[0].radii_array, run.outcomes[0].plan.radii_m)
    assert plans[0].target_edge_m == 2.0 and plans[0].dt_s == 1.0
    assert [s.status for s in solves] == ["admitted", "admitted", "infeasible"]
    assert [s.wall_time_s for s in solves] == [1000.5, 1001.0, 1002.25]  # cumulative, distributed
    assert any("uav3 rejected: infeasible" in d.text and d.level == "WARN" for d in decisions)

    central = RunResult(run.params, "centralized", run.order, run.outcomes)
    walls = {s.wall_time_s for s in records_from_run(central, wall_time0_s=0.0) if isinstance(s, SolveRecord)}
    assert walls == {1.25}  # one joint solve: one time for all UAVs


def test_telemetry_records():
    states = np.c_[np.arange(12.0).reshape(4, 3), np.ones((4, 3))]
    recs = telemetry_records("uav1", states, 0.5, step0=2)
    assert [r.step for r in recs] == [2, 3, 4, 5]
    assert [r.sim_time_s for r in recs] == [1.0, 1.5, 2.0, 2.5]
    assert recs[1].position_m == (3.0, 4.0, 5.0) and recs[1].velocity_m_s == (1.0, 1.0, 1.0)
    with pytest.raises(ConfigError):
        telemetry_records("uav1", np.zeros((4, 3)), 1.0)
