"""The ``atm4d reproduce`` handler: run one experiment and print its console summary."""

from __future__ import annotations

import argparse
import sys
from typing import Any, Mapping

from atm4d.common.errors import ConfigError
from atm4d.reproduce.config import config_from_args
from atm4d.reproduce.experiments import EXPERIMENT_FUNCS
from atm4d.reproduce.formatting import _ci_text, _fmt_hms, _num
from atm4d.reproduce.paper import DEFAULT_OUT, EXPERIMENTS, PAPER


def _print_summary(exp: str, s: Mapping[str, Any]) -> None:
    out = []
    if exp == "table2":
        for a in s["approaches"].values():
            out.append(f"{a['label']}: mean admitted {a['mean']:.2f} {_ci_text(a['ci95'])} over {a['n_sims']} sims "
                       f"(paper {PAPER['table2_mean'].get(a['approach'], '-')}); stops {a['stops']}")
    elif exp == "fig5":
        for a in s["approaches"].values():
            out.append(a["label"] + ": " + ", ".join(f"k={r['k']}: {r['mean_s']:.1f} s" for r in a["rows"]))
    elif exp == "fig6":
        for x in s["scenarios"].values():
            out.append(f"l = {x['edge_m']:g} m: all admitted in {x['n_all_admitted']}/{x['n_sims']}, mean admitted "
                       f"{x['mean_admitted_total']:.2f}/{x['n_requests']}, mean flying time {_num(x['mean_flying_time_s'])} s")
    elif exp == "toy":
        for c in s["cases"]:
            parts = []
            for who in ("dist", "rand", "cent"):
                x = c.get(who)
                if x:
                    parts.append(f"{who} {x['aggregate_s'] if x['aggregate_s'] is not None else x['status']}")
            out.append(f"k={c['k']}: " + ", ".join(parts) + (f"; saving {c['saving_dist_s']:g} s" if
                                                            c.get("saving_dist_s") is not None else ""))
        mc = s.get("montecarlo")
        if mc:
            out.append(f"Monte Carlo: {mc['runs']} runs, {mc['total_collisions']} collisions, min distance "
                       f"{mc['overall_min_distance_m']:.2f} m, peaks {mc['pdf_peaks_m']}")
    elif exp == "sensitivity":
        for r in s["readings"]:
            out.append(f"{r['reading']}: score {_num(r['score']['score'], '.3f')}")
    for line in out:
        print(line)


def run(args: argparse.Namespace) -> int:
    """``atm4d reproduce`` handler: run one experiment (or write the report); returns the exit code."""
    exp = args.experiment
    if exp not in EXPERIMENT_FUNCS:
        raise ConfigError(f"unknown experiment {exp!r} (known: {', '.join(EXPERIMENTS)})")
    from atm4d.common.process.outpaths import check_outputs

    # the data directory is created (it is where the runs go, ./runs/reproduce by default); a
    # folder the user names must lie inside an existing one
    check_outputs(dirs=[("--docs", getattr(args, "docs", None))] + ([] if exp == "report" or getattr(args, "out", DEFAULT_OUT) in (None, DEFAULT_OUT) else
                                                  [("--out", args.out)]))
    cfg = config_from_args(args)
    summary, stats = EXPERIMENT_FUNCS[exp](cfg)
    if exp != "report":
        _print_summary(exp, summary)
        print(f"wrote {cfg.out / exp}/ (summary.json, CSV, figures/); {stats.ran} simulations run, "
              f"{stats.resumed} resumed, {stats.solves} solves, {_fmt_hms(stats.elapsed_s)} elapsed")
    if stats.violations:
        print(f"atm4d reproduce: FAILED: {stats.violations} validator violation(s) in admitted plans "
              "(see the records' result.validation)", file=sys.stderr)
    if stats.errors:
        print(f"atm4d reproduce: FAILED: {len(stats.errors)} simulation(s) crashed; rerun to retry them", file=sys.stderr)
    return 1 if (stats.violations or stats.errors) else 0
