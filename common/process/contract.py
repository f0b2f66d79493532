"""The agreement between a process (the NM, a UAV agent) and whoever launches it.

Both sides import this module: the processes to write what the launcher reads, the launcher
(:mod:`atm4d.swarm`) to start them and read it back. The agreement is:

* **how a process is started**: ``python -m NM_MODULE ...`` / ``python -m AGENT_MODULE ...``
  (:func:`command`); the flags are those of ``atm4d nm`` / ``atm4d agent``;
* **exit codes**: the NM exits :data:`NM_OK` once every expected request is decided (and the
  plan file written), :data:`NM_FAILED` when timed out or failed, and the stop signal's code (:func:`stopped_exit_code`)
  when stopped; an agent exits
  :data:`AGENT_OK` admitted (and flown), :data:`AGENT_REJECTED` rejected, :data:`AGENT_FAILED` on
  an error (timeout, NM lost, no connection); both exit :data:`BAD_INPUT` on bad input;
* **the ready signal**: the NM prints :data:`NM_READY` and writes its ``--ready-file`` (JSON,
  atomically: :func:`write_json_atomic`) once it serves;
* **the summary**: the last stdout line of each process is ``TAG {json}`` with
  :data:`NM_SUMMARY` or :data:`AGENT_SUMMARY` (:func:`print_summary`, :func:`read_summary`);
* **logging**: on stderr, one format (:func:`setup_logging`), which the launcher forwards;
* **stopping**: SIGTERM and SIGHUP stop a command as Ctrl-C does (:func:`raise_on_stop_signals`),
  exiting 128 + the signal's number; a process a launcher started stops by itself when its
  launcher is gone, even by SIGKILL (:func:`follow_launcher`, :data:`LAUNCHER_PID_ENV`).

Standard library only (and :func:`atm4d.common.wire.counters.clean_text`, itself standard library only).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import logging
import os
import re
import resource
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from atm4d.common.errors import ConfigError

NM_MODULE = "atm4d.nm.main"
AGENT_MODULE = "atm4d.uav_agent.main"

#: exit codes of both processes (OK, FAILED, BAD_INPUT and INTERRUPTED: of every atm4d command too)
OK, FAILED = 0, 1
BAD_INPUT = 2
INTERRUPTED = 130  # Ctrl-C (SIGINT), as a shell reports it: 128 + the signal (stopped_exit_code)
NM_OK, NM_FAILED = 0, 1
AGENT_OK, AGENT_FAILED, AGENT_REJECTED = 0, 1, 3

NM_READY = "ATM4D-NM-READY"
NM_SUMMARY = "ATM4D-NM-SUMMARY"
AGENT_SUMMARY = "ATM4D-AGENT-SUMMARY"


def command(python: str, module: str, argv: Sequence[str]) -> list[str]:
    """The command line starting ``module`` (:data:`NM_MODULE` or :data:`AGENT_MODULE`) with ``argv``."""
    if module not in (NM_MODULE, AGENT_MODULE):
        raise ValueError(f"not a process module: {module!r}")
    return [python, "-m", module, *argv]


class OneLineFormatter(logging.Formatter):
    """Every message on one line: control characters escaped (a newline that came from the
    network can never start a forged line); tracebacks are kept as they are."""

    def formatMessage(self, record: logging.LogRecord) -> str:
        from atm4d.common.wire.counters import clean_text

        record.message = clean_text(record.message, 4096)
        return super().formatMessage(record)


def setup_logging(verbose: int, name: str) -> None:
    """Log records of ``atm4d.*`` on stderr as ``HH:MM:SS.mmm NAME LEVEL message`` (one line each:
    :class:`OneLineFormatter`). Called again, it replaces the handler: an agent started ahead of
    its request learns its name from it."""
    level = logging.DEBUG if verbose > 0 else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(OneLineFormatter(f"%(asctime)s.%(msecs)03d {name} %(levelname)s %(message)s",
                                          datefmt="%H:%M:%S"))
    logging.basicConfig(level=level, handlers=[handler], force=True)
    logging.getLogger("atm4d").setLevel(level)


def peak_rss_mib() -> float:
    """This process's peak resident set size, MiB (Linux: ``ru_maxrss`` is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def write_json_atomic(path: str | os.PathLike, data: dict) -> None:
    """``data`` as JSON in ``path``, written to a temporary file and renamed (never half-written)."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=1)
    os.replace(tmp, path)


def summary_line(tag: str, summary: dict[str, Any]) -> str:
    return f"{tag} {json.dumps(summary)}"


def print_summary(tag: str, summary: dict[str, Any]) -> None:
    """The summary as the last line on stdout (flushed)."""
    print(summary_line(tag, summary), flush=True)


def parse_summary(lines: Sequence[str], tag: str) -> dict[str, Any]:
    """The last ``TAG {json}`` line's object; {} if there is none or it is not a JSON object."""
    for line in reversed(lines):
        if line.startswith(tag + " "):
            try:
                data = json.loads(line[len(tag) + 1:])
            except ValueError:
                return {}
            return data if isinstance(data, dict) else {}
    return {}


