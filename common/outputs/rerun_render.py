"""Render planning records (:mod:`atm4d.common.outputs.records`) into a Rerun ``.rrd`` recording.

"Record, then render": processes only write JSON-lines records; this module, run afterwards,
turns them into one recording. Layout (all entity paths are relative to the recording root)::

    world                       ViewCoordinates RIGHT_HAND_Z_UP (static)
    world/airspace              Boxes3D, the flying-zone cube (static, logged once)
    world/uav/<id>/plan         LineStrips3D of the expected positions mu_t (static)
    world/uav/<id>/safety       Ellipsoids3D, sphere of radius r_t around mu_t, one row per step
    world/uav/<id>/mean         Points3D, mu_t, one row per step
    world/uav/<id>/actual       Points3D, telemetry positions, one row per telemetry record
    world/uav/<id>/start        Boxes3D (static)
    world/uav/<id>/target       Boxes3D, the target cube (static)
    world/history/<id>/<k>_<status>   LineStrips3D of the UAV's other plans (older commits, rejected)
    log/<source>                TextLog of DecisionRecords (``log/nm`` for the NM)
    log/plans                   TextLog, one line per plan record
    metrics/solve_time_s/<id>   Scalars, one per SolveRecord

Timelines: ``step`` (sequence) and ``sim_time`` (duration, step * dt) for the per-step data;
``wall`` (timestamp) and ``solve`` (sequence, order of the solve records) for logs and metrics.
The default blueprint selects the ``step`` timeline, so scrubbing it moves the safety spheres;
switch to ``wall`` to see the text logs and solve-time series.

Per UAV, the plan drawn under ``world/uav/<id>`` is its latest committed plan (highest version,
then latest wall time); without one, its latest non-rejected plan. Every per-step entity is
written with ``send_columns`` (no ``log_time`` timeline, and fast).

Several processes, one recording: simplest is ``render_rrd(read_records(all_jsonl_files), out)``.
When each process renders its own file, give them the same ``recording_id`` (and
``blueprint=False, scene=False`` to all but one), then :func:`merge_rrd` them: ``rerun rrd merge``
keeps the blueprint store, one per input file that has one.

Cost: every :func:`render_rrd` call leaves two idle native threads behind (Rerun keeps Python
recording streams alive after ``disconnect()``, rerun-io/rerun#2116; one stream per call, the
blueprint goes into the same sink). Fine for a CLI or a test run; a long-lived process
rendering hundreds of files should render in a child process.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import shutil
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from atm4d.common.errors import ConfigError
from atm4d.common.obstacles import BUILDING, Obstacle
from atm4d.common.outputs.records import (
    AirspaceRecord,
    DecisionRecord,
    PlanRecord,
    Record,
    SolveRecord,
    TelemetryRecord,
    records_from_run,
    uav_color,
)

__all__ = [
    "render_rrd",
    "merge_rrd",
    "render_plan_file",
    "default_blueprint",
    "select_plans",
    "rerun_cli_command",
]

log = logging.getLogger(__name__)

SAFETY_FILL_MODE = "MajorWireframe"
START_EDGE_FRACTION = 0.5  # start cube edge = this * target_edge_m


def _rr():
    import rerun as rr  # lazy: `common` never imports rerun at module level

    return rr


def default_blueprint():
    """3D view of /world, time series of /metrics and text log of /log; timeline ``step``."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="Airspace"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/metrics", name="Solve time (s)"),
                rrb.TextLogView(origin="/log", name="Decisions"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="step"),
        collapse_panels=False,
    )


def _plan_key(p: PlanRecord) -> tuple:
    return (-1 if p.version is None else p.version, p.wall_time_s)


def select_plans(records: Iterable[Record]) -> dict[str, PlanRecord]:
    """The plan drawn for each UAV: latest committed (version, then wall time), else latest
    non-rejected; UAVs with only rejected plans are absent."""
    by_uav: dict[str, list[PlanRecord]] = defaultdict(list)
    for r in records:
        if isinstance(r, PlanRecord):
            by_uav[r.uav_id].append(r)
    out: dict[str, PlanRecord] = {}
    for uav, plans in by_uav.items():
        committed = [p for p in plans if p.status == "committed"]
        if committed:
            out[uav] = max(committed, key=_plan_key)
            continue
        others = [p for p in plans if p.status != "rejected"]
        if others:
            out[uav] = max(others, key=lambda p: p.wall_time_s)
    return out


