"""``OUT/cells.jsonl``: one JSON line per finished cell, keyed by the hash of its parameters.

A line is written whole, with one ``write`` of the complete line and an ``fsync``, by the one
process that runs the study; a study stopped in the middle of a line leaves a last line without
its newline, which :class:`CellStore` drops when it opens the file. A line whose key is not the
hash of its parameters is not a finished cell.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any, Mapping

from atm4d.study.spec import SCHEMA, cell_key

CELLS_FILE = "cells.jsonl"


class CellStore:
    """The finished cells of ``OUT`` (read when opened) and the appending of new ones."""

    def __init__(self, out: str | os.PathLike) -> None:
        self.path = Path(out) / CELLS_FILE
        self.records: dict[str, dict[str, Any]] = {}
        if self.path.is_file():
            self._read()

    def _read(self) -> None:
        data = self.path.read_bytes()
        whole = data[: data.rfind(b"\n") + 1]
        if len(whole) != len(data):  # a line cut short by a stop: not a finished cell
            with open(self.path, "r+b") as fh:
                fh.truncate(len(whole))
        for line in whole.splitlines():
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if _complete(rec):
                self.records[rec["key"]] = rec

    def __contains__(self, key: str) -> bool:
        return key in self.records

    def add(self, params: Mapping[str, Any], result: Mapping[str, Any]) -> dict[str, Any]:
        """Append a finished cell: its key, parameters and ``result`` (rows, summary, elapsed_s)."""
        rec = {"schema": SCHEMA, "key": cell_key(params), "cell": dict(params), **result}
        line = (json.dumps(_finite(rec), allow_nan=False, default=_plain) + "\n").encode()  # rows keep their column order
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "ab") as fh:
            fh.write(line)
            fh.flush()
            os.fsync(fh.fileno())
        rec = json.loads(line)  # as a later run reads it back
        self.records[rec["key"]] = rec
        return rec


def _complete(rec: Any) -> bool:
    return (isinstance(rec, dict) and rec.get("schema") == SCHEMA and isinstance(rec.get("cell"), dict)
            and isinstance(rec.get("rows"), list) and rec.get("key") == cell_key(rec["cell"]))


def _finite(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float as None (JSON has neither)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _plain(obj: Any) -> Any:
    """numpy scalars (and anything with ``.item()``) as Python numbers."""
    item = getattr(obj, "item", None)
    if callable(item):
        return item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
