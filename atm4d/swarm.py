"""``atm4d swarm``: run a scenario as a real distributed system, one OS process per UAV.

:func:`run_swarm` starts the NM process (a Zenoh router listening on a free loopback port, or on
``listen``), waits until it serves, starts one agent process per UAV (Zenoh clients of the NM),
forwards the NM's log to stderr as progress, and collects the outcome: the NM's committed
result (a :class:`~atm4d.common.types.RunResult`, saved as a plan file), each agent's summary (exit
code, solve time, message counts, pid, peak RSS), and optionally a Rerun recording rendered
from the records every process wrote.

Every child runs in its own session (its own process group), so a Ctrl-C in the terminal
reaches only the launcher, which then terminates each child's group (SIGTERM, then SIGKILL
after a grace period). Every wait has a timeout; whatever happens, no child is left running.

With ``connect`` an external Zenoh router is used instead of the NM's own: the NM and the
agents are all its clients.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from atm4d.common.errors import ConfigError
from atm4d.common.process.contract import AGENT_OK, AGENT_REJECTED, AGENT_SUMMARY, NM_SUMMARY, read_summary

log = logging.getLogger("atm4d.swarm")

EXIT_OK, EXIT_FAIL = 0, 1
_KILL_GRACE_S = 3.0


@dataclass
class AgentInfo:
    """One agent process and how it ended."""

    uav_id: str
    index: int
    pid: int
    returncode: int | None = None
    status: str = ""  # from the agent's summary: flown, admitted, rejected, error
    reason: str = ""
    solve_time_s: float = 0.0  # SCIP solving time reported by the agent
    plan_wall_s: float = 0.0  # the agent's planning wall time (model build + solve)
    peak_rss_mib: float = math.nan
    wall_time_s: float = 0.0
    messages: dict[str, Any] = field(default_factory=dict)
    log_path: str = ""
    faults: dict[str, Any] = field(default_factory=dict)  # the agent's fault-injector counters
    chaos: str = ""  # kill_agent / stop_agent if the launcher did that to it
    arrival_step: int | None = None  # as the agent saw its committed plan
    version: int = 0  # the newest committed-set version the agent saw


@dataclass
class SwarmResult:
    """Outcome of :func:`run_swarm`; ``ok`` is False if any process failed or a check failed."""

    ok: bool
    run: Any  # RunResult | None
    agents: list[AgentInfo]
    nm_pid: int
    nm_returncode: int | None
    nm_summary: dict[str, Any]
    wall_time_s: float
    startup_s: float  # until every agent process was started
    problems: list[str]
    ready_s: float = math.nan  # until the NM had every request (first batch closed)
    planning_s: float = math.nan  # from then until every request was decided
    plan_file: str | None = None
    recording: str | None = None
    workdir: str | None = None
    chaos: list[dict[str, Any]] = field(default_factory=list)  # process faults injected, with wall times
    nm_restarts: int = 0
    journal: dict[str, Any] | None = None  # atm4d.nm.journal.read_journal() at the end
    secure: bool = False
    nm_pids: list[int] = field(default_factory=list)  # every NM process (restarts included)

    @property
    def sum_solve_time_s(self) -> float:
        return float(sum(a.solve_time_s for a in self.agents))

    @property
    def sum_plan_wall_s(self) -> float:
        return float(sum(a.plan_wall_s for a in self.agents))

    def message_counts(self) -> dict[str, Any]:
        """Messages sent/received by type, NM and agents added up, plus dropped counts."""
        sent: dict[str, int] = {}
        dropped: dict[str, int] = {}
        total_bytes = 0
        parts = [self.nm_summary.get("messages", {})] + [a.messages for a in self.agents]
        for m in parts:
            for k, v in (m.get("sent") or {}).items():
                sent[k] = sent.get(k, 0) + int(v)
            for k, v in (m.get("dropped") or {}).items():
                dropped[k] = dropped.get(k, 0) + int(v)
            total_bytes += int(m.get("bytes_sent", 0))
        return {"sent": sent, "total_sent": sum(sent.values()), "bytes_sent": total_bytes, "dropped": dropped}

    def fault_counts(self) -> dict[str, int]:
        """The fault injectors' counters, NM and agents added up ({} without faults)."""
        out: dict[str, int] = {}
        for f in [self.nm_summary.get("faults") or {}] + [a.faults for a in self.agents]:
            for k, v in f.items():
                out[k] = out.get(k, 0) + int(v)
        return out

    def summary_lines(self) -> list[str]:
        dt = self.run.params.planning.dt_s if self.run is not None else 1.0
        outcomes = {o.request.uav_id: o for o in self.run.outcomes} if self.run is not None else {}
        rows = [("uav", "pid", "rc", "agent", "nm decision", "arrival", "flying_s", "solve_s", "rss_MiB")]
        for a in self.agents:
            o = outcomes.get(a.uav_id)
            if o is None:
                decision, arr, fly = "undecided", "-", "-"
            elif o.admitted and o.plan is not None:
                decision, arr, fly = "admitted", str(o.plan.arrival_step), f"{o.plan.arrival_step * dt:.1f}"
            else:
                decision, arr, fly = f"rejected ({o.reason[:60]})", "-", "-"
            rows.append((a.uav_id, str(a.pid), "-" if a.returncode is None else str(a.returncode),
                         a.status or "?", decision, arr, fly, f"{a.solve_time_s:.2f}",
                         "-" if math.isnan(a.peak_rss_mib) else f"{a.peak_rss_mib:.0f}"))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        mc = self.message_counts()
        admitted = len(self.run.admitted) if self.run is not None else 0
        lines.append("")
        lines.append(f"admitted {admitted}/{len(self.agents)}; wall {self.wall_time_s:.2f} s = start-up "
                     f"{self.ready_s:.2f} s (all requests in) + planning {self.planning_s:.2f} s + rest; "
                     f"NM pid {self.nm_pid} rc {self.nm_returncode}, peak RSS "
                     f"{self.nm_summary.get('peak_rss_mib', math.nan):.0f} MiB")
        rss = [a.peak_rss_mib for a in self.agents if not math.isnan(a.peak_rss_mib)]
        lines.append(f"agents: sum of SCIP solve times {self.sum_solve_time_s:.2f} s, sum of planning wall "
                     f"times (build + solve) {self.sum_plan_wall_s:.2f} s; peak RSS per agent "
                     + (f"{min(rss):.0f}-{max(rss):.0f} MiB (mean {sum(rss) / len(rss):.0f})" if rss else "-"))
        lines.append(f"messages sent: {mc['total_sent']} ({mc['bytes_sent']} bytes) "
                     + ", ".join(f"{k} {v}" for k, v in sorted(mc["sent"].items()))
                     + (f"; dropped: {mc['dropped']}" if mc["dropped"] else ""))
        fs = self.fault_counts()
        if fs:
            lines.append("faults injected: " + ", ".join(f"{k} {v}" for k, v in fs.items()
                                                           if k in ("faulted", "dropped", "duplicated", "reordered",
                                                                    "delayed")))
        for c in self.chaos:
            what = c.get("uav_id") or "NM"
            lines.append(f"chaos: {c['kind']}: {c['action']} {what} (pid {c.get('pid')})"
                         + (f", down {c['down_s']:.2f} s" if "down_s" in c else ""))
        rec = self.nm_summary.get("recovered")
        if self.nm_restarts or rec:
            lines.append(f"NM restarts: {self.nm_restarts}; the last NM recovered {rec}")
        if self.secure:
            lines.append("secure: user/password authentication and per-UAV access control")
        if self.plan_file:
            lines.append(f"plan file: {self.plan_file}")
        if self.recording:
            lines.append(f"recording: {self.recording}")
        for p in self.problems:
            lines.append(f"PROBLEM: {p}")
        lines.append("OK" if self.ok else "FAILED")
        return lines

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "wall_time_s": self.wall_time_s, "startup_s": self.startup_s,
                "ready_s": self.ready_s, "planning_s": self.planning_s,
                "sum_solve_time_s": self.sum_solve_time_s, "sum_plan_wall_s": self.sum_plan_wall_s, "nm_pid": self.nm_pid,
                "nm_returncode": self.nm_returncode, "nm_summary": self.nm_summary,
                "agents": [dataclasses.asdict(a) for a in self.agents], "messages": self.message_counts(),
                "problems": self.problems, "plan_file": self.plan_file, "recording": self.recording,
                "faults": self.fault_counts(), "chaos": self.chaos, "nm_restarts": self.nm_restarts,
                "journal": self.journal, "secure": self.secure, "nm_pids": self.nm_pids,
                "admitted": None if self.run is None else [o.request.uav_id for o in self.run.admitted]}


