"""The one thread of a process that runs SCIP solves.

Two facts of SCIP as PySCIPOpt ships it decide how solves are run:

- SCIP's expression interpreter (CppAD, used by the NLP heuristics of every model with a
  quadratic constraint, such as the obstacle-free MIQCP) numbers each thread that evaluates an
  expression, and a process in which more than about 64 different threads have done so
  segfaults in ``SCIPexprintEval``. A thread per solve -- per turn in an agent, per batch in the
  Network Manager -- would crash a long run. So every solve of the process runs on one
  long-lived thread, this module's (docs/decisions/one-solve-thread.md).
- Python runs signal handlers only in the main thread, between lines of Python, never while
  it is inside a GIL-free solve. A caller in the main thread therefore waits for the solve
  thread in short, interruptible waits: a Ctrl-C raises ``KeyboardInterrupt`` there at once, and
  the solve is stopped with ``interruptSolve`` before the exception goes on.

The thread is process-wide state on purpose (a resource of the SCIP library, like its memory):
it is started at the first solve, is a daemon (it never holds a process open), and runs one
solve at a time, in the order asked (an agent or the NM never solves two at once anyway).
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass, field

from pyscipopt import Model

#: how often a caller waiting for its solve looks for a Ctrl-C (a signal the kernel delivered
#: to another thread interrupts no wait of the main thread: it is handled at its next line)
POLL_S = 0.05

#: how long a solve stopped by Ctrl-C is waited for before the interrupt goes on regardless
INTERRUPT_WAIT_S = 1.0


@dataclass
class _Job:
    model: Model
    done: threading.Event = field(default_factory=threading.Event)
    failed: list[BaseException] = field(default_factory=list)
    cancelled: bool = False


_JOBS: queue.SimpleQueue[_Job] = queue.SimpleQueue()
_START = threading.Lock()
_thread: threading.Thread | None = None


def _serve() -> None:
    while True:
        job = _JOBS.get()
        try:
            if not job.cancelled:  # (a caller interrupted while its job was still queued)
                job.model.optimizeNogil()
        except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
            job.failed.append(exc)
        finally:
            job.done.set()
            del job  # the caller owns the model: it is freed where the caller drops it


def _solve_thread() -> threading.Thread:
    global _thread
    with _START:
        if _thread is None or not _thread.is_alive():
            _thread = threading.Thread(target=_serve, name="atm4d-scip", daemon=True)
            _thread.start()
        return _thread


def run_solve(model: Model) -> None:
    """Run ``model.optimizeNogil()`` on the solve thread and wait for it.

    Raises
    ------
    KeyboardInterrupt
        (or whatever the program's SIGINT handler raises) when the caller is the main thread and
        a Ctrl-C came during the wait; the solve has been asked to stop.
    Exception
        Whatever ``optimizeNogil`` raised.
    """
    if threading.current_thread() is _thread:  # a solve asked for from within a solve's callback
        model.optimizeNogil()
        return
    job = _Job(model)
    _solve_thread()
    try:
        _JOBS.put(job)  # (in the try: a Ctrl-C raised right after the put must still stop the job)
        while not job.done.wait(POLL_S):
            pass
    except BaseException:
        # SCIP clears a pending interrupt when a solve starts and refuses one in some stages
        # (INITSOLVE: "cannot call method <SCIPinterruptSolve> in init solve stage", which as
        # an exception here would have replaced the KeyboardInterrupt), so it is asked again
        # until the solve has ended (a second Ctrl-C meanwhile goes on at once)
        job.cancelled = True
        for _ in range(max(1, round(INTERRUPT_WAIT_S / POLL_S))):
            try:
                model.interruptSolve()
            except Exception:  # noqa: BLE001 - a stage that takes no interrupt: ask again
                pass
            if job.done.wait(POLL_S):
                break
        raise
    if job.failed:
        raise job.failed[0]
