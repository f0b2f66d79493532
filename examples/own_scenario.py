"""A scenario written from scratch, planned open and closed loop.

The scenario is a TOML string (the format of docs/scenario-format.md): a 40 m cube and three
UAVs crossing at its centre along the three axes. It is written to a file, loaded with
:func:`atm4d.load_scenario` and planned as written (open loop) and with ``safety.uncertainty = closed_loop`` given as an override; the
rows of each plan are printed, and the open-loop plans written to ``own_plans.json`` (look at
them with ``atm4d show own_plans.json --png own.png``).

    python examples/own_scenario.py
    python examples/own_scenario.py --quick    # open loop only, 10 s per solve
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import atm4d

SCENARIO = """
name = "three_crossing"
description = "three UAVs crossing near the centre of a 40 m cube"
seed = 0

[airspace]
edge_m = 40.0

[planning]
horizon_steps = 20

[[uav]]
id = "north"
start = [0.0, 20.0, 0.0]
target = [0.0, -20.0, 0.0]

[[uav]]
id = "east"
start = [20.0, 0.0, 0.0]
target = [-20.0, 0.0, 0.0]
speed_m_s = 1.0

[[uav]]
id = "up"
start = [0.0, 0.0, -20.0]
target = [0.0, 0.0, 20.0]
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="open loop only, a short time limit")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "three_crossing.toml"
        path.write_text(SCENARIO)
        scenario = atm4d.load_scenario(path, {"planning.time_limit_s": 10.0} if args.quick else None)
    print(f"{scenario.name}: {len(scenario.requests)} UAVs in a {scenario.params.airspace.edge_m:g} m cube")

    results = {"open loop": atm4d.plan(scenario)}
    results["open loop"].to_plan_file("own_plans.json")
    if not args.quick:
        # the same UAVs flown closed loop: overrides on a loaded scenario change its parameters
        results["closed loop"] = atm4d.plan(scenario, overrides={"safety.uncertainty": "closed_loop"})
    for name, res in results.items():
        s = res.summary()
        print(f"\n{name}: {s['admitted']} of {s['uavs']} admitted, aggregate flying time "
              f"{s['aggregate_flying_time_s']:.0f} s")
        for r in res.rows():
            how = (f"arrives at step {r['arrival_step']}" if r["status"] == "admitted" else r["reason"])
            print(f"  {r['uav']:6s} {r['status']:9s} {how}; solved in {r['solve_time_s']:.2f} s")
    print("\nwrote own_plans.json")


if __name__ == "__main__":
    main()