def read_summary(path: str | os.PathLike, tag: str) -> dict[str, Any]:
    """The summary in a process's captured stdout (:func:`parse_summary`); {} if unreadable."""
    try:
        lines = Path(path).read_text(errors="replace").splitlines()
    except OSError:
        return {}
    return parse_summary(lines, tag)


# ---------------------------------------------------------------------------- stopping

#: the signals that stop a command as Ctrl-C does: a terminal's Ctrl-C, ``kill`` / ``timeout`` /
#: a CI cancel / ``subprocess.terminate()``, the terminal going away
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

# the first stop signal this process received (process-wide, as signal dispositions are)
_received: list[int] = []


def stopped_exit_code(sig: int) -> int:
    """A command's exit code after stop signal ``sig``: 128 + its number, as a shell reports a
    process killed by it (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP)."""
    return 128 + int(sig)


def handled_stop_signals() -> tuple[signal.Signals, ...]:
    """The stop signals this process acts on: SIGTERM always (how a launcher stops its children);
    SIGINT and SIGHUP unless the process was started with them ignored (the Unix convention: a
    background job ignores Ctrl-C, ``nohup`` the hangup, and whatever it runs keeps doing so)."""
    return tuple(s for s in STOP_SIGNALS if s == signal.SIGTERM or signal.getsignal(s) != signal.SIG_IGN)


def _note(sig: int) -> None:
    if not _received:
        _received.append(int(sig))


def _raise_interrupt(sig: int, frame: Any) -> None:
    _note(sig)
    raise KeyboardInterrupt


def raise_on_stop_signals() -> None:
    """Every stop signal raises ``KeyboardInterrupt`` in the main thread, as Ctrl-C does, so every
    ``except KeyboardInterrupt`` / ``finally`` that cleans up after a Ctrl-C (children stopped,
    temporary folders removed, no half result written) runs for SIGTERM and SIGHUP too;
    :func:`interrupted_exit_code` then says which signal it was. Called by a command at its start
    (outside the main thread, where no handler can be installed, it does nothing)."""
    _received.clear()
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in handled_stop_signals():
        signal.signal(sig, _raise_interrupt)


