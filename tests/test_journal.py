"""The NM's durable journal (SQLite, WAL) and recovery after a crash, over the in-memory bus."""

from __future__ import annotations

import sqlite3
import threading
import time

import pytest

from atm4d.common.wire import protocol as P
from atm4d.common.errors import ConfigError
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.planning.run import run_scenario
from atm4d.common.wire.transport import InMemoryBus, TransportWrapper
from atm4d.common.validator import validate_run
from atm4d.nm.core import NmConfig, NmCore
from atm4d.nm.journal import Journal, read_journal
from conftest import PARAMS, REQS, Spy, same_run, NM_KEY, SIGNER
from atm4d.uav_agent.core import AgentCore


def committed_versions_on_disk(path) -> list[int]:
    """Read the journal through a separate connection, as another process would."""
    con = sqlite3.connect(str(path))
    try:
        return [v for (v,) in con.execute("SELECT version FROM commits ORDER BY version")]
    finally:
        con.close()


class DiskCheck(TransportWrapper):
    """Before each commit broadcast leaves, check that its version is already on disk."""

    def __init__(self, inner, path) -> None:
        super().__init__(inner)
        self.path = path
        self.checked: list[tuple[int, list[int]]] = []

    def publish(self, key, payload):
        if key == P.KEY_COMMIT:
            c = P.decode_commit(payload)
            if c.kind == "delta":
                self.checked.append((c.version, committed_versions_on_disk(self.path)))
        super().publish(key, payload)


def run_agents(bus, reqs, **kw):
    results, threads = {}, []
    for i, r in enumerate(reqs):
        t = bus.transport(r.uav_id)
        core = AgentCore(t, r, index=i, params=PARAMS, fly=False, request_retry_s=0.3, max_retry_s=1.0,
                         submit_retry_s=0.5, **kw, nm_key=NM_KEY)

        def body(core=core, t=t):
            try:
                results[core.uav_id] = core.run(timeout_s=90)
            finally:
                t.close()

        th = threading.Thread(target=body, daemon=True)
        th.start()
        threads.append(th)
    return results, threads


def test_wal_mode_and_every_commit_on_disk_before_its_broadcast(tmp_path) -> None:
    path = tmp_path / "j.sqlite"
    bus = InMemoryBus()
    nm_t = DiskCheck(bus.transport("nm"), path)
    nm = NmCore(nm_t, NmConfig(PARAMS, expect=3), journal=Journal(path), signer=SIGNER)
    try:
        nm.start()
        results, threads = run_agents(bus, REQS)
        for th in threads:
            th.join(120)
        assert nm.wait(10)
    finally:
        nm.stop()
        nm_t.close()
        nm.journal.close()
    assert [v for v, _ in nm_t.checked] == [1, 2, 3]
    assert all(v in on_disk for v, on_disk in nm_t.checked)
    con = sqlite3.connect(str(path))
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    con.close()
    j = read_journal(path)
    assert [c["uav_ids"] for c in j["commits"]] == [["a"], ["b"], ["c"]]
    assert sorted(d["uav_id"] for d in j["decisions"] if d["admitted"]) == ["a", "b", "c"]
    assert [g["uav_id"] for g in j["grants"]] == ["a", "b", "c"]