# --------------------------------------------------------------------------- processes


def _kill_group(p: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(p.pid, sig)  # the child leads its own session / process group
    except (ProcessLookupError, PermissionError):
        pass


def _stop_all(procs: Sequence[subprocess.Popen], grace_s: float = _KILL_GRACE_S) -> None:
    """SIGTERM every live child's group, wait up to ``grace_s``, then SIGKILL, then reap."""
    live = [p for p in procs if p.poll() is None]
    for p in live:
        _kill_group(p, signal.SIGTERM)
    end = time.monotonic() + grace_s
    for p in live:
        try:
            p.wait(max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for p in procs:
        _kill_group(p, signal.SIGKILL)  # also reaches any grandchild left in the group
        if p.poll() is None:
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                log.error("process %d did not die after SIGKILL", p.pid)


def _forward(stream: Any, log_file: Path, echo: Callable[[str], None] | None) -> None:
    with open(log_file, "a") as fh:
        for raw in iter(stream.readline, b""):
            line = raw.decode(errors="replace").rstrip("\n")
            fh.write(line + "\n")
            fh.flush()
            if echo is not None:
                echo(line)
    stream.close()


def _default_timeout(n: int, params: Any, mode: str) -> float:
    """Generous: every solve at its time limit (with overshoot), plus start-up."""
    del mode  # centralized: up to n + 1 joint solves, distributed: n solves
    return 120.0 + (n + 2) * (2.0 * float(params.planning.time_limit_s) + 15.0)


@dataclass(frozen=True)
class Chaos:
    """A process fault the launcher injects during a run (:func:`run_swarm` ``chaos=``).

    ``kind``:

    * ``"kill_agent"`` / ``"stop_agent"``: SIGKILL / SIGSTOP the agent process ``uav_id``
      ``delay_s`` after the NM grants it turn ``turn`` (the NM's log line), i.e. mid-solve;
      a stopped agent gets SIGCONT ``resume_after_s`` later (None: never; it is killed at the end);
    * ``"kill_nm"``: SIGKILL the NM ``delay_s`` after it logs the commit of version
      ``after_commit`` (``in_commit=True``: the NM kills itself right after *journaling* that
      version, before broadcasting it -- ``atm4d nm --crash-after-journal``); with ``restart`` a
      new NM process is started on the same journal and port and the agents carry on.
    """

    kind: str
    uav_id: str = ""
    turn: int = 1
    after_commit: int = 1
    delay_s: float = 0.3
    resume_after_s: float | None = 3.0
    restart: bool = True
    in_commit: bool = False

    def __post_init__(self) -> None:
        if self.kind not in ("kill_agent", "stop_agent", "kill_nm"):
            raise ConfigError(f"chaos kind must be kill_agent, stop_agent or kill_nm, got {self.kind!r}")
        if self.kind != "kill_nm" and not self.uav_id:
            raise ConfigError(f"chaos {self.kind} needs a uav_id")


_GRANT_LINE = re.compile(r"turn (\d+) granted to (\S+) ")
_COMMIT_LINE = re.compile(r"committed (\S+) as version (\d+) ")


def run_swarm(
    scenario: Any,
    *,
    mode: str = "distributed",
    order: str = "arrival",
    seed: int | None = None,
    variant: str = "dodecahedron",
    polyhedron: str = "dodecahedron",
    formulation: str = "fast",
    overrides: dict[str, dict[str, Any]] | None = None,
    out: str | os.PathLike | None = None,
    record: str | os.PathLike | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    lease_ms: int | None = None,
    allow_remote: bool = False,
    time_scale: float = 0.0,
    fly: bool = True,
    timeout_s: float | None = None,
    workdir: str | os.PathLike | None = None,
    python: str = sys.executable,
    progress: Callable[[str], None] | None = None,
    faults: Sequence[Any] = (),
    fault_seed: int | None = None,
    chaos: Sequence[Chaos] = (),
    secure: bool = False,
    journal: bool = True,
    nm_args: Sequence[str] = (),
    agent_args: Sequence[str] = (),
) -> SwarmResult:
    """Run ``scenario`` (a name, a path or a loaded :class:`~atm4d.scenarios.loader.Scenario`) as an NM
    process plus one process per UAV; see the module docstring.

    Parameters
    ----------
    mode, order, seed, variant, polyhedron, formulation :
        As for :func:`atm4d.common.planning.planner.run_scenario` (``seed`` defaults to the scenario's).
    overrides : dict, optional
        ``{section: {field: value}}`` applied to the scenario's parameters.
    out : path, optional
        Copy of the plan file (``atm4d.plans/1``) of the committed result.
    record : path, optional
        Render a Rerun ``.rrd`` of the run from the records of all processes.
    listen, connect, lease_ms, allow_remote :
        Zenoh endpoints (see :func:`atm4d.common.wire.zenoh_transport.add_connection_args`, role swarm);
        ``lease_ms`` is every process's transport lease (how fast a frozen process is detected).
    time_scale : float
        Wall seconds per simulated second while flying (0 = as fast as possible).
    fly : bool
        False: agents exit once admitted.
    timeout_s : float, optional
        Overall limit; default from the number of UAVs and the solver time limit.
    workdir : path, optional
        Logs and intermediate files; default a temporary directory, removed on success.
    progress : callable(str), optional
        Receives progress lines (the NM's log and the launcher's own lines).
    faults : sequence of FaultSpec or spec strings
        Transport faults (:mod:`atm4d.common.wire.faults`) applied in the NM and in every agent, before the
        scenario's own ``[[fault]]`` tables (the first matching spec applies).
    fault_seed : int, optional
        Seed of the fault decisions (default: the scenario's seed).
    chaos : sequence of Chaos
        Process faults: agents killed or frozen mid-solve, the NM killed (and restarted).
    secure : bool
        Per-UAV credentials and the access-control config of :mod:`atm4d.common.wire.security` (the NM's
        router authenticates every client; each agent may publish only under its own id).
    journal : bool
        The NM keeps its durable journal in the work directory (needed to restart it).
    nm_args, agent_args : sequence of str
        Extra command-line flags for the NM / every agent (e.g. ``["--on-deadline", "requeue"]``).

    Returns
    -------
    SwarmResult
    """
    from atm4d.common.wire.zenoh_transport import check_endpoint, connection_argv, free_port, loopback_endpoint
    from atm4d.uav_agent.request_json import request_to_json

    say = progress or (lambda line: None)
    t_start = time.monotonic()
    wall_start = time.time()
    sc = _load(scenario, seed, overrides)
    params = sc.params
    n = len(sc.requests)
    if n == 0:
        raise ConfigError("the scenario has no UAVs")
    if time_scale < 0:
        raise ConfigError("time_scale must be >= 0")
    for ep in list(listen) + list(connect):
        check_endpoint(ep, allow_remote=allow_remote)
    if secure and connect:
        raise ConfigError("--secure needs the NM's own router (no --connect to an external router)")
    ids = [r.uav_id for r in sc.requests]
    chaos = tuple(chaos)
    for c in chaos:
        if c.kind != "kill_nm" and c.uav_id not in ids:
            raise ConfigError(f"chaos {c.kind}: no UAV {c.uav_id!r} in the scenario")
        if c.kind == "kill_nm" and c.restart and not journal:
            raise ConfigError("restarting the NM needs its journal")
    from atm4d.common.wire.faults import FaultSpec, parse_fault_spec

    # the command line's specs come first, so they take precedence over the scenario's (first match wins)
    fault_specs = tuple(f if isinstance(f, FaultSpec) else parse_fault_spec(f) for f in faults) + tuple(sc.faults)
    fault_argv: list[str] = []
    for f in fault_specs:
        fault_argv += ["--fault", f.text()]
    if fault_specs:
        fault_argv += ["--fault-seed", str(sc.seed if fault_seed is None else int(fault_seed))]
    timeout_s = float(timeout_s) if timeout_s is not None else _default_timeout(n, params, mode)
    deadline = t_start + timeout_s
    own_dir = workdir is None
    wd = Path(tempfile.mkdtemp(prefix="atm4d-swarm-")) if own_dir else Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    params_file = wd / "params.json"
    params_file.write_text(json.dumps(params.to_dict()))
    nm_plans = wd / "nm_plans.json"
    journal_file = wd / "nm_journal.sqlite"
    for stale in (nm_plans, journal_file, Path(f"{journal_file}-wal"), Path(f"{journal_file}-shm")):
        stale.unlink(missing_ok=True)  # a reused --workdir must not resume an old run
    creds = None
    if secure:
        from atm4d.common.wire.security import generate_credentials

        creds = generate_credentials(wd / "secrets", ids)
        say(f"swarm: secure mode: credentials and access control in {creds.directory}")
    rec_files: list[Path] = []
    procs: list[subprocess.Popen] = []
    agents: list[AgentInfo] = []
    problems: list[str] = []
    chaos_log: list[dict[str, Any]] = []
    nm: subprocess.Popen | None = None
    nm_threads: list[threading.Thread] = []
    nm_lines: "queue.Queue[str]" = queue.Queue()
    startup_s = math.nan
    run = None
    interrupted = False
    nm_restarts = 0
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    crash_in_commit = next((c for c in chaos if c.kind == "kill_nm" and c.in_commit), None)

    def echo(line: str) -> None:
        nm_lines.put(line)
        if progress:
            say(f"  {line}")

    def start_nm(nm_conn: list[str], first: bool) -> subprocess.Popen:
        ready = wd / "nm_ready.json"
        ready.unlink(missing_ok=True)
        cmd = [python, "-m", "atm4d.nm.main", "--params", str(params_file), "--mode", mode, "--order", order,
               "--seed", str(sc.seed), "--variant", variant, "--polyhedron", polyhedron,
               "--formulation", formulation, "--expect", str(n), "--out", str(nm_plans),
               "--summary", str(wd / "nm_summary.json"), "--ready-file", str(ready),
               "--collect-timeout", str(max(60.0, min(600.0, timeout_s / 4))),
               "--linger", str(timeout_s)] + nm_conn + fault_argv + list(nm_args)
        if journal:
            cmd += ["--journal", str(journal_file)]
        if first and crash_in_commit is not None:
            cmd += ["--crash-after-journal", str(crash_in_commit.after_commit)]
        if record:
            rec = wd / ("nm.jsonl" if first else f"nm_{nm_restarts}.jsonl")
            rec_files.append(rec)
            cmd += ["--records", str(rec)]
        p = subprocess.Popen(cmd, stdout=open(wd / "nm.out", "wb"), stderr=subprocess.PIPE, env=env,
                             start_new_session=True, cwd=str(wd))
        procs.append(p)
        th = threading.Thread(target=_forward, args=(p.stderr, wd / "nm.log", echo), daemon=True)
        th.start()
        nm_threads.append(th)
        t_ready = time.monotonic() + 30.0
        while not ready.exists() and p.poll() is None and time.monotonic() < min(t_ready, deadline):
            time.sleep(0.05)
        if not ready.exists():
            _stop_all([p])
            th.join(5)
            raise _NmStartError(f"the NM did not start (rc {p.returncode}); see {wd / 'nm.log'}")
        return p

    try:
        # ---------------------------------------------------------- the NM
        nm_auth = str(creds.router_auth) if creds else None
        for attempt in range(3):
            if connect:
                nm_conn = connection_argv("client", connect=connect, lease_ms=lease_ms, allow_remote=allow_remote)
                agent_connect = list(connect)
            else:
                nm_listen = list(listen) or [loopback_endpoint(free_port())]
                nm_conn = connection_argv("router", listen=nm_listen, lease_ms=lease_ms, allow_remote=allow_remote,
                                          auth_file=nm_auth)
                agent_connect = [nm_listen[0]]
            say(f"swarm: starting the NM ({mode}, {n} UAVs, Zenoh {' '.join(nm_conn[1:])})")
            try:
                nm = start_nm(nm_conn, True)
                break
            except _NmStartError as exc:
                if listen or connect or attempt == 2:
                    raise RuntimeError(str(exc)) from None
                say("swarm: the NM did not come up; retrying on another port")
        assert nm is not None  # the loop above either breaks with a running NM or raises

        # ---------------------------------------------------------- the agents
        agent_timeout = max(10.0, deadline - time.monotonic())
        agent_procs: dict[str, subprocess.Popen] = {}
        for i, req in enumerate(sc.requests):
            a_conn = connection_argv("client", connect=agent_connect, lease_ms=lease_ms, allow_remote=allow_remote,
                                     auth_file=str(creds.for_user(req.uav_id)) if creds else None)
            cmd = [python, "-m", "atm4d.uav_agent.main", "--request", request_to_json(req), "--index", str(i),
                   "--seed", str(sc.seed), "--params", str(params_file), "--time-scale", str(time_scale),
                   "--timeout", str(agent_timeout)] + a_conn + fault_argv + list(agent_args)
            if not fly:
                cmd.append("--no-fly")
            if record:
                rec_files.append(wd / f"agent_{req.uav_id}.jsonl")
                cmd += ["--records", str(rec_files[-1])]
            log_path = wd / f"agent_{req.uav_id}.log"
            p = subprocess.Popen(cmd, stdout=open(wd / f"agent_{req.uav_id}.out", "wb"), stderr=open(log_path, "wb"),
                                 env=env, start_new_session=True, cwd=str(wd))
            procs.append(p)
            agent_procs[req.uav_id] = p
            agents.append(AgentInfo(req.uav_id, i, p.pid, log_path=str(log_path)))
        startup_s = time.monotonic() - t_start
        say(f"swarm: NM pid {nm.pid}, {n} agent processes started in {startup_s:.2f} s")

        # ---------------------------------------------------------- wait (and inject process faults)
        by_id = {a.uav_id: a for a in agents}
        pending_chaos = [c for c in chaos if not (c.kind == "kill_nm" and c.in_commit)]
        timers: list[tuple[float, str, Chaos]] = []  # (due, action, event)
        expect_nm_death = False

        def act(action: str, c: Chaos) -> None:
            nonlocal expect_nm_death
            entry: dict[str, Any] = {"kind": c.kind, "action": action, "wall": time.time()}
            if action in ("SIGKILL", "SIGSTOP", "SIGCONT") and c.kind != "kill_nm":
                p = agent_procs[c.uav_id]
                entry.update(uav_id=c.uav_id, pid=p.pid)
                by_id[c.uav_id].chaos = c.kind if action != "SIGCONT" else by_id[c.uav_id].chaos
                _kill_group(p, getattr(signal, action))
                if action == "SIGSTOP" and c.resume_after_s is not None:
                    timers.append((time.monotonic() + c.resume_after_s, "SIGCONT", c))
            elif action == "SIGKILL" and c.kind == "kill_nm":
                entry.update(pid=nm.pid)
                expect_nm_death = c.restart
                _kill_group(nm, signal.SIGKILL)
            chaos_log.append(entry)
            say(f"swarm: chaos: {action} {entry.get('uav_id', 'NM')} (pid {entry.get('pid')})")

        if crash_in_commit is not None:
            expect_nm_death = crash_in_commit.restart
        finished = 0
        while True:
            while True:  # triggers from the NM's log
                try:
                    line = nm_lines.get_nowait()
                except queue.Empty:
                    break
                m = _GRANT_LINE.search(line)
                mc = _COMMIT_LINE.search(line)
                for c in list(pending_chaos):
                    if c.kind in ("kill_agent", "stop_agent") and m and int(m.group(1)) == c.turn \
                            and m.group(2) == c.uav_id:
                        pending_chaos.remove(c)
                        timers.append((time.monotonic() + c.delay_s,
                                       "SIGKILL" if c.kind == "kill_agent" else "SIGSTOP", c))
                    elif c.kind == "kill_nm" and not c.in_commit and mc and int(mc.group(2)) == c.after_commit:
                        pending_chaos.remove(c)
                        timers.append((time.monotonic() + c.delay_s, "SIGKILL", c))
            now = time.monotonic()
            for item in sorted(t for t in timers if t[0] <= now):
                timers.remove(item)
                act(item[1], item[2])
            for a in agents:
                p = agent_procs[a.uav_id]
                if a.returncode is None and p.poll() is not None:
                    a.returncode = p.returncode
                    finished += 1
                    s = read_summary(wd / f"agent_{a.uav_id}.out", AGENT_SUMMARY)
                    say(f"swarm: [{finished}/{n}] {a.uav_id} (pid {a.pid}) exited {p.returncode}"
                        f" {s.get('status', '?')}{(': ' + s['reason']) if s.get('reason') else ''}")
            if finished == n:
                break
            if nm.poll() is not None:
                if expect_nm_death and nm.returncode == -signal.SIGKILL:
                    expect_nm_death = False
                    nm_restarts += 1
                    t_dead = time.time()
                    if crash_in_commit is not None and nm_restarts == 1:
                        chaos_log.append({"kind": "kill_nm", "action": "SIGKILL (self, journaled version "
                                          f"{crash_in_commit.after_commit}, not broadcast)", "wall": t_dead,
                                          "pid": nm.pid})
                    say(f"swarm: the NM (pid {nm.pid}) is dead; restarting it on the same journal")
                    for th in nm_threads:
                        th.join(2)
                    nm = None
                    for attempt in range(5):  # the port may take a moment to be free again
                        try:
                            nm = start_nm(nm_conn, False)
                            break
                        except _NmStartError as exc:
                            if attempt == 4:
                                raise RuntimeError(f"restarting the NM failed: {exc}") from None
                            time.sleep(0.5)
                    chaos_log.append({"kind": "kill_nm", "action": "restart", "wall": time.time(), "pid": nm.pid,
                                      "down_s": time.time() - t_dead})
                    say(f"swarm: NM restarted as pid {nm.pid}")
                    continue
                if nm.returncode != 0:
                    problems.append(f"the NM exited with {nm.returncode} while agents were running")
                    break
            if time.monotonic() > deadline:
                problems.append(f"timeout after {timeout_s:.0f} s with {n - finished} agent(s) running")
                break
            time.sleep(0.02)
        for c in pending_chaos:
            problems.append(f"chaos {c.kind} {c.uav_id or ''} never triggered")
        if finished == n and nm is not None:
            try:
                nm.wait(max(1.0, min(30.0, deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                problems.append("the NM did not exit after all agents had")
    except KeyboardInterrupt:
        interrupted = True
        problems.append("interrupted")
        say("swarm: interrupted; stopping every process")
    finally:
        for p in procs:
            if p.poll() is None:
                _kill_group(p, signal.SIGCONT)  # a stopped process cannot act on SIGTERM
        _stop_all(procs)
        for th in nm_threads:
            th.join(5)

    # -------------------------------------------------------------- collect
    for a in agents:
        p = next(q for q in procs if q.pid == a.pid)
        a.returncode = p.returncode
        s = read_summary(wd / f"agent_{a.uav_id}.out", AGENT_SUMMARY)
        a.status = str(s.get("status", ""))
        a.reason = str(s.get("reason", ""))
        a.solve_time_s = float(s.get("solve_time_s", 0.0) or 0.0)
        a.plan_wall_s = float(s.get("plan_wall_s", 0.0) or 0.0)
        a.peak_rss_mib = float(s.get("peak_rss_mib", math.nan))
        a.wall_time_s = float(s.get("wall_time_s", 0.0) or 0.0)
        a.messages = s.get("messages", {}) or {}
        a.faults = s.get("faults", {}) or {}
        a.arrival_step = s.get("arrival_step")
        a.version = int(s.get("version", 0) or 0)
        if a.chaos == "kill_agent":
            continue  # killed on purpose: no summary, exit -9
        if a.chaos == "stop_agent" and a.returncode == 1:
            continue  # frozen on purpose: resumed after the NM may have finished (it then exits 1: NM lost)
        if a.returncode not in (AGENT_OK, AGENT_REJECTED):
            problems.append(f"agent {a.uav_id} (pid {a.pid}) exited with {a.returncode}: {a.reason or 'see ' + a.log_path}")
    nm_summary = read_summary(wd / "nm.out", NM_SUMMARY) if nm is not None else {}
    nm_rc = nm.returncode if nm is not None else None
    if nm is not None and nm_rc != 0 and not any("NM" in p for p in problems):
        problems.append(f"the NM exited with {nm_rc}; see {wd / 'nm.log'}")
    if nm_plans.exists():
        from atm4d.common.outputs.planfile import read_plan_file

        try:
            run = read_plan_file(nm_plans)
        except Exception as exc:
            problems.append(f"cannot read the NM's plan file: {exc}")
    elif not interrupted:
        problems.append("the NM wrote no plan file")
    journal_info = None
    if journal and journal_file.exists():
        from atm4d.nm.journal import read_journal

        try:
            journal_info = read_journal(journal_file)
        except Exception as exc:
            problems.append(f"cannot read the NM's journal: {exc}")
    plan_file = None
    if run is not None:
        problems.extend(_check_run(run, agents))
        if out:
            from atm4d.common.outputs.planfile import write_plan_file

            write_plan_file(run, out)
            plan_file = str(out)
    recording = None
    if record and rec_files:
        try:
            recording = str(render_recording([f for f in rec_files if f.exists()], record))
        except Exception as exc:
            problems.append(f"recording not rendered: {type(exc).__name__}: {exc}")
    wall = time.monotonic() - t_start
    ok = not problems
    fb, dw = nm_summary.get("first_batch_wall"), nm_summary.get("done_wall")
    ready_s = float(fb) - wall_start if isinstance(fb, (int, float)) else math.nan
    planning_s = float(dw) - float(fb) if isinstance(fb, (int, float)) and isinstance(dw, (int, float)) else math.nan
    result = SwarmResult(ok=ok, run=run, agents=agents, nm_pid=nm.pid if nm is not None else 0,
                         nm_returncode=nm_rc, nm_summary=nm_summary, wall_time_s=wall,
                         startup_s=startup_s, problems=problems, ready_s=ready_s, planning_s=planning_s,
                         plan_file=plan_file, recording=recording, workdir=str(wd), chaos=chaos_log,
                         nm_restarts=nm_restarts, journal=journal_info, secure=secure,
                         nm_pids=[p.pid for p in procs if p.pid not in {a.pid for a in agents}])
    if own_dir and ok:
        shutil.rmtree(wd, ignore_errors=True)
        result.workdir = None
    if interrupted:
        raise KeyboardInterrupt
    return result


class _NmStartError(RuntimeError):
    pass


def _load(scenario: Any, seed: int | None, overrides: dict | None) -> Any:
    if hasattr(scenario, "requests") and hasattr(scenario, "params"):
        if overrides:
            from atm4d.scenarios.overrides import apply_overrides

            scenario = dataclasses.replace(scenario, params=apply_overrides(scenario.params, overrides))
        if seed is not None:
            scenario = dataclasses.replace(scenario, seed=int(seed))
        return scenario
    from atm4d.scenarios.loader import load_scenario

    return load_scenario(scenario, seed=seed, overrides=overrides)


def _check_run(run: Any, agents: Sequence[AgentInfo]) -> list[str]:
    """The committed result passes the validator and agrees with how each agent ended."""
    from atm4d.common.validator import validate_run

    problems = [f"plan file violation: {v}" for v in validate_run(run)[:20]]
    decided = {o.request.uav_id: o for o in run.outcomes}
    for a in agents:
        o = decided.get(a.uav_id)
        if o is None:
            problems.append(f"{a.uav_id}: no decision in the NM's result")
        elif a.status in ("flown", "admitted") and not o.admitted:
            problems.append(f"{a.uav_id}: the agent flew a committed plan the NM's result does not have (lost commit)")
        elif a.status in ("flown", "admitted") and a.arrival_step is not None \
                and o.plan is not None and a.arrival_step != o.plan.arrival_step:
            problems.append(f"{a.uav_id}: the agent's plan (arrival {a.arrival_step}) differs from the NM's "
                            f"(arrival {o.plan.arrival_step})")
        elif a.chaos == "kill_agent":
            continue  # killed on purpose
        elif o.admitted and a.returncode not in (AGENT_OK, None):
            problems.append(f"{a.uav_id}: admitted by the NM but the agent exited {a.returncode}")
        elif not o.admitted and a.returncode == AGENT_OK:
            problems.append(f"{a.uav_id}: rejected by the NM but the agent exited 0")
    return problems


def render_recording(record_files: Sequence[Path], out: str | os.PathLike) -> Path:
    """Hook to the records module: one ``.rrd`` from the JSON-lines records of all processes."""
    from atm4d.common.outputs.records import read_records
    from atm4d.common.outputs.rerun_render import render_rrd

    records = read_records(list(record_files), strict=False)
    return render_rrd(records, out)


# --------------------------------------------------------------------------- CLI


def add_swarm_args(p: Any) -> None:
    """``atm4d swarm``: an NM process plus one process per UAV of a scenario (argparse only)."""
    from atm4d.common.process.flags import add_deadline_args, add_fault_args, add_params_args, add_planning_args
    from atm4d.common.wire.zenoh_transport import add_connection_args

    add_params_args(p, scenario_positional=True)
    add_planning_args(p)
    p.add_argument("--out", default=None, metavar="PLANS.json", help="write the plan file (atm4d.plans/1) here")
    p.add_argument("--record", default=None, metavar="OUT.rrd", help="render a Rerun recording of the run")
    p.add_argument("--time-scale", type=float, default=0.0, metavar="F",
                   help="wall seconds per simulated second while the UAVs fly (default 0: as fast as possible)")
    p.add_argument("--no-fly", action="store_true", help="agents exit once admitted, without flying")
    p.add_argument("--timeout", type=float, default=None, metavar="SEC",
                   help="give up (and kill everything) after this long (default from the scenario size)")
    p.add_argument("--workdir", default=None, metavar="DIR", help="where logs and intermediate files go "
                   "(default: a temporary directory, removed unless something failed)")
    p.add_argument("--summary-json", default=None, metavar="FILE.json", help="write the swarm summary as JSON")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    add_deadline_args(p)
    add_fault_args(p, swarm=True)
    add_connection_args(p, role="swarm")


def cmd_swarm(args: Any) -> int:
    """Handler of ``atm4d swarm``."""
    from atm4d.scenarios.overrides import overrides_from_args

    overrides = overrides_from_args(args)
    err = (lambda line: print(line, file=sys.stderr, flush=True)) if not args.quiet else None
    try:
        res = run_swarm(args.scenario, secure=args.secure, mode=args.mode, order=args.order, seed=args.seed,
                        variant=args.variant,
                        polyhedron=args.polyhedron, formulation=args.formulation, overrides=overrides or None,
                        out=args.out, record=args.record, listen=args.listen, connect=args.connect,
                        lease_ms=args.lease_ms, allow_remote=args.allow_remote, time_scale=args.time_scale,
                        fly=not args.no_fly, timeout_s=args.timeout, workdir=args.workdir, progress=err,
                        faults=args.faults, fault_seed=args.fault_seed,
                        nm_args=(["--on-deadline", args.on_deadline]
                                 + (["--grant-timeout", str(args.grant_timeout)] if args.grant_timeout else [])))
    except RuntimeError as exc:
        print(f"atm4d swarm: {exc}", file=sys.stderr)
        return EXIT_FAIL
    print("\n".join(res.summary_lines()))
    if res.workdir:
        print(f"logs: {res.workdir}")
    if args.summary_json:
        Path(args.summary_json).write_text(json.dumps(res.as_dict(), indent=1))
    return EXIT_OK if res.ok else EXIT_FAIL


def main(argv: list[str] | None = None) -> int:
    """``python -m atm4d.swarm SCENARIO ...`` (same arguments as ``atm4d swarm``)."""
    import argparse

    p = argparse.ArgumentParser(prog="atm4d swarm", description="an NM process plus one process per UAV")
    add_swarm_args(p)
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else 2
    try:
        return cmd_swarm(args)
    except ConfigError as exc:
        print(f"atm4d swarm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("atm4d swarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
