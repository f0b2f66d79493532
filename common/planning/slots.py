"""Departure slots: a request that has no plan at its earliest departure waits on the ground.

:func:`plan_first_slot` probes the departure steps of a window in order, each one a distributed
solve (Eq. 17) against the committed plans put on the airspace clock, and returns the first
slot with a plan -- the earliest feasible departure, since every earlier slot was refuted. A
window with no feasible slot is refused with the reason ``"no feasible slot in [a, b]"``.

With a budget (a live turn) the search is anytime: :func:`free_slot` finds, without a solve, the
first slot at which the request's obstacle-free optimum keeps clear of every committed plan, and
when the budget ends before an earlier slot is decided that slot comes back (the budget's stop (``TIME_LIMIT``, ``WORK_LIMIT`` under work) with
its plan: a safe departure, not proven the earliest) instead of nothing.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable, Sequence

from atm4d.common.choices import PlanChoice
from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning import planner
from atm4d.common.budget import Budget
from atm4d.common.planning.clearance import polyhedron_clear
from atm4d.common.planning.bounds import free_arrival
from atm4d.common.planning.plans import validate_plans
from atm4d.common.planning.polyhedra import polyhedron as get_polyhedron
from atm4d.common.planning.timeline import last_present_step
from atm4d.common.types import SolveResult, SolveStats, SolveStatus, UavPlan, UavRequest, check_step
from atm4d.common.vertiports import PadBook

#: ``(request, committed, params, *, limit, **kw) -> SolveResult``, as
#: :func:`planner.plan_distributed` (a slot search passes each probe's share as ``limit``, in the
#: unit of the parameters' budget)
SolveOne = Callable[..., SolveResult]

MAX_SLOTS = 100_000  # a window wider than this is refused before any solve


@dataclass(frozen=True)
class SlotResult:
    """The outcome of a slot search.

    ``start_step`` is the chosen departure (None: no feasible slot); ``result`` the solve of
    that slot, or the refusal; ``tried`` every probed slot with its status, in order (the
    fallback's slot last).
    """

    start_step: int | None
    result: SolveResult
    tried: tuple[tuple[int, SolveStatus | str], ...]  # "passed": skipped, the clock was past it
    fallback: bool = False  # the slot of :func:`free_slot`, taken when the budget decided no earlier one

    @property
    def delay_steps(self) -> int | None:
        """Steps waited on the ground after the earliest departure (None: refused)."""
        return None if self.start_step is None else self.start_step - self.tried[0][0]


def _clear_from(committed: Sequence[UavPlan], params: Params) -> int:
    """First absolute step at which no committed plan is in the air any more."""
    return max((p.start_step + last_present_step(p, params.safety) + 1 for p in committed), default=0)


def free_slot(request: UavRequest, committed: Sequence[UavPlan], params: Params, earliest: int, latest: int,
              *, choice: PlanChoice = PlanChoice(),
              usable: Callable[[int], bool] | None = None) -> tuple[int, UavPlan] | None:
    """The first slot in ``[earliest, latest]`` at which the request's obstacle-free optimum,
    departing then, keeps clear of every committed plan, with that plan (None: no such slot).

    A safe departure found without a search: the lone UAV's optimum is one cached solve, and each
    slot costs a clearance check (the region of ``choice``'s variant: the circumscribed polyhedron,
    or the exact sphere for ``optimum``) and the independent validator's. The plan is the optimum *of that
    slot* (nothing arrives earlier than the lone UAV), not necessarily the earliest departure.
    ``usable(slot)`` False skips a slot (on a live clock: one that can no longer be committed).
    The ``bound`` variant, a relaxation whose plans are not safe, has none.
    """
    variant = choice.variant
    if variant == "bound" or latest < earliest:
        return None
    vehicle = request.vehicle or params.vehicle
    _, plan = free_arrival(dataclasses.replace(request, start_step=earliest, latest_step=None), vehicle, params)
    if plan is None:
        return None
    poly = None if variant == "optimum" else get_polyhedron(choice.polyhedron, "circumscribed")
    free_from = _clear_from(committed, params)
    for slot in range(earliest, latest + 1):
        if usable is not None and not usable(slot):
            continue
        shifted = dataclasses.replace(plan, start_step=slot)
        if slot < free_from and not polyhedron_clear(shifted, committed, poly, params):
            continue
        req = dataclasses.replace(request, start_step=slot, latest_step=None)
        if not validate_plans([shifted], params, committed, variant, [req]):
            return slot, shifted
    return None


def plan_first_slot(
    request: UavRequest,
    committed: Sequence[UavPlan],
    params: Params,
    earliest: int,
    latest: int,
    *,
    solve_one: SolveOne | None = None,
    budget_s: float | None = None,
    probe_cap_s: float | None = None,
    not_before: Callable[[], int] | None = None,
    time_left: Callable[[int], float] | None = None,
    fallback: bool = True,
    improve_share: float | None = None,
    **kw,
) -> SlotResult:
    """The earliest departure step in ``[earliest, latest]`` at which ``request`` has a plan.

    Slots are probed in increasing order, each by ``solve_one`` (default
    :func:`planner.plan_distributed`) with ``request.start_step`` set to the slot. A slot whose
    solve stops at the time limit (or fails) is not proven infeasible; the search goes on and
    ``tried`` records it, so "earliest" holds among the slots decided. Once the slot is past
    every committed plan's presence, the slot's problem is the obstacle-free one, the same for
    all later slots: its answer ends the search (a refusal then covers the rest of the window).

    Parameters
    ----------
    request : UavRequest
        Its ``start_step`` / ``latest_step`` are ignored: the window is given explicitly.
    earliest, latest : int
        The window of acceptable departure steps (absolute, inclusive).
    budget_s : float, optional
        Wall time for the whole search (e.g. what is left of an NM turn; under the work budget
        its work equivalent, ``Budget.amount``): each slot's solve gets at most what remains
        (as its ``limit``), and the search stops when nothing does (the budget's stop (``TIME_LIMIT``, ``WORK_LIMIT`` under work), the
        reason naming the slots not probed). None: each slot has the solver's own time limit.
    probe_cap_s : float, optional
        Wall time for one slot's solve at most: a slot that is hard to decide is left undecided
        after that and the next slot is probed with the rest of the budget (a later departure
        is often clear at once). The answer is then the earliest *decided* slot, as for a slot
        stopped by the time limit. None: a probe may use all that is left.
    not_before : callable() -> int, optional
        On a live clock: the first slot that can still be committed in time, asked before each
        probe. Slots before it are skipped (``tried`` records them as ``"passed"``): a plan for a
        slot that has begun would never be committed, so probing it only wastes the step.
    time_left : callable(slot) -> float, optional
        On a live clock: the wall seconds left before a plan for ``slot`` could no longer be
        committed; a probe's solve gets at most that (then the search moves on to the next slot).
    fallback : bool
        With ``budget_s``: when the search ends with no slot decided feasible, the slot of
        :func:`free_slot` (if the window has one) is the answer, the budget's stop (``TIME_LIMIT``, ``WORK_LIMIT`` under work) with its plan
        and the slots before it left undecided (``OPTIMAL`` if every one of them was refuted).
        False: the search answers the budget's stop (``TIME_LIMIT``, ``WORK_LIMIT`` under work) without a plan then, as without a budget.
    improve_share : float, optional
        With ``budget_s`` and ``fallback``: this share of the budget is kept back from the probes
        in increasing order and spent, when they decide no slot, on probing the slots just
        before the fallback's, downwards, while each has a plan (a measurement lever of
        ``benchmarks.planner --improve-share``). None: the probes may use the whole budget.
    **kw
        ``choice`` (a :class:`~atm4d.common.choices.PlanChoice`): passed to every solve.

    Returns
    -------
    SlotResult
        With the plan of the chosen slot, or ``SolveStatus.INFEASIBLE`` with the message
        ``"no feasible slot in [earliest, latest]"`` (the budget's stop (``TIME_LIMIT``, ``WORK_LIMIT`` under work) if some slot was undecided).
    """
    earliest, latest = check_step(earliest, "earliest"), check_step(latest, "latest")
    if latest < earliest:
        raise ConfigError(f"slot window [{earliest}, {latest}] is empty")
    if latest - earliest + 1 > MAX_SLOTS:
        raise ConfigError(f"slot window [{earliest}, {latest}] has more than {MAX_SLOTS} slots")
    one = solve_one or planner.plan_distributed
    t0 = time.perf_counter()
    bud = Budget.of(params.planning)
    begun = bud.clock()
    full_budget = None if budget_s is None else bud.amount(budget_s)
    budget = full_budget
    if budget is not None and fallback and improve_share:
        budget = budget * (1.0 - improve_share)  # the rest is for the slots before the fallback's
    tried: list[tuple[int, SolveStatus | str]] = []
    free_from = _clear_from(committed, params)
    undecided = 0
    unprobed = ""
    slot = earliest - 1
    while slot < latest:
        slot += 1
        if not_before is not None and (first := not_before()) > slot:
            tried += [(s, "passed") for s in range(slot, min(first, latest + 1))]
            slot = first
            if slot > latest:
                unprobed = "; the clock passed the rest of the window while probing"
                break
        # the probe's deadline goes as the call's time limit, not into the parameters: the same
        # parameters for every probe keep the obstacle-free bound of the request cached
        limit = bud.call_limit
        if budget is not None:
            left = budget - (bud.clock() - begun)
            if left <= 0:
                unprobed = f"; slots {slot}..{latest} not probed within the {budget_s:g} s budget"
                break
            limit = min(limit, left)
        if probe_cap_s is not None:
            limit = min(limit, bud.amount(probe_cap_s))
        if time_left is not None:
            left = time_left(slot)
            if left <= 0:
                tried.append((slot, "passed"))  # the clock got there first
                continue
            limit = min(limit, bud.amount(left))
        res = one(dataclasses.replace(request, start_step=slot, latest_step=None), committed, params,
                  limit=limit, **kw)
        tried.append((slot, res.status))
        if res.has_plan:
            return SlotResult(slot, res.timed(time.perf_counter() - t0), tuple(tried))
        if res.status is not SolveStatus.INFEASIBLE:
            undecided += 1
        if slot >= free_from:
            break  # alone in the air and still no plan: every later slot is this same problem
    window = f"[{earliest}, {latest}]"
    passed = sum(1 for _, st in tried if st == "passed")
    if passed and not unprobed:
        unprobed = f"; {passed} slot(s) passed by the clock before they were probed"
    if budget is not None and fallback and (undecided or unprobed):
        found = _fallback(request, committed, params, earliest, latest, tried, not_before, time_left, t0, **kw)
        if found is not None:
            if improve_share and found.result.status is not SolveStatus.OPTIMAL:
                found = _improve(found, request, committed, params, one, tried, full_budget, begun, t0, time_left,
                                 **kw)
            return found
    if undecided or unprobed:
        status = SolveStatus.stop_of(bud)
        why = f"no feasible slot in {window} ({undecided} slot(s) undecided{unprobed})"
    else:
        status, why = SolveStatus.INFEASIBLE, f"no feasible slot in {window}"
    return SlotResult(None, SolveResult(status, message=why, stats=SolveStats(time.perf_counter() - t0)), tuple(tried))


def _fallback(request: UavRequest, committed: Sequence[UavPlan], params: Params, earliest: int, latest: int,
              tried: list, not_before, time_left, t0: float, **kw) -> SlotResult | None:
    """The answer of a budgeted search that decided no slot: :func:`free_slot`'s, if any."""
    first = not_before() if not_before is not None else earliest

    def usable(slot: int) -> bool:
        return slot >= first and (time_left is None or time_left(slot) > 0)

    found = free_slot(request, committed, params, earliest, latest, choice=kw.get("choice", PlanChoice()),
                      usable=usable)
    if found is None:
        return None
    slot, plan = found
    refuted = {s for s, st in tried if st is SolveStatus.INFEASIBLE}
    open_ = [s for s in range(earliest, slot) if s not in refuted]
    proven = not open_
    obj = float(max(plan.arrival_step - 1, 0))
    why = ("the obstacle-free optimum departing at the first slot after refuted ones" if proven else
           f"the first slot where the obstacle-free optimum keeps clear; {len(open_)} earlier slot(s) undecided "
           "within the budget")
    # (unproven: the slot is not proven the earliest; the plan is that slot's lone optimum)
    res = SolveResult(SolveStatus.OPTIMAL if proven else SolveStatus.stop_of(Budget.of(params.planning)),
                      objective=obj, dual_bound=obj,
                      gap=0.0, plans=(plan,), message=why, stats=SolveStats(time.perf_counter() - t0))
    return SlotResult(slot, res, tuple(tried) + ((slot, res.status),), fallback=True)


def _improve(found: SlotResult, request: UavRequest, committed: Sequence[UavPlan], params: Params, one: SolveOne,
             tried: list, budget: float, begun: float, t0: float, time_left, **kw) -> SlotResult:
    """The fallback's slot improved by probing the slots before it, downwards, while each has a
    plan and the ``budget`` from ``begun`` lasts (in the unit and on the clock of the parameters'
    budget; they are close to clear, so they may be cheap to decide)."""
    bud = Budget.of(params.planning)
    best_slot, best = found.start_step, found.result
    floor = max((s for s, _ in tried), default=found.start_step - 1)  # probed already, upwards
    out = list(found.tried)
    slot = found.start_step - 1
    while slot > floor:
        left = budget - (bud.clock() - begun)
        if time_left is not None:
            left = min(left, bud.amount(time_left(slot)))
        if left <= 0:
            break
        res = one(dataclasses.replace(request, start_step=slot, latest_step=None), committed, params,
                  limit=min(left, bud.call_limit), **kw)
        out.append((slot, res.status))
        if not res.has_plan:
            break
        best_slot, best = slot, dataclasses.replace(
            res, status=SolveStatus.stop_of(bud), stats=res.stats.timed(time.perf_counter() - t0),
            message=f"{found.start_step - slot} slot(s) before the obstacle-free one; earlier slots undecided")
        slot -= 1
    return SlotResult(best_slot, best, tuple(out), fallback=True)


def plan_request(request: UavRequest, committed: Sequence[UavPlan], params: Params,
                 *, solve_one: SolveOne | None = None, budget_s: float | None = None,
                 probe_cap_s: float | None = None, not_before: Callable[[], int] | None = None,
                 time_left: Callable[[int], float] | None = None, fallback: bool = True, **kw) -> SolveResult:
    """One request against the committed plans: at its ``start_step``, or -- with a window
    (``latest_step`` after it) -- at the earliest feasible slot of that window (within
    ``budget_s``, see :func:`plan_first_slot`). A single slot's solve, too, ends by
    ``budget_s`` (its work equivalent under the work budget) when that is shorter than the
    budget's call limit."""
    one = solve_one or planner.plan_distributed
    if request.latest_step is None or request.latest_step == request.start_step:
        bud = Budget.of(params.planning)
        if budget_s is not None and bud.amount(budget_s) < bud.call_limit:  # the turn's deadline first
            kw["limit"] = max(bud.amount(budget_s), 0.0)
        return one(request, committed, params, **kw)
    return plan_first_slot(request, committed, params, request.start_step, request.latest_step,
                           solve_one=one, budget_s=budget_s, probe_cap_s=probe_cap_s, not_before=not_before,
                           time_left=time_left, fallback=fallback, **kw).result


def plan_at_pads(request: UavRequest, committed: Sequence[UavPlan], params: Params, book: PadBook,
                 *, solve_one: SolveOne | None = None, **kw) -> tuple[SolveResult, str]:
    """:func:`plan_request` under the vertiports' occupancy (:mod:`atm4d.common.vertiports`).

    The departure window ends at the last step at which the departure pad has room from the
    window's start on (none: refused at once); a plan that lands on a full pad moves the search
    on to the slots after its own. Returns the result and, when the pads refused the request,
    the sentence naming the vertiport ("" otherwise: the result is the slot search's own).
    """
    if not book.involves(request):
        return plan_request(request, committed, params, solve_one=solve_one, **kw), ""
    t0 = time.perf_counter()
    last, why = book.last_departure(request)
    if last is None:
        return SolveResult.infeasible(why, SolveStats(time.perf_counter() - t0)), why
    first = request.start_step
    while first <= last:
        slot_req = dataclasses.replace(request, start_step=first, latest_step=last if last > first else None)
        res = plan_request(slot_req, committed, params, solve_one=solve_one, **kw)
        if not res.has_plan:
            if why:  # the pads refused the earlier slots' plans: theirs is the reason
                return SolveResult(res.status, message=f"{why}; no plan departing later ({res.message})",
                                   stats=SolveStats(time.perf_counter() - t0)), why
            return res, ""
        why = book.plan_refusal(request, res.plans[0])
        if not why:
            return res.timed(time.perf_counter() - t0), ""
        first = res.plans[0].start_step + 1
    if request.latest_step is not None:
        why = f"{why}, and no later departure in [{request.start_step}, {request.latest_step}] has room"
    return SolveResult.infeasible(why, SolveStats(time.perf_counter() - t0)), why
