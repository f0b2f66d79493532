"""Plain records that the planning processes emit, and their JSON-lines files.

"Record, then render": every process (the NM, each UAV agent, an in-process run) appends small
frozen records to its own ``*.jsonl`` file while it runs; :mod:`atm4d.common.outputs.rerun_render` and
:mod:`atm4d.common.outputs.plots` turn them into a Rerun recording or figures afterwards. This module imports
neither rerun nor matplotlib.

One line per record, each a JSON object with a ``"kind"`` key (``plan``, ``telemetry``,
``decision``, ``solve``, ``airspace``) and the record's fields. Non-finite floats (a NaN
objective) are written as ``null``. :class:`RecordWriter` writes each line with a single
unbuffered ``os.write`` on an ``O_APPEND`` descriptor, so a killed process loses at most the line
being written, and :func:`read_records` drops such a truncated last line.

One writer per file: two processes appending to the same file are not supported (give each
process its own file and pass all of them to :func:`read_records`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar, Iterable, Sequence, Union

import numpy as np

from atm4d.common.errors import ConfigError, RecordFormatError
from atm4d.common.obstacles import Obstacle, obstacle_from_dict
from atm4d.common.types import RunResult, UavPlan, check_uav_id

__all__ = [
    "PLAN_SOURCES",
    "PLAN_STATUSES",
    "LOG_LEVELS",
    "UAV_COLORS",
    "RecordFormatError",
    "PlanRecord",
    "TelemetryRecord",
    "DecisionRecord",
    "SolveRecord",
    "AirspaceRecord",
    "Record",
    "RecordWriter",
    "record_to_dict",
    "record_from_dict",
    "write_records",
    "read_records",
    "records_from_run",
    "telemetry_records",
    "uav_color",
]

log = logging.getLogger(__name__)

PLAN_SOURCES = ("nm", "agent")
PLAN_STATUSES = ("proposed", "committed", "rejected", "superseded", "withdrawn")
LOG_LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")
MAX_TEXT_LEN = 10_000
MAX_STATUS_LEN = 64

# matplotlib's "tab10", as 0-255 RGB, so that figures and the Rerun view use the same colours.
UAV_COLORS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
)


def uav_color(index: int) -> tuple[int, int, int]:
    """RGB colour (0-255) of the ``index``-th UAV; the palette repeats after 10 UAVs."""
    return UAV_COLORS[int(index) % len(UAV_COLORS)]


# --------------------------------------------------------------------------- field checks


def _finite(obj: Any, name: str, *, lo: float | None = None, allow_nan: bool = False) -> float:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{type(obj).__name__}.{name} must be a number, got {value!r}")
    value = float(value)
    if math.isnan(value) and allow_nan:
        return value
    if not math.isfinite(value):
        raise ConfigError(f"{type(obj).__name__}.{name} must be finite, got {value!r}")
    if lo is not None and value < lo:
        raise ConfigError(f"{type(obj).__name__}.{name} must be >= {lo}, got {value!r}")
    return value


def _int(obj: Any, name: str, *, lo: int = 0) -> int:
    value = getattr(obj, name)
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{type(obj).__name__}.{name} must be an int, got {value!r}")
    if value < lo:
        raise ConfigError(f"{type(obj).__name__}.{name} must be >= {lo}, got {value!r}")
    return int(value)


def _text(obj: Any, name: str, max_len: int) -> str:
    value = getattr(obj, name)
    if not isinstance(value, str) or not 1 <= len(value) <= max_len:
        raise ConfigError(f"{type(obj).__name__}.{name} must be a string of 1..{max_len} characters, got {value!r}")
    return value


def _array(obj: Any, name: str, shape: tuple[int | None, ...]) -> tuple:
    """Finite float array of the given shape (None = any length >= 1), stored as nested tuples."""
    value = getattr(obj, name)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{type(obj).__name__}.{name} must be numeric, got {type(value).__name__}") from None
    ok = arr.ndim == len(shape) and all(
        (s is None and n >= 1) or n == s for n, s in zip(arr.shape, shape)
    )
    if not ok:
        want = "x".join("n" if s is None else str(s) for s in shape)
        raise ConfigError(f"{type(obj).__name__}.{name} must have shape ({want}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{type(obj).__name__}.{name} must be finite")
    return tuple(arr.tolist()) if arr.ndim == 1 else tuple(tuple(row) for row in arr.tolist())


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class PlanRecord:
    """One UAV plan as seen by a process: the expected positions mu_t and safety radii r_t.

    ``means_m`` has shape (T+1, 3) (row 0 = start), ``radii_m`` shape (T+1,); both are stored as
    tuples so the record is immutable and comparable. ``version`` is the NM's committed-plan
    version (None when there is none, e.g. an agent's proposal or an in-process run).
    ``arrival_step`` is the first step from which the UAV stays in its target cube.
    """

    KIND: ClassVar[str] = "plan"

    uav_id: str
    source: str  # "nm" | "agent"
    wall_time_s: float
    version: int | None
    means_m: tuple  # (T+1, 3)
    radii_m: tuple  # (T+1,)
    start_m: tuple  # (3,)
    target_m: tuple  # (3,)
    target_edge_m: float
    arrival_step: int
    status: str  # one of PLAN_STATUSES
    dt_s: float = 1.0
    start_step: int = 0  # the absolute step of the airspace clock at which row 0 is (live service)

    def __post_init__(self) -> None:
        check_uav_id(self.uav_id)
        if self.source not in PLAN_SOURCES:
            raise ConfigError(f"PlanRecord.source must be one of {PLAN_SOURCES}, got {self.source!r}")
        if self.status not in PLAN_STATUSES:
            raise ConfigError(f"PlanRecord.status must be one of {PLAN_STATUSES}, got {self.status!r}")
        _set(self, "wall_time_s", _finite(self, "wall_time_s"))
        if self.version is not None:
            _set(self, "version", _int(self, "version"))
        _set(self, "means_m", _array(self, "means_m", (None, 3)))
        n = len(self.means_m)
        _set(self, "radii_m", _array(self, "radii_m", (n,)))
        if min(self.radii_m) < 0:
            raise ConfigError("PlanRecord.radii_m must be >= 0")
        _set(self, "start_m", _array(self, "start_m", (3,)))
        _set(self, "target_m", _array(self, "target_m", (3,)))
        _set(self, "target_edge_m", _finite(self, "target_edge_m", lo=0.0))
        _set(self, "dt_s", _finite(self, "dt_s", lo=0.0))
        if self.target_edge_m <= 0 or self.dt_s <= 0:
            raise ConfigError("PlanRecord.target_edge_m and dt_s must be > 0")
        step = _int(self, "arrival_step")
        if step > n - 1:
            raise ConfigError(f"PlanRecord.arrival_step {step} is beyond the horizon T = {n - 1}")
        _set(self, "arrival_step", step)
        _set(self, "start_step", _int(self, "start_step"))

    @property
    def horizon_steps(self) -> int:
        return len(self.means_m) - 1

    @property
    def means_array(self) -> np.ndarray:
        """``means_m`` as a (T+1, 3) float array (a fresh copy)."""
        return np.asarray(self.means_m, dtype=float).reshape(-1, 3)

    @property
    def radii_array(self) -> np.ndarray:
        return np.asarray(self.radii_m, dtype=float)

    @classmethod
    def from_plan(
        cls,
        plan: UavPlan,
        *,
        source: str,
        status: str,
        target_edge_m: float,
        dt_s: float,
        wall_time_s: float | None = None,
        version: int | None = None,
    ) -> "PlanRecord":
        """Record of a :class:`~atm4d.common.types.UavPlan` (wall time defaults to now)."""
        return cls(
            uav_id=plan.uav_id,
            source=source,
            wall_time_s=time.time() if wall_time_s is None else wall_time_s,
            version=version,
            means_m=plan.positions_m,
            radii_m=plan.radii_m,
            start_m=plan.start_state[:3],
            target_m=plan.target_m,
            target_edge_m=target_edge_m,
            arrival_step=plan.arrival_step,
            status=status,
            dt_s=dt_s,
            start_step=plan.start_step,
        )


@dataclass(frozen=True)
class TelemetryRecord:
    """An actual (flown or simulated) UAV state at one step."""

    KIND: ClassVar[str] = "telemetry"

    uav_id: str
    step: int
    sim_time_s: float
    position_m: tuple  # (3,)
    velocity_m_s: tuple  # (3,)

    def __post_init__(self) -> None:
        check_uav_id(self.uav_id)
        _set(self, "step", _int(self, "step"))
        _set(self, "sim_time_s", _finite(self, "sim_time_s"))
        _set(self, "position_m", _array(self, "position_m", (3,)))
        _set(self, "velocity_m_s", _array(self, "velocity_m_s", (3,)))


@dataclass(frozen=True)
class DecisionRecord:
    """A human-readable decision of a process (the NM by default): admitted, rejected, ...

    ``level`` is one of :data:`LOG_LEVELS` (case-insensitive on input, stored upper-case);
    ``source`` names the log entity (``log/<source>``).
    """

    KIND: ClassVar[str] = "decision"

    wall_time_s: float
    text: str
    level: str = "INFO"
    source: str = "nm"

    def __post_init__(self) -> None:
        _set(self, "wall_time_s", _finite(self, "wall_time_s"))
        _text(self, "text", MAX_TEXT_LEN)
        level = self.level.upper() if isinstance(self.level, str) else self.level
        if level == "WARNING":
            level = "WARN"
        if level not in LOG_LEVELS:
            raise ConfigError(f"DecisionRecord.level must be one of {LOG_LEVELS}, got {self.level!r}")
        _set(self, "level", level)
        check_uav_id(self.source)  # same character rules: it becomes an entity path part


@dataclass(frozen=True)
class SolveRecord:
    """One solve: how long it took, its status (``optimal``, ``infeasible``, ...), objective."""

    KIND: ClassVar[str] = "solve"

    uav_id: str
    solve_time_s: float
    status: str
    objective: float = math.nan
    wall_time_s: float | None = None

    def __post_init__(self) -> None:
        check_uav_id(self.uav_id)
        _set(self, "solve_time_s", _finite(self, "solve_time_s", lo=0.0))
        _text(self, "status", MAX_STATUS_LEN)
        obj = math.nan if self.objective is None else self.objective
        _set(self, "objective", obj)
        _set(self, "objective", _finite(self, "objective", allow_nan=True))
        if self.wall_time_s is not None:
            _set(self, "wall_time_s", _finite(self, "wall_time_s"))


@dataclass(frozen=True)
class AirspaceRecord:
    """The flying zone: a cube of edge ``edge_m`` centred at the origin, and its static obstacles
    (written in the plan file's form, :meth:`~atm4d.common.obstacles.Obstacle.to_dict`)."""

    KIND: ClassVar[str] = "airspace"

    edge_m: float
    obstacles: tuple[Obstacle, ...] = ()

    def __post_init__(self) -> None:
        _set(self, "edge_m", _finite(self, "edge_m", lo=0.0))
        if self.edge_m <= 0:
            raise ConfigError("AirspaceRecord.edge_m must be > 0")
        obs = self.obstacles
        if isinstance(obs, (str, bytes, dict)) or not isinstance(obs, (list, tuple)):
            raise ConfigError("AirspaceRecord.obstacles must be a list of obstacles")
        _set(self, "obstacles", tuple(obstacle_from_dict(o, f"AirspaceRecord.obstacles[{k}]")
                                      for k, o in enumerate(obs)))

    @classmethod
    def of(cls, airspace: Any) -> "AirspaceRecord":
        """The record of a :class:`~atm4d.common.params.Airspace`."""
        return cls(edge_m=float(airspace.edge_m), obstacles=airspace.obstacles)


Record = Union[PlanRecord, TelemetryRecord, DecisionRecord, SolveRecord, AirspaceRecord]
_KINDS: dict[str, type] = {c.KIND: c for c in (PlanRecord, TelemetryRecord, DecisionRecord, SolveRecord, AirspaceRecord)}


# --------------------------------------------------------------------------- (de)serialisation


def _jsonable(value: Any) -> Any:
    if isinstance(value, Obstacle):
        return value.to_dict()
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def record_to_dict(record: Record) -> dict[str, Any]:
    """JSON-able dict of a record, with its ``"kind"`` first; NaN becomes None."""
    if type(record) not in _KINDS.values():
        raise TypeError(f"not a record: {type(record).__name__}")
    out: dict[str, Any] = {"kind": record.KIND}
    for f in dataclasses.fields(record):
        value = getattr(record, f.name)
        if f.name in _ADDITIVE and value == f.default:
            continue  # a field added later is written only when it says something: old files stay as they were
        out[f.name] = _jsonable(value)
    return out


#: fields added to a record kind after its first release, left out of the JSON at their default
_ADDITIVE = frozenset({"start_step", "obstacles"})


def record_from_dict(data: Any) -> Record:
    """Inverse of :func:`record_to_dict`; raises ConfigError on unknown kinds or keys."""
    if not isinstance(data, dict):
        raise ConfigError(f"a record must be a JSON object, got {type(data).__name__}")
    kind = data.get("kind")
    cls = _KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ConfigError(f"unknown record kind {kind!r} (known: {sorted(_KINDS)})")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {k: v for k, v in data.items() if k != "kind"}
    unknown = set(kwargs) - set(fields)
    if unknown:
        raise ConfigError(f"unknown key(s) in {kind} record: {sorted(unknown)}")
    missing = [
        n for n, f in fields.items()
        if n not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ConfigError(f"{kind} record lacks key(s): {missing}")
    if cls is SolveRecord and kwargs.get("objective", 0.0) is None:
        kwargs["objective"] = math.nan
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{kind} record: {exc}") from None


def _encode_line(record: Record) -> bytes:
    return (json.dumps(record_to_dict(record), separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8")


def _repair_tail(path: Path) -> None:
    """Cut a partial last line (no trailing newline) left by a killed writer."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return
    if size == 0:
        return
    with open(path, "rb+") as fh:
        fh.seek(size - 1)
        if fh.read(1) == b"\n":
            return
        pos = size
        block = 65536
        keep = 0
        while pos > 0:
            start = max(0, pos - block)
            fh.seek(start)
            chunk = fh.read(pos - start)
            idx = chunk.rfind(b"\n")
            if idx >= 0:
                keep = start + idx + 1
                break
            pos = start
        fh.truncate(keep)
    log.warning("records file %s ended in a partial line; cut %d byte(s)", path, size - keep)


class RecordWriter:
    """Append records to a JSON-lines file, one line and one ``os.write`` per record.

    Thread-safe (agents write from Zenoh callback threads). Each record reaches the kernel at
    once, so a killed process loses at most the line it was writing; ``fsync=True`` also syncs
    each line to disk (survives a power loss, much slower). Opening a file whose last line is
    partial cuts that line first, so later appends stay parseable.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self, path: str | os.PathLike, *, fsync: bool = False) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        _repair_tail(self.path)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self._fsync = fsync
        self._lock = threading.Lock()
        self.count = 0

    def write(self, record: Record) -> None:
        """Append one record (validated by its constructor, encoded before taking the lock)."""
        data = _encode_line(record)
        with self._lock:
            if self._fd is None:
                raise ValueError(f"RecordWriter({self.path}) is closed")
            view = memoryview(data)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
            if self._fsync:
                os.fsync(self._fd)
            self.count += 1

    def write_quietly(self, make: Callable[[], Record]) -> None:
        """Build and append a record, logging instead of raising: recording is never fatal to
        the process that records (the NM and the agents call this on their hot paths)."""
        try:
            self.write(make())
        except Exception as exc:
            logging.getLogger("atm4d.records").warning("record not written: %s", exc)

    def write_all(self, records: Iterable[Record]) -> None:
        for r in records:
            self.write(r)

    def close(self) -> None:
        with self._lock:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None

    @property
    def closed(self) -> bool:
        return self._fd is None

    def __enter__(self) -> "RecordWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


def write_records(path: str | os.PathLike, records: Iterable[Record]) -> Path:
    """Append ``records`` to ``path`` (created if needed) and return the path."""
    with RecordWriter(path) as w:
        w.write_all(records)
    return w.path


def _as_paths(paths: str | os.PathLike | Iterable[str | os.PathLike]) -> list[Path]:
    if isinstance(paths, (str, os.PathLike)):
        return [Path(paths)]
    return [Path(p) for p in paths]


def read_records(
    paths: str | os.PathLike | Iterable[str | os.PathLike], *, strict: bool = True
) -> list[Record]:
    """Read the records of one or more JSON-lines files, in file order then line order.

    A last line without its newline that does not parse (a writer killed mid-line) is dropped
    with a warning. Any other bad line raises :class:`RecordFormatError` naming file and line,
    unless ``strict=False``, which skips it with a warning. Blank lines are ignored.
    """
    out: list[Record] = []
    for path in _as_paths(paths):
        data = path.read_bytes()
        lines = data.split(b"\n")
        complete_last = data.endswith(b"\n")
        if complete_last:
            lines.pop()  # the empty string after the final newline
        for i, raw in enumerate(lines):
            lineno = i + 1
            if not raw.strip():
                continue
            is_partial_tail = (i == len(lines) - 1) and not complete_last
            try:
                record = record_from_dict(json.loads(raw.decode("utf-8")))
            except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError, ConfigError
                if is_partial_tail:
                    log.warning("%s:%d: dropped a truncated last line (%d bytes)", path, lineno, len(raw))
                    continue
                msg = f"{path}:{lineno}: {exc}"
                if strict:
                    raise RecordFormatError(msg) from None
                log.warning("skipped bad record line %s", msg)
                continue
            out.append(record)
    return out


# --------------------------------------------------------------------------- from runs


def records_from_run(run: RunResult, *, wall_time0_s: float | None = None) -> list[Record]:
    """Records of an in-process planning result, as the NM would have emitted them.

    One :class:`AirspaceRecord`, then per outcome in planning order a :class:`SolveRecord`, a
    committed :class:`PlanRecord` (admitted UAVs only; ``source="nm"``, ``version=None``) and a
    :class:`DecisionRecord`. Wall times are synthetic: ``wall_time0_s`` (default: now) plus the
    cumulative solve times (distributed), or plus the one joint solve time (centralized), so the
    "wall" timeline shows the planning order. SolveRecord status is ``"admitted"`` (objective =
    arrival step) or the rejection reason (objective NaN): a RunResult keeps no solver status.
    """
    params = run.params
    dt_s = float(params.planning.dt_s)  # type: ignore[attr-defined]
    target_edge_m = float(params.airspace.target_edge_m)  # type: ignore[attr-defined]
    t = time.time() if wall_time0_s is None else float(wall_time0_s)
    out: list[Record] = [AirspaceRecord.of(params.airspace)]  # type: ignore[attr-defined]
    out.append(
        DecisionRecord(
            wall_time_s=t,
            text=f"run: mode={run.mode} variant={run.choice.variant} polyhedron={run.choice.polyhedron} "
            f"formulation={run.choice.formulation} order={','.join(run.order)}",
            level="INFO",
        )
    )
    if run.mode == "centralized":  # one joint solve decides every UAV
        t += max((float(o.solve_time_s) for o in run.outcomes), default=0.0)
    for outcome in run.outcomes:
        uav = outcome.request.uav_id
        solve_s = float(outcome.solve_time_s)
        if run.mode != "centralized":
            t += solve_s
        if outcome.admitted and outcome.plan is not None:
            plan = outcome.plan
            out.append(SolveRecord(uav, solve_s, "admitted", float(plan.arrival_step), wall_time_s=t))
            out.append(
                PlanRecord.from_plan(
                    plan, source="nm", status="committed", target_edge_m=target_edge_m, dt_s=dt_s, wall_time_s=t
                )
            )
            out.append(
                DecisionRecord(
                    wall_time_s=t,
                    text=f"{uav} admitted: arrival step {plan.arrival_step} "
                    f"(flying time {plan.arrival_step * dt_s:g} s), solve {solve_s:.3f} s",
                    level="INFO",
                )
            )
        else:
            reason = outcome.reason or "rejected"
            out.append(SolveRecord(uav, solve_s, reason[:MAX_STATUS_LEN], wall_time_s=t))
            out.append(DecisionRecord(wall_time_s=t, text=f"{uav} rejected: {reason}", level="WARN"))
    return out


def telemetry_records(
    uav_id: str,
    states: Sequence[Sequence[float]] | np.ndarray,
    dt_s: float,
    *,
    step0: int = 0,
) -> list[TelemetryRecord]:
    """Telemetry records of a state sequence (n, 6) = [p, v] per step, from step ``step0``."""
    arr = np.asarray(states, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise ConfigError(f"states must have shape (n, 6), got {arr.shape}")
    return [
        TelemetryRecord(uav_id, step0 + k, (step0 + k) * float(dt_s), arr[k, :3], arr[k, 3:])
        for k in range(arr.shape[0])
    ]