class _Crash(SystemExit):
    pass


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")  # the simulated crash
def test_crash_between_journal_write_and_broadcast_loses_nothing(tmp_path) -> None:
    """NM 1 dies right after journaling version 1 (never broadcast); NM 2 recovers from the same
    file: the plan is re-broadcast, the agents carry on, and every UAV is committed exactly once."""
    path = tmp_path / "j.sqlite"
    ref = run_scenario(REQS, PARAMS, mode="distributed")
    bus = InMemoryBus()
    spy = Spy(bus)
    nm1_t = bus.transport("nm1")

    def crash(version: int) -> None:
        if version == 1:
            raise _Crash()  # kills the NM loop thread, like SIGKILL kills the process

    nm1 = NmCore(nm1_t, NmConfig(PARAMS, expect=3), journal=Journal(path), after_journal_commit=crash, signer=SIGNER)
    nm2 = None
    try:
        nm1.start()
        results, threads = run_agents(bus, REQS, nm_grace_s=30.0)
        t0 = time.monotonic()
        while nm1._thread.is_alive() and time.monotonic() - t0 < 60:
            time.sleep(0.01)
        assert not nm1._thread.is_alive()
        assert committed_versions_on_disk(path) == [1] and spy.of(P.Commit) == []  # on disk, never sent
        nm1_t.close()  # the process is gone: its token and subscriptions with it
        nm1.journal.close()
        time.sleep(0.2)
        nm2_t = bus.transport("nm2")
        nm2 = NmCore(nm2_t, NmConfig(PARAMS, expect=3), journal=Journal(path), signer=SIGNER)
        nm2.start()
        assert nm2.recovered["version"] == 1 and nm2.recovered["commits"] == 1
        for th in threads:
            th.join(120)
        assert nm2.wait(10)
        run = nm2.result()
    finally:
        if nm2 is not None:
            nm2.stop()
            nm2.t.close()
            nm2.journal.close()
        nm1.stop()
        spy.close()
    same_run(run, ref)
    assert validate_run(run) == []
    assert all(results[r.uav_id].status == "admitted" for r in REQS)
    deltas = {}
    for c in spy.of(P.Commit):
        for p in c.plans:
            deltas.setdefault(p.uav_id, set()).add(c.version)
    assert deltas == {"a": {1}, "b": {2}, "c": {3}}  # a re-broadcast repeats a version, never makes a new one
    full = [c for c in spy.of(P.Commit) if c.kind == "full"]
    assert full and full[0].version == 1 and [p.uav_id for p in full[0].plans] == ["a"]
    j = read_journal(path)
    assert [c["uav_ids"] for c in j["commits"]] == [["a"], ["b"], ["c"]]


def test_recovery_restores_decisions_queue_and_open_turn(tmp_path) -> None:
    path = tmp_path / "j.sqlite"
    bus = InMemoryBus()
    cfg = NmConfig(PARAMS, expect=3)
    nm = NmCore(bus.transport("nm"), cfg, journal=Journal(path), signer=SIGNER)
    a, b = REQS[0], REQS[1]
    nm.handle_data("atm4d/req/e", P.encode(P.Request("e", 1, (0, 0, 0, 0, 0, 0), (50, 5, 5),
                                                     index=2)))
    for i, r in enumerate((a, b)):
        nm.handle_data(P.key("req", r.uav_id), P.encode(P.Request.from_uav_request(r, 10 + i, index=i)))
    nm._tick()
    assert nm.holder.uav_id == "a" and nm.queue == ["b"] and nm.outcomes["e"].admitted is False
    nm.t.close()
    nm.journal.close()

    spy = Spy(bus)
    nm2 = NmCore(bus.transport("nm2"), cfg, journal=Journal(path), signer=SIGNER)
    nm2.recover(nm2.journal.load())
    assert nm2.holder.uav_id == "a" and nm2.holder.turn == 1 and nm2.queue == ["b"]
    assert set(nm2.requests) == {"a", "b", "e"} and not nm2.outcomes["e"].admitted
    assert nm2.outcomes["e"].reason.startswith("bad_request")
    # the agent's submission for the turn granted before the crash is accepted after it
    res = plan_distributed(a, [], PARAMS)
    nm2.handle_data("atm4d/plan/a", P.encode(P.submission_from_result("a", 12, 1, 0, res)))
    assert nm2.version == 1 and nm2.outcomes["a"].admitted and nm2.holder.uav_id == "b" and nm2.turn == 2
    # e's retransmitted request gets its (restored) final rejection again
    nm2.handle_data("atm4d/req/e", P.encode(P.Request("e", 1, (0, 0, 0, 0, 0, 0), (50, 5, 5),
                                                      index=2)))
    bus.wait_idle()
    rj = spy.of(P.Reject, "e")
    assert rj and rj[-1].final and rj[-1].code == "bad_request"
    nm2.t.close()
    nm2.journal.close()
    spy.close()


def test_journal_of_another_configuration_is_refused(tmp_path) -> None:
    path = tmp_path / "j.sqlite"
    bus = InMemoryBus()
    nm = NmCore(bus.transport("nm"), NmConfig(PARAMS, expect=3), journal=Journal(path), signer=SIGNER)
    nm.start()
    nm.stop()
    nm.t.close()
    nm.journal.close()
    other = NmCore(bus.transport("nm2"), NmConfig(PARAMS, expect=4), journal=Journal(path), signer=SIGNER)
    with pytest.raises(ConfigError, match="expect"):
        other.start()
    other.stop()
    other.t.close()
    other.journal.close()
