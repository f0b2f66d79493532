"""Whole runs: the planning order, the one admission loop, and :func:`run_scenario`.

:func:`admit` is the only place where a sequence of requests is admitted: one after another,
each against the plans committed before it (distributed, Eq. 17), or jointly (centralized,
Eq. 18) with a one-by-one fall-back in which each newcomer is re-solved jointly with the
admitted set. ``atm4d plan`` (:func:`run_scenario`), the NM's centralized batches and the
reproduction's simulations all go through it, so they cannot drift apart.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from atm4d.common.choices import MODES, ORDERS, PlanChoice
from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning import planner, slots
from atm4d.common.planning.diagnose import Diagnosis, diagnose
from atm4d.common.types import RunResult, SolveResult, SolveStatus, UavOutcome, UavPlan, UavRequest
from atm4d.common.vertiports import PadBook, Vertiport

Progress = Callable[[int, int, str], None]
#: ``(request, committed, params, **kw) -> SolveResult``, as :func:`planner.plan_distributed`
SolveOne = Callable[..., SolveResult]
#: ``(requests, params, *, committed, warm_start, **kw) -> SolveResult``, as :func:`planner.plan_centralized`
SolveJoint = Callable[..., SolveResult]


def order_requests(requests: Sequence[UavRequest], policy: str = ORDERS[0], seed: int = 0) -> list[UavRequest]:
    """Planning order: ``arrival`` (as given), ``random`` (seeded shuffle, the paper's), or
    ``shortest`` (shortest straight-line trip first, ties by arrival)."""
    reqs = list(requests)
    if policy == "arrival":
        return reqs
    if policy == "random":
        perm = np.random.default_rng(seed).permutation(len(reqs))
        return [reqs[i] for i in perm]
    if policy == "shortest":
        def trip(r: UavRequest) -> float:
            return float(np.linalg.norm(np.array(r.target_m) - np.array(r.start_state[:3])))
        return sorted(reqs, key=trip)  # sorted is stable: ties keep arrival order
    raise ConfigError(f"order must be one of {ORDERS}, got {policy!r}")


def check_one_clock(requests: Sequence[UavRequest]) -> None:
    """ConfigError if a request has a departure window: a joint problem (centralized mode)
    plans each UAV at its given departure step; the slot search is the distributed mode's."""
    windowed = [r.uav_id for r in requests if r.last_departure_step != r.start_step]
    if windowed:
        raise ConfigError(f"centralized mode plans each UAV at its earliest_step; latest_step windows "
                          f"({', '.join(windowed[:5])}) need mode distributed")


def reason_of(res: SolveResult, diagnosis: Diagnosis | None = None) -> str:
    """Why a request was not admitted, as the outcome records it: ``status: sentence``, the
    sentence from :func:`~atm4d.common.planning.diagnose.diagnose` when given, else the solver's message."""
    text = diagnosis.text if diagnosis is not None else res.message
    return res.status.value + (f": {text}" if text else "")


def outcome_of(req: UavRequest, res: SolveResult, admitted: bool, plan: UavPlan | None, solve_time_s: float,
               diagnosis: Diagnosis | None = None) -> UavOutcome:
    """The outcome of a decided request, with how its solve ended (status, gap) and, when
    rejected, the diagnosed reason."""
    gap = float(res.gap) if res.has_plan else float("nan")
    if admitted:
        return UavOutcome(req, True, plan, solve_time_s=solve_time_s, solve_status=res.status.value, solve_gap=gap,
                          nondeterminism=res.nondeterminism)
    return UavOutcome(req, False, reason=reason_of(res, diagnosis), solve_time_s=solve_time_s,
                      reason_code=diagnosis.code if diagnosis is not None else "", solve_status=res.status.value,
                      nondeterminism=res.nondeterminism)


@dataclass(frozen=True)
class Decision:
    """How one request was decided.

    ``result`` is the solve that decided it (for a joint success of the whole batch, the joint
    solve, shared by every request); ``n_planned`` the UAVs planned in that solve; ``plans``
    the admitted set's plans right after the decision (not counting the committed ones).
    """

    request: UavRequest
    result: SolveResult
    admitted: bool
    n_planned: int
    plans: tuple[UavPlan, ...]
    solve_time_s: float
    whole_batch: bool = False  # admitted by the joint solve of every request at once
    diagnosis: Diagnosis | None = None  # why it was rejected (set when not admitted)


@dataclass(frozen=True)
class Admission:
    """The decisions of :func:`admit` in planning order, and the final plans of the admitted."""

    decisions: tuple[Decision, ...]
    plans: tuple[UavPlan, ...]
    stopped_early: bool = False

    def outcomes(self) -> list[UavOutcome]:
        """One outcome per decided request, in planning order, each admitted one with its final plan."""
        by_id = {p.uav_id: p for p in self.plans}
        return [outcome_of(d.request, d.result, d.admitted, by_id.get(d.request.uav_id), d.solve_time_s, d.diagnosis)
                for d in self.decisions]


def admit(
    ordered: Sequence[UavRequest],
    params: Params,
    *,
    mode: str = MODES[0],
    committed: Sequence[UavPlan] = (),
    joint_first: bool = True,
    stop_at_first_failure: bool = False,
    solve_one: SolveOne | None = None,
    solve_joint: SolveJoint | None = None,
    on_start: Callable[[int, UavRequest], None] | None = None,
    on_decision: Callable[[int, Decision], None] | None = None,
    on_joint: Callable[[SolveResult], None] | None = None,
    choice: PlanChoice = PlanChoice(),
    pads: PadBook | None = None,
) -> Admission:
    """Admit ``ordered`` (already in planning order) around the ``committed`` plans.

    Parameters
    ----------
    mode : {"distributed", "centralized"}
        Distributed: each request against ``committed`` plus the plans admitted before it; a
        request with no plan is rejected and the next one goes on. Centralized: with
        ``joint_first``, first all requests jointly; if that has no plan (or without
        ``joint_first``), one by one, each newcomer solved jointly with the admitted set (warm
        started from its plans); a newcomer that does not fit is rejected.
    stop_at_first_failure : bool
        Stop at the first request that is not admitted (the paper's Table 2 counts admissions
        up to there); the later requests are left undecided.
    solve_one, solve_joint
        The solves (default: :func:`planner.plan_distributed` / :func:`planner.plan_centralized`,
        looked up when called); callers wrap them to count or guard solves.
    on_start, on_decision, on_joint
        Called with the request's position before each solve (-1 before the joint solve of
        the whole batch) and after each decision, and with the result of that joint solve.
    choice : PlanChoice
        Passed to every solve.
    pads : PadBook, optional
        The vertiports and the pad uses of the ``committed`` plans: each request that departs
        from or lands on a vertiport is planned by :func:`slots.plan_at_pads` (its slots
        respect the pads' occupancy; refused ``pad_full`` when they cannot), and its admitted
        plan books its pads for the requests after it. Distributed mode, with admit's own
        slot search (no ``solve_one``).
    """
    if mode not in MODES:
        raise ConfigError(f"mode must be one of {MODES}, got {mode!r}")
    padded = pads is not None and any(pads.involves(r) for r in ordered)
    if padded and (mode != "distributed" or solve_one is not None):
        raise ConfigError("UAVs that depart from or land on vertiports are planned in mode distributed "
                          "(each one's slots against the pads booked before it)")
    if mode == "centralized":
        check_one_clock(ordered)
    # (a request with a departure window is planned at the earliest feasible slot of it)
    one = solve_one or (lambda *a, **k: slots.plan_request(*a, **k))
    joint = solve_joint or (lambda *a, **k: planner.plan_centralized(*a, **k))
    ordered = list(ordered)
    committed = list(committed)
    decisions: list[Decision] = []

    def why(req: UavRequest, res: SolveResult, fixed: Sequence[UavPlan], joint: Sequence[UavRequest] = ()) -> Diagnosis:
        return diagnose(req, res.status, res.message, params, fixed=fixed, joint=joint, choice=choice)

    def decide(i: int, d: Decision) -> bool:
        decisions.append(d)
        if on_decision is not None:
            on_decision(i, d)
        return d.admitted or not stop_at_first_failure

    if mode == "distributed":
        plans: list[UavPlan] = []
        for i, req in enumerate(ordered):
            if on_start is not None:
                on_start(i, req)
            pad_why = ""
            if padded and pads.involves(req):
                res, pad_why = slots.plan_at_pads(req, committed + plans, params, pads, choice=choice)
            else:
                res = one(req, committed + plans, params, choice=choice)
            ok = res.has_plan
            if ok:
                plans.append(res.plans[0])
                if padded:
                    pads = pads.booked(req, res.plans[0])
            diag = None if ok else (Diagnosis("pad_full", pad_why) if pad_why else why(req, res, committed + plans))
            if not decide(i, Decision(req, res, ok, len(plans) + (0 if ok else 1), tuple(plans), res.solve_time_s,
                                      diagnosis=diag)):
                return Admission(tuple(decisions), tuple(plans), stopped_early=i + 1 < len(ordered))
        return Admission(tuple(decisions), tuple(plans))

    if joint_first and ordered:
        if on_start is not None:
            on_start(-1, ordered[0])
        res = joint(ordered, params, committed=committed, choice=choice)
        if on_joint is not None:
            on_joint(res)
        if res.has_plan:
            share = res.solve_time_s / len(ordered)
            for i, req in enumerate(ordered):
                decide(i, Decision(req, res, True, len(ordered), tuple(res.plans), share, whole_batch=True))
            return Admission(tuple(decisions), tuple(res.plans))
    admitted: list[UavRequest] = []
    current: tuple[UavPlan, ...] = ()
    for i, req in enumerate(ordered):
        if on_start is not None:
            on_start(i, req)
        res = joint(admitted + [req], params, committed=committed, warm_start=current, choice=choice)
        ok = res.has_plan
        if ok:
            admitted.append(req)
            current = tuple(res.plans)
        diag = None if ok else why(req, res, committed, admitted)
        if not decide(i, Decision(req, res, ok, len(admitted) + (0 if ok else 1), current, res.solve_time_s,
                                  diagnosis=diag)):
            return Admission(tuple(decisions), current, stopped_early=i + 1 < len(ordered))
    return Admission(tuple(decisions), current)


def run_scenario(
    requests: Sequence[UavRequest],
    params: Params,
    *,
    mode: str = MODES[0],
    choice: PlanChoice = PlanChoice(),
    order: str = ORDERS[0],
    seed: int = 0,
    progress: Progress | None = None,
    on_decision: Callable[[Decision], None] | None = None,
    vertiports: Sequence[Vertiport] = (),
) -> RunResult:
    """Plan a whole scenario in-process: :func:`order_requests`, then :func:`admit`.

    ``distributed``: UAVs in order, each against the plans committed before it (Eq. 17);
    a UAV with no plan is rejected and the next one goes on.
    ``centralized``: first all UAVs jointly (Eq. 18); if that has no plan, UAVs are admitted
    one by one, each admission re-solving the admitted set plus the newcomer jointly (warm
    started from the previous joint plan), and a newcomer that does not fit is rejected.
    ``on_decision`` is called with each :class:`Decision` as it is made (e.g. to draw it live).
    ``vertiports``: the scenario's; the UAVs that use them respect their occupancy (see
    :func:`admit`'s ``pads``), and the result records them.
    """
    if mode not in MODES:
        raise ConfigError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "centralized":
        check_one_clock(requests)
    ordered = order_requests(requests, order, seed)
    t0 = time.perf_counter()
    total = len(ordered)

    def tell(done: int, msg: str) -> None:
        if progress is not None:
            progress(done, total, msg)

    def started(i: int, req: UavRequest) -> None:
        if i < 0:
            tell(0, f"joint solve of {total} UAVs")
        elif mode == "distributed":
            tell(i, f"planning {req.uav_id}")
        else:
            tell(i, f"joint solve with {req.uav_id} added")

    def joint_done(res: SolveResult) -> None:
        if res.has_plan:
            how = "proven optimal" if res.status is SolveStatus.OPTIMAL else \
                f"NOT proven optimal: {res.message or 'stopped early'}, gap {100 * res.gap:.1f}%"
            tell(total, f"all {total} admitted jointly in {res.solve_time_s:.2f} s ({how})")
        else:
            tell(0, f"joint solve: {res.status.value}; admitting one by one")

    def decided(i: int, d: Decision) -> None:
        if on_decision is not None:
            on_decision(d)
        if not d.whole_batch:
            tell(i + 1, f"{d.request.uav_id}: {d.result.status.value} in {d.result.solve_time_s:.2f} s")

    adm = admit(ordered, params, mode=mode, on_start=started, on_decision=decided, on_joint=joint_done,
                choice=choice, pads=PadBook(tuple(vertiports)) if vertiports else None)
    return RunResult(
        params=params, mode=mode, order=tuple(r.uav_id for r in ordered), outcomes=tuple(adm.outcomes()),
        choice=choice, wall_time_s=time.perf_counter() - t0, vertiports=tuple(vertiports),
    )