def _uav_order(records: Sequence[Record]) -> list[str]:
    order: dict[str, None] = {}
    for r in records:
        uav = getattr(r, "uav_id", None)
        if uav is not None:
            order.setdefault(uav, None)
    return list(order)


def _rgba(rgb: tuple[int, int, int], alpha: int = 255) -> tuple[int, int, int, int]:
    return (rgb[0], rgb[1], rgb[2], alpha)


def render_rrd(
    records: Iterable[Record],
    out_path: str | os.PathLike,
    *,
    application_id: str = "atm4d",
    recording_id: str | None = None,
    blueprint=None,
    scene: bool = True,
) -> Path:
    """Write ``records`` as one Rerun recording (with a default blueprint) to ``out_path``.

    Parameters
    ----------
    records : iterable of records
        Any mix of :mod:`atm4d.common.outputs.records` records, e.g. from :func:`~atm4d.common.outputs.records.read_records`.
    out_path : path
        The ``.rrd`` file to (over)write, complete or not at all (written as a hidden temporary
        file beside it, then renamed); parent directories are created.
    application_id, recording_id : str
        Rerun store ids. Give the same ``recording_id`` to every process's file to merge them
        into one recording; ``None`` lets Rerun pick a random one.
    blueprint : rerun blueprint, None or False
        Replaces :func:`default_blueprint`; ``False`` writes no blueprint store (for all but one
        of several files to be merged: ``rerun rrd merge`` keeps every file's blueprint store).
    scene : bool
        Log the static scene (``world`` view coordinates and the airspace box). Set False in
        all but one of several files to be merged, so static data is logged once.

    Returns
    -------
    Path
        ``out_path``, complete with its footer.
    """
    rr = _rr()
    records = list(records)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    # written under a temporary name in the same folder and renamed when complete: a failed or
    # stopped render (Ctrl-C, SIGTERM) leaves neither a partial recording at out_path nor the temp file
    part = out.with_name(f".{out.name}.part{os.getpid()}")
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    try:
        if blueprint is False:
            rec.save(part)
        else:
            rec.save(part, default_blueprint=default_blueprint() if blueprint is None else blueprint)
        try:
            _log_all(rr, rec, records, scene=scene)
        finally:
            rec.disconnect()  # flush() alone writes no footer
        os.replace(part, out)
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    return out


def log_records(rec, records: Iterable[Record], *, scene: bool = True,
                color_index: dict[str, int] | None = None) -> None:
    """Log ``records`` into an open recording stream ``rec`` (a live one: see
    :mod:`atm4d.common.outputs.web_viewer`), with the layout of :func:`render_rrd`.
    ``color_index`` fixes each UAV's colour across several calls."""
    _log_all(_rr(), rec, list(records), scene=scene, color_index=color_index)


