"""The flood figure: a swarm with and without a flood of fake requests.

    python benchmarks/flood.py [--scenario paper_6_1] [--rate 10000] [--duration 20] [--json out.json]

Runs the scenario's swarm (real NM and agent processes over Zenoh on loopback, open mode: the
worst case, an anonymous client reaching the NM) twice: without a flood, then with ``--rate``
well-formed requests a second under fake ids from one client, starting with the swarm and lasting
``--duration`` seconds. Prints each UAV's decision and the agent's wall time (start to decision)
(agent start to the NM's decision) in both runs, the NM's planning time and peak RSS, and what the
NM's intake dropped. The agents fly in real time (time scale 1), so the NM serves the swarm -- and
takes the flood -- for the flood's whole duration.
"""

from __future__ import annotations

import argparse
import json
import math
import time


def one_run(sc, flood_hz: float, duration_s: float) -> dict:
    from atm4d.common.wire.zenoh_transport import free_port, loopback_endpoint
    from atm4d.swarm import run_swarm
    from atm4d.swarm.flood import Flooder

    ep = loopback_endpoint(free_port())
    flooder = Flooder(ep, rate_hz=flood_hz, duration_s=duration_s).start() if flood_hz > 0 else None
    t0 = time.monotonic()
    try:
        # the agents fly in real time, so the NM serves (and is flooded) for the whole flood
        res = run_swarm(sc, listen=[ep], timeout_s=300, time_scale=1.0, secure=False)
    finally:
        if flooder is not None:
            flooder.join(duration_s + 35)  # the whole flood, also after the swarm is done
    s = res.nm_summary
    return {"flood": None if flooder is None else flooder.stats.as_dict(), "ok": res.ok,
            "problems": res.problems, "wall_s": time.monotonic() - t0, "planning_s": res.planning_s,
            "nm_peak_rss_mib": s.get("peak_rss_mib"), "nm_intake": s.get("intake", {}),
            "nm_refusals": s.get("refusals_by_code", {}),
            "uavs": {a.uav_id: {"status": a.status, "decided_s": a.decided_s, "solve_s": a.solve_time_s}
                     for a in res.agents}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.flood", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="paper_6_1")
    p.add_argument("--rate", type=float, default=10_000.0)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    from atm4d.common.errors import ConfigError
    from atm4d.common.process.outpaths import check_outputs
    from atm4d.swarm import load_scenario_for_swarm
    from atm4d.swarm.flood import check_flood

    try:  # refused before the two swarms run (each takes the flood's whole duration)
        check_flood(args.rate, args.duration)
        check_outputs(files=[("--json", args.json)])
        sc = load_scenario_for_swarm(args.scenario)
    except ConfigError as exc:
        p.error(str(exc))
    base = one_run(sc, 0.0, args.duration)
    flood = one_run(sc, args.rate, args.duration)
    print(f"{'uav':6} {'no flood: decided after':>24} {'flood: decided after':>24}")
    for u in base["uavs"]:
        a, b = base["uavs"][u], flood["uavs"].get(u, {})
        print(f"{u:6} {a['status']:>10} {a['decided_s']:9.2f} s  {b.get('status', '?'):>10} "
              f"{b.get('decided_s', math.nan):9.2f} s")
    for name, r in (("no flood", base), ("flood", flood)):
        f = r["flood"] or {}
        print(f"{name}: ok {r['ok']}, wall {r['wall_s']:.1f} s, planning {r['planning_s']:.2f} s, NM peak RSS "
              f"{r['nm_peak_rss_mib']:.0f} MiB, flood sent {f.get('sent', 0)} at {f.get('rate_hz', 0):.0f}/s, "
              f"NM intake dropped {r['nm_intake']}, refusal notices {r['nm_refusals']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"no_flood": base, "flood": flood}, fh, indent=1)
    return 0 if base["ok"] and flood["ok"] else 1


if __name__ == "__main__":
    from benchmarks import run_command

    run_command(main, "python -m benchmarks.flood")
