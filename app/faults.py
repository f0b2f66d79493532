"""Fault matrix: the swarm under message delay, loss, duplication and reordering, an agent
killed mid-solve, and the NM killed and restarted; checks that no commit is unsafe, lost or
duplicated.

``atm4d faults [--scenario toy_6_2] [--uavs 3] [--rows none,delay,...] [--time-limit SEC]`` or
``python -m atm4d.faults ...``. Each row is one :func:`atm4d.swarm.run_swarm` of real
processes over Zenoh on loopback, with an observer client recording every commit broadcast.
Per row it prints:

* ``admitted`` / ``rejected``: the NM's final result;
* ``unsafe``: violations of the independent validator in the final result, plus separation
  violations among *all* plans ever broadcast (the observer's view) -- must be 0;
* ``lost``: UAVs whose plan was committed (in the NM's journal, on the wire, or flown by the
  agent) but is missing from the final result -- must be 0;
* ``dup``: UAVs committed in more than one version (journal or wire), twice in the result, or
  broadcast with two different plans -- must be 0;
* ``undecided``: UAVs the NM never decided (neither admitted nor rejected) -- must be 0;
* ``time``: the row's wall time relative to the ``none`` row (and in seconds).

The ``flood`` row runs the swarm with :data:`FLOOD_HZ` well-formed requests a second under fake
ids (:class:`atm4d.swarm.flood.Flooder`) for the whole run; its notes give the rate achieved,
what the NM's intake dropped and the NM's peak RSS. The ``bombs`` row has a client send
:data:`BOMB_HZ` decode bombs a second under a registered UAV's id (:func:`bomb_payloads`); the
``replay`` row first runs the swarm once with an NM key it then reuses, capturing every signed
NM message an agent takes (:class:`Capture`), and replays them at :data:`REPLAY_HZ` into the
row's run. The observer takes only commits the row's NM signed (:class:`CommitObserver`).

Exit code 0 if every row's invariants hold, 1 otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

ROW_NAMES = ("none", "delay", "loss", "dup+reorder", "agent-kill", "nm-restart", "nm-crash-in-commit", "flood",
             "bombs", "replay")
#: the flood row: fake requests a second from an anonymous client, for the whole run (open mode: the
#: worst case, since in secure mode the router refuses anonymous clients and a UAV may publish
#: only under its own id)
FLOOD_HZ = 10_000.0
#: the bombs row: decode bombs a second under a registered id (two of every three of 8 MiB)
BOMB_HZ = 6.0
#: the replay row: an earlier run's signed NM messages a second, replayed under the same key
REPLAY_HZ = 100.0
MAX_CAPTURED = 10_000
DEFAULT_ROWS = ROW_NAMES


@dataclass
class Row:
    name: str
    description: str
    admitted: int = 0
    rejected: int = 0
    unsafe: int = 0
    lost: int = 0
    duplicate: int = 0
    undecided: int = 0
    wall_s: float = math.nan
    relative: float = math.nan
    ok: bool = False
    notes: list[str] = field(default_factory=list)
    faults: dict[str, int] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def invariants_hold(self) -> bool:
        return self.unsafe == 0 and self.lost == 0 and self.duplicate == 0 and self.undecided == 0

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["invariants_hold"] = self.invariants_hold
        return d


def row_setup(name: str, ids: Sequence[str]) -> tuple[str, dict[str, Any]]:
    """(description, run_swarm keyword arguments) of a matrix row."""
    from atm4d.swarm import Chaos

    victim = ids[1] if len(ids) > 1 else ids[0]
    turn = 2 if len(ids) > 1 else 1
    if name == "none":
        return "no fault", {}
    if name == "delay":
        return "delay 0.5-2 s on all traffic", {"faults": ["atm4d/**:delay=0.5..2.0"]}
    if name == "loss":
        return "20 % loss on all traffic", {"faults": ["atm4d/**:drop=0.2"]}
    if name == "dup+reorder":
        return "20 % duplication + 20 % reordering", {"faults": ["atm4d/**:dup=0.2,reorder=0.2,hold=0.5"]}
    if name == "agent-kill":
        return f"SIGKILL {victim} mid-solve (turn {turn})", {
            "chaos": [Chaos("kill_agent", victim, turn=turn, delay_s=0.15)]}
    if name == "nm-restart":
        return "SIGKILL the NM after commit 1, restart", {"chaos": [Chaos("kill_nm", after_commit=1, delay_s=0.0)]}
    if name == "nm-crash-in-commit":
        return "NM dies between journaling commit 1 and its broadcast, restart", {
            "chaos": [Chaos("kill_nm", after_commit=1, in_commit=True)]}
    if name == "flood":
        return f"{FLOOD_HZ:.0f} fake requests/s for the whole run", {"flood_hz": FLOOD_HZ}
    if name == "bombs":
        insider = ids[-1]
        return f"{BOMB_HZ:g} decode bombs/s under {insider}'s id for the whole run", {"bombs": insider}
    if name == "replay":
        return (f"an earlier run's signed NM messages replayed at {REPLAY_HZ:.0f}/s, same NM key",
                {"replay": True})
    raise ValueError(f"unknown row {name!r} (rows: {', '.join(ROW_NAMES)})")


class Watcher:
    """A Zenoh client subscribed to ``keyexpr`` once the router is up (it retries until then);
    subclasses take each message in :meth:`_on` (a delivery thread)."""

    keyexpr = "atm4d/**"

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t: Any = None
        self._thread = threading.Thread(target=self._connect, name=type(self).__name__, daemon=True)
        self._thread.start()

    def _connect(self) -> None:
        from atm4d.common.wire.zenoh_transport import ZenohTransport, make_config

        while not self._stop.is_set():
            try:
                t = ZenohTransport.open(make_config("client", connect=[self.endpoint]), retry_s=0.0)
            except ConnectionError:
                self._stop.wait(0.1)
                continue
            try:
                t.subscribe(self.keyexpr, self._on)
            except Exception:  # the router went away meanwhile: never leave a session open
                t.close()
                self._stop.wait(0.1)
                continue
            with self._lock:
                if not self._stop.is_set():
                    self._t = t
                    return
            t.close()  # opened after close() was asked for
            return

    def _on(self, key: str, payload: bytes) -> None:
        raise NotImplementedError

    def close(self) -> None:
        with self._lock:
            self._stop.set()
            t, self._t = self._t, None
        if t is not None:
            t.close()
        self._thread.join(5)


class CommitObserver(Watcher):
    """Records every commit broadcast (reconnects by itself after an NM restart).

    It takes only what the run's NM signed for ``atm4d/commit``, as an agent does: ``nm_key`` is
    the public key file of the run (read when the first commit arrives: the launcher writes it
    before the NM starts); a commit signed before the observer started is a replay (it runs on
    the NM's host and starts before the NM: no clock skew to allow), one of another run than the
    first taken is refused. Whatever it refuses is counted in ``refused``
    by class and never recorded, so no other client can change the matrix's counts."""

    keyexpr = "atm4d/commit"

    def __init__(self, endpoint: str, nm_key: Path) -> None:
        self.nm_key = nm_key
        self.commits: list[Any] = []
        self.refused: dict[str, int] = {}
        self._verifier: Any = None
        self._since_ns = time.time_ns()
        self._run_id: bytes | None = None
        super().__init__(endpoint)

    def _on(self, key: str, payload: bytes) -> None:
        from atm4d.common.errors import ConfigError, ProtocolError
        from atm4d.common.wire import protocol as P
        from atm4d.common.wire.signing import NmVerifier

        try:
            if self._verifier is None:
                self._verifier = NmVerifier.load(self.nm_key)
            signed = self._verifier.open(key, payload)
            if signed.seq < self._since_ns:
                raise ProtocolError("replay: signed before the observer started", code="replay")
            if self._run_id not in (None, signed.run_id):
                raise ProtocolError("other_run: another NM run", code="other_run")
            c = P.decode(signed.body, expect="commit")
        except (ProtocolError, ConfigError) as exc:
            cls = P.classify_rejection(exc) if isinstance(exc, ProtocolError) else "no_key"
            with self._lock:
                self.refused[cls] = self.refused.get(cls, 0) + 1
            return
        with self._lock:
            self._run_id = signed.run_id
            self.commits.append(c)


class Capture(Watcher):
    """Records every NM-signed message on the keys agents take (``ack``, ``grant``, ``reject``,
    ``conformance``, ``commit``) as its raw bytes: what a client could replay later."""

    def __init__(self, endpoint: str) -> None:
        self.captured: list[tuple[str, bytes]] = []
        super().__init__(endpoint)

    def _on(self, key: str, payload: bytes) -> None:
        from atm4d.common.wire import protocol as P

        parts = key.split("/")
        agents_take = key == P.KEY_COMMIT or (len(parts) == 3 and parts[1] in ("ack", "grant", "reject",
                                                                                 "conformance"))
        if agents_take and bytes(payload[:len(P.SIGNED_MAGIC)]) == P.SIGNED_MAGIC:
            with self._lock:
                if len(self.captured) < MAX_CAPTURED:
                    self.captured.append((key, bytes(payload)))


class HostileClient:
    """An anonymous client publishing ``payloads`` (``(key, bytes)``, cycled) at ``rate_hz`` for at
    most ``duration_s`` once its router is up, until :meth:`stop`; ``sent`` counts them."""

    def __init__(self, endpoint: str, payloads: Sequence[tuple[str, bytes]], rate_hz: float,
                 duration_s: float) -> None:
        self.endpoint, self.payloads, self.rate_hz, self.duration_s = endpoint, list(payloads), rate_hz, duration_s
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hostile-client", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from atm4d.common.wire.zenoh_transport import make_config, open_session

        try:
            session = open_session(make_config("client", connect=[self.endpoint]), retry_s=60.0)
        except ConnectionError:
            return
        try:
            t0 = time.monotonic()
            while not self._stop.is_set() and time.monotonic() - t0 < self.duration_s and self.payloads:
                due = int((time.monotonic() - t0) * self.rate_hz) + 1
                while self.sent < due and not self._stop.is_set():
                    key, data = self.payloads[self.sent % len(self.payloads)]
                    try:
                        session.put(key, data)
                    except Exception:
                        pass  # the router went away: the row ends anyway
                    self.sent += 1
                self._stop.wait(0.002)
        finally:
            session.close()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)