def ignore_stop_signals() -> None:
    """From now on the stop signals do nothing: for a command that has stopped everything it
    started and decided its exit code, so that a signal arriving while the interpreter exits
    cannot turn that exit into a death by signal. Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in handled_stop_signals():
        signal.signal(sig, signal.SIG_IGN)


def on_stop_signals(callback: Callable[[signal.Signals], None]) -> None:
    """A process that ends by itself when asked (the NM, an agent): ``callback(sig)`` on each stop
    signal instead of an exception. Main thread only."""
    def handler(sig: int, frame: Any) -> None:
        _note(sig)
        callback(signal.Signals(sig))

    for sig in handled_stop_signals():
        signal.signal(sig, handler)


def interrupted_exit_code() -> int:
    """The exit code of a command ended by ``KeyboardInterrupt``: that of the first stop signal
    received (:data:`INTERRUPTED` when none was noted: a Ctrl-C that Python's own handler raised)."""
    return stopped_exit_code(_received[0]) if _received else INTERRUPTED


def interrupted_text() -> str:
    """What a command prints when a stop signal ended it: ``interrupted`` (Ctrl-C) or ``interrupted (SIGTERM)``."""
    sig = _received[0] if _received else signal.SIGINT
    return "interrupted" if sig == signal.SIGINT else f"interrupted ({signal.Signals(sig).name})"


@contextlib.contextmanager
def stop_signals_deferred() -> Iterator[None]:
    """Within the block a stop signal is noted but raises nothing, so the cleanup after a first
    one (children stopped, secrets removed) is not cut short by a second; on leaving, one that came
    is raised as ``KeyboardInterrupt`` (unless the block is already ending with an exception).
    Outside the main thread (where no signal handler runs) it changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []

    def defer(sig: int, frame: Any) -> None:
        _note(sig)
        came.append(sig)

    before = {}
    for sig in handled_stop_signals():
        old = signal.getsignal(sig)
        if old is not None:  # (None: a handler not installed from Python, which cannot be put back)
            before[sig] = old
            signal.signal(sig, defer)
    try:
        yield
    finally:
        for sig, old in before.items():
            signal.signal(sig, old)
    if came:
        raise KeyboardInterrupt


# ---------------------------------------------------------------------------- a launcher's children

#: the environment variable in which a launcher gives its children its pid (:func:`launcher_env`)
LAUNCHER_PID_ENV = "ATM4D_LAUNCHER_PID"
#: the environment variable in which a launcher names the files and folders holding its run's secrets
#: (joined by ``os.pathsep``): a child removes them when the launcher is gone (:func:`follow_launcher`),
#: since a launcher killed by SIGKILL runs no cleanup of its own
LAUNCHER_SECRETS_ENV = "ATM4D_LAUNCHER_SECRETS"
#: how often a child looks whether its launcher is still there
LAUNCHER_POLL_S = 0.25
#: how long a child whose launcher is gone has to end by itself (its stop: SIGTERM) before it exits hard
LAUNCHER_GONE_GRACE_S = 2.5

_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def launcher_env(env: dict[str, str]) -> dict[str, str]:
    """``env`` for a child of this process, naming this process as its launcher (:func:`follow_launcher`)."""
    return {**env, LAUNCHER_PID_ENV: str(os.getpid())}


def secrets_env(env: dict[str, str], paths: Sequence[Path]) -> dict[str, str]:
    """``env`` for the children of a run whose secrets are ``paths``: removed by the children when
    the launcher is gone (:data:`LAUNCHER_SECRETS_ENV`)."""
    return {**env, LAUNCHER_SECRETS_ENV: os.pathsep.join(str(p) for p in paths)}


def _discard(paths: Sequence[str]) -> None:
    for p in paths:
        if os.path.isdir(p) and not os.path.islink(p):
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                os.unlink(p)


def _parent_death_signal(sig: signal.Signals) -> bool:
    """Ask the kernel for ``sig`` when this process's parent dies (Linux ``prctl(PR_SET_PDEATHSIG)``)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _watch_launcher(launcher_pid: int, kernel_signals: bool, secrets: Sequence[str]) -> None:
    while os.getppid() == launcher_pid:
        time.sleep(LAUNCHER_POLL_S)
    log = logging.getLogger("atm4d")
    log.warning("the launcher (pid %d) is gone: stopping", launcher_pid)
    _discard(secrets)  # (an ended launcher removed them already: then there is nothing left to remove)
    if not kernel_signals:
        os.kill(os.getpid(), signal.SIGTERM)  # the process's own stop, as if the launcher had sent it
    time.sleep(LAUNCHER_GONE_GRACE_S)
    log.error("still running %.1f s after the launcher went: exiting", LAUNCHER_GONE_GRACE_S)
    os._exit(FAILED)  # e.g. an agent in a long solve, which reads its stop only after it


def follow_launcher() -> None:
    """A process a launcher started (:data:`LAUNCHER_PID_ENV` set) ends when its launcher is gone,
    whatever ended the launcher (SIGKILL, a crash): the kernel sends it SIGTERM when its parent
    dies (Linux), else a thread watching its parent pid (a lease, which also covers a launcher
    gone before this ran) sends it; either way the process exits hard if it has not ended
    :data:`LAUNCHER_GONE_GRACE_S` later. Does nothing without the variable, which is removed so
    that nothing this process starts takes it for its own."""
    text = os.environ.pop(LAUNCHER_PID_ENV, None)
    secrets = [p for p in os.environ.pop(LAUNCHER_SECRETS_ENV, "").split(os.pathsep) if p]
    if not text:
        return
    try:
        launcher_pid = int(text)
    except ValueError:
        return
    # a launcher that died before the kernel was asked sends nothing: the lease then stops us at once
    kernel = _parent_death_signal(signal.SIGTERM) and os.getppid() == launcher_pid
    threading.Thread(target=_watch_launcher, args=(launcher_pid, kernel, secrets), name="atm4d-launcher-lease",
                     daemon=True).start()


# ---------------------------------------------------------------------------- parsing

#: an option's value that argparse would take for an option: a dash and a digit (``-3/min``, ``-3s``)
_DASH_VALUE = re.compile(r"-\.?[0-9]")


class Parser(argparse.ArgumentParser):
    """argparse, except that a value beginning with a dash and a digit after an option that takes
    one value is that option's value (``--rate -3/min``), so that the option's own check refuses
    it with its message instead of argparse's "expected one argument" (argparse takes only plain
    negative numbers such as ``-3`` for values). Sub-command parsers are of this class too."""

    def parse_known_args(self, args: Sequence[str] | None = None, namespace: Any = None) -> Any:
        argv = list(sys.argv[1:] if args is None else args)
        one_value = {opt for action in self._actions if action.option_strings and action.nargs is None
                     for opt in action.option_strings}
        joined: list[str] = []
        i = 0
        while i < len(argv):
            if argv[i] in one_value and i + 1 < len(argv) and _DASH_VALUE.match(argv[i + 1]):
                joined.append(f"{argv[i]}={argv[i + 1]}")
                i += 2
                continue
            if argv[i] == "--":
                joined.extend(argv[i:])
                break
            joined.append(argv[i])
            i += 1
        return super().parse_known_args(joined, namespace)


def entry_point(prog: str, description: str, add_args: Callable[[argparse.ArgumentParser], None],
                handler: Callable[[argparse.Namespace], int], argv: Sequence[str] | None = None) -> int:
    """The ``main()`` of a process (``python -m ...``): parse its flags, run ``handler``.

    A usage error or ``--help`` exits with argparse's code, a :class:`ConfigError` with
    :data:`BAD_INPUT` and a one-line message, a stop signal (Ctrl-C, SIGTERM, SIGHUP) with
    :func:`interrupted_exit_code`. A process a launcher started follows it (:func:`follow_launcher`).
    """
    raise_on_stop_signals()
    follow_launcher()
    p = Parser(prog=prog, description=description)
    add_args(p)
    try:
        args = p.parse_args(None if argv is None else list(argv))
    except SystemExit as exc:
        return int(exc.code) if isinstance(exc.code, int) else BAD_INPUT
    try:
        return int(handler(args))
    except ConfigError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return BAD_INPUT
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted_text()}", file=sys.stderr)
        return interrupted_exit_code()
