"""Live-service latency: `atm4d traffic` sessions, one per seed, and what planning cost there.

Run ``python -m benchmarks.live [--scenario live_6_1] [--rate 32/min] [--duration 10min]
[--time-scale 1] [--seeds 1,2] [--json out.json]`` from the repository root. Each seed is one
session (the NM and one agent process per UAV, in real time by default). Prints one row per
session: requests, admitted, rejected, decision latency (request to decision) and turn time
(grant to submission) p50 / p95 / max against the step, the lead the NM ended with, airborne on
average, collisions, and the NM's CPU time. No timing is asserted: these are figures to read.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from atm4d.traffic.flags import parse_duration, parse_rate

COLUMNS = ("seed", "requests", "admitted", "rejected", "decision p50/p95/max s", "turn p50/p95/max s",
           "step s", "lead", "airborne", "collisions", "NM CPU s")


def _pct(d: Any) -> str:
    if not isinstance(d, dict):
        return "n/a"
    return "/".join("n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}"
                    for v in (d.get("p50"), d.get("p95"), d.get("max")))


def row(seed: int, figures: dict[str, Any]) -> list[str]:
    """One table row of a session's figures (``TrafficResult.figures()``)."""
    f = figures
    airborne = f.get("mean_airborne")
    return [str(seed), str(f.get("requests")), str(f.get("admitted")), str(sum((f.get("rejected") or {}).values())),
            _pct(f.get("decision_latency_s")), _pct(f.get("turn_s")), f"{f.get('step_wall_s')}",
            str(f.get("lead_steps")), "n/a" if airborne is None else f"{airborne:.2f}", str(f.get("collisions")),
            "n/a" if f.get("nm_cpu_s") is None else f"{f['nm_cpu_s']:.1f}"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.live", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="live_6_1")
    p.add_argument("--rate", type=parse_rate, default=None, metavar="N/min")
    p.add_argument("--duration", type=parse_duration, default=parse_duration("2min"), metavar="T")
    p.add_argument("--time-scale", type=float, default=1.0)
    p.add_argument("--seeds", default="1", help="comma-separated seeds, one session each")
    p.add_argument("--json", default=None, metavar="OUT.json")
    args = p.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        p.error(f"--seeds: not a list of ints: {args.seeds!r}")
    from atm4d.common.errors import ConfigError
    from atm4d.common.process.outpaths import check_outputs
    from atm4d.traffic.launcher import run_traffic

    try:
        check_outputs(files=[("--json", args.json)])  # refused before any session starts
    except ConfigError as exc:
        print(f"benchmarks.live: error: {exc}", file=sys.stderr)
        return 2

    rows, out = [], []
    for seed in seeds:
        print(f"session seed {seed} ...", file=sys.stderr, flush=True)
        try:
            res = run_traffic(args.scenario, rate_per_min=args.rate, duration_s=args.duration,
                              time_scale=args.time_scale, seed=seed,
                              progress=lambda line: print(line, file=sys.stderr, flush=True))
        except ConfigError as exc:
            print(f"benchmarks.live: error: {exc}", file=sys.stderr)
            return 2
        rows.append(row(seed, res.figures()))
        out.append({"seed": seed, "ok": res.ok, "figures": res.figures(), "problems": res.problems})
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(COLUMNS)]
    print("  ".join(c.ljust(w) for c, w in zip(COLUMNS, widths)))
    for r in rows:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"scenario": args.scenario, "rate_per_min": args.rate, "duration_s": args.duration,
                       "time_scale": args.time_scale, "sessions": out}, fh, indent=1, default=str)
    return 0 if all(o["ok"] for o in out) else 1


if __name__ == "__main__":
    from benchmarks import run_command

    run_command(main, "python -m benchmarks.live")
