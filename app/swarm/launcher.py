""":func:`run_swarm`: an NM process and one agent process per UAV, run to the end and collected.

The NM starts first (a Zenoh router listening on a free loopback port, or on ``listen``; with
``connect`` a client of that external router), then -- if a fault of :mod:`~atm4d.swarm.chaos`
waits for its status -- the launcher's own status session on it
(:class:`~atm4d.swarm.status.StatusWatcher`), then one agent per UAV. While they run, the NM's
log goes to ``progress``, chaos fires on the NM's statuses, and a killed NM is restarted on its
journal. At the end every process is stopped (:func:`atm4d.swarm.procs.stop_all`) and the
outcome collected into a :class:`~atm4d.swarm.result.SwarmResult`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from atm4d.common.choices import MODES, ORDERS, PlanChoice
from atm4d.common.errors import ConfigError
from atm4d.common.process.contract import (AGENT_FAILED, AGENT_OK, AGENT_REJECTED, AGENT_SUMMARY, NM_OK, NM_SUMMARY,
                                           read_summary, secrets_env, stop_signals_deferred)
from atm4d.swarm.chaos import Chaos, ChaosSchedule
from atm4d.swarm.children import Commands, Workdir, fault_argv
from atm4d.swarm.procs import INTERRUPT_GRACE_S, NmStartError, signal_group, start_child, stop_all, wait_ready
from atm4d.swarm.result import AgentInfo, SwarmResult, check_run


def load_scenario_for_swarm(scenario: Any, seed: int | None = None, overrides: dict | None = None) -> Any:
    """A :class:`~atm4d.scenarios.loader.Scenario` from a name, a path or a loaded scenario, with
    ``overrides`` (``{section: {field: value}}``) applied and ``seed`` (if given) set."""
    if hasattr(scenario, "requests") and hasattr(scenario, "params"):
        if overrides:
            from atm4d.scenarios.overrides import apply_overrides

            scenario = dataclasses.replace(scenario, params=apply_overrides(scenario.params, overrides))
        if seed is not None:
            scenario = dataclasses.replace(scenario, seed=int(seed))
        return scenario
    from atm4d.scenarios.loader import load_scenario

    return load_scenario(scenario, seed=seed, overrides=overrides)


def default_timeout(n: int, params: Any) -> float:
    """Generous: every solve at its time limit (with overshoot), plus start-up (centralized: up to
    n + 1 joint solves, distributed: n solves)."""
    from atm4d.common.budget import call_wall_s

    return 120.0 + (n + 2) * (2.0 * call_wall_s(params.planning) + 15.0)


def render_recording(record_files: Sequence[Path], out: str | os.PathLike) -> Path:
    """Hook to the records module: one ``.rrd`` from the JSON-lines records of all processes."""
    from atm4d.common.outputs.records import read_records
    from atm4d.common.outputs.rerun_render import render_rrd

    records = read_records(list(record_files), strict=False)
    return render_rrd(records, out)


def run_swarm(
    scenario: Any,
    *,
    mode: str = MODES[0],
    order: str = ORDERS[0],
    seed: int | None = None,
    choice: PlanChoice = PlanChoice(),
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
    secure: bool = True,
    journal: bool = True,
    nm_args: Sequence[str] = (),
    agent_args: Sequence[str] = (),
) -> SwarmResult:
    """Run ``scenario`` (a name, a path or a loaded :class:`~atm4d.scenarios.loader.Scenario`) as an NM
    process plus one process per UAV; see the module docstring.

    Parameters
    ----------
    mode, order, seed, choice :
        As for :func:`atm4d.common.planning.run.run_scenario` (``seed`` defaults to the scenario's).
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
        Logs and intermediate files, and (secure mode) the run's credentials; made private (0700)
        if it does not exist. Default a temporary directory, removed at the end, or when the run
        failed stripped of its credentials and kept for its logs.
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
        True (the default): per-run credentials, the access-control config of
        :mod:`atm4d.common.wire.security` (the NM's router authenticates every client; each agent may
        publish only under its own id) and TLS certificates (:mod:`atm4d.common.wire.tls`: the router
        listens on TLS only). False is a debugging switch (``--insecure``): anyone on the machine
        can then connect and publish under any id; NM messages are still signed.
    journal : bool
        The NM keeps its durable journal in the work directory (needed to restart it).
    nm_args, agent_args : sequence of str
        Extra command-line flags for the NM / every agent (e.g. ``["--on-deadline", "requeue"]``).

    Returns
    -------
    SwarmResult
    """
    from atm4d.common.wire.faults import FaultSpec, parse_fault_spec
    from atm4d.common.wire.zenoh_transport import check_endpoint

    t_start, wall_start = time.monotonic(), time.time()
    sc = load_scenario_for_swarm(scenario, seed, overrides)
    n = len(sc.requests)
    if n == 0:
        raise ConfigError("the scenario has no UAVs")
    if time_scale < 0:
        raise ConfigError("time_scale must be >= 0")
    for ep in list(listen) + list(connect):
        check_endpoint(ep, allow_remote=allow_remote)
    if secure and connect:
        raise ConfigError("an external router (--connect) needs --insecure: secure mode needs the NM's own router")
    ids = [r.uav_id for r in sc.requests]
    chaos = tuple(chaos)
    for c in chaos:
        if c.kind != "kill_nm" and c.uav_id not in ids:
            raise ConfigError(f"chaos {c.kind}: no UAV {c.uav_id!r} in the scenario")
        if c.kind == "kill_nm" and c.restart and not journal:
            raise ConfigError("restarting the NM needs its journal")
    # the command line's specs come first, so they take precedence over the scenario's (first match wins)
    fault_specs = tuple(f if isinstance(f, FaultSpec) else parse_fault_spec(f) for f in faults) + tuple(sc.faults)
    timeout_s = float(timeout_s) if timeout_s is not None else default_timeout(n, sc.params)
    if not (math.isfinite(timeout_s) and timeout_s > 0):  # (0 killed the NM at start, NaN never timed out)
        raise ConfigError(f"--timeout must be > 0 s, got {timeout_s!r}")
    own_dir = workdir is None
    wd = Workdir.at(workdir, "atm4d-swarm-")  # a new temporary folder is private (0700)
    with OwnedWorkdir(wd, own_dir) as owned:
        wd.path.mkdir(mode=0o700, parents=True, exist_ok=True)
        wd.params.write_text(json.dumps(sc.params.to_dict()))
        wd.vertiports.write_text(json.dumps([v.to_dict() for v in sc.vertiports]))
        wd.clear_stale()
        from atm4d.common.registry import Registry

        wd.new_run_keys(Registry.from_requests(sc.requests, sc.params.vehicle))
        cmds = Commands(python=python, wd=wd, seed=sc.seed, mode=mode, order=order, choice=choice, expect=n,
                        timeout_s=timeout_s, time_scale=time_scale, fly=fly, journal=journal, lease_ms=lease_ms,
                        allow_remote=allow_remote,
                        faults=tuple(fault_argv(fault_specs, sc.seed if fault_seed is None else int(fault_seed))),
                        nm_extra=tuple(nm_args), agent_extra=tuple(agent_args))
        swarm = _Swarm(sc, cmds, chaos=chaos, listen=listen, connect=connect, secure=secure, record=record,
                       progress=progress, t_start=t_start, wall_start=wall_start)
        swarm.run()
        if swarm.interrupted:  # stopped: nothing that looks like a result (no plan file, no recording)
            raise KeyboardInterrupt
        res = swarm.collect(out)
        owned.done(res.ok)
    if own_dir and res.ok:
        res.workdir = None
    return res


class OwnedWorkdir:
    """A run's work directory for the length of the run: on leaving the block, on every path (a
    failure, Ctrl-C, SIGTERM), one the run made itself (``own``) is discarded
    (:func:`discard_workdir`): a run that failed keeps its logs without its secrets (it says
    :meth:`done` with ``ok`` False, or raises), one stopped or done keeps nothing."""

    def __init__(self, wd: Workdir, own: bool) -> None:
        self.wd, self.own, self.keep_logs = wd, own, True

    def done(self, ok: bool) -> None:
        """The run ended with its result: its logs are kept only if it failed."""
        self.keep_logs = not ok

    def __enter__(self) -> "OwnedWorkdir":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        if exc_type is not None and issubclass(exc_type, KeyboardInterrupt):
            self.keep_logs = False
        if self.own:
            discard_workdir(self.wd, keep_logs=self.keep_logs)


def discard_workdir(wd: Workdir, *, keep_logs: bool) -> None:
    """A temporary work directory at the end of its run, on every path (a failure, Ctrl-C, SIGTERM):
    removed, or with ``keep_logs`` (a failed run, whose logs say why) only its secrets (the run's
    credentials and the NM's signing key). Not cut short by a second stop signal."""
    with stop_signals_deferred():
        if keep_logs:
            wd.remove_secrets()
        else:
            shutil.rmtree(wd.path, ignore_errors=True)


class _Swarm:
    """One run: its processes, its chaos, what it found wrong (``problems``)."""

    def __init__(self, sc: Any, cmds: Commands, *, chaos: Sequence[Chaos], listen: Sequence[str],
                 connect: Sequence[str], secure: bool, record: Any, progress: Callable[[str], None] | None,
                 t_start: float, wall_start: float) -> None:
        self.sc, self.cmds, self.wd = sc, cmds, cmds.wd
        self.n = len(sc.requests)
        self.listen, self.connect = list(listen), list(connect)
        self.record = record
        self.progress = progress
        self.say: Callable[[str], None] = progress or (lambda line: None)
        self.t_start, self.wall_start = t_start, wall_start
        self.deadline = t_start + cmds.timeout_s
        self.env = secrets_env(dict(os.environ, PYTHONUNBUFFERED="1"), self.wd.secret_paths())
        self.schedule = ChaosSchedule(chaos)
        self.crash_in_commit = next((c for c in chaos if c.kind == "kill_nm" and c.in_commit), None)
        self.creds = None
        if secure:
            from atm4d.common.wire.security import generate_credentials

            self.creds = generate_credentials(self.wd.secrets, [r.uav_id for r in sc.requests], tls=True)
            self.say(f"swarm: secure mode: credentials and access control in {self.creds.directory}")
        self.procs: list[subprocess.Popen] = []
        self.agents: list[AgentInfo] = []
        self.agent_procs: dict[str, subprocess.Popen] = {}
        self.rec_files: list[Path] = []
        self.problems: list[str] = []
        self.chaos_log: list[dict[str, Any]] = []
        self.nm: subprocess.Popen | None = None
        self.nm_conn: list[str] = []
        self.nm_threads: list[threading.Thread] = []
        self.agent_connect: list[str] = []
        self.watcher: Any = None
        self.startup_s = math.nan
        self.nm_restarts = 0
        self.expect_nm_death = False
        self.interrupted = False

    # ------------------------------------------------------------------ starting

    def _echo(self, line: str) -> None:
        self.say(f"  {line}")

    def _start_nm(self) -> subprocess.Popen:
        first = self.nm_restarts == 0
        self.wd.nm_ready.unlink(missing_ok=True)
        records = None
        if self.record:
            records = self.wd.nm_records(self.nm_restarts)
            self.rec_files.append(records)
        crash = self.crash_in_commit.after_commit if first and self.crash_in_commit is not None else None
        p, th = start_child(self.cmds.nm(self.nm_conn, crash_after_journal=crash, records=records),
                            out=self.wd.nm_out, log_path=self.wd.nm_log, env=self.env, cwd=self.wd.path,
                            forward=True, echo=self._echo if self.progress else None)
        self.procs.append(p)
        assert th is not None
        self.nm_threads.append(th)
        if not wait_ready(p, self.wd.nm_ready, self.deadline):
            stop_all([p])
            th.join(5)
            raise NmStartError(f"the NM did not start (rc {p.returncode}); see {self.wd.nm_log}")
        return p

    def _start_first_nm(self) -> None:
        from atm4d.common.wire.zenoh_transport import free_port, loopback_endpoint

        nm_auth = str(self.creds.router_auth) if self.creds else None
        for attempt in range(3):
            if self.connect:
                self.nm_conn = self.cmds.connection("client", connect=self.connect)
                self.agent_connect = list(self.connect)
            else:
                nm_listen = self.listen or [loopback_endpoint(free_port())]
                self.agent_connect = [nm_listen[0]]
                if self.creds is not None and self.creds.tls:  # nothing in clear: TLS only
                    from atm4d.common.wire.tls import tls_endpoint

                    nm_listen = [tls_endpoint(e, client=False) for e in nm_listen]
                    self.agent_connect = [tls_endpoint(nm_listen[0], client=True)]
                self.nm_conn = self.cmds.connection("router", listen=nm_listen, auth_file=nm_auth)
            self.say(f"swarm: starting the NM ({self.cmds.mode}, {self.n} UAVs, Zenoh {' '.join(self.nm_conn[1:])})")
            try:
                self.nm = self._start_nm()
                return
            except NmStartError as exc:
                if self.listen or self.connect or attempt == 2:
                    raise RuntimeError(str(exc)) from None
                self.say("swarm: the NM did not come up; retrying on another port")

    def _watch_status(self) -> None:
        """The launcher's own status session, if a fault waits for a status."""
        if not self.schedule.needs_status:
            return
        from atm4d.common.wire.security import LAUNCHER_USER
        from atm4d.swarm.status import StatusWatcher

        auth = str(self.creds.for_user(LAUNCHER_USER)) if self.creds else None
        try:
            from atm4d.common.wire.signing import NmVerifier, public_key_path

            self.watcher = StatusWatcher(self.agent_connect, allow_remote=self.cmds.allow_remote, auth_file=auth,
                                         nm_key=NmVerifier.load(public_key_path(self.wd.nm_key)))
        except (ConnectionError, ConfigError) as exc:
            self.problems.append(f"cannot watch the NM's status, no chaos injected: {exc}")

    def _start_agents(self) -> None:
        agent_timeout = max(10.0, self.deadline - time.monotonic())
        for i, req in enumerate(self.sc.requests):
            uid = req.uav_id
            conn = self.cmds.connection("client", connect=self.agent_connect,
                                        auth_file=str(self.creds.for_user(uid)) if self.creds else None)
            records = None
            if self.record:
                records = self.wd.agent_records(uid)
                self.rec_files.append(records)
            p, _ = start_child(self.cmds.agent(req, i, conn, timeout_s=agent_timeout, records=records),
                               out=self.wd.agent_out(uid), log_path=self.wd.agent_log(uid), env=self.env,
                               cwd=self.wd.path)
            self.procs.append(p)
            self.agent_procs[uid] = p
            self.agents.append(AgentInfo(uid, i, p.pid, log_path=str(self.wd.agent_log(uid))))

    # ------------------------------------------------------------------ while it runs

    def _act(self, sig: signal.Signals, c: Chaos) -> None:
        entry: dict[str, Any] = {"kind": c.kind, "action": sig.name, "wall": time.time()}
        if c.kind != "kill_nm":
            p = self.agent_procs[c.uav_id]
            entry.update(uav_id=c.uav_id, pid=p.pid)
            if sig != signal.SIGCONT:
                next(a for a in self.agents if a.uav_id == c.uav_id).chaos = c.kind
            signal_group(p, sig)
        elif self.nm is not None:
            entry.update(pid=self.nm.pid)
            self.expect_nm_death = c.restart
            signal_group(self.nm, signal.SIGKILL)
        self.chaos_log.append(entry)
        self.say(f"swarm: chaos: {sig.name} {entry.get('uav_id', 'NM')} (pid {entry.get('pid')})")

    def _restart_nm(self) -> None:
        assert self.nm is not None
        self.expect_nm_death = False
        self.nm_restarts += 1
        t_dead = time.time()
        if self.crash_in_commit is not None and self.nm_restarts == 1:
            self.chaos_log.append({"kind": "kill_nm", "action": "SIGKILL (self, journaled version "
                                   f"{self.crash_in_commit.after_commit}, not broadcast)", "wall": t_dead,
                                   "pid": self.nm.pid})
        self.say(f"swarm: the NM (pid {self.nm.pid}) is dead; restarting it on the same journal")
        for th in self.nm_threads:
            th.join(2)
        self.nm = None
        for attempt in range(5):  # the port may take a moment to be free again
            try:
                self.nm = self._start_nm()
                break
            except NmStartError as exc:
                if attempt == 4:
                    raise RuntimeError(f"restarting the NM failed: {exc}") from None
                time.sleep(0.5)
        assert self.nm is not None
        self.chaos_log.append({"kind": "kill_nm", "action": "restart", "wall": time.time(), "pid": self.nm.pid,
                               "down_s": time.time() - t_dead})
        self.say(f"swarm: NM restarted as pid {self.nm.pid}")

    def _wait(self) -> None:
        """Until every agent exited (or the NM failed, or the deadline), injecting the chaos."""
        if self.crash_in_commit is not None:
            self.expect_nm_death = self.crash_in_commit.restart
        finished = 0
        while True:
            if self.watcher is not None:
                for st in self.watcher.drain():
                    self.schedule.on_status(st, time.monotonic())
            for sig, c in self.schedule.due(time.monotonic()):
                self._act(sig, c)
            for a in self.agents:
                p = self.agent_procs[a.uav_id]
                if a.returncode is None and p.poll() is not None:
                    a.returncode = p.returncode
                    finished += 1
                    s = read_summary(self.wd.agent_out(a.uav_id), AGENT_SUMMARY)
                    self.say(f"swarm: [{finished}/{self.n}] {a.uav_id} (pid {a.pid}) exited {p.returncode}"
                             f" {s.get('status', '?')}{(': ' + s['reason']) if s.get('reason') else ''}")
            if finished == self.n:
                break
            nm = self.nm
            if nm is not None and nm.poll() is not None:
                if self.expect_nm_death and nm.returncode == -signal.SIGKILL:
                    self._restart_nm()
                    continue
                if nm.returncode != NM_OK:
                    self.problems.append(f"the NM exited with {nm.returncode} while agents were running")
                    break
            if time.monotonic() > self.deadline:
                self.problems.append(f"timeout after {self.cmds.timeout_s:.0f} s with {self.n - finished} "
                                     "agent(s) running")
                break
            time.sleep(0.02)
        for c in self.schedule.never_triggered():
            self.problems.append(f"chaos {c.kind} {c.uav_id or ''} never triggered")
        if finished == self.n and self.nm is not None:
            try:
                self.nm.wait(max(1.0, min(30.0, self.deadline - time.monotonic())))
            except subprocess.TimeoutExpired:
                self.problems.append("the NM did not exit after all agents had")

    def run(self) -> None:
        """Start everything, wait, and stop whatever is still running (whatever happens)."""
        try:
            self._start_first_nm()
            assert self.nm is not None  # started, or _start_first_nm raised
            self._watch_status()
            self._start_agents()
            self.startup_s = time.monotonic() - self.t_start
            self.say(f"swarm: NM pid {self.nm.pid}, {self.n} agent processes started in {self.startup_s:.2f} s")
            self._wait()
        except KeyboardInterrupt:
            self.interrupted = True
            self.say("swarm: interrupted; stopping every process")
        finally:
            with stop_signals_deferred():
                self._stop_all()

    def _stop_all(self) -> None:
        if self.watcher is not None:
            self.watcher.close()
        for p in self.procs:
            if p.poll() is None:
                signal_group(p, signal.SIGCONT)  # a stopped process cannot act on SIGTERM
        if self.interrupted:  # nothing of the run is kept: everything at once, soon
            stop_all(self.procs, grace_s=INTERRUPT_GRACE_S)
        else:
            if self.nm is not None:  # the NM first: what it writes is what was decided by then,
                stop_all([self.nm])   # not agents "lost" because the launcher stopped them
            stop_all(self.procs)
        for th in self.nm_threads:
            th.join(5)

    # ------------------------------------------------------------------ the outcome

    def collect(self, out: str | os.PathLike | None) -> SwarmResult:
        """Every process's summary, the NM's plan file and journal, the checks; ``out``: copy of the plan file."""
        problems, wd, nm = self.problems, self.wd, self.nm
        for a in self.agents:
            a.returncode = self.agent_procs[a.uav_id].returncode
            a.take_summary(read_summary(wd.agent_out(a.uav_id), AGENT_SUMMARY))
            if a.chaos == "kill_agent":
                continue  # killed on purpose: no summary, exit -9
            if a.chaos == "stop_agent" and a.returncode == AGENT_FAILED:
                continue  # frozen on purpose: resumed after the NM may have finished (it then exits 1: NM lost)
            if a.returncode not in (AGENT_OK, AGENT_REJECTED):
                problems.append(f"agent {a.uav_id} (pid {a.pid}) exited with {a.returncode}: "
                                f"{a.reason or 'see ' + a.log_path}")
        nm_summary = read_summary(wd.nm_out, NM_SUMMARY) if nm is not None else {}
        nm_rc = nm.returncode if nm is not None else None
        if nm is not None and nm_rc != NM_OK and not any("NM" in p for p in problems):
            problems.append(f"the NM exited with {nm_rc}; see {wd.nm_log}")
        run = None
        if wd.nm_plans.exists():
            from atm4d.common.outputs.planfile import read_plan_file

            try:
                run = read_plan_file(wd.nm_plans)
            except Exception as exc:
                problems.append(f"cannot read the NM's plan file: {exc}")
        else:
            problems.append(f"the NM wrote no plan file ({nm_summary.get('plan_file_error', 'no reason given')})")
        journal_info = None
        if self.cmds.journal and wd.journal.exists():
            from atm4d.nm import read_journal

            try:
                journal_info = read_journal(wd.journal)
            except Exception as exc:
                problems.append(f"cannot read the NM's journal: {exc}")
        recording = None  # (before the plan file: a stop while it renders leaves neither)
        if self.record and self.rec_files:
            try:
                recording = str(render_recording([f for f in self.rec_files if f.exists()], self.record))
            except Exception as exc:
                problems.append(f"recording not rendered: {type(exc).__name__}: {exc}")
        plan_file = None
        if run is not None:
            problems.extend(check_run(run, self.agents))
            if out:
                from atm4d.common.outputs.planfile import write_plan_file

                write_plan_file(run, out)
                plan_file = str(out)
        wall = time.monotonic() - self.t_start
        fb, dw = nm_summary.get("first_batch_wall"), nm_summary.get("done_wall")
        timed = isinstance(fb, (int, float))
        ready_s = float(fb) - self.wall_start if timed else math.nan
        planning_s = float(dw) - float(fb) if timed and isinstance(dw, (int, float)) else math.nan
        agent_pids = {a.pid for a in self.agents}
        return SwarmResult(ok=not problems, run=run, agents=self.agents, nm_pid=nm.pid if nm is not None else 0,
                           nm_returncode=nm_rc, nm_summary=nm_summary, wall_time_s=wall, startup_s=self.startup_s,
                           problems=problems, ready_s=ready_s, planning_s=planning_s, plan_file=plan_file,
                           recording=recording, workdir=str(wd.path), chaos=self.chaos_log,
                           nm_restarts=self.nm_restarts, journal=journal_info, secure=self.creds is not None,
                           nm_pids=[p.pid for p in self.procs if p.pid not in agent_pids])