def bomb_payloads(insider: str, params: Any) -> list[tuple[str, bytes]]:
    """An insider's decode bombs: nested empty arrays just under the general 8 MiB cap on its
    request and plan keys, and the most empty arrays its sync key's own cap lets through."""
    from atm4d.common.wire import protocol as P

    inner = b"\xdc\x27\x10" + b"\x90" * 10_000  # a 10 000-item list of empty lists
    n = (P.MAX_PAYLOAD_BYTES - 16) // len(inner)
    flat = b"\xdc" + n.to_bytes(2, "big") + inner * n
    cap = P.inbound_bounds(params.planning.horizon_steps).of("sync").max_bytes
    deep = b"\x91" * (cap - 1) + b"\x90"
    return [(P.key("req", insider), flat), (P.key("plan", insider), flat), (P.key("sync", insider), deep)]


def evaluate(res: Any, observed: Sequence[Any]) -> tuple[int, int, int, list[str]]:
    """(unsafe, lost, duplicate, notes) of one swarm result and the observed commit broadcasts."""
    import numpy as np

    from atm4d.common.validator import check_plans, validate_run

    notes: list[str] = []
    run = res.run
    final: dict[str, Any] = {}
    unsafe = lost = dup = 0
    if run is None:
        return 0, 0, 0, ["no final result"]
    for o in run.admitted:
        uid = o.request.uav_id
        if uid in final:
            dup += 1
            notes.append(f"{uid} twice in the result")
        final[uid] = o.plan
    violations = validate_run(run)
    unsafe += len(violations)
    notes += [f"violation: {v}" for v in violations[:3]]
    # what was committed according to the journal, the wire and the agents
    committed: dict[str, set[int]] = {}
    for c in (res.journal or {}).get("commits", []):
        for uid in c["uav_ids"]:
            committed.setdefault(uid, set()).add(int(c["version"]))
    wire_versions: dict[str, set[int]] = {}
    wire_plans: dict[str, Any] = {}
    for c in observed:
        for p in c.plans:
            if c.kind == "delta":
                wire_versions.setdefault(p.uav_id, set()).add(c.version)
            prev = wire_plans.get(p.uav_id)
            if prev is None:
                wire_plans[p.uav_id] = p
            elif not (np.array_equal(prev.controls_n, p.controls_n) and prev.arrival_step == p.arrival_step):
                dup += 1
                notes.append(f"{p.uav_id} broadcast with two different plans")
    for uid, vs in list(committed.items()) + list(wire_versions.items()):
        if len(vs) > 1:
            dup += 1
            notes.append(f"{uid} committed in versions {sorted(vs)}")
    flown = {a.uav_id for a in res.agents if a.status in ("flown", "admitted")}
    for uid in sorted(set(committed) | set(wire_plans) | flown):
        if uid not in final:
            lost += 1
            notes.append(f"{uid} committed (journal/wire/agent) but not in the final result")
        elif uid in wire_plans and not np.array_equal(wire_plans[uid].controls_n, final[uid].controls_n):
            dup += 1
            notes.append(f"{uid}: the broadcast plan differs from the final one")
    if len(wire_plans) > 1:  # everything ever broadcast, pairwise
        wire = check_plans(list(wire_plans.values()), run.params, separation=run.choice.variant != "bound")
        sep = [v for v in wire if v.kind == "separation"]
        unsafe += len(sep)
        notes += [f"wire: {v}" for v in sep[:3]]
    return unsafe, lost, dup, notes