def _log_all(rr, rec, records: list[Record], *, scene: bool, color_index: dict[str, int] | None = None) -> None:
    colors = {uav: uav_color(i) for i, uav in enumerate(_uav_order(records))}
    if color_index:
        colors.update({uav: uav_color(i) for uav, i in color_index.items()})

    # --- static scene ------------------------------------------------------------------
    airspaces = [r for r in records if isinstance(r, AirspaceRecord)] if scene else []
    if scene:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if airspaces:
        edges = {a.edge_m for a in airspaces}
        if len(edges) > 1:
            log.warning("records name %d different airspace edges %s; drawing the last", len(edges), sorted(edges))
        h = 0.5 * airspaces[-1].edge_m
        rec.log(
            "world/airspace",
            rr.Boxes3D(half_sizes=[h, h, h], fill_mode="MajorWireframe", colors=[(160, 160, 160)], labels=["airspace"]),
            static=True,
        )

    if airspaces:
        for ob in airspaces[-1].obstacles:
            _log_obstacle(rr, rec, ob)

    # --- plans -------------------------------------------------------------------------
    plans = [r for r in records if isinstance(r, PlanRecord)]
    main = select_plans(plans)
    for uav, plan in main.items():
        _log_plan(rr, rec, plan, colors[uav])
    history_count: dict[str, int] = defaultdict(int)
    for p in sorted(plans, key=lambda p: p.wall_time_s):
        if p is main.get(p.uav_id) or p.status == "proposed":
            continue
        k = history_count[p.uav_id]
        history_count[p.uav_id] += 1
        alpha = 70 if p.status == "rejected" else 110
        label = f"{p.uav_id} {p.status}" + ("" if p.version is None else f" v{p.version}")
        rec.log(
            f"world/history/{p.uav_id}/{k}_{p.status}",
            rr.LineStrips3D([p.means_array], colors=[_rgba(colors[p.uav_id], alpha)], radii=[0.03], labels=[label]),
            static=True,
        )
        if p.uav_id not in main:  # a UAV that was only rejected: still show where it wanted to go
            _log_endpoints(rr, rec, p, colors[p.uav_id])
    if plans:
        ps = sorted(plans, key=lambda p: p.wall_time_s)
        texts = [
            f"{p.uav_id} {p.status}" + ("" if p.version is None else f" v{p.version}")
            + f" ({p.source}): arrival step {p.arrival_step} of {p.horizon_steps}"
            for p in ps
        ]
        levels = ["WARN" if p.status == "rejected" else "INFO" for p in ps]
        rec.send_columns(
            "log/plans",
            indexes=[rr.TimeColumn("wall", timestamp=[p.wall_time_s for p in ps])],
            columns=rr.TextLog.columns(text=texts, level=levels),
        )

    # --- telemetry ---------------------------------------------------------------------
    tele: dict[str, list[TelemetryRecord]] = defaultdict(list)
    for r in records:
        if isinstance(r, TelemetryRecord):
            tele[r.uav_id].append(r)
    for uav, rows in tele.items():
        rows.sort(key=lambda t: (t.step, t.sim_time_s))
        path = f"world/uav/{uav}/actual"
        rec.log(path, rr.Points3D.from_fields(colors=[(0, 0, 0)], radii=[0.2]), static=True)
        rec.send_columns(
            path,
            indexes=[
                rr.TimeColumn("step", sequence=[t.step for t in rows]),
                rr.TimeColumn("sim_time", duration=[t.sim_time_s for t in rows]),
            ],
            columns=rr.Points3D.columns(positions=np.array([t.position_m for t in rows], dtype=float)),
        )

    # --- decisions ---------------------------------------------------------------------
    decisions: dict[str, list[DecisionRecord]] = defaultdict(list)
    for r in records:
        if isinstance(r, DecisionRecord):
            decisions[r.source].append(r)
    for source, rows in decisions.items():
        rows.sort(key=lambda d: d.wall_time_s)
        rec.send_columns(
            f"log/{source}",
            indexes=[rr.TimeColumn("wall", timestamp=[d.wall_time_s for d in rows])],
            columns=rr.TextLog.columns(text=[d.text for d in rows], level=[d.level for d in rows]),
        )

    # --- solve metrics -----------------------------------------------------------------
    solves = [r for r in records if isinstance(r, SolveRecord)]
    by_uav: dict[str, list[tuple[int, SolveRecord]]] = defaultdict(list)
    for i, s in enumerate(solves):
        by_uav[s.uav_id].append((i, s))
    for uav, rows in by_uav.items():
        path = f"metrics/solve_time_s/{uav}"
        rec.log(path, rr.SeriesPoints(colors=[colors[uav]], names=[uav], markers=["circle"]), static=True)
        timed = [(i, s) for i, s in rows if s.wall_time_s is not None]
        untimed = [(i, s) for i, s in rows if s.wall_time_s is None]
        if timed:
            rec.send_columns(
                path,
                indexes=[
                    rr.TimeColumn("solve", sequence=[i for i, _ in timed]),
                    rr.TimeColumn("wall", timestamp=[s.wall_time_s for _, s in timed]),
                ],
                columns=rr.Scalars.columns(scalars=[s.solve_time_s for _, s in timed]),
            )
        if untimed:
            rec.send_columns(
                path,
                indexes=[rr.TimeColumn("solve", sequence=[i for i, _ in untimed])],
                columns=rr.Scalars.columns(scalars=[s.solve_time_s for _, s in untimed]),
            )


