"""A live progress line for long solves: elapsed time, incumbent, bound and gap.

The command line starts a phase with :meth:`LiveLine.begin` (its progress message, e.g.
``[3/4] planning uav4``), feeds it the solver's incumbent and bound with :meth:`LiveLine.update`
(:func:`atm4d.common.planning.solver.watch_solves` calls it from SCIP's event callbacks), and a
ticker thread prints the line once a phase has lasted ``after_s``: rewritten in place on a
terminal, a new line every ``every_s`` otherwise (logs, pipes).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from typing import IO


def progress_text(label: str, elapsed_s: float, model: str, incumbent: float, bound: float) -> str:
    """``[3/4] planning uav4: 12.3 s; SCIP model M: incumbent 20, bound 18.5, gap 7.5%`` (the
    values are those of the model being solved: a phase may solve several)."""
    if not model:
        return f"{label}: {elapsed_s:.1f} s"
    parts = [f"{label}: {elapsed_s:.1f} s; SCIP model {model}: "
             + (f"incumbent {incumbent:g}" if math.isfinite(incumbent) else "no incumbent yet")]
    if math.isfinite(bound):
        parts.append(f"bound {bound:g}")
    if math.isfinite(incumbent) and math.isfinite(bound):
        parts.append(f"gap {100 * abs(incumbent - bound) / max(abs(incumbent), 1e-9):.1f}%")
    return ", ".join(parts)


class LiveLine:
    """See the module docstring; use as a context manager (the ticker stops on exit)."""

    def __init__(self, stream: IO[str] | None = None, *, after_s: float = 2.0, every_s: float | None = None,
                 tty: bool | None = None) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.after_s = after_s
        self.every_s = every_s if every_s is not None else (0.5 if self.tty else 2.0)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._label = ""
        self._t0 = 0.0
        self._last_print = 0.0
        self._incumbent = self._bound = math.nan
        self._model = ""
        self._thread: threading.Thread | None = None

    def __enter__(self) -> "LiveLine":
        self._thread = threading.Thread(target=self._run, name="atm4d-live-line", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def begin(self, label: str) -> None:
        """A new phase (the previous one ends)."""
        with self._lock:
            self._label, self._t0 = label, time.monotonic()
            self._incumbent = self._bound = math.nan
            self._model = ""

    def update(self, model: str, incumbent: float, bound: float) -> None:
        """The latest incumbent and bound (nan: none yet) of the SCIP model ``model``."""
        with self._lock:
            self._model, self._incumbent, self._bound = str(model), float(incumbent), float(bound)

    def _run(self) -> None:
        while not self._stop.wait(min(self.every_s, 0.25)):
            with self._lock:
                if not self._label:
                    continue
                now = time.monotonic()
                if now - self._t0 < self.after_s or now - self._last_print < self.every_s:
                    continue
                text = progress_text(self._label, now - self._t0, self._model, self._incumbent, self._bound)
                self._last_print = now
            try:
                if self.tty:
                    print(f"\r\033[K{text}", end="", file=self.stream, flush=True)
                else:
                    print(text, file=self.stream, flush=True)
            except (OSError, ValueError):  # the stream went away: stop showing progress
                return
