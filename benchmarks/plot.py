"""The figure of a planner benchmark: each formulation's solve times as an empirical CDF.

Run ``python -m benchmarks.plot RESULT.json [--png OUT.png]`` on a JSON that
``python -m benchmarks.planner --json`` wrote (those in ``benchmarks/results/`` among them);
``python -m benchmarks.planner --png OUT.png`` draws the same figure at the end of its run. One
figure per workload in the file, the formulations side by side on a log time axis, with the
paper's 1 s step, the run's time limit and the 95 % level drawn in: a curve that crosses the
95 % line left of a time has its p95 below that time, and the time at which a curve reaches
the top is its slowest solve.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from atm4d.common.errors import ConfigError

#: the workloads of benchmarks.planner, in the order it runs them (a result has some of them)
WORKLOADS = ("table2", "large", "central", "live")
STEP_S = 1.0  # the paper's sampling step: a plan later than that is late


def figure_paths(path: str | Path, workloads: list[str]) -> dict[str, Path]:
    """One file per workload: ``path`` itself for one, ``STEM_WORKLOAD.SUFFIX`` beside it for several."""
    p = Path(path)
    if len(workloads) == 1:
        return {workloads[0]: p}
    return {w: p.with_name(f"{p.stem}_{w}{p.suffix}") for w in workloads}


def solve_times(result: dict, workload: str) -> dict[str, tuple[list[float], list[str]]]:
    """Wall seconds and status of every solve (request, for ``live``) per formulation, in the
    result's order."""
    try:
        solves = result[workload]["solves"]
        return {form: ([float(s["wall_s"]) for s in rows], [str(s["status"]) for s in rows])
                for form, rows in solves.items()}
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ConfigError(f"the {workload!r} part has no solve times per formulation ({exc!r})") from None


def legend(form: str, times: np.ndarray, statuses: list[str]) -> str:
    """``form`` with its p95, max and total, and the solves that ended undecided (they end the
    curve at the time limit)."""
    text = f"{form}: p95 {np.percentile(times, 95):.2f} s, max {times.max():.2f} s, total {times.sum():.1f} s"
    for status, one, many in (("time_limit", "time limit", "time limits"), ("feasible", "with a gap", "with a gap")):
        if n := statuses.count(status):
            text += f", {n} {one if n == 1 else many}"
    return text


def plot_result(result: dict, path: str | Path) -> list[Path]:
    """Draw each workload of ``result`` (a benchmarks.planner JSON) into its file; the paths written."""
    from atm4d.common.outputs.plots import plot_cdf

    workloads = [w for w in WORKLOADS if w in result]
    if not workloads:
        raise ConfigError(f"no workload of {', '.join(WORKLOADS)} in the result")
    limit = result.get("time_limit_s")
    what = f"reading {result.get('reading', '?')}, variant {result.get('variant', '?')}" + (
        ", obstacle-free bound before the turn" if result.get("bound_before_turn") else "")
    written = []
    for w, out in figure_paths(path, workloads).items():
        series = {}
        for form, (times, statuses) in solve_times(result, w).items():
            t = np.asarray(times, dtype=float)
            if t.size:
                series[legend(form, t, statuses)] = t
        if not series:
            raise ConfigError(f"the {w!r} part has no solves")
        vlines = {f"one step ({STEP_S:g} s)": STEP_S}
        if isinstance(limit, (int, float)) and limit > STEP_S:
            vlines[f"time limit ({limit:g} s)"] = float(limit)
        per = "request" if w == "live" else "solve"
        written.append(plot_cdf(series, out, f"wall time per {per} [s] (log scale)",
                                ylabel=f"share of the {per}s", title=f"{w}: {what}", log_x=True,
                                vlines=vlines, hlines={"95 %": 0.95}, legend_below=True))
    return written


def main(argv: list[str] | None = None) -> int:
    from atm4d.common.process.contract import entry_point
    from atm4d.common.process.flags import figure_suffixes

    def add_args(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("result", help="a JSON written by python -m benchmarks.planner --json")
        ap.add_argument("--png", default=None, metavar="OUT.png",
                        help=f"the figure ({figure_suffixes()}; default: the result's path with .png); with "
                             "several workloads in the result, one file per workload, named OUT_WORKLOAD.png")

    def run(args: argparse.Namespace) -> int:
        from atm4d.common.process.outpaths import check_outputs

        src = Path(args.result)
        out = args.png or str(src.with_suffix(".png"))
        check_outputs(figures=[("--png", out)])
        try:
            result = json.loads(src.read_text())
        except OSError as exc:
            raise ConfigError(f"{args.result}: cannot be read ({exc.strerror or exc})") from None
        except ValueError as exc:
            raise ConfigError(f"{args.result}: not JSON ({exc})") from None
        if not isinstance(result, dict):
            raise ConfigError(f"{args.result}: not a benchmarks.planner result")
        try:
            paths = plot_result(result, out)
        except ConfigError as exc:
            raise ConfigError(f"{args.result}: {exc}") from None
        for p in paths:
            print(f"wrote {p}")
        return 0

    return entry_point("python -m benchmarks.plot", __doc__.splitlines()[0], add_args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