def _log_endpoints(rr, rec, plan: PlanRecord, rgb: tuple[int, int, int]) -> None:
    base = f"world/uav/{plan.uav_id}"
    hs = 0.5 * START_EDGE_FRACTION * plan.target_edge_m
    rec.log(
        f"{base}/start",
        rr.Boxes3D(centers=[plan.start_m], half_sizes=[[hs, hs, hs]], colors=[rgb], fill_mode="Solid",
                   labels=[f"{plan.uav_id} start"]),
        static=True,
    )
    ht = 0.5 * plan.target_edge_m
    rec.log(
        f"{base}/target",
        rr.Boxes3D(centers=[plan.target_m], half_sizes=[[ht, ht, ht]], colors=[rgb], fill_mode="MajorWireframe",
                   labels=[f"{plan.uav_id} target"]),
        static=True,
    )


#: buildings solid grey; geofences translucent red
BUILDING_RGBA = (130, 130, 140, 255)
ZONE_RGBA = (220, 50, 50, 80)


def prism_mesh(ob: Obstacle) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (2m, 3) and triangles of an obstacle's prism: the bottom ring, then the top ring."""
    xy = np.array(ob.polygon_m)
    m = len(xy)
    verts = np.vstack([np.c_[xy, np.full(m, ob.z_min_m)], np.c_[xy, np.full(m, ob.z_max_m)]])
    tris = []
    for k in range(m):  # the sides
        a, b = k, (k + 1) % m
        tris += [(a, b, m + b), (a, m + b, m + a)]
    for k in range(1, m - 1):  # the bottom and the top, as fans (the polygon is convex)
        tris += [(0, k + 1, k), (m, m + k, m + k + 1)]
    return verts, np.array(tris, dtype=np.uint32)


def _log_obstacle(rr, rec, ob: Obstacle) -> None:
    """A building or a geofence, at ``world/obstacles/<id>``; a time-windowed one shown only in
    its window of the step timeline."""
    path = f"world/obstacles/{ob.id}"
    rgba = BUILDING_RGBA if ob.source == BUILDING else ZONE_RGBA
    verts, tris = prism_mesh(ob)
    mesh = rr.Mesh3D(vertex_positions=verts, triangle_indices=tris, albedo_factor=rgba)
    if ob.active_steps is None:
        rec.log(path, mesh, static=True)
        return
    first, last = ob.active_steps
    rec.set_time("step", sequence=first)
    rec.log(path, mesh)
    rec.set_time("step", sequence=last + 1)
    rec.log(path, rr.Clear(recursive=False))
    rec.reset_time()


def _log_plan(rr, rec, plan: PlanRecord, rgb: tuple[int, int, int]) -> None:
    base = f"world/uav/{plan.uav_id}"
    mu = plan.means_array
    r = plan.radii_array
    n = mu.shape[0]
    steps = plan.start_step + np.arange(n, dtype=np.int64)  # on the airspace clock (0 in a batch run)
    indexes = [
        rr.TimeColumn("step", sequence=steps),
        rr.TimeColumn("sim_time", duration=steps * plan.dt_s),
    ]
    label = plan.uav_id + ("" if plan.version is None else f" v{plan.version}")
    rec.log(f"{base}/plan", rr.LineStrips3D([mu], colors=[rgb], radii=[0.06], labels=[label]), static=True)
    # Static style, temporal geometry: different components, so they combine (never log the same
    # component both static and temporal: the static one would hide the other).
    rec.log(
        f"{base}/safety",
        rr.Ellipsoids3D.from_fields(fill_mode=SAFETY_FILL_MODE, colors=[_rgba(rgb, 180)]),
        static=True,
    )
    rec.send_columns(
        f"{base}/safety",
        indexes=indexes,
        columns=rr.Ellipsoids3D.columns(centers=mu, half_sizes=np.c_[r, r, r]),
    )
    rec.log(f"{base}/mean", rr.Points3D.from_fields(colors=[rgb], radii=[0.3]), static=True)
    rec.send_columns(f"{base}/mean", indexes=indexes, columns=rr.Points3D.columns(positions=mu))
    if plan.start_step:  # live: the plan appears at its departure and is gone after its last row
        rec.set_time("step", sequence=int(steps[-1]) + 1)
        rec.set_time("sim_time", duration=(int(steps[-1]) + 1) * plan.dt_s)
        for part in ("safety", "mean"):
            rec.log(f"{base}/{part}", rr.Clear(recursive=False))
    _log_endpoints(rr, rec, plan, rgb)


