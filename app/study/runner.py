"""Running a study's missing cells (here, in a local process pool or on a Dask cluster) and
writing its table and figures."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

from atm4d.common.errors import ConfigError
from atm4d.study.cells import run_cell
from atm4d.study.figures import estimates, figure_path, group_label, plot_metric
from atm4d.study.spec import Cell, Study
from atm4d.study.store import CellStore
from atm4d.study.table import TABLE_CSV, TABLE_PARQUET, cell_columns, tidy_rows, write_csv, write_parquet

#: ``(cell parameters, scenario reference) -> record`` (``rows``, ``summary``, ``elapsed_s``), as :func:`run_cell`
CellFn = Callable[[Mapping[str, Any], str], dict]
#: ``(tag, fn(*args), None)`` or ``(tag, None, exception)`` per call, as each finishes
Results = Iterator[tuple[Cell, Any, BaseException | None]]
Calls = Sequence[tuple[Cell, tuple]]


@dataclass(frozen=True)
class Where:
    """Where the cells run: ``jobs`` local processes (1: this process), or the Dask scheduler at
    ``dask`` (``tcp://HOST:PORT``)."""

    jobs: int = 1
    dask: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise ConfigError(f"--jobs must be an integer >= 1, got {self.jobs!r}")
        if self.dask is not None:
            if self.jobs != 1:
                raise ConfigError("--jobs and --dask exclude each other (the cluster's workers are the jobs)")
            scheme, sep, rest = self.dask.partition("://")
            host, colon, port = rest.rpartition(":")
            if not sep or scheme != "tcp" or not host or not colon or not port.isdigit():
                raise ConfigError(f"--dask expects tcp://HOST:PORT, got {self.dask!r}")

    def results(self, fn: CellFn, calls: Calls) -> Results:
        if self.dask is not None:
            return _dask_results(fn, calls, self.dask)
        from atm4d.reproduce.runner import each_result

        return each_result(fn, calls, self.jobs)


def dask_client_class() -> Any:
    """``distributed.Client``, or ConfigError naming the extra that installs it."""
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError("--dask needs dask.distributed, which is not installed: pip install 'atm4d[dask]'") from None
    return Client


def _dask_results(fn: CellFn, calls: Calls, address: str) -> Results:
    from distributed import as_completed

    client_class = dask_client_class()
    try:
        client = client_class(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"--dask {address}: cannot reach the scheduler: {exc}") from None
    with client:
        futures = {client.submit(fn, *args, pure=False): tag for tag, args in calls}
        try:
            for fut in as_completed(futures):
                try:
                    yield futures[fut], fut.result(), None
                except Exception as exc:  # noqa: BLE001 - the cell's error, reported by the caller
                    yield futures[fut], None, exc
        except (KeyboardInterrupt, GeneratorExit):
            client.cancel(list(futures))
            raise


@dataclass
class StudyOutcome:
    """What :func:`run_study` did and wrote."""

    total: int = 0
    resumed: int = 0
    ran: int = 0
    errors: list[str] = field(default_factory=list)
    table_rows: int = 0
    written: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def run_study(study: Study, where: Where = Where(), *, cell_fn: CellFn = run_cell, stream: Any = None) -> StudyOutcome:
    """Run the cells of ``study`` that ``study.out`` has no record of, then write the table of
    every finished cell and a figure per metric. A cell that raised is reported and left without
    a record (a rerun retries it); the others go on."""
    from atm4d.reproduce.runner import Progress

    stream = stream if stream is not None else sys.stderr
    unique: dict[str, Cell] = {}
    for c in study.cells():
        unique.setdefault(c.key, c)
    cells = list(unique.values())
    store = CellStore(study.out)
    pending = [c for c in cells if c.key not in store]
    outcome = StudyOutcome(total=len(cells), resumed=len(cells) - len(pending))
    bar = Progress(study.path.name, outcome.total, outcome.resumed, stream=stream, command="study")
    for cell, record, exc in where.results(cell_fn, [(c, (c.params(), c.scenario_ref)) for c in pending]):
        if exc is None:
            store.add(cell.params(), record)
            outcome.ran += 1
        else:
            msg = f"cell {cell.key} ({_cell_text(cell)}) failed: {type(exc).__name__}: {exc}"
            print(f"\natm4d study: ERROR: {msg}", file=stream, flush=True)
            outcome.errors.append(msg)
        bar.advance()
    _write_outputs(study, cells, store, outcome)
    return outcome


def _cell_text(cell: Cell) -> str:
    return ", ".join(f"{k}={v}" for k, v in cell_columns(cell).items() if k != "cell" and v is not None)


def _write_outputs(study: Study, cells: Sequence[Cell], store: CellStore, outcome: StudyOutcome) -> None:
    columns, rows = tidy_rows(cells, store.records)
    outcome.table_rows = len(rows)
    outcome.written.append(write_csv(study.out / TABLE_CSV, columns, rows))
    parquet = write_parquet(study.out / TABLE_PARQUET, columns, rows)
    if parquet is not None:
        outcome.written.append(parquet)
    varied = study.varied()
    # groups in the order of the study's axes, not of the keys' hashes
    rank = {}
    for c in study.cells():
        rank.setdefault(group_label(cell_columns(c), varied), len(rank))
    for metric in study.metrics:
        groups = sorted(estimates(metric, rows, varied), key=lambda g: rank.get(g.label, len(rank)))
        if not groups:
            outcome.notes.append(f"no row has a value of {metric.column!r}: no figure of {metric.name}")
            continue
        path = figure_path(study.out, metric)
        title = f"{study.path.stem}: {metric.name} ({sum(g.n_rows for g in groups)} rows, {len(study.seeds)} seeds)"
        outcome.written.append(plot_metric(metric, groups, path, title=title, xlabel=", ".join(
            v.removeprefix("set.") for v in varied)))
