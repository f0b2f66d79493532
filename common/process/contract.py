"""The agreement between a process (the NM, a UAV agent) and whoever launches it.

Both sides import this module: the processes to write what the launcher reads, the launcher
(:mod:`atm4d.swarm`) to start them and read it back. The agreement is:

* **how a process is started**: ``python -m NM_MODULE ...`` / ``python -m AGENT_MODULE ...``
  (:func:`command`); the flags are those of ``atm4d nm`` / ``atm4d agent``;
* **exit codes**: the NM exits :data:`NM_OK` once every expected request is decided (and the
  plan file written), :data:`NM_FAILED` when interrupted, timed out or failed; an agent exits
  :data:`AGENT_OK` admitted (and flown), :data:`AGENT_REJECTED` rejected, :data:`AGENT_FAILED` on
  an error (timeout, NM lost, no connection); both exit :data:`BAD_INPUT` on bad input;
* **the ready signal**: the NM prints :data:`NM_READY` and writes its ``--ready-file`` (JSON,
  atomically: :func:`write_json_atomic`) once it serves;
* **the summary**: the last stdout line of each process is ``TAG {json}`` with
  :data:`NM_SUMMARY` or :data:`AGENT_SUMMARY` (:func:`print_summary`, :func:`read_summary`);
* **logging**: on stderr, one format (:func:`setup_logging`), which the launcher forwards.

Standard library only (and :func:`atm4d.common.wire.counters.clean_text`, itself standard library only).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

from atm4d.common.errors import ConfigError

NM_MODULE = "atm4d.nm.main"
AGENT_MODULE = "atm4d.uav_agent.main"

#: exit codes of both processes (OK, FAILED, BAD_INPUT and INTERRUPTED: of every atm4d command too)
OK, FAILED = 0, 1
BAD_INPUT = 2
INTERRUPTED = 130  # Ctrl-C (SIGINT), as a shell reports it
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
    :class:`OneLineFormatter`)."""
    level = logging.DEBUG if verbose > 0 else logging.INFO
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(OneLineFormatter(f"%(asctime)s.%(msecs)03d {name} %(levelname)s %(message)s",
                                          datefmt="%H:%M:%S"))
    logging.basicConfig(level=level, handlers=[handler])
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


def entry_point(prog: str, description: str, add_args: Callable[[argparse.ArgumentParser], None],
                handler: Callable[[argparse.Namespace], int], argv: Sequence[str] | None = None) -> int:
    """The ``main()`` of a process (``python -m ...``): parse its flags, run ``handler``.

    A usage error or ``--help`` exits with argparse's code, a :class:`ConfigError` with
    :data:`BAD_INPUT` and a one-line message, Ctrl-C with :data:`INTERRUPTED`.
    """
    p = argparse.ArgumentParser(prog=prog, description=description)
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
        print(f"{prog}: interrupted", file=sys.stderr)
        return INTERRUPTED
