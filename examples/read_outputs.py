"""Reading a plan file and a Rerun recording back, for one's own analysis.

Plans ``two_uav_demo`` (or takes a plan file given with ``--plans``), then

* reads the plan file (``atm4d.plans/1``) with :func:`atm4d.common.outputs.planfile.read_plan_file`:
  each admitted UAV's mean path, safety radii and arrival, and the smallest distance between
  the two paths' means over the horizon;
* renders its recording (``plans.rrd``, as ``atm4d swarm --record`` or the viewer would show
  it) and reads the recording back with rerun-sdk's :class:`rerun.chunk.RrdReader`: each
  chunk's columns as a pyarrow record batch, here the UAVs' mean positions per step, checked
  against the plan file's.

    python examples/read_outputs.py                      # plans two_uav_demo first
    python examples/read_outputs.py --plans PLANS.json   # your own plan file
    python examples/read_outputs.py --quick              # (the same, with a 10 s time limit)
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

import atm4d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plans", default=None, help="a plan file to read (default: plan two_uav_demo into plans.json)")
    ap.add_argument("--quick", action="store_true", help="a short solver time limit")
    args = ap.parse_args()
    path = args.plans
    if path is None:
        path = "plans.json"
        atm4d.plan("two_uav_demo", time_limit_s=10.0 if args.quick else None).to_plan_file(path)

    # --- the plan file
    from atm4d.common.outputs.planfile import read_plan_file

    run = read_plan_file(path)
    dt = run.params.planning.dt_s
    plans = {o.request.uav_id: o.plan for o in run.outcomes if o.admitted}
    print(f"{path}: {run.mode}, {len(plans)} of {len(run.outcomes)} admitted")
    for uav, p in plans.items():
        speed = np.linalg.norm(p.mean_states[:, 3:], axis=1)
        print(f"  {uav}: arrives at step {p.arrival_step} ({p.arrival_step * dt:.0f} s), top speed {speed.max():.2f} m/s, "
              f"safety radius {p.radii_m[1]:.2f} .. {p.radii_m.max():.2f} m")
    for (a, pa), (b, pb) in itertools.combinations(plans.items(), 2):
        gap = np.linalg.norm(pa.positions_m - pb.positions_m, axis=1)  # same clock: start_step 0 here
        print(f"  {a}-{b}: closest means {gap.min():.2f} m at step {int(gap.argmin())}")

    # --- the recording
    from atm4d.common.outputs.rerun_render import render_plan_file
    from rerun.chunk import RrdReader

    rrd = render_plan_file(path, "plans.rrd")
    steps_read = 0
    for chunk in RrdReader(rrd).stream():
        uav = chunk.entity_path.split("/")[3] if chunk.entity_path.startswith("/world/uav/") else None
        if uav is None or not chunk.entity_path.endswith("/mean") or chunk.is_static:
            continue
        batch = chunk.to_record_batch()  # a pyarrow RecordBatch: one row per logged step
        steps = batch.column("step").to_pylist()
        positions = np.array([cell[0] for cell in batch.column("Points3D:positions").to_pylist()])
        expected = plans[uav].positions_m[: len(steps)]
        if not np.allclose(positions, expected, atol=1e-3):  # (float32 in the recording)
            raise SystemExit(f"{rrd}: {uav}'s positions differ from the plan file's")
        steps_read += len(steps)
        print(f"  {rrd}: {uav}'s mean at {len(steps)} steps, the same as in the plan file")
    print(f"read {steps_read} positions back from {rrd}")


if __name__ == "__main__":
    main()
