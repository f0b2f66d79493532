"""The NM's durable journal: SQLite in WAL mode, one committed transaction per decision.

Every state change that an NM restart must not forget is written here *before* anyone hears of
it: a request before its ack, a batch's planning order and a grant before the grant goes out, a
commit (the plans and the new version) before the commit broadcast, a final rejection before
the reject message. Each write is one transaction with ``synchronous=FULL``, so when
:meth:`Journal.record_commit` returns the plan is on disk (the WAL is fsynced) even if the
process is SIGKILLed on the next line.

Group commit: between :meth:`Journal.begin_group` and :meth:`Journal.end_group` the records share
one transaction (each in its own savepoint, so a failed record is undone alone), and the caller
holds back everything it would announce until :meth:`end_group` has returned. The NM's loop
wraps each drain of its event queue in a group, so a burst of requests costs one fsync, not one
per request, and still nothing is announced before it is on disk.

After a crash, ``atm4d nm --journal PATH`` (same path) calls :meth:`Journal.load` and
:meth:`atm4d.nm.core.NmCore.recover` rebuilds the requests, the committed set and its version, every
decision, the planning order, the queue and the open turn; the NM then re-broadcasts the full
committed set and answers each agent's retransmission with its decision.

Tables: ``meta(key, value)`` (JSON values: ``config``, ``turn``, ``batches``, ``planning_order``,
``queue``, ``requeues``), ``requests(uav_id, arrival, payload, wall)`` (the request as received,
msgpack), ``grants(turn, uav_id, version, wall)``, ``commits(version, payload, wall)``
(the commit message's bytes, a ``delta``), ``decisions(uav_id, admitted, version, turn, code,
reason, solve_time_s, wall)``.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

from atm4d.common.errors import ConfigError

log = logging.getLogger("atm4d.nm")

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS requests (uav_id TEXT PRIMARY KEY, arrival INTEGER NOT NULL, payload BLOB NOT NULL,
                                     wall REAL NOT NULL);
CREATE TABLE IF NOT EXISTS grants (turn INTEGER PRIMARY KEY, uav_id TEXT NOT NULL, version INTEGER NOT NULL,
                                   wall REAL NOT NULL);
CREATE TABLE IF NOT EXISTS commits (version INTEGER PRIMARY KEY, payload BLOB NOT NULL, wall REAL NOT NULL);
CREATE TABLE IF NOT EXISTS decisions (uav_id TEXT PRIMARY KEY, admitted INTEGER NOT NULL, version INTEGER,
                                      turn INTEGER NOT NULL, code TEXT NOT NULL, reason TEXT NOT NULL,
                                      solve_time_s REAL NOT NULL, wall REAL NOT NULL);
"""


class JournalError(ConfigError):
    """The journal cannot be opened or written, or belongs to another configuration."""


@dataclass
class JournalState:
    """Everything :meth:`Journal.load` found (empty for a new journal)."""

    meta: dict[str, Any] = field(default_factory=dict)
    requests: list[tuple[str, int, bytes]] = field(default_factory=list)  # (uav_id, arrival, payload)
    grants: list[tuple[int, str, int]] = field(default_factory=list)  # (turn, uav_id, version)
    commits: list[tuple[int, bytes]] = field(default_factory=list)  # (version, commit payload)
    decisions: list[dict[str, Any]] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return not (self.requests or self.commits or self.decisions or self.grants)


