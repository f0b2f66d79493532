"""``atm4d study``: check the study file and the options, run, print what was written.

Exit codes: 0 every cell finished, 1 a cell failed (the others are kept; a rerun retries it),
2 bad input (the study file, ``--out``, ``--jobs``, ``--dask``), 130 interrupted (the finished
cells are kept).
"""

from __future__ import annotations

import argparse

from atm4d.common.process import contract


def add_args(p: argparse.ArgumentParser) -> None:
    """The flags of ``atm4d study`` (argparse only)."""
    p.add_argument("study", metavar="STUDY.toml", help="the study file (docs/study.md)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="where cells.jsonl, the table and the figures go (default: the file's [study] out, "
                        "else ./study-<its name>)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=int, default=1, metavar="N",
                       help="run the cells in N local processes (default 1: in this process)")
    where.add_argument("--dask", default=None, metavar="tcp://HOST:PORT",
                       help="run the cells on the Dask cluster of this scheduler (needs the extra atm4d[dask])")


def run(args: argparse.Namespace) -> int:
    """Handler of ``atm4d study``."""
    from atm4d.common.process.outpaths import check_outputs
    from atm4d.study.runner import Where, dask_client_class, run_study
    from atm4d.study.spec import load_study

    where = Where(jobs=args.jobs, dask=args.dask)
    if where.dask is not None:
        dask_client_class()
    study = load_study(args.study, out=args.out)
    check_outputs(dirs=[("--out", study.out)])
    outcome = run_study(study, where)
    print(f"study {study.path.name}: {outcome.total} cell{'s' if outcome.total != 1 else ''}, "
          f"{outcome.resumed} resumed, {outcome.ran} ran"
          + (f", {len(outcome.errors)} failed (rerun to retry them)" if outcome.errors else ""))
    for note in outcome.notes:
        print(note)
    for path in outcome.written:
        print(f"wrote {path}" + (f" ({outcome.table_rows} rows)" if path.name.startswith("table.") else ""))
    return contract.FAILED if outcome.errors else contract.OK
