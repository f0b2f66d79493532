"""Rendering records into a Rerun recording (atm4d.common.outputs.rerun_render), read back with RrdReader."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from atm4d.common import outputs  # noqa: E402
from atm4d.common.outputs.records import (  # noqa: E402
    AirspaceRecord,
    DecisionRecord,
    PlanRecord,
    SolveRecord,
    read_records,
    records_from_run,
    telemetry_records,
    write_records,
)
from atm4d.common.outputs.rerun_render import merge_rrd, render_plan_file, render_rrd, rerun_cli_command, select_plans  # noqa: E402

T = 20
UAVS = ("uav1", "uav2")


@pytest.fixture(autouse=True)
def strict_rerun():
    """Invalid archetype arguments become errors instead of warnings (tests only)."""
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(False)


def _line(k):
    """UAV k flies a straight line across the 30 m cube; its radii grow with time."""
    start = np.array([-15.0, 4.0 * k - 2.0, 0.0])
    target = np.array([15.0, 4.0 * k - 2.0, 0.0])
    mu = np.linspace(start, target, T + 1)
    radii = 0.05 * np.arange(T + 1) + 0.01 * k
    return mu, radii, start, target


def _synthetic_records():
    recs = [AirspaceRecord(30.0)]
    for k, uav in enumerate(UAVS):
        mu, radii, start, target = _line(k)
        # a rejected proposal first, then the committed plan: the committed one must be drawn
        recs.append(PlanRecord(uav, "agent", 10.0 + k, None, mu + [0, 0, 5], radii, start, target, 2.0, T,
                               "rejected"))
        recs.append(PlanRecord(uav, "nm", 11.0 + k, k + 1, mu, radii, start, target, 2.0, T - 1, "committed"))
        recs.append(SolveRecord(uav, 0.25 * (k + 1), "optimal", float(T - 1), wall_time_s=10.5 + k))
        states = np.c_[mu[:15] + 0.1, np.zeros((15, 3))]
        recs.extend(telemetry_records(uav, states, 1.0))
    recs.append(DecisionRecord(11.0, "uav1 admitted v1"))
    recs.append(DecisionRecord(12.0, "uav2 admitted v2", "INFO"))
    recs.append(DecisionRecord(12.5, "uav3 rejected: infeasible", "WARN"))
    return recs


def _chunks(path, entity, *, is_static=None):
    return RrdReader(path).stream().filter(content=entity, is_static=is_static).to_chunks()


def _column(chunks, name):
    out = []
    for c in chunks:
        rb = c.to_record_batch()
        if name in rb.schema.names:
            out.extend(rb.column(name).to_pylist())
    return out


@pytest.fixture
def rendered(tmp_path):
    path = render_rrd(_synthetic_records(), tmp_path / "run.rrd", recording_id="test-run")
    return path


def test_entity_paths_and_stores(rendered):
    rd = RrdReader(rendered)
    (recording,) = rd.recordings()
    assert (recording.application_id, recording.recording_id) == ("atm4d", "test-run")
    assert len(rd.blueprints()) == 1  # the default blueprint is its own store
    assert len(rd.stream(store=rd.blueprints()[0]).to_chunks()) > 0
    paths = {c.entity_path for c in rd.stream().to_chunks()}
    expected = {"/world", "/world/airspace", "/log/nm", "/log/plans"}
    for uav in UAVS:
        expected |= {f"/world/uav/{uav}/{leaf}" for leaf in ("plan", "safety", "mean", "actual", "start", "target")}
        expected |= {f"/metrics/solve_time_s/{uav}", f"/world/history/{uav}/0_rejected"}
    assert expected <= paths, expected - paths


def test_safety_spheres_one_row_per_step(rendered):
    for k, uav in enumerate(UAVS):
        mu, radii, _, _ = _line(k)
        temporal = _chunks(rendered, f"/world/uav/{uav}/safety", is_static=False)
        assert sum(c.num_rows for c in temporal) == T + 1
        assert all({"step", "sim_time"} <= set(c.timeline_names) for c in temporal)
        steps = _column(temporal, "step")
        assert sorted(steps) == list(range(T + 1))
        order = np.argsort(steps)
        centers = np.array(_column(temporal, "Ellipsoids3D:centers"), dtype=float)[order, 0, :]
        half = np.array(_column(temporal, "Ellipsoids3D:half_sizes"), dtype=float)[order, 0, :]
        np.testing.assert_allclose(centers, mu, atol=1e-5)  # the committed plan, not the rejected one
        np.testing.assert_allclose(half, np.c_[radii, radii, radii], atol=1e-6)  # spheres r_t
        static = _chunks(rendered, f"/world/uav/{uav}/safety", is_static=True)
        assert _column(static, "Ellipsoids3D:fill_mode") == [[rr.components.FillMode.MajorWireframe.value]]
        means = _chunks(rendered, f"/world/uav/{uav}/mean", is_static=False)
        assert sum(c.num_rows for c in means) == T + 1 and "step" in means[0].timeline_names
        actual = _chunks(rendered, f"/world/uav/{uav}/actual", is_static=False)
        assert sum(c.num_rows for c in actual) == 15


def test_static_scene_logs_and_metrics(rendered):
    box = _chunks(rendered, "/world/airspace")
    assert all(c.is_static for c in box)
    np.testing.assert_allclose(_column(box, "Boxes3D:half_sizes")[0], [[15.0, 15.0, 15.0]])
    strip = _chunks(rendered, "/world/uav/uav1/plan")
    assert all(c.is_static for c in strip) and len(_column(strip, "LineStrips3D:strips")[0][0]) == T + 1
    target = _chunks(rendered, "/world/uav/uav2/target")
    np.testing.assert_allclose(_column(target, "Boxes3D:half_sizes")[0], [[1.0, 1.0, 1.0]])
    np.testing.assert_allclose(_column(target, "Boxes3D:centers")[0], [[15.0, 2.0, 0.0]])
    nm = _chunks(rendered, "/log/nm")
    assert sum(c.num_rows for c in nm) == 3
    assert "wall" in nm[0].timeline_names
    assert sorted(t for row in _column(nm, "TextLog:text") for t in row) == ["uav1 admitted v1", "uav2 admitted v2", "uav3 rejected: infeasible"]
    solve = _chunks(rendered, "/metrics/solve_time_s/uav2", is_static=False)
    assert _column(solve, "Scalars:scalars") == [[0.5]]
    assert {"wall", "solve"} <= set(solve[0].timeline_names)


def test_select_plans_prefers_highest_committed_version():
    mu, radii, start, target = _line(0)
    recs = [
        PlanRecord("a", "nm", 5.0, 2, mu, radii, start, target, 2.0, 3, "committed"),
        PlanRecord("a", "nm", 6.0, 1, mu, radii, start, target, 2.0, 4, "committed"),  # later but older version
        PlanRecord("a", "agent", 7.0, None, mu, radii, start, target, 2.0, 5, "proposed"),
        PlanRecord("b", "agent", 1.0, None, mu, radii, start, target, 2.0, 6, "proposed"),
        PlanRecord("b", "agent", 2.0, None, mu, radii, start, target, 2.0, 7, "proposed"),
        PlanRecord("c", "nm", 3.0, None, mu, radii, start, target, 2.0, 8, "rejected"),
    ]
    chosen = select_plans(recs)
    assert chosen["a"].version == 2 and chosen["b"].arrival_step == 7 and "c" not in chosen


def test_from_jsonl_with_truncated_tail(tmp_path):
    path = write_records(tmp_path / "nm.jsonl", _synthetic_records())
    with open(path, "ab") as fh:
        fh.write(b'{"kind":"plan","uav_id":"uav9","sou')
    out = render_rrd(read_records(path), tmp_path / "from_jsonl.rrd")
    assert sum(c.num_rows for c in _chunks(out, "/world/uav/uav1/safety", is_static=False)) == T + 1
    assert not _chunks(out, "/world/uav/uav9/**")


@pytest.mark.slow
def test_merge_two_process_files_into_one_recording(tmp_path):
    recs = _synthetic_records()
    per_uav = {uav: [r for r in recs if getattr(r, "uav_id", None) == uav] for uav in UAVS}
    nm_recs = [r for r in recs if getattr(r, "uav_id", None) is None]
    files = [render_rrd(nm_recs, tmp_path / "nm.rrd", recording_id="shared")]
    for uav in UAVS:
        files.append(render_rrd(per_uav[uav], tmp_path / f"{uav}.rrd", recording_id="shared",
                                blueprint=False, scene=False))
    merged = merge_rrd(files, tmp_path / "all.rrd")
    rd = RrdReader(merged)
    assert [s.recording_id for s in rd.recordings()] == ["shared"]
    assert len(rd.blueprints()) == 1
    paths = {c.entity_path for c in rd.stream().to_chunks()}
    assert {"/world/airspace", "/log/nm", "/world/uav/uav1/safety", "/world/uav/uav2/safety"} <= paths
    world = [c for c in rd.stream().filter(content="/world").to_chunks() if "ViewCoordinates:xyz" in c.to_record_batch().schema.names]
    assert sum(c.num_rows for c in world) == 1  # static scene logged once
    for uav in UAVS:
        assert sum(c.num_rows for c in _chunks(merged, f"/world/uav/{uav}/safety", is_static=False)) == T + 1


@pytest.mark.slow
def test_merge_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        merge_rrd([tmp_path / "missing.rrd"], tmp_path / "out.rrd")
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not an rrd file")
    with pytest.raises(RuntimeError, match="rrd merge"):
        merge_rrd([bad], tmp_path / "out.rrd")
    assert rerun_cli_command()  # the CLI bundled with rerun-sdk is found


def _hand_run():
    from atm4d.common.params import Params, Vehicle
    from atm4d.common.types import RunResult, UavOutcome, UavPlan, UavRequest

    outcomes = []
    for k, uav in enumerate(UAVS):
        mu, radii, start, target = _line(k)
        st = (*start, 0.0, 0.0, 0.0)
        ms = np.c_[mu, np.zeros((T + 1, 3))]
        plan = UavPlan(uav, Vehicle(), st, target, np.zeros((T, 3)), ms, radii, T - 2)
        outcomes.append(UavOutcome(UavRequest(uav, st, target), True, plan, solve_time_s=0.1))
    return RunResult(Params(), "distributed", UAVS, tuple(outcomes))


def test_render_plan_file_uses_read_plan_file(tmp_path, monkeypatch):
    run = _hand_run()
    seen = []
    fake = types.ModuleType("atm4d.common.outputs.planfile")

    def read_plan_file(path):
        seen.append(path)
        return run

    fake.read_plan_file = read_plan_file
    monkeypatch.setitem(sys.modules, "atm4d.common.outputs.planfile", fake)
    monkeypatch.setattr(outputs, "planfile", fake, raising=False)
    plan_json = tmp_path / "plans.json"
    plan_json.write_text("{}")
    out = render_plan_file(plan_json, tmp_path / "plans.rrd")
    assert seen == [plan_json]
    for uav in UAVS:
        assert sum(c.num_rows for c in _chunks(out, f"/world/uav/{uav}/safety", is_static=False)) == T + 1
    assert sum(c.num_rows for c in _chunks(out, "/log/nm")) == 1 + len(UAVS)  # run line + one per UAV


def test_render_plan_file_without_planfile_module(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "atm4d.common.outputs.planfile", None)  # makes the import fail
    monkeypatch.delattr(outputs, "planfile", raising=False)
    with pytest.raises(RuntimeError, match="atm4d.common.outputs.planfile is not available"):
        render_plan_file(tmp_path / "x.json", tmp_path / "x.rrd")


def test_in_process_run_records_render(tmp_path):
    out = render_rrd(records_from_run(_hand_run(), wall_time0_s=0.0), tmp_path / "run.rrd")
    paths = {c.entity_path for c in RrdReader(out).stream().to_chunks()}
    assert {"/world/airspace", "/world/uav/uav1/safety", "/metrics/solve_time_s/uav2", "/log/nm"} <= paths


def test_render_real_plan_file(tmp_path):
    planfile = pytest.importorskip("atm4d.common.outputs.planfile")
    plan_json = tmp_path / "plans.json"
    planfile.write_plan_file(_hand_run(), plan_json)
    out = render_plan_file(plan_json, tmp_path / "plans.rrd", recording_id="from-file")
    assert RrdReader(out).recordings()[0].recording_id == "from-file"
    for k, uav in enumerate(UAVS):
        temporal = _chunks(out, f"/world/uav/{uav}/safety", is_static=False)
        assert sum(c.num_rows for c in temporal) == T + 1
        half = np.array(_column(temporal, "Ellipsoids3D:half_sizes"), dtype=float)[np.argsort(_column(temporal, "step")), 0, 0]
        np.testing.assert_allclose(half, _line(k)[1], atol=1e-6)


def test_a_live_plan_is_drawn_on_the_airspace_clock_and_cleared_after_it(tmp_path):
    mu, radii, start, target = _line(0)
    recs = [AirspaceRecord(30.0),
            PlanRecord("uav1", "nm", 11.0, 1, mu, radii, start, target, 2.0, T - 1, "committed", start_step=40)]
    path = render_rrd(recs, tmp_path / "live.rrd")
    temporal = _chunks(path, "/world/uav/uav1/safety", is_static=False)
    steps = sorted(_column(temporal, "step"))
    assert steps[:T + 1] == list(range(40, 40 + T + 1))  # the spheres from its departure on
    assert steps[-1] == 40 + T + 1  # ... and the Clear after its last row
    # a batch plan (start_step 0) writes no start_step into its record: old files stay as they were
    from atm4d.common.outputs.records import record_to_dict

    assert "start_step" not in record_to_dict(recs[1].__class__(**{**recs[1].__dict__, "start_step": 0}))
    assert record_to_dict(recs[1])["start_step"] == 40


@pytest.mark.parametrize("stop", [KeyboardInterrupt, ValueError])
def test_a_stopped_render_leaves_no_recording_and_no_temporary_file(tmp_path, monkeypatch, stop):
    """Ctrl-C, SIGTERM (both KeyboardInterrupt) or an error while rendering: nothing at the given
    name (before, a partial .rrd), nothing beside it; a complete one is written under its name."""
    from atm4d.common.outputs import rerun_render

    def fail(*args, **kwargs):
        raise stop

    (tmp_path / "run.rrd").write_bytes(b"an older recording")
    with monkeypatch.context() as m:
        m.setattr(rerun_render, "_log_all", fail)
        with pytest.raises(stop):
            render_rrd(_synthetic_records(), tmp_path / "run.rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]
    assert (tmp_path / "run.rrd").read_bytes() == b"an older recording"  # untouched until a complete one
    render_rrd(_synthetic_records(), tmp_path / "run.rrd")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]
    assert _chunks(tmp_path / "run.rrd", "/world/**")
