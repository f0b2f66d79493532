"""``atm4d swarm`` (and ``python -m atm4d.swarm``): parse the flags, run, print the summary.

Exit codes: 0 every check passed, 1 a process or a check failed, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from atm4d.common.process import contract

EXIT_OK, EXIT_FAIL = contract.OK, contract.FAILED  # (bad input and Ctrl-C: contract.entry_point)


def cmd_swarm(args: Any) -> int:
    """Handler of ``atm4d swarm``."""
    from atm4d.common.process.outpaths import check_outputs

    png = getattr(args, "png", None)
    check_outputs(files=[("--out", args.out), ("--record", args.record), ("--summary-json", args.summary_json)],
                  dirs=[("--workdir", args.workdir)], figures=[("--png", png)])
    from atm4d.common.outputs.web_viewer import RecordsTail, open_viewer, serve_until_interrupted
    from atm4d.common.process.flags import plan_choice
    from atm4d.scenarios.overrides import overrides_from_args
    from atm4d.swarm.children import Workdir
    from atm4d.swarm.launcher import discard_workdir, run_swarm

    overrides = overrides_from_args(args)
    err = (lambda line: print(line, file=sys.stderr, flush=True)) if not args.quiet else None
    viewer = open_viewer(getattr(args, "serve_web", None))
    workdir, record, tail, own_dir = args.workdir, args.record, None, False
    keep_logs = True  # as run_swarm keeps its own temporary folder
    try:
        if viewer is not None:
            # the processes write their records into the work directory as they go: follow them
            if workdir is None:
                workdir, own_dir = tempfile.mkdtemp(prefix="atm4d-swarm-"), True
            record = record or str(Path(workdir) / "live.rrd")
            tail = RecordsTail(Path(workdir), viewer, on_error=err)
        try:
            res = run_swarm(args.scenario, secure=not args.insecure, mode=args.mode, order=args.order, seed=args.seed,
                            choice=plan_choice(args), overrides=overrides or None,
                            out=args.out, record=record, listen=args.listen, connect=args.connect,
                            lease_ms=args.lease_ms, allow_remote=args.allow_remote, time_scale=args.time_scale,
                            fly=not args.no_fly, timeout_s=args.timeout, workdir=workdir, progress=err,
                            faults=args.faults, fault_seed=args.fault_seed,
                            nm_args=(["--on-deadline", args.on_deadline]
                                     + (["--grant-timeout", str(args.grant_timeout)] if args.grant_timeout else [])))
        except RuntimeError as exc:
            print(f"atm4d swarm: {exc}", file=sys.stderr)
            return EXIT_FAIL
        if tail is not None:
            tail.close()
            tail = None
        keep_logs = not res.ok
        if own_dir and res.ok:
            res.workdir = None
            if res.recording and not args.record:
                res.recording = None  # the live view's own file, gone with the work directory
        print("\n".join(res.summary_lines()))
        if res.workdir:
            print(f"logs: {res.workdir}")
        if args.summary_json:
            Path(args.summary_json).write_text(json.dumps(res.as_dict(), indent=1))
        if png and res.run is not None:
            from atm4d.common.outputs.plan_plot import plot_run

            plot_run(res.run, png)
            print(f"wrote {png}")
        if viewer is not None:
            serve_until_interrupted(viewer)
    except KeyboardInterrupt:
        keep_logs = False
        raise
    finally:
        if tail is not None:
            tail.close()
        if viewer is not None:
            viewer.close()
        if own_dir:
            discard_workdir(Workdir(Path(workdir)), keep_logs=keep_logs)
    return EXIT_OK if res.ok else EXIT_FAIL


def main(argv: list[str] | None = None) -> int:
    """``python -m atm4d.swarm SCENARIO ...`` (same arguments as ``atm4d swarm``)."""
    from atm4d.swarm.flags import add_swarm_args

    return contract.entry_point("atm4d swarm", "an NM process plus one process per UAV", add_swarm_args, cmd_swarm, argv)
