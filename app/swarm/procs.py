"""The launcher's child processes: started each in its own session (process group), their stderr
forwarded, stopped without leaving anything behind.

Every child leads its own session, so a Ctrl-C in the terminal reaches only the launcher, which
then terminates each child's group (SIGTERM, then SIGKILL after a grace period). Every wait has
a timeout. Every child follows its launcher (:func:`atm4d.common.process.contract.follow_launcher`):
a launcher that dies without stopping them (SIGKILL) leaves nothing running.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from atm4d.common.process.contract import launcher_env

log = logging.getLogger("atm4d.swarm")

KILL_GRACE_S = 3.0
#: a stopped run (Ctrl-C, SIGTERM, SIGHUP) keeps nothing its children write: less time to end
#: cleanly, so the whole process tree is gone within about 2 s of the signal
INTERRUPT_GRACE_S = 1.5
NM_READY_TIMEOUT_S = 30.0


class NmStartError(RuntimeError):
    """The NM process exited or did not write its ready file in time."""


def signal_group(p: subprocess.Popen, sig: int) -> None:
    """Send ``sig`` to the child's process group (it leads its own session); gone is fine."""
    try:
        os.killpg(p.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_all(procs: Sequence[subprocess.Popen], grace_s: float = KILL_GRACE_S) -> None:
    """SIGTERM every live child's group, wait up to ``grace_s``, then SIGKILL, then reap."""
    live = [p for p in procs if p.poll() is None]
    for p in live:
        signal_group(p, signal.SIGTERM)
    end = time.monotonic() + grace_s
    for p in live:
        try:
            p.wait(max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for p in procs:
        signal_group(p, signal.SIGKILL)  # also reaches any grandchild left in the group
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


def start_child(cmd: Sequence[str], *, out: Path, log_path: Path, env: Mapping[str, str], cwd: Path,
                forward: bool = False, echo: Callable[[str], None] | None = None, stdin_pipe: bool = False,
                ) -> tuple[subprocess.Popen, threading.Thread | None]:
    """Start ``cmd`` in a new session, stdout to ``out``, stderr to ``log_path``.

    ``forward``: the stderr goes through a pipe and a thread (returned, to be joined) that
    *appends* every line to ``log_path`` (so the logs of a restarted process follow each other)
    and passes it to ``echo``; else it is written straight to a new ``log_path``.
    ``stdin_pipe``: its stdin is a pipe the caller writes (``p.stdin``), else the launcher's.
    """
    env = launcher_env(dict(env))
    stdin = subprocess.PIPE if stdin_pipe else None
    with open(out, "wb") as stdout:
        if not forward:
            with open(log_path, "wb") as stderr:
                return subprocess.Popen(list(cmd), stdin=stdin, stdout=stdout, stderr=stderr, env=env,
                                        start_new_session=True, cwd=str(cwd)), None
        p = subprocess.Popen(list(cmd), stdin=stdin, stdout=stdout, stderr=subprocess.PIPE, env=env,
                             start_new_session=True, cwd=str(cwd))
    th = threading.Thread(target=_forward, args=(p.stderr, log_path, echo), daemon=True)
    th.start()
    return p, th


def wait_ready(p: subprocess.Popen, ready_file: Path, deadline: float) -> bool:
    """Wait until the NM wrote its ready file; False if it exited or ``deadline`` (monotonic) passed."""
    end = min(time.monotonic() + NM_READY_TIMEOUT_S, deadline)
    while not ready_file.exists() and p.poll() is None and time.monotonic() < end:
        time.sleep(0.05)
    return ready_file.exists()