# --------------------------------------------------------------------------- merging


def rerun_cli_command() -> list[str]:
    """argv prefix that runs the Rerun CLI bundled with the installed rerun-sdk.

    Tried in order: ``$RERUN_CLI_PATH``; the native binary in the ``rerun_cli`` package;
    ``rerun`` next to the Python executable (the venv's wrapper); ``rerun`` on PATH;
    ``python -m rerun_cli``.
    """
    env = os.environ.get("RERUN_CLI_PATH")
    if env and Path(env).is_file():
        return [env]
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        native = Path(spec.origin).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if native.is_file() and os.access(native, os.X_OK):
            return [str(native)]
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return [str(beside)]
    found = shutil.which("rerun")
    if found:
        return [found]
    if spec is not None:
        return [sys.executable, "-m", "rerun_cli"]
    raise FileNotFoundError("no Rerun CLI found: install rerun-sdk (it bundles the `rerun` binary)")


def merge_rrd(inputs: Sequence[str | os.PathLike], out: str | os.PathLike, *, timeout_s: float = 300.0) -> Path:
    """Merge ``.rrd`` files into ``out`` with ``rerun rrd merge`` (keeps the blueprint store).

    Files with the same application and recording ids become one recording. Raises
    FileNotFoundError for a missing input and RuntimeError when the CLI fails.
    """
    paths = [Path(p) for p in inputs]
    if not paths:
        raise ConfigError("merge_rrd needs at least one input file")
    for p in paths:
        if not p.is_file():
            raise FileNotFoundError(f"rrd input not found: {p}")
    dst = Path(out)
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.resolve() in {p.resolve() for p in paths}:
        raise ConfigError(f"merge output {dst} is also an input")
    cmd = [*rerun_cli_command(), "rrd", "merge", *map(str, paths), "-o", str(dst)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as exc:
        raise RuntimeError(f"`rerun rrd merge` timed out after {timeout_s} s") from exc
    if proc.returncode != 0 or not dst.is_file():
        raise RuntimeError(f"`rerun rrd merge` failed (exit {proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return dst


# --------------------------------------------------------------------------- plan files


def render_plan_file(
    plan_json_path: str | os.PathLike,
    out_rrd: str | os.PathLike,
    *,
    extra_records: Iterable[Record] = (),
    application_id: str = "atm4d",
    recording_id: str | None = None,
) -> Path:
    """Render a plan file (``atm4d.plans/1``, read by ``atm4d.common.outputs.planfile.read_plan_file``).

    The run's records come from :func:`~atm4d.common.outputs.records.records_from_run`, with wall times
    starting at the file's modification time (so re-rendering a file is reproducible apart
    from Rerun's own ids). ``extra_records`` (e.g. telemetry of a Monte Carlo run) are added.
    """
    try:
        from atm4d.common.outputs import planfile  # imported lazily: rendering records needs no plan-file code
    except ModuleNotFoundError as exc:
        if exc.name not in ("atm4d.common.outputs.planfile", f"{__package__}.planfile"):
            raise
        raise RuntimeError("atm4d.common.outputs.planfile is not available: cannot read plan files yet") from exc
    path = Path(plan_json_path)
    run = planfile.read_plan_file(path)
    records = records_from_run(run, wall_time0_s=path.stat().st_mtime)
    records.extend(extra_records)
    return render_rrd(records, out_rrd, application_id=application_id, recording_id=recording_id)
