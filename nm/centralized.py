"""The NM's centralized mode: the joint solve of a batch in a worker thread, and what the NM
does with its result (re-validate, commit the admitted plans in one version, reject the others)."""

from __future__ import annotations

import logging
import time
from typing import Any, Callable

from atm4d.common.types import UavOutcome, UavPlan, UavRequest
from atm4d.nm.config import NmConfig, reason_code
from atm4d.nm.state import NmContext

log = logging.getLogger("atm4d.nm")

#: a batch solver: (requests, committed set, seed) -> the outcomes in planning order
BatchSolver = Callable[[list[UavRequest], list[UavPlan], int], list[UavOutcome]]


def solver_thread(solve: BatchSolver, post: Callable[[tuple], Any], batch: int, reqs: list[UavRequest],
                  committed: list[UavPlan], seed: int) -> None:
    """The worker thread's body: ``solve`` the batch, ``post`` the result as a ``solved`` event
    for the loop thread (which alone changes the NM's state)."""
    t0 = time.perf_counter()
    try:
        outcomes = solve(reqs, committed, seed)
        err = ""
    except Exception as exc:  # a crashed solve becomes rejections, never a dead NM
        log.exception("centralized solve of batch %d failed", batch)
        outcomes, err = [], f"error: centralized solve failed: {type(exc).__name__}: {exc}"
    post(("solved", batch, reqs, outcomes, err, time.perf_counter() - t0))


def solve_batch(cfg: NmConfig, reqs: list[UavRequest], committed: list[UavPlan], seed: int) -> list[UavOutcome]:
    """Joint solve of one batch (the one admission loop); returns the outcomes in planning order."""
    from atm4d.common.planning.run import admit, order_requests

    ordered = order_requests(reqs, cfg.order, seed)
    adm = admit(ordered, cfg.params, mode="centralized", committed=committed, choice=cfg.choice)
    return adm.outcomes()


def on_solved(core: NmContext, batch: int, reqs: list[UavRequest], outcomes: list[UavOutcome], err: str,
               wall_s: float) -> None:
    core.solving = False
    core.solving_ids = set()
    log.info("batch %d solved in %.2f s", batch, wall_s)
    if err or len(outcomes) != len(reqs):
        err = err or "error: centralized solver returned an incomplete result"
        core.planning_order.extend(r.uav_id for r in reqs)
        for r in reqs:
            if r.uav_id not in core.outcomes:
                core.reject(r.uav_id, "error", err)
        core.maybe_done()
        return
    core.planning_order.extend(o.request.uav_id for o in outcomes)
    admitted = [o for o in outcomes if o.admitted and o.plan is not None]
    violations = core.validate([o.plan for o in admitted], core.committed) if admitted else []
    if violations:
        text = "; ".join(str(v) for v in violations[:5])
        for o in outcomes:
            core.reject(o.request.uav_id, "error", f"error: joint plan failed NM validation: {text}",
                        solve_time_s=o.solve_time_s)
        core.maybe_done()
        return
    if admitted:
        core.commit([o.plan for o in admitted], [o.solve_time_s for o in admitted],
                    statuses=[(o.solve_status, o.solve_gap) for o in admitted])
    for o in outcomes:
        if not o.admitted:
            core.reject(o.request.uav_id, reason_code(o.reason), o.reason or "rejected",
                        solve_time_s=o.solve_time_s, why=o.reason_code, solve_status=o.solve_status)
    core.maybe_done()
