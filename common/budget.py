"""What bounds a planning call: an amount of the solver's work, or of seconds (``planning.budget``).

A planning call (one UAV's plan, one joint plan) has one :class:`Budget`, resolved once from the
parameters (:meth:`Budget.of`). Its amounts are in the budget's :attr:`~Budget.unit`:

* ``work`` (deterministic): LP iterations. Every SCIP solve of the call is bounded by what is left
  of the call's LP iterations (counted by an event handler and stopped at the threshold, the same
  on every machine on one thread) and by ``work_nodes`` branch-and-bound nodes; every local NLP by
  ``work_nlp_iterations`` IPOPT iterations. The planner's own caps, stated in seconds
  (``PROBE_S``, the NLP probe's slice, ...), take :data:`LP_ITERATIONS_PER_S` LP iterations per
  second of them. :meth:`Budget.clock` is the LP iterations this thread's solves have run, so a
  deadline written as ``clock() + amount`` is a share of the call's work, never of its seconds. A
  wall-clock cap (``work_cap_s`` per solve) stays as a safety net only: when it fires, the result
  says so (:attr:`SolveResult.nondeterminism`).
* ``time``: seconds of the wall clock (``time_limit_s`` per call), today's live service; its
  answers depend on the machine's speed.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from functools import lru_cache

from atm4d.common.choices import BUDGETS

#: the work equivalent of one second of the planner's own caps (the face probe's, the NLP probe's
#: slice, a turn's share): LP iterations per second of a cap, about what SCIP runs in a second of
#: this model family's solves, so that a cap keeps under ``work`` the share of a call it has under
#: ``time``
LP_ITERATIONS_PER_S = 10_000.0

#: why a result bounded by the wall clock may differ on another run
TIME_BUDGET_WHY = "bounded by the wall clock (planning.budget = time)"


@dataclass(frozen=True)
class Budget:
    """One planning call's budget: its kind (``BUDGETS``), the call's limit in the kind's
    :attr:`unit`, and under ``work`` the limits of each SCIP solve and NLP and the wall-clock
    safety cap of each."""

    kind: str
    call_limit: float  # s under time, LP iterations under work
    nodes: int = 0  # work: branch-and-bound nodes of each SCIP solve
    nlp_iterations: int = 0  # work: IPOPT iterations of each local NLP
    cap_s: float = 0.0  # work: wall-clock safety cap of each SCIP solve and NLP

    def __post_init__(self) -> None:
        if self.kind not in BUDGETS:
            raise ValueError(f"budget kind must be one of {BUDGETS}, got {self.kind!r}")

    @classmethod
    def of(cls, planning) -> "Budget":
        """The budget of the parameters' ``planning`` section (a :class:`~atm4d.common.params.Planning`)."""
        return _of(planning)

    @classmethod
    def seconds(cls, limit_s: float) -> "Budget":
        """A call bounded by ``limit_s`` seconds of the wall clock."""
        return cls("time", float(limit_s))

    @property
    def work(self) -> bool:
        return self.kind == "work"

    @property
    def unit(self) -> str:
        return "LP iterations" if self.work else "s"

    def amount(self, seconds: float) -> float:
        """A cap the planner states in seconds, in the budget's unit."""
        return float(seconds) * LP_ITERATIONS_PER_S if self.work else float(seconds)

    @property
    def call_s(self) -> float:
        """About how long a call takes at most, in seconds, for the timeouts of whoever waits
        for one: its limit under ``time``; under ``work`` its LP iterations at
        :data:`LP_ITERATIONS_PER_S` (a slower machine takes longer: callers add their margin)."""
        return self.call_limit / LP_ITERATIONS_PER_S if self.work else self.call_limit

    def clock(self) -> float:
        """Now, in the budget's unit: the LP iterations this thread's solves have run so far
        (``work``), or ``time.perf_counter()`` (``time``). Only differences of it mean anything."""
        return float(_WORK.lp_iterations) if self.work else time.perf_counter()

    def describe(self) -> str:
        """The budget in words, for summaries."""
        if self.work:
            return (f"work: {self.call_limit:g} LP iterations per call, {self.nodes} nodes per solve, "
                    f"{self.nlp_iterations} IPOPT iterations per NLP, {self.cap_s:g} s wall-clock safety cap")
        return f"time: {self.call_limit:g} s per call"


def call_wall_s(planning) -> float:
    """Seconds one planning call of ``planning`` (a :class:`~atm4d.common.params.Planning`) may
    take, for the timeouts that wait for one: its time limit under either budget, or more when
    the work budget's LP iterations take longer at :data:`LP_ITERATIONS_PER_S`."""
    return max(float(planning.time_limit_s), Budget.of(planning).call_s)


@lru_cache(maxsize=64)
def _of(planning) -> Budget:
    if planning.budget == "work":
        return Budget("work", float(planning.work_lp_iterations), planning.work_nodes,
                      planning.work_nlp_iterations, planning.work_cap_s)
    return Budget("time", float(planning.time_limit_s))


class _Work(threading.local):
    """What this thread's solves have done: LP iterations run, and how many wall-clock safety
    caps fired (with the last one's reason), both only ever growing."""

    def __init__(self) -> None:
        self.lp_iterations = 0
        self.caps_fired = 0
        self.last_cap = ""


_WORK = _Work()


def charge(lp_iterations: int) -> None:
    """Count ``lp_iterations`` of a solve run for this thread (the solver adapter's call)."""
    _WORK.lp_iterations += int(lp_iterations)


def cap_fired(reason: str) -> None:
    """Note that a wall-clock safety cap stopped a solve of this thread under ``work``."""
    _WORK.caps_fired += 1
    _WORK.last_cap = reason


def caps_mark() -> int:
    """A mark of the safety caps fired so far, for :func:`caps_since`."""
    return _WORK.caps_fired


def caps_since(mark: int) -> str:
    """Why the solves since ``mark`` may differ on another run ("" if none of them can)."""
    fired = _WORK.caps_fired - mark
    if fired <= 0:
        return ""
    return _WORK.last_cap + (f" ({fired} solves)" if fired > 1 else "")
