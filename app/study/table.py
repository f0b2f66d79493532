"""The study's tidy table: one row per result row (a UAV of a ``plan`` or ``swarm`` cell, a request
of a ``traffic`` cell), the cell's parameters beside it, sorted by cell key then row, so the same
cells give the same table whatever order they finished in."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from atm4d.study.spec import Cell

TABLE_CSV, TABLE_PARQUET = "table.csv", "table.parquet"
#: the columns of a cell's parameters, before one ``set.NAME`` per ``[grid.set]`` axis and one
#: ``option.NAME`` per option
CELL_COLUMNS = ("cell", "run", "scenario", "seed", "reading", "mode", "fault")
#: the prefix of a result column whose name is also a cell column
RESULT_PREFIX = "result."


def cell_columns(cell: Cell) -> dict[str, Any]:
    p = cell.params()
    out = {"cell": cell.key, **{c: p[c] for c in CELL_COLUMNS[1:]}}
    out.update({f"set.{name}": value for name, value in cell.sets})
    out.update({f"option.{name}": value for name, value in cell.options})
    return out


def tidy_rows(cells: Sequence[Cell], records: Mapping[str, Mapping[str, Any]]) -> tuple[list[str], list[dict[str, Any]]]:
    """(columns, rows) of the finished ``cells`` (``records`` by key), sorted by cell key."""
    rows: list[dict[str, Any]] = []
    columns: dict[str, None] = {}
    for cell in sorted(cells, key=lambda c: c.key):
        rec = records.get(cell.key)
        if rec is None:
            continue
        base = cell_columns(cell)
        columns.update(dict.fromkeys(base))
        for r in rec["rows"]:
            row = dict(base)
            for k, v in r.items():
                row[RESULT_PREFIX + k if k in base else k] = v
            columns.update(dict.fromkeys(row))
            rows.append(row)
    return list(columns), rows


def _cell_text(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, sort_keys=True)
    return v


def write_csv(path: str | os.PathLike, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> Path:
    """Written to a temporary file then renamed, so a stop leaves the previous table whole."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow([_cell_text(r.get(c)) for c in columns])
    os.replace(tmp, out)
    return out


def write_parquet(path: str | os.PathLike, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> Path | None:
    """The table as Parquet when pyarrow is installed (None when it is not). A column of mixed
    types is written as text."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    arrays = {}
    for c in columns:
        values = [r.get(c) for r in rows]
        try:
            arrays[c] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[c] = pa.array([None if v is None else str(_cell_text(v)) for v in values])
    out = Path(path)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    pq.write_table(pa.table(arrays), tmp)
    os.replace(tmp, out)
    return out
