"""``atm4d traffic``: parse the flags, run the session, print the summary.

Exit codes: 0 every check passed, 1 a process or a check failed, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from atm4d.common.process import contract

EXIT_OK, EXIT_FAIL = contract.OK, contract.FAILED


def cmd_traffic(args: Any) -> int:
    """Handler of ``atm4d traffic``."""
    from atm4d.common.process.outpaths import check_outputs

    check_outputs(files=[("--out", args.out), ("--summary-json", args.summary_json), ("--record", args.record)],
                  dirs=[("--workdir", args.workdir)])
    from atm4d.nm import live_clock_config
    from atm4d.scenarios.overrides import overrides_from_args
    from atm4d.traffic.launcher import live_nm_args, run_traffic

    clock = live_clock_config(args)  # the live NM's flags, refused here (exit 2), not by the NM process later
    from atm4d.common.wire.faults import parse_fault_specs

    faults = parse_fault_specs(args.faults)  # a bad spec refused before any process starts
    from atm4d.scenarios.loader import load_zone

    zones = [(step, load_zone(path)) for step, path in args.zones_at]  # (refused here too: exit 2)

    err = (lambda line: print(line, file=sys.stderr, flush=True)) if not args.quiet else None
    try:
        res = run_traffic(args.scenario, rate_per_min=args.rate, duration_s=args.duration, time_scale=clock.time_scale,
                          clock=clock.clock,
                          seed=args.seed or 0, max_delay_s=args.max_delay, max_agents=args.max_agents,
                          lead_s=clock.lead_s, times_s=args.times, plant=args.plant, plant_share=args.plant_share, overrides=overrides_from_args(args) or None,
                          out=args.out, workdir=args.workdir, progress=err, record=args.record, pads=args.pads,
                          faults=faults, zones=zones,
                          nm_args=live_nm_args(variant=args.variant, formulation=args.formulation,
                                               turn_budget_s=args.turn_budget, max_undecided=args.max_undecided,
                                               fallback_after=args.fallback_after,
                                               parallel_turns=args.parallel_turns))
    except RuntimeError as exc:
        print(f"atm4d traffic: {exc}", file=sys.stderr)
        return EXIT_FAIL
    print("\n".join(res.summary_lines()))
    if res.workdir:
        print(f"logs: {res.workdir}")
    if args.summary_json:
        Path(args.summary_json).write_text(json.dumps(res.as_dict(), indent=1, default=str))
    return EXIT_OK if res.ok else EXIT_FAIL
