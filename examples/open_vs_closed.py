"""Open against closed loop on the Section 6.1 set-up (``paper_6_1``), over a few seeds.

Plans each seed's 8 UAVs twice in process, flown open loop (the paper) and closed loop
(``safety.uncertainty = closed_loop``: the means tracked by feedback, so the safety spheres
stay small), and compares how many UAVs each admits and their aggregate flying time. Writes
``open_vs_closed.png`` and ``open_vs_closed.csv`` (one row per seed, loop and UAV).

    python examples/open_vs_closed.py            # seeds 0..4
    python examples/open_vs_closed.py --quick    # seed 0, 10 s per solve
"""

from __future__ import annotations

import argparse
import csv

import atm4d

LOOPS = {"open loop": {}, "closed loop": {"safety.uncertainty": "closed_loop"}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed and a short time limit")
    ap.add_argument("--out", default="open_vs_closed.png", help="the figure (default open_vs_closed.png)")
    args = ap.parse_args()
    seeds = [0] if args.quick else [0, 1, 2, 3, 4]
    time_limit_s = 10.0 if args.quick else None  # None: the scenario's own

    admitted: dict[str, list[int]] = {loop: [] for loop in LOOPS}
    rows = []
    for seed in seeds:
        for loop, overrides in LOOPS.items():
            res = atm4d.plan("paper_6_1", seed=seed, overrides=overrides, time_limit_s=time_limit_s)
            s = res.summary()
            admitted[loop].append(s["admitted"])
            print(f"seed {seed}, {loop}: admitted {s['admitted']}/{s['uavs']}, "
                  f"aggregate flying time {s['aggregate_flying_time_s']:.0f} s")
            rows += [{"seed": seed, "loop": loop, **r} for r in res.rows()]

    with open("open_vs_closed.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    width = 0.38
    for k, (loop, counts) in enumerate(admitted.items()):
        ax.bar([i + (k - 0.5) * width for i in range(len(seeds))], counts, width, label=loop)
    ax.set_xticks(range(len(seeds)), [f"seed {s}" for s in seeds])
    ax.set_ylabel("admitted UAVs (of 8)")
    ax.set_title("paper_6_1: open against closed loop")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out} and open_vs_closed.csv")


if __name__ == "__main__":
    main()