def run_matrix(scenario: Any = "toy_6_2", *, uavs: int | None = 3, rows: Sequence[str] = DEFAULT_ROWS,
               overrides: dict[str, dict[str, Any]] | None = None, seed: int | None = None,
               timeout_s: float = 300.0, progress: Callable[[str], None] | None = None,
               time_scale: float = 0.0) -> list[Row]:
    """Run the rows (see the module docstring) and return them; ``none`` first if present."""
    from atm4d.common.wire.signing import NmSigner, public_key_path
    from atm4d.common.wire.zenoh_transport import free_port, loopback_endpoint
    from atm4d.swarm import load_scenario_for_swarm, run_swarm
    from atm4d.swarm.children import Workdir

    say = progress or (lambda line: None)
    sc = load_scenario_for_swarm(scenario, seed, overrides)
    if uavs is not None:
        sc = dataclasses.replace(sc, requests=sc.requests[:uavs])
    ids = [r.uav_id for r in sc.requests]
    order = sorted(rows, key=lambda r: r != "none")
    out: list[Row] = []
    base = math.nan
    for name in order:
        desc, kw = row_setup(name, ids)
        ep = loopback_endpoint(free_port())
        workdir = Path(tempfile.mkdtemp(prefix=f"atm4d-faults-{name}-"))
        obs = CommitObserver(ep, public_key_path(Workdir(workdir).nm_key))
        say(f"faults: row {name!r}: {desc} ({len(ids)} UAVs of {sc.name})")
        flood_hz = kw.pop("flood_hz", None)
        insider = kw.pop("bombs", None)
        nm_args: list[str] = []
        agent_args = ["--nm-grace", "20"]
        hostile = captured = None
        if kw.pop("replay", False):  # the same NM key in both runs (the launcher's own key is fresh)
            key = workdir / "reused_nm.key"
            pub = NmSigner.generate().save(key)
            nm_args, agent_args = ["--signing-key", str(key)], agent_args + ["--nm-key", str(pub)]
            captured = _earlier_run(sc, nm_args, agent_args, timeout_s, time_scale)
            obs.close()
            obs = CommitObserver(ep, pub)  # started after the earlier run, as the row's agents are
            say(f"faults: row {name!r}: captured {len(captured)} signed NM messages of the earlier run")
            hostile = HostileClient(ep, captured, REPLAY_HZ, timeout_s)
        elif insider is not None:
            hostile = HostileClient(ep, bomb_payloads(insider, sc.params), BOMB_HZ, timeout_s)
        flooder = None
        if flood_hz:
            from atm4d.swarm.flood import Flooder

            flooder = Flooder(ep, rate_hz=flood_hz, duration_s=min(600.0, timeout_s)).start()
        t0 = time.monotonic()
        try:
            # open mode: the observer (and the flooder) are anonymous clients of the NM's router
            res = run_swarm(sc, listen=[ep], timeout_s=timeout_s, time_scale=time_scale, secure=False,
                            nm_args=nm_args, agent_args=agent_args, workdir=workdir, **kw)
        finally:
            time.sleep(0.1)
            obs.close()
            if flooder is not None:
                flooder.stop()
                flooder.join(10)
            if hostile is not None:
                hostile.stop()
        if res.ok:
            shutil.rmtree(workdir, ignore_errors=True)
        wall = time.monotonic() - t0
        row = Row(name, desc, wall_s=wall)
        if res.run is not None:
            row.admitted = len(res.run.admitted)
            row.rejected = len(res.run.outcomes) - row.admitted
        row.unsafe, row.lost, row.duplicate, row.notes = evaluate(res, obs.commits)
        decided = {o.request.uav_id for o in res.run.outcomes} if res.run is not None else set()
        row.undecided = len(set(ids) - decided)
        if row.undecided:
            row.notes.append(f"undecided: {sorted(set(ids) - decided)}")
        if flooder is not None:
            fs = flooder.stats
            row.notes.append(f"flood {fs.sent} fake requests at {fs.rate_hz:.0f}/s; NM intake dropped "
                             f"{res.nm_summary.get('intake', {})}; NM peak RSS "
                             f"{res.nm_summary.get('peak_rss_mib', math.nan):.0f} MiB")
        if obs.refused:
            row.notes.append(f"observer refused {obs.refused} on atm4d/commit")
        if insider is not None:
            nm_rej = res.nm_summary.get("messages", {}).get("rejected", {})
            row.notes.append(f"{hostile.sent} decode bombs under {insider}; NM intake dropped "
                             f"{res.nm_summary.get('intake', {})}, decoder refused {nm_rej}; NM peak RSS "
                             f"{res.nm_summary.get('peak_rss_mib', math.nan):.0f} MiB")
        if captured is not None:
            refused: dict[str, int] = {}
            for a in res.agents:
                for cls, n in a.messages.get("rejected", {}).items():
                    refused[cls] = refused.get(cls, 0) + n
            row.notes.append(f"replayed {hostile.sent} of {len(captured)} captured messages; agents refused {refused}")
        row.faults = res.fault_counts()
        row.problems = list(res.problems)
        row.ok = res.ok
        by_code: dict[str, list[str]] = {}
        for o in (res.run.outcomes if res.run is not None else ()):
            if not o.admitted:
                by_code.setdefault(o.reason.split(":")[0], []).append(o.request.uav_id)
        if by_code:
            row.notes.insert(0, "rejected " + "; ".join(f"{c}: {','.join(u)}" for c, u in by_code.items()))
        if res.nm_restarts:
            row.notes.append(f"NM restarted {res.nm_restarts}x, recovered version "
                             f"{(res.nm_summary.get('recovered') or {}).get('version')}")
        if name == "none":
            base = wall
        row.relative = wall / base if base == base and base > 0 else math.nan
        say(f"faults: row {name!r}: admitted {row.admitted}, rejected {row.rejected}, unsafe {row.unsafe}, "
            f"lost {row.lost}, dup {row.duplicate}, undecided {row.undecided}, {wall:.1f} s" + ("" if row.ok else f"; problems: {row.problems}"))
        out.append(row)
    return out


