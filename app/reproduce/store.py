"""Records on disk: the key of a spec, atomic JSON/CSV writes, tasks and the store that finds
records."""

from __future__ import annotations

import csv
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

SCHEMA = "atm4d.repro/1"


def _canon(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def spec_key(spec: Mapping[str, Any]) -> str:
    """16 hex digits of SHA-256 over the canonical JSON of ``spec`` and the record schema."""
    return hashlib.sha256(_canon({"schema": SCHEMA, "spec": spec}).encode()).hexdigest()[:16]


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False, default=_json_default) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow(["" if v is None else v for v in r])
    os.replace(tmp, path)


@dataclass(frozen=True)
class Task:
    """One simulation: its spec and the experiment directory a new record goes to."""

    home: str
    spec: dict

    @property
    def key(self) -> str:
        return spec_key(self.spec)


class Store:
    """Records ``ROOT/<experiment>/<key>.json``; a key is found in any experiment directory."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    def find(self, key: str) -> Path | None:
        if not self.root.is_dir():
            return None
        for d in sorted(self.root.iterdir()):
            p = d / f"{key}.json"
            if d.is_dir() and p.is_file():
                return p
        return None

    def load(self, key: str) -> dict[str, Any] | None:
        """The record of ``key``, or None if missing, unreadable or not a complete record."""
        p = self.find(key)
        if p is None:
            return None
        try:
            rec = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(rec, dict) or rec.get("schema") != SCHEMA or rec.get("key") != key or "result" not in rec:
            return None
        if spec_key(rec.get("spec", {})) != key:
            return None
        return rec

    def records(self, tasks: Sequence[Task]) -> dict[str, dict[str, Any]]:
        out = {}
        for t in tasks:
            rec = self.load(t.key)
            if rec is not None:
                out[t.key] = rec
        return out