class Journal:
    """One SQLite file; thread-safe (a lock around the connection)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        try:
            self.conn = sqlite3.connect(str(self.path), isolation_level=None, check_same_thread=False, timeout=10.0)
            mode = self.conn.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise JournalError(f"journal {self.path}: WAL mode not available (got {mode!r})")
            self.conn.execute("PRAGMA synchronous=FULL")
            self.conn.executescript(SCHEMA)
        except sqlite3.Error as exc:
            raise JournalError(f"cannot open the journal {self.path}: {exc}") from None
        self.writes = 0  # records written
        self.transactions = 0  # transactions committed (fsyncs): fewer than writes under group commit
        self._group = False
        self._group_open = False

    # ------------------------------------------------------------------ writing

    def begin_group(self) -> None:
        """Records from now on share one transaction (opened at the first record)."""
        with self._lock:
            self._group = True

    def end_group(self) -> None:
        """Commit the group's transaction (if any record opened one); JournalError if that fails
        (the group's records are then rolled back: none of them may be announced)."""
        with self._lock:
            was_open, self._group, self._group_open = self._group_open, False, False
            if not was_open:
                return
            try:
                self.conn.execute("COMMIT")
                self.transactions += 1
            except sqlite3.Error as exc:
                try:
                    self.conn.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
                raise JournalError(f"journal group commit failed: {exc}") from None

    def _tx(self, statements: Iterable[tuple[str, Sequence[Any]]]) -> None:
        with self._lock:
            if self._group:
                self._group_record(statements)
                return
            try:
                self.conn.execute("BEGIN IMMEDIATE")
                try:
                    for sql, args in statements:
                        self.conn.execute(sql, args)
                except BaseException:
                    self.conn.execute("ROLLBACK")
                    raise
                self.conn.execute("COMMIT")
                self.writes += 1
                self.transactions += 1
            except sqlite3.Error as exc:
                raise JournalError(f"journal write failed: {exc}") from None

    def _group_record(self, statements: Iterable[tuple[str, Sequence[Any]]]) -> None:
        """One record inside the group's transaction, in a savepoint (the lock is held)."""
        try:
            if not self._group_open:
                self.conn.execute("BEGIN IMMEDIATE")
                self._group_open = True
            self.conn.execute("SAVEPOINT rec")
            try:
                for sql, args in statements:
                    self.conn.execute(sql, args)
            except BaseException:
                self.conn.execute("ROLLBACK TO rec")
                self.conn.execute("RELEASE rec")
                raise
            self.conn.execute("RELEASE rec")
            self.writes += 1
        except sqlite3.Error as exc:
            raise JournalError(f"journal write failed: {exc}") from None

    @staticmethod
    def _meta(items: dict[str, Any]) -> list[tuple[str, Sequence[Any]]]:
        return [("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (k, json.dumps(v))) for k, v in items.items()]

    def check_config(self, config: dict[str, Any]) -> None:
        """Store the NM's configuration, or refuse a journal written under a different one."""
        with self._lock:
            row = self.conn.execute("SELECT value FROM meta WHERE key = 'config'").fetchone()
        if row is None:
            self._tx(self._meta({"config": config}))
            return
        old = json.loads(row[0])
        if old != config:
            diff = sorted(k for k in set(old) | set(config) if old.get(k) != config.get(k))
            raise JournalError(f"journal {self.path} was written by an NM with another configuration "
                               f"(differs in {diff}); use a new journal path")

    def record_request(self, uav_id: str, arrival: int, payload: bytes) -> None:
        self._tx([("INSERT OR REPLACE INTO requests (uav_id, arrival, payload, wall) VALUES (?, ?, ?, ?)",
                   (uav_id, int(arrival), bytes(payload), time.time()))])

    def record_state(self, **meta: Any) -> None:
        """Meta values (planning order, queue, batches, requeues) in one transaction."""
        self._tx(self._meta(meta))

    def record_grant(self, turn: int, uav_id: str, version: int, /, **meta: Any) -> None:
        self._tx([("INSERT OR REPLACE INTO grants (turn, uav_id, version, wall) VALUES (?, ?, ?, ?)",
                   (int(turn), uav_id, int(version), time.time()))] + self._meta({**meta, "turn": int(turn)}))

    def record_commit(self, version: int, payload: bytes, decisions: Sequence[dict[str, Any]], /,
                      **meta: Any) -> None:
        """The commit message (bytes of a ``delta``) and the admitted UAVs' decisions, atomically."""
        now = time.time()
        stm: list[tuple[str, Sequence[Any]]] = [
            ("INSERT INTO commits (version, payload, wall) VALUES (?, ?, ?)", (int(version), bytes(payload), now))]
        stm += [self._decision_sql(d, now) for d in decisions]
        self._tx(stm + self._meta(meta))

    def record_reject(self, decision: dict[str, Any], /, **meta: Any) -> None:
        self._tx([self._decision_sql(decision, time.time())] + self._meta(meta))

    @staticmethod
    def _decision_sql(d: dict[str, Any], now: float) -> tuple[str, Sequence[Any]]:
        return ("INSERT OR REPLACE INTO decisions (uav_id, admitted, version, turn, code, reason, solve_time_s, wall) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (d["uav_id"], int(bool(d["admitted"])), d.get("version"), int(d.get("turn", 0)), d.get("code", ""),
                 str(d.get("reason", ""))[:4096], float(d.get("solve_time_s", 0.0)), now))

    # ------------------------------------------------------------------ reading

    def load(self) -> JournalState:
        with self._lock:
            c = self.conn
            st = JournalState(
                meta={k: json.loads(v) for k, v in c.execute("SELECT key, value FROM meta")},
                requests=[(u, int(a), bytes(p)) for u, a, p in
                          c.execute("SELECT uav_id, arrival, payload FROM requests ORDER BY arrival")],
                grants=[(int(t), u, int(v)) for t, u, v in
                        c.execute("SELECT turn, uav_id, version FROM grants ORDER BY turn")],
                commits=[(int(v), bytes(p)) for v, p in c.execute("SELECT version, payload FROM commits ORDER BY version")],
                decisions=[dict(zip(("uav_id", "admitted", "version", "turn", "code", "reason", "solve_time_s", "wall"),
                                    row)) for row in
                           c.execute("SELECT uav_id, admitted, version, turn, code, reason, solve_time_s, wall "
                                     "FROM decisions ORDER BY wall, rowid")],
            )
        for d in st.decisions:
            d["admitted"] = bool(d["admitted"])
        return st

    def close(self) -> None:
        with self._lock:
            try:
                self.conn.close()
            except sqlite3.Error:
                pass


def read_journal(path: str | Path) -> dict[str, Any]:
    """A plain summary of a journal file (for the launcher and the fault benchmark): the committed
    versions with their UAV ids, and the decisions."""
    from atm4d.common.wire import protocol as P

    j = Journal(path)
    try:
        st = j.load()
    finally:
        j.close()
    commits = []
    for version, payload in st.commits:
        try:
            c = P.decode_commit(payload)
            commits.append({"version": version, "uav_ids": [p.uav_id for p in c.plans]})
        except Exception as exc:  # a corrupt row is reported, not fatal
            commits.append({"version": version, "uav_ids": [], "error": str(exc)[:200]})
    return {"commits": commits, "decisions": st.decisions, "requests": [u for u, _, _ in st.requests],
            "grants": [{"turn": t, "uav_id": u, "version": v} for t, u, v in st.grants]}
