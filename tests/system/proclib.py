"""Starting ``atm4d`` commands as a user's shell would, for the tests that signal them.

A command keeps a stop signal ignored when it was started ignoring it (the Unix convention), so a
test runner started as a background job (which ignores SIGINT) would pass that on: every child a
test starts gets SIGINT, SIGTERM and SIGHUP at their defaults before it runs
(:func:`default_signals`), unless the test means otherwise.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import psutil

ATM4D = [sys.executable, "-m", "atm4d"]


def default_signals() -> None:
    """``preexec_fn``: SIGINT, SIGTERM and SIGHUP at their defaults in the child."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


def start(argv: Sequence[str], cwd: Path, *, env: dict[str, str] | None = None,
          preexec: Callable[[], None] = default_signals) -> subprocess.Popen:
    """``atm4d argv`` in its own session (a terminal's job), stdout and stderr captured as text."""
    return subprocess.Popen([*ATM4D, *argv], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env=env, preexec_fn=preexec)


def descendants(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def wait_for_descendants(p: subprocess.Popen, at_least: int, timeout_s: float) -> list[psutil.Process]:
    """The command's process tree once it has ``at_least`` descendants (its NM and agents)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert p.poll() is None, "ended before its processes had started: " + p.communicate()[1][-3000:]
        tree = descendants(p.pid)
        if len(tree) >= at_least:
            return tree
        time.sleep(0.05)
    raise AssertionError(f"fewer than {at_least} processes after {timeout_s} s")


def still_running(procs: Sequence[psutil.Process]) -> list[str]:
    """Those of ``procs`` that still run (a zombie has ended), as ``pid cmdline`` for a message."""
    out = []
    for q in procs:
        try:
            if q.status() != psutil.STATUS_ZOMBIE:
                out.append(f"{q.pid} {' '.join(q.cmdline())[:160]}")
        except psutil.NoSuchProcess:
            pass
    return out


def gone_within(procs: Sequence[psutil.Process], seconds: float) -> list[str]:
    """Wait until every one of ``procs`` has ended or ``seconds`` passed; those left."""
    end = time.monotonic() + seconds
    while time.monotonic() < end and still_running(procs):
        time.sleep(0.05)
    return still_running(procs)


def kill_tree(p: subprocess.Popen, procs: Sequence[psutil.Process]) -> None:
    """After a failed assertion: leave nothing behind."""
    for q in [*procs]:
        try:
            q.kill()
        except psutil.NoSuchProcess:
            pass
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
