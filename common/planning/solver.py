"""The one adapter between atm4d and SCIP (PySCIPOpt).

Everything SCIP-specific about *solving* lives here: parameter settings, the GIL-free solve,
mapping SCIP's status strings to :class:`~atm4d.common.types.SolveStatus`, and copying values out of
the model before it is freed (a PySCIPOpt ``Variable`` used after its model is collected
segfaults). Raw SCIP status strings never leave this module.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from typing import Callable, Iterator, Sequence

import numpy as np
from pyscipopt import SCIP_EVENTTYPE, SCIP_PARAMSETTING, Eventhdlr, Model

from atm4d.common.planning.solve_thread import run_solve
from atm4d.common.types import SolveStatus

# SCIP status strings that end a solve early for a reason other than infeasibility.
_LIMIT_STATUSES = {
    "timelimit", "gaplimit", "nodelimit", "totalnodelimit", "stallnodelimit", "sollimit",
    "bestsollimit", "memlimit", "restartlimit", "userinterrupt", "primallimit", "duallimit",
}

_LIMIT_WORDS = {
    "timelimit": "time limit", "gaplimit": "gap limit", "nodelimit": "node limit",
    "totalnodelimit": "node limit", "stallnodelimit": "stall node limit", "sollimit": "solution limit",
    "bestsollimit": "solution limit", "memlimit": "memory limit", "restartlimit": "restart limit",
    "userinterrupt": "interrupt (SIGINT)", "primallimit": "objective limit", "duallimit": "objective limit",
}

# Settings applied to every solve. The mpec heuristic corrupted memory on large instances of
# this family in SCIP 10.0 (see shared platform notes), so it is off. SCIP's own SIGINT handler
# is off too: Ctrl-C reaches the program instead (:func:`optimize`).
BASE_SETTINGS: dict[str, object] = {
    "parallel/maxnthreads": 1,
    "heuristics/mpec/freq": -1,
    "display/verblevel": 0,
    "misc/catchctrlc": False,
}

#: SCIP's emphasis settings for its primal heuristics, by the name a formulation gives them
HEURISTIC_EMPHASES: dict[str, SCIP_PARAMSETTING] = {
    "default": SCIP_PARAMSETTING.DEFAULT,
    "fast": SCIP_PARAMSETTING.FAST,
    "off": SCIP_PARAMSETTING.OFF,
}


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


@dataclass
class RawSolve:
    """What a solve produced, with every value already copied out of SCIP."""

    status: SolveStatus
    objective: float = math.nan
    dual_bound: float = math.nan
    gap: float = math.nan
    solve_time_s: float = 0.0
    nodes: int = 0
    values: list[np.ndarray] = field(default_factory=list)  # one array per requested var group
    message: str = ""
    n_binaries: int = 0
    n_constraints: int = 0


def solve(
    model: Model,
    var_groups: Sequence[Sequence],
    *,
    time_limit_s: float,
    settings: dict[str, object] | None = None,
    warm_start: Callable[[Model], None] | None = None,
    cuts: bool = True,
    heuristics: str = "default",
) -> RawSolve:
    """Solve ``model`` without holding the GIL and copy out the values of ``var_groups``.

    Parameters
    ----------
    model : pyscipopt.Model
        A built model (from :func:`new_model`).
    var_groups : sequence of sequences of pyscipopt.Variable
        Groups whose solution values are returned, as float arrays, in ``RawSolve.values``.
    time_limit_s : float
        SCIP ``limits/time``. SCIP may overshoot it somewhat.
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
    RawSolve
    """

    def prepare() -> int:
        model.setParam("limits/time", float(time_limit_s))
        if not cuts:
            model.setSeparating(SCIP_PARAMSETTING.OFF)
        if heuristics != "default":
            model.setHeuristics(HEURISTIC_EMPHASES[heuristics])
        if settings:
            model.setParams(dict(settings))
        if warm_start is not None:
            warm_start(model)
        return 0

    return _run(model, var_groups, prepare)


def resume(model: Model, var_groups: Sequence[Sequence], *, time_limit_s: float,
           warm_start: Callable[[Model], None] | None = None) -> RawSolve:
    """Go on with a solve that :func:`solve` stopped at its time limit, for ``time_limit_s`` more.

    SCIP keeps its search tree, cuts and incumbent between the two calls, so nothing of the
    first part is solved again. ``warm_start`` may add a plan found meanwhile (it is then called
    in SCIP's solving stage: see :func:`models.warm_start_of`). Nodes and time are those of
    this part only.
    """

    def prepare() -> int:
        nodes_before = int(model.getNNodes())
        # SCIP's limit is on the whole solving time of the problem, this part included
        model.setParam("limits/time", float(model.getSolvingTime()) + float(time_limit_s))
        if warm_start is not None:
            warm_start(model)
        return nodes_before

    return _run(model, var_groups, prepare)


def _run(model: Model, var_groups: Sequence[Sequence], prepare: Callable[[], int]) -> RawSolve:
    """Set ``model`` up with ``prepare`` (which returns the nodes solved before), solve it and
    copy out what it produced."""
    n_bin = model.getNBinVars()
    n_cons = model.getNConss()
    try:
        nodes_before = prepare()
        t0 = time.perf_counter()
        scip_status = optimize(model)
        wall = time.perf_counter() - t0
        n_sols = model.getNSols()
        nodes = int(model.getNNodes()) - nodes_before
        dual = float(model.getDualbound())
    except Exception as exc:  # SCIP raised: never let it escape as a raw SCIP error
        return RawSolve(SolveStatus.ERROR, message=f"solver error: {exc}", n_binaries=n_bin, n_constraints=n_cons)

    if scip_status == "optimal" and n_sols > 0:
        status = SolveStatus.OPTIMAL
    elif scip_status == "infeasible":
        status = SolveStatus.INFEASIBLE
    elif scip_status in _LIMIT_STATUSES:
        status = SolveStatus.FEASIBLE if n_sols > 0 else SolveStatus.TIME_LIMIT
    else:
        return RawSolve(SolveStatus.ERROR, solve_time_s=wall, nodes=nodes,
                        message="unexpected solver outcome (unbounded or unknown)",
                        n_binaries=n_bin, n_constraints=n_cons)

    out = RawSolve(status, solve_time_s=wall, nodes=nodes, dual_bound=dual,
                   n_binaries=n_bin, n_constraints=n_cons)
    if status.has_plan:
        sol = model.getBestSol()
        out.objective = float(model.getSolObjVal(sol))
        out.values = [np.array([model.getSolVal(sol, v) for v in group], dtype=float) for group in var_groups]
        if status is SolveStatus.FEASIBLE and scip_status != "gaplimit":
            out.message = f"stopped at the {_LIMIT_WORDS[scip_status]} with a plan"
        denom = max(abs(out.objective), 1e-9)
        out.gap = 0.0 if status is SolveStatus.OPTIMAL else abs(out.objective - dual) / denom
    elif status is SolveStatus.TIME_LIMIT:
        out.message = f"no plan found within the {_LIMIT_WORDS[scip_status]}"
    return out
