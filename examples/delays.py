"""The toy scenario (Section 6.2) as a swarm under message delays.

Runs ``toy_6_2`` as an NM process plus one process per UAV, with every message delayed by
0, 0.2, 0.5 and 1.0 s (a :class:`atm4d.Fault` on ``atm4d/**``), and shows how many UAVs are
admitted, how long each waits for its decision (from its start to the NM's decision) and the
aggregate flying time, against the delay. Writes ``delays.png`` and ``delays.csv`` (one row per
UAV and delay) in the current folder.

    python examples/delays.py            # the four delays
    python examples/delays.py --quick    # 0 and 0.5 s only
"""

from __future__ import annotations

import argparse
import csv
import statistics

import atm4d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two delays instead of four")
    ap.add_argument("--out", default="delays.png", help="the figure (default delays.png)")
    args = ap.parse_args()
    delays_s = [0.0, 0.5] if args.quick else [0.0, 0.2, 0.5, 1.0]

    rows = []
    for delay in delays_s:
        faults = [atm4d.Fault(delay_s=delay)] if delay else []
        res = atm4d.swarm("toy_6_2", faults=faults, timeout_s=300)
        s = res.summary()
        latency = [r["decision_latency_s"] for r in res.rows() if r["decision_latency_s"] is not None]
        print(f"delay {delay:.1f} s: admitted {s['admitted']}/{s['uavs']}, mean decision latency "
              f"{statistics.fmean(latency):.2f} s, aggregate flying time {s['aggregate_flying_time_s']} s"
              + ("" if res.ok else f"  (problems: {s['problems']})"))
        rows += [{"delay_s": delay, **r} for r in res.rows()]

    with open("delays.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def per_delay(key, how):
        return [how([r[key] for r in rows if r["delay_s"] == d and r[key] is not None] or [0]) for d in delays_s]

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
    admitted = [sum(r["status"] == "admitted" for r in rows if r["delay_s"] == d) for d in delays_s]
    for ax, values, label in [(axes[0], admitted, "admitted UAVs"),
                              (axes[1], per_delay("decision_latency_s", statistics.fmean), "mean decision latency [s]"),
                              (axes[2], per_delay("flying_time_s", sum), "aggregate flying time [s]")]:
        ax.plot(delays_s, values, "o-")
        ax.set_xlabel("message delay [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(0, max(admitted) + 1)
    fig.suptitle("toy_6_2 as a swarm under message delays")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out} and delays.csv")


if __name__ == "__main__":
    main()
