"""Running the tasks whose records are missing, in this process or a pool, with a progress bar.

:class:`Progress` and :func:`each_result` are also the study runner's (:mod:`atm4d.study`)."""

from __future__ import annotations

import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Sequence, TypeVar

from atm4d.reproduce.formatting import _fmt_hms
from atm4d.reproduce.simulations import execute
from atm4d.reproduce.store import Store, Task


class Progress:
    """A text progress bar on stderr: done/total, resumed, elapsed and ETA, after
    ``"{command} {label}:"``."""

    def __init__(self, label: str, total: int, resumed: int, stream: Any = None, command: str = "reproduce") -> None:
        self.label, self.total, self.resumed, self.command = label, total, resumed, command
        self.done = resumed
        self.ran = 0
        self.t0 = time.perf_counter()
        self.stream = stream if stream is not None else sys.stderr
        self._last = 0.0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.show(force=True)

    def advance(self, n: int = 1) -> None:
        self.done += n
        self.ran += n
        self.show()

    def show(self, force: bool = False) -> None:
        now = time.perf_counter()
        final = self.done >= self.total
        if not (force or final or self.tty or now - self._last >= 2.0):
            return
        self._last = now
        elapsed = now - self.t0
        remaining = self.total - self.done
        eta = elapsed / self.ran * remaining if self.ran else (0.0 if remaining == 0 else math.inf)
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        line = (f"{self.command} {self.label}: [{bar}] {self.done}/{self.total}"
                f"{f' ({self.resumed} resumed)' if self.resumed else ''} "
                f"elapsed {_fmt_hms(elapsed)} ETA {_fmt_hms(eta)}")
        if self.tty:
            print(f"\r\033[K{line}", end="\n" if final else "", file=self.stream, flush=True)
        else:
            print(line, file=self.stream, flush=True)


@dataclass
class RunStats:
    """What :func:`run_tasks` did."""

    total: int = 0
    resumed: int = 0
    ran: int = 0
    solves: int = 0
    violations: int = 0
    errors: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0

    def add(self, other: "RunStats") -> None:
        self.total += other.total
        self.resumed += other.resumed
        self.ran += other.ran
        self.solves += other.solves
        self.violations += other.violations
        self.errors += other.errors
        self.elapsed_s += other.elapsed_s


def _limit_threads() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


T = TypeVar("T")


def each_result(fn: Callable[..., Any], calls: Sequence[tuple[T, tuple]], jobs: int) -> Iterator[tuple[T, Any, BaseException | None]]:
    """``(tag, fn(*args), None)``, or ``(tag, None, exception)`` when it raised, for each ``(tag, args)``
    of ``calls``, as they finish.

    ``jobs <= 1`` (or a single call) runs them in this process, in order; otherwise in a
    ``forkserver`` process pool of ``jobs`` workers (``fn`` and its arguments must pickle). Ctrl-C
    stops the pool's workers at once and propagates; a call that raised does not stop the others.
    """
    if jobs <= 1 or len(calls) <= 1:
        for tag, fargs in calls:
            try:
                result = fn(*fargs)
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as exc:  # noqa: BLE001 - handed to the caller, which reports it
                yield tag, None, exc
            else:
                yield tag, result, None
        return
    _limit_threads()
    ctx = multiprocessing.get_context("forkserver")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        futures = {pool.submit(fn, *fargs): tag for tag, fargs in calls}
        try:
            for fut in as_completed(futures):
                exc = fut.exception()
                if isinstance(exc, KeyboardInterrupt):  # Ctrl-C reached a worker's solve first
                    raise KeyboardInterrupt
                yield futures[fut], (fut.result() if exc is None else None), exc
        except (KeyboardInterrupt, GeneratorExit):
            workers = list((getattr(pool, "_processes", None) or {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            # a worker whose solve caught the Ctrl-C goes on with the calls already queued to it,
            # and the executor's exit hook waits for them: stop the workers now (the callers write
            # each result atomically, so an interrupted one leaves nothing behind)
            for proc in workers:
                if proc.is_alive():
                    proc.terminate()
            raise


def run_tasks(tasks: Sequence[Task], store: Store, jobs: int, label: str) -> RunStats:
    """Run the tasks whose records are missing, ``jobs`` at a time, with a progress bar.

    ``jobs == 1`` runs in this process; otherwise in a ``forkserver`` process pool
    (:func:`each_result`). A crashed simulation is reported (and left without a record, so a
    rerun retries it); the others go on.
    """
    unique: dict[str, Task] = {}
    for t in tasks:
        unique.setdefault(t.key, t)
    pending = [t for t in unique.values() if store.load(t.key) is None]
    # longest first (centralized, many UAVs) keeps the workers busy to the end
    pending.sort(key=lambda t: (t.spec.get("mode") != "centralized", -(t.spec.get("uavs") or 100)))
    stats = RunStats(total=len(unique), resumed=len(unique) - len(pending))
    t0 = time.perf_counter()
    bar = Progress(label, stats.total, stats.resumed)
    calls = [(t, (t.home, t.spec, str(store.root))) for t in pending]
    for task, summary, exc in each_result(execute, calls, jobs):
        if exc is None:
            stats.ran += 1
            stats.solves += int(summary["n_solves"])
            stats.violations += int(summary["violations"])
        else:
            msg = f"simulation {task.key} ({task.spec.get('kind')}, seed {task.spec.get('seed')}) crashed: " \
                  f"{type(exc).__name__}: {exc}"
            print(f"\natm4d reproduce: ERROR: {msg}", file=sys.stderr, flush=True)
            stats.errors.append(msg)
        bar.advance()
    stats.elapsed_s = time.perf_counter() - t0
    return stats
