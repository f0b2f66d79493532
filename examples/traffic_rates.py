"""A live-traffic study over arrival rates, on ``live_6_1`` (the 30 m cube, closed loop).

For each rate, a short session of the live service: the NM on the airspace clock and one agent
process per arriving UAV (Poisson arrivals, seeded), on the simulated clock (the default), so the
same seed gives the same figures on any machine. Prints, per rate, the requests, the share
admitted, the median delay from request to departure (simulated seconds) and the landed count,
and writes ``traffic_rates.csv`` (one row per request and rate).

    python examples/traffic_rates.py            # 10, 20, 40 and 80 per minute, 60 s each
    python examples/traffic_rates.py --quick    # 20 and 60 per minute, 15 s each
"""

from __future__ import annotations

import argparse
import csv
import statistics

import atm4d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two rates, short sessions")
    args = ap.parse_args()
    rates = [20.0, 60.0] if args.quick else [10.0, 20.0, 40.0, 80.0]
    duration_s = 15.0 if args.quick else 60.0

    rows = []
    print("rate/min  requests  admitted  delay p50 [s]  landed")
    for rate in rates:
        res = atm4d.traffic("live_6_1", rate_per_min=rate, duration_s=duration_s, seed=1)
        s = res.summary()
        requests = res.rows()
        dt_s = res.scenario.params.planning.dt_s
        delay = [r["departure_step"] * dt_s - r["request_time_s"] for r in requests if r["status"] == "flown"]
        n = s["requests"] or 0  # None if the NM wrote no summary (its problem is then listed)
        share = f"{(s['admitted'] or 0) / n:.0%}" if n else "-"
        p50 = f"{statistics.median(delay):.1f}" if delay else "-"
        print(f"{rate:8.0f}  {n:8d}  {share:>8}  {p50:>13}  {s['landed']:6d}"
              + ("" if res.ok else f"  problems: {s['problems']}"))
        rows += [{"rate_per_min": rate, **r} for r in requests]

    with open("traffic_rates.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        w.writeheader()
        w.writerows(rows)
    print("wrote traffic_rates.csv")


if __name__ == "__main__":
    main()