def _earlier_run(sc: Any, nm_args: list[str], agent_args: list[str], timeout_s: float,
                 time_scale: float) -> list[tuple[str, bytes]]:
    """Run ``sc`` once with these arguments and return the signed NM messages a client captured."""
    from atm4d.common.wire.zenoh_transport import free_port, loopback_endpoint
    from atm4d.swarm import run_swarm

    ep = loopback_endpoint(free_port())
    cap = Capture(ep)
    try:
        run_swarm(sc, listen=[ep], timeout_s=timeout_s, time_scale=time_scale, secure=False, nm_args=nm_args,
                  agent_args=agent_args)
    finally:
        time.sleep(0.1)
        cap.close()
    return cap.captured


def format_table(rows: Sequence[Row]) -> list[str]:
    head = ("row", "faults", "admitted", "rejected", "unsafe", "lost", "dup", "undec", "time", "wall_s", "notes")
    lines = [head]
    for r in rows:
        fc = r.faults
        inj = (f"drop {fc.get('dropped', 0)} dup {fc.get('duplicated', 0)} reord {fc.get('reordered', 0)} "
               f"delay {fc.get('delayed', 0)}" if fc else "-")
        lines.append((r.name, inj, str(r.admitted), str(r.rejected), str(r.unsafe), str(r.lost), str(r.duplicate),
                      str(r.undecided),
                      "-" if r.relative != r.relative else f"{r.relative:.2f}x", f"{r.wall_s:.1f}",
                      "; ".join(r.notes[:2]) + ("" if r.ok else "; NOT OK: " + "; ".join(r.problems[:2]))))
    widths = [max(len(x[i]) for x in lines) for i in range(len(head) - 1)]
    text = ["  ".join(c.ljust(w) for c, w in zip(x[:-1], widths)) + "  " + x[-1] for x in lines]
    text.insert(1, "  ".join("-" * w for w in widths) + "  " + "-" * 5)
    return text


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="toy_6_2", help="scenario file or packaged name (default toy_6_2)")
    p.add_argument("--uavs", type=int, default=3, metavar="K",
                   help="use the first K UAVs (default 3, to keep each row short: the 4th toy UAV is admitted "
                        "but its solve is the slowest; 0 = all)")
    p.add_argument("--rows", default=",".join(DEFAULT_ROWS), help=f"comma-separated subset of {','.join(ROW_NAMES)}")
    p.add_argument("--time-limit", type=float, default=None, metavar="SEC",
                   help="planning.time_limit_s per planning call, with planning.budget=time (default: the "
                        "scenario's budget)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a parameter (repeatable)")
    p.add_argument("--seed", type=int, default=None, help="scenario seed (also the fault seed; default: the scenario's)")
    p.add_argument("--timeout", type=float, default=300.0, metavar="SEC", help="per row (default 300)")
    p.add_argument("--json", default=None, metavar="FILE.json", help="write the rows as JSON")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    """Handler of ``atm4d faults``."""
    from atm4d.common.errors import ConfigError
    from atm4d.common.process.outpaths import check_outputs
    from atm4d.scenarios.overrides import overrides_from_args

    check_outputs(files=[("--json", args.json)])
    if not (math.isfinite(args.timeout) and args.timeout > 0):  # before any row (0 ended in a traceback)
        raise ConfigError(f"--timeout must be > 0 s, got {args.timeout!r}")
    if args.uavs < 0:  # (-1 took all but the last UAV: a slice from the end)
        raise ConfigError(f"--uavs must be >= 0 (0 = all), got {args.uavs}")
    rows = [r.strip() for r in args.rows.split(",") if r.strip()]
    bad = [r for r in rows if r not in ROW_NAMES]
    if bad or not rows:
        raise ConfigError(f"unknown row(s) {bad}; rows: {', '.join(ROW_NAMES)}")
    overrides = overrides_from_args(args)
    say = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    result = run_matrix(args.scenario, uavs=args.uavs or None, rows=rows, overrides=overrides or None,
                        seed=args.seed, timeout_s=args.timeout, progress=say)
    print("\n".join(format_table(result)))
    good = all(r.invariants_hold and r.ok for r in result)
    print("invariants: unsafe = lost = duplicate = 0 in every row, every UAV decided" if good
          else "FAILED: see the rows above")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([r.as_dict() for r in result], fh, indent=1)
    return 0 if good else 1


def main(argv: list[str] | None = None) -> int:
    """``python -m atm4d.faults`` (the flags of ``atm4d faults``): bad input exits 2, Ctrl-C 130."""
    from atm4d.common.process.contract import entry_point

    return entry_point("atm4d faults", __doc__.split("\n\n")[0], add_args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
