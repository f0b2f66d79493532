"""The one adapter between atm4d and SCIP (PySCIPOpt).

Everything SCIP-specific about *solving* lives here: parameter settings, the GIL-free solve,
mapping SCIP's status strings to :class:`~atm4d.common.types.SolveStatus` (:data:`STATUS_MAP`), and copying values out of
the model before it is freed (a PySCIPOpt ``Variable`` used after its model is collected
segfaults). Raw SCIP status strings never leave this module.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Callable, Iterator, NamedTuple, Sequence

import numpy as np
from pyscipopt import SCIP_EVENTTYPE, SCIP_PARAMSETTING, Eventhdlr, Model

from atm4d.common import choices
from atm4d.common import budget as work
from atm4d.common.budget import Budget
from atm4d.common.planning.solve_thread import run_solve
from atm4d.common.types import SolveResult, SolveStats, SolveStatus, no_plan_found, relative_gap, stopped_with_plan


class ScipOutcome(NamedTuple):
    """What one SCIP status string means: our outcome, and what stopped the solve in words."""

    status: SolveStatus
    words: str = ""


_TIME = SolveStatus.TIME_LIMIT
_WORK = SolveStatus.WORK_LIMIT

#: every status string of SCIP (``Model.getStatus``) as our outcome: the one table, as CVXPY's
#: STATUS_MAP is per solver. A limit on the solver's work is kept apart from the time limit.
STATUS_MAP: dict[str, ScipOutcome] = {
    "optimal": ScipOutcome(SolveStatus.OPTIMAL),
    "infeasible": ScipOutcome(SolveStatus.INFEASIBLE),
    "timelimit": ScipOutcome(_TIME, "time limit"),
    "nodelimit": ScipOutcome(_WORK, "node limit"),
    "totalnodelimit": ScipOutcome(_WORK, "node limit"),
    "stallnodelimit": ScipOutcome(_WORK, "stall node limit"),
    "gaplimit": ScipOutcome(_WORK, "gap limit"),
    "sollimit": ScipOutcome(_WORK, "solution limit"),
    "bestsollimit": ScipOutcome(_WORK, "solution limit"),
    "memlimit": ScipOutcome(_WORK, "memory limit"),
    "restartlimit": ScipOutcome(_WORK, "restart limit"),
    "primallimit": ScipOutcome(_WORK, "objective limit"),
    "duallimit": ScipOutcome(_WORK, "objective limit"),
    "userinterrupt": ScipOutcome(SolveStatus.INTERRUPTED, "interrupt (SIGINT)"),
    "unbounded": ScipOutcome(SolveStatus.ERROR, "unexpected solver outcome (unbounded)"),
    "inforunbd": ScipOutcome(SolveStatus.ERROR, "unexpected solver outcome (infeasible or unbounded)"),
    "unknown": ScipOutcome(SolveStatus.ERROR, "unexpected solver outcome (unknown)"),
}

#: a solve that :class:`_WorkLimit` stopped (SCIP reports it as ``userinterrupt``): SCIP has no
#: limit on a solve's total LP iterations, so the adapter keeps it and this is its outcome
LP_ITERATION_LIMIT = ScipOutcome(_WORK, "LP iteration limit")

#: Ipopt's options for the NLPs of SCIP's heuristics: MUMPS orders by approximate minimum fill,
#: the ordering its automatic choice takes for small matrices, and never by METIS (which that
#: choice takes for large ones), whose copy bundled with SCIP aborts the process
#: (``free(): invalid pointer``) on some large NLPs of this model family (the obstacle models
#: of a district, in the NLP diving heuristic)
IPOPT_OPTIONS = Path(__file__).with_name("ipopt.opt")

# Settings applied to every solve. SCIP 10.0's mpec heuristic corrupts memory on large instances
# of this model family, so it is off; Ipopt reads :data:`IPOPT_OPTIONS`. SCIP's own SIGINT handler
# is off too: Ctrl-C reaches the program instead (:func:`optimize`).
BASE_SETTINGS: dict[str, object] = {
    "parallel/maxnthreads": 1,
    "heuristics/mpec/freq": -1,
    "nlpi/ipopt/optfile": str(IPOPT_OPTIONS),
    "display/verblevel": 0,
    "misc/catchctrlc": False,
}

#: SCIP's emphasis settings for its primal heuristics, by the name a formulation gives them
HEURISTIC_EMPHASES: dict[str, SCIP_PARAMSETTING] = {
    name: getattr(SCIP_PARAMSETTING, name.upper()) for name in choices.HEURISTIC_EMPHASES}


#: ``fn(model_name, incumbent, bound)`` told of every solve's progress (nan: none yet), or None. A context
#: variable, not a global: set by a caller for its own solves with :func:`watch_solves`, and not
#: seen by the solves of other threads (a new thread starts with an empty context).
SolveWatch = Callable[[str, float, float], None]
_WATCH: ContextVar[SolveWatch | None] = ContextVar("atm4d_solve_watch", default=None)


@contextmanager
def watch_solves(fn: SolveWatch) -> Iterator[None]:
    """Within the block, every model made by :func:`new_model` in this thread tells ``fn`` of its
    incumbent and dual bound as SCIP finds them (from SCIP's event callbacks)."""
    token = _WATCH.set(fn)
    try:
        yield
    finally:
        _WATCH.reset(token)


class _Watcher(Eventhdlr):
    """SCIP event handler passing the incumbent and bound on: at every new best solution, and at
    most every 0.2 s on node or bound events. The callbacks take the GIL only for that (the
    solve itself runs without it); a failing watcher never breaks a solve."""

    EVENTS = SCIP_EVENTTYPE.BESTSOLFOUND | SCIP_EVENTTYPE.DUALBOUNDIMPROVED | SCIP_EVENTTYPE.NODESOLVED

    def __init__(self, fn: SolveWatch) -> None:
        self.fn = fn
        self.last = 0.0

    # The callbacks run on the solve thread (:mod:`.solve_thread`), never on the main thread,
    # the only one where Python raises KeyboardInterrupt: no Ctrl-C can land inside a callback,
    # where PySCIPOpt would print and swallow it. There is no Python eventexit, the callback
    # that runs when a model is freed (by whichever thread drops it): PySCIPOpt (>= 6.3) drops
    # the events caught through ``catchEvent`` itself on exit.

    def eventinit(self) -> None:
        self.model.catchEvent(self.EVENTS, self)

    def eventexec(self, event) -> None:
        now = time.monotonic()
        if event.getType() != SCIP_EVENTTYPE.BESTSOLFOUND and now - self.last < 0.2:
            return
        self.last = now
        try:
            m = self.model
            inf = m.infinity()
            primal, dual = float(m.getPrimalbound()), float(m.getDualbound())
            self.fn(m.getProbName(), primal if abs(primal) < inf else math.nan, dual if abs(dual) < inf else math.nan)
        except Exception:  # noqa: BLE001 - progress display only
            pass


class _WorkLimit(Eventhdlr):
    """Stops a solve once SCIP's LP iterations reach ``threshold`` (checked after every LP and
    every node: on one thread the same point of the search on any machine)."""

    EVENTS = SCIP_EVENTTYPE.LPSOLVED | SCIP_EVENTTYPE.NODESOLVED

    def __init__(self) -> None:
        self.threshold = math.inf
        self.fired = False

    def eventinit(self) -> None:
        self.model.catchEvent(self.EVENTS, self)

    def eventexec(self, event) -> None:
        if not self.fired and self.model.getNLPIterations() >= self.threshold:
            self.fired = True
            self.model.interruptSolve()


def _work_limit(model: Model) -> _WorkLimit:
    """The model's :class:`_WorkLimit` (included at its first work-bounded solve)."""
    data = model.data if isinstance(model.data, dict) else {}
    hdlr = data.get("atm4d_work_limit")
    if hdlr is None:
        hdlr = _WorkLimit()
        model.includeEventhdlr(hdlr, "atm4d_work_limit", "stops a solve at its LP iteration budget")
        model.data = {**data, "atm4d_work_limit": hdlr}
    return hdlr


def new_model(name: str) -> Model:
    """A fresh, silent SCIP model with the project's base settings (and the watcher of
    :func:`watch_solves`, if one is set)."""
    model = Model(name)
    model.hideOutput()
    model.setParams(dict(BASE_SETTINGS))
    fn = _WATCH.get()
    if fn is not None:
        model.includeEventhdlr(_Watcher(fn), "atm4d_watch", "live progress of the solve")
    return model


def optimize(model: Model) -> str:
    """Solve ``model`` on the process's solve thread (:mod:`.solve_thread`) and return SCIP's
    status string, with Ctrl-C passed on to the program.

    SCIP's own SIGINT handler (``misc/catchctrlc``) is off (:data:`BASE_SETTINGS`): a Ctrl-C that came
    just before a solve ended was counted by SCIP, not seen by its next check and reset by the
    next solve, so the program planned on as if nothing had been pressed (2 CI runs in 4), and
    two solves in two threads restored each other's handlers. Instead the program's handler
    runs at once in the main thread (``KeyboardInterrupt`` by default, raised from here when
    the main thread is the one waiting, after the solve has been stopped); a process that
    ignores Ctrl-C (a background job, a worker) is not stopped by it either.
    """
    run_solve(model)
    return model.getStatus()


def solve(
    model: Model,
    var_groups: Sequence[Sequence],
    budget: Budget,
    limit: float | None = None,
    *,
    settings: dict[str, object] | None = None,
    warm_start: Callable[[Model], None] | None = None,
    cuts: bool = True,
    heuristics: str = choices.HEURISTIC_EMPHASES[0],
) -> SolveResult:
    """Solve ``model`` without holding the GIL and copy out the values of ``var_groups``.

    Parameters
    ----------
    model : pyscipopt.Model
        A built model (from :func:`new_model`).
    var_groups : sequence of sequences of pyscipopt.Variable
        Groups whose solution values are returned, as float arrays, in ``SolveResult.values``.
    budget : Budget
        What bounds the solve (:mod:`.budget`): under ``work`` the LP iterations ``limit``, the
        budget's nodes and its wall-clock safety cap; under ``time`` SCIP's ``limits/time`` of
        ``limit`` seconds (SCIP may overshoot it somewhat).
    limit : float, optional
        The solve's share of the call, in the budget's unit (default: the whole call's limit).
    settings : dict, optional
        Extra SCIP parameters.
    warm_start : callable, optional
        Called with the model before solving to add a (partial) start solution.
    cuts : bool
        False turns SCIP's cutting-plane separators off.
    heuristics : {"default", "fast", "off"}
        SCIP's emphasis for its primal heuristics (:data:`HEURISTIC_EMPHASES`), applied before
        ``settings`` (so a heuristic that ``settings`` switches off stays off).

    Returns
    -------
    SolveResult
        Its status from :data:`STATUS_MAP`; the values when SCIP holds a solution (a stopped
        solve too). SCIP raising is the ``error`` outcome, never an exception.
    """

    def prepare() -> int:
        _set_limits(model, budget, budget.call_limit if limit is None else limit, resumed=False)
        if not cuts:
            model.setSeparating(SCIP_PARAMSETTING.OFF)
        if heuristics != "default":
            model.setHeuristics(HEURISTIC_EMPHASES[heuristics])
        if settings:
            model.setParams(dict(settings))
        if warm_start is not None:
            warm_start(model)
        return 0

    return _run(model, var_groups, prepare, budget)


def resume(model: Model, var_groups: Sequence[Sequence], budget: Budget, limit: float, *,
           warm_start: Callable[[Model], None] | None = None) -> SolveResult:
    """Go on with a solve that :func:`solve` stopped at a limit, for ``limit`` more (in the
    budget's unit).

    SCIP keeps its search tree, cuts and incumbent between the two calls, so nothing of the
    first part is solved again. ``warm_start`` may add a plan found meanwhile (it is then called
    in SCIP's solving stage: see :func:`models.warm_start_of`). Nodes and time are those of
    this part only.
    """

    def prepare() -> int:
        nodes_before = int(model.getNNodes())
        _set_limits(model, budget, limit, resumed=True)
        if warm_start is not None:
            warm_start(model)
        return nodes_before

    return _run(model, var_groups, prepare, budget)


def _set_limits(model: Model, budget: Budget, limit: float, resumed: bool) -> None:
    """SCIP's limits for one solve (or one more part of a solve, ``resumed``) of ``limit`` in
    the budget's unit. SCIP's limits are on the whole problem, earlier parts included."""
    so_far_s = float(model.getSolvingTime()) if resumed else 0.0
    if not budget.work:
        model.setParam("limits/time", so_far_s + max(float(limit), 0.0))
        return
    model.setParam("limits/time", so_far_s + float(budget.cap_s))
    model.setParam("limits/totalnodes", (int(model.getNTotalNodes()) if resumed else 0) + int(budget.nodes))
    hdlr = _work_limit(model)
    hdlr.fired = False
    hdlr.threshold = (int(model.getNLPIterations()) if resumed else 0) + max(int(math.ceil(limit)), 1)


def presolve_refutes(model: Model, budget: Budget, limit_s: float = 5.0) -> bool:
    """True if SCIP's presolve alone proves the model infeasible (within ``limit_s``, under the
    ``time`` budget; under ``work`` presolve has no LP to count and is bounded by the budget's
    safety cap alone).

    Run as a GIL-free solve stopped before the first node (``Model.presolve`` holds the GIL,
    which stalled the transport callbacks of an agent for a few hundred milliseconds).
    """
    try:
        model.setParams({"limits/time": budget.cap_s if budget.work else limit_s, "limits/nodes": 0})
        t0 = time.perf_counter()
        status = optimize(model)
        if budget.work and status == "timelimit":
            work.cap_fired(f"presolve stopped by the {budget.cap_s:g} s wall-clock safety cap "
                           f"after {time.perf_counter() - t0:.1f} s")
        return status == "infeasible"
    except Exception:  # a presolve failure only means we learnt nothing
        return False


def _run(model: Model, var_groups: Sequence[Sequence], prepare: Callable[[], int], budget: Budget) -> SolveResult:
    """Set ``model`` up with ``prepare`` (which returns the nodes solved before), solve it and
    copy out what it produced."""
    n_bin = model.getNBinVars()
    n_cons = model.getNConss()
    try:
        nodes_before = prepare()
        lp_before = int(model.getNLPIterations()) if model.getStage() > 1 else 0
        t0 = time.perf_counter()
        scip_status = optimize(model)
        wall = time.perf_counter() - t0
        work.charge(int(model.getNLPIterations()) - lp_before)
        n_sols = model.getNSols()
        nodes = int(model.getNNodes()) - nodes_before
        dual = float(model.getDualbound())
    except Exception as exc:  # SCIP raised: never let it escape as a raw SCIP error
        return SolveResult.error(f"solver error: {exc}", SolveStats(n_binaries=n_bin, n_constraints=n_cons))

    stats = SolveStats(wall, nodes, n_bin, n_cons)
    outcome = STATUS_MAP.get(scip_status, STATUS_MAP["unknown"])
    nondeterminism = ""
    if budget.work:
        hdlr = _work_limit(model)
        if outcome.status is SolveStatus.INTERRUPTED and hdlr.fired:
            outcome = LP_ITERATION_LIMIT
        elif outcome.status is SolveStatus.TIME_LIMIT:
            nondeterminism = f"stopped by the {budget.cap_s:g} s wall-clock safety cap"
            work.cap_fired(nondeterminism)
    else:
        nondeterminism = work.TIME_BUDGET_WHY
    if outcome.status is SolveStatus.OPTIMAL and n_sols == 0:
        outcome = STATUS_MAP["unknown"]
    if outcome.status is SolveStatus.ERROR:
        return SolveResult.error(outcome.words, stats)
    if outcome.status is SolveStatus.INFEASIBLE or n_sols == 0:
        return SolveResult(outcome.status, dual_bound=dual, stats=stats, nondeterminism=nondeterminism,
                           message="" if outcome.status is SolveStatus.INFEASIBLE else no_plan_found(outcome.words))
    sol = model.getBestSol()
    objective = float(model.getSolObjVal(sol))
    values = tuple(np.array([model.getSolVal(sol, v) for v in group], dtype=float) for group in var_groups)
    if outcome.status is SolveStatus.OPTIMAL:
        return SolveResult(SolveStatus.OPTIMAL, objective=objective, dual_bound=dual, gap=0.0, stats=stats,
                           values=values, nondeterminism=nondeterminism)
    return SolveResult(outcome.status, objective=objective, dual_bound=dual, gap=relative_gap(objective, dual),
                       stats=stats, values=values, message=stopped_with_plan(outcome.words),
                       nondeterminism=nondeterminism)
