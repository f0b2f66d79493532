"""The exact-sphere Optimum of one UAV, sandwiched between its polyhedral neighbours.

For one UAV against committed plans the exact separation sphere lies between two polyhedra:
the *inscribed* one (``bound``) is a relaxation, so its optimal arrival step ``a`` is a lower
bound on the exact optimum; the *circumscribed* one (``dodecahedron``) is a restriction, so
its plan keeps clear of the spheres and is an incumbent. Both are MIQCPs that SCIP solves by
constraint generation in well under a second; the sphere itself needs spatial branching. So:

1. solve the relaxation (in at most half of the time); if it is infeasible, so is the exact
   problem (a proof); if it stops unproven, the restriction's plan (if it finds one in the rest
   of the time) is returned as ``TIME_LIMIT`` with it and without a proven bound -- or, with ``unproven_nlp``,
   the best of the NLP's plans at the horizon's end and at the relaxation's incumbent arrival
   and the restriction's, with its gap to the relaxation's dual bound (:func:`_unproven`);
2. if its plan already keeps clear of the exact spheres, it is the exact optimum;
3. else a local NLP (:mod:`atm4d.common.planning.nlp`) looks, from the relaxed plan, for a
   plan that keeps clear of the spheres and arrives at ``a``, then ``a + 1``, ... (a few
   tries); if one passes the independent validator at ``a``, it is the exact optimum;
4. else the best validated plan (the NLP's; or the circumscribed restriction's, given a share
   of the time, when the NLP found none; or -- when the restriction has none either, as its
   extra volume allows -- one arriving by the horizon's end: the NLP there, from the relaxed
   plan and then from rest, then SCIP's feasibility model at the last step, whose
   infeasibility is a proof) arrives at some
   ``k > a``. Under the arrival reading 'stay' feasibility is monotone in the arrival step, so
   one proof suffices: SCIP decides the exact problem with the arrival fixed to ``k - 1`` (a
   feasibility model, no objective). Infeasible: the plan is optimal. A plan: it becomes the
   best, and the step below it is decided next;
5. when the time runs out, the best validated plan is returned as ``TIME_LIMIT`` with its gap
   to the proven lower bound -- never nothing when a validated plan exists.

Every plan returned here has passed the independent validator (the exact spheres on the
airspace clock, the limits, the target). The solvers are given by the caller
(:func:`atm4d.common.planning.planner.plan_distributed`), so this module needs no planner.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from atm4d.common.params import Params, Vehicle
from atm4d.common.budget import Budget
from atm4d.common.planning.nlp import sphere_plan_nlp
from atm4d.common.types import SolveResult, SolveStats, SolveStatus, UavPlan, UavRequest

#: IPOPT's share of the call's time limit, and its cap (a local solve that takes longer is
#: lost; SCIP has the rest)
NLP_SHARE = 0.25
NLP_CAP_S = 1.0


@dataclass(frozen=True)
class Solvers:
    """What the sandwich needs from the planner, each with the time it may take.

    ``relaxed(s)`` / ``restricted(s)``: the bound / dodecahedron variants of the same request;
    ``feasible_at(k, s)``: the exact-sphere problem with the arrival fixed to step ``k``
    (``OPTIMAL`` with a validated plan, ``INFEASIBLE`` with a proof, or stopped);
    ``plan_of(u)``: the plan of forces ``u`` (re-propagated, with the plan's uncertainty
    model); ``violations(p)``: the independent validator's findings for ``p``.
    """

    relaxed: Callable[[float], SolveResult]
    restricted: Callable[[float], SolveResult]
    feasible_at: Callable[[int, float], SolveResult]
    plan_of: Callable[[np.ndarray], UavPlan]
    violations: Callable[[UavPlan], list]


#: arrival steps the NLP tries above the relaxation's before the restriction is asked
NLP_TRIES = 3
#: the relaxation's share of the call's time: the restriction needs the rest for a safe plan
RELAX_SHARE = 0.5
#: the NLP's share of what is left after a relaxation that stopped unproven (a plan from it is
#: the answer then, and a local NLP needs little time)
UNPROVEN_NLP_SHARE = 0.5
#: the restriction's share of what is left after the NLP: the search at the horizon's end and
#: the proofs need the rest
RESTRICT_SHARE = 0.25


def _since(start: float) -> SolveStats:
    return SolveStats(time.perf_counter() - start)


def _optimal(plan: UavPlan, how: str, start: float) -> SolveResult:
    return SolveResult.optimal((plan,), float(max(plan.arrival_step - 1, 0)), _since(start), how)


def _with_gap(plan: UavPlan, lower: int, how: str, start: float,
              stop: SolveStatus = SolveStatus.TIME_LIMIT) -> SolveResult:
    """Stopped at the call's limit (``stop``) with ``plan``, over the proven arrival ``lower``."""
    return SolveResult.with_gap((plan,), float(max(plan.arrival_step - 1, 0)), float(max(lower - 1, 0)),
                                _since(start), how, stop)


def plan_optimum(request: UavRequest, vehicle: Vehicle, committed, params: Params, solvers: Solvers,
                 budget: Budget, limit: float, *, sep_margin_m: float, target_margin_m: float,
                 unproven_nlp: bool = False, local_nlp: bool = True) -> SolveResult:
    """The exact-sphere Optimum of ``request`` against ``committed`` (see the module's text),
    under the arrival reading 'stay'.

    With ``unproven_nlp``, a relaxation that stops unproven is followed by :func:`_unproven`
    (the local NLP first) instead of the restriction alone. Without ``local_nlp`` the local NLP
    is never tried (it knows no static obstacle: its plans would cross the buildings the
    validator then refuses), only the SCIP models of ``solvers``.

    Returns
    -------
    SolveResult
        ``OPTIMAL`` with a proof, ``INFEASIBLE`` when the relaxation is, ``TIME_LIMIT`` when time
        ran out: with a validated plan and its gap to the proven lower bound (to step 1 if none
        was proven), or without one.
    """
    start = time.perf_counter()
    begun = budget.clock()
    stop = SolveStatus.stop_of(budget)  # the call's limit ran out
    n = params.planning.horizon_steps

    def left() -> float:  # what is left of the call's ``limit``, in the budget's unit
        return limit - (budget.clock() - begun)

    def local(arrival: int, from_n: np.ndarray, share: float = NLP_SHARE) -> UavPlan | None:
        """The NLP's plan arriving by ``arrival``, from the forces ``from_n``, if it passes the
        validator (None as well when no time is left: ``left()`` only decreases); the NLP gets
        ``share`` of what is left, up to ``NLP_CAP_S``."""
        nlp = min(budget.amount(NLP_CAP_S), share * left())
        if nlp <= 0 or not local_nlp:
            return None
        forces = sphere_plan_nlp(request, vehicle, committed, params, arrival, from_n, budget, nlp,
                                 sep_margin_m=sep_margin_m, target_margin_m=target_margin_m)
        if forces is None:
            return None
        plan = solvers.plan_of(forces)
        return plan if plan.arrival_step <= arrival and not solvers.violations(plan) else None

    relaxed = solvers.relaxed(RELAX_SHARE * left())
    if relaxed.status is SolveStatus.INFEASIBLE:
        return SolveResult.infeasible("the inscribed relaxation is infeasible: " + (relaxed.message or ""),
                                      _since(start))
    if relaxed.status is not SolveStatus.OPTIMAL and unproven_nlp:
        return _unproven(relaxed, n, local, solvers.restricted, left, start, stop)
    if relaxed.status is not SolveStatus.OPTIMAL:  # no lower bound: a safe plan at least, if there is time
        safe = solvers.restricted(left()) if left() > 0 else None
        if safe is not None and safe.has_plan:
            return _with_gap(safe.plans[0], 1, "the relaxation stopped unproven: the circumscribed plan", start, stop)
        return SolveResult.no_plan(stop, _since(start))
    guess = np.asarray(relaxed.plans[0].controls_n)
    lower = relaxed.plans[0].arrival_step  # proven: no plan of the exact problem arrives earlier
    candidate = solvers.plan_of(guess)
    if candidate.arrival_step <= lower and not solvers.violations(candidate):
        return _optimal(candidate, "the relaxation's plan keeps clear of the exact spheres", start)

    best: UavPlan | None = None
    for arrival in range(lower, min(lower + NLP_TRIES, n + 1)):
        best = local(arrival, guess)
        if best is not None:
            break
    if best is not None and best.arrival_step <= lower:
        return _optimal(best, "local NLP at the relaxation's arrival, validated", start)
    if best is None and left() > 0:
        # a share of the time only: the restriction can spend all of it failing to refute
        # itself
        safe = solvers.restricted(RESTRICT_SHARE * left())
        best = safe.plans[0] if safe.has_plan else None
    # the dodecahedron can be infeasible where the sphere is not (its extra volume): look for
    # any plan arriving by the horizon's end, locally (the most room) and then by SCIP (quick
    # when a plan exists, also where the NLP finds none), whose infeasibility there is a proof
    # for every arrival (monotone under 'stay')
    if best is None and left() > 0:
        best = local(n, guess)
    if best is None and left() > 0:
        # and from rest: the relaxed plan can lead IPOPT into a local infeasibility that a start
        # from rest avoids, where SCIP's model at the last step may find nothing in the time left
        # (docs/decisions/nlp-from-rest.md)
        best = local(n, np.zeros_like(guess))
    if best is None and left() > 0:
        last = solvers.feasible_at(n, left())
        if last.status is SolveStatus.INFEASIBLE:
            return SolveResult.infeasible(f"exact sphere infeasible at the last arrival {n} (SCIP)", _since(start))
        best = last.plans[0] if last.has_plan else None
    if best is None:
        return SolveResult.no_plan(stop, _since(start))
    while best.arrival_step - 1 >= lower:
        if left() <= 0:
            return _with_gap(best, lower, f"stopped at the {stop.limit} with a validated plan", start, stop)
        below = solvers.feasible_at(best.arrival_step - 1, left())
        if below.status is SolveStatus.INFEASIBLE:
            return _optimal(best, f"exact sphere infeasible at arrival {best.arrival_step - 1} (SCIP)", start)
        if not below.has_plan or below.plans[0].arrival_step >= best.arrival_step:
            return _with_gap(best, lower, f"stopped at the {stop.limit} with a validated plan", start, stop)
        best = below.plans[0]
    return _optimal(best, "arrives at the relaxation's bound", start)


def _unproven(relaxed: SolveResult, n: int, local: Callable[..., UavPlan | None],
              restricted: Callable[[float], SolveResult], left: Callable[[], float], start: float,
              stop: SolveStatus) -> SolveResult:
    """The sandwich after a relaxation that stopped unproven (``relaxed``: stopped with its
    incumbent and dual bound, or with neither): the time is short.

    The restriction rarely finds a plan in what is left, while the local NLP at the horizon's
    end usually finds one quickly from the relaxation's incumbent or from rest. So: the NLP
    there (from the incumbent, then from rest), then the NLP at the incumbent's own arrival,
    then -- if the plan is still above the bound -- the restriction with all the time left, and
    the best plan that passed the validator with its gap to the relaxation's dual bound (step 1
    without one). docs/decisions/unproven-nlp.md has the figures.
    """
    lower = 1
    guesses = [np.zeros((n, 3))]
    if relaxed.has_plan:
        guesses.insert(0, np.asarray(relaxed.plans[0].controls_n))
        if math.isfinite(relaxed.dual_bound):  # objective = arrival step - 1, an integer
            lower = max(int(math.ceil(relaxed.dual_bound - 1e-6)) + 1, 1)
    best = None
    for guess in guesses:
        best = local(n, guess, UNPROVEN_NLP_SHARE)
        if best is not None:
            break
    if best is not None and relaxed.has_plan and relaxed.plans[0].arrival_step < best.arrival_step:
        better = local(relaxed.plans[0].arrival_step, guesses[0], UNPROVEN_NLP_SHARE)
        best = better if better is not None and better.arrival_step < best.arrival_step else best
    if left() > 0 and (best is None or best.arrival_step > lower):
        safe = restricted(left())
        if safe.has_plan and (best is None or safe.plans[0].arrival_step < best.arrival_step):
            best = safe.plans[0]
    if best is None:
        return SolveResult.no_plan(stop, _since(start))
    if best.arrival_step <= lower:
        return _optimal(best, "the relaxation stopped unproven: a plan at its dual bound", start)
    return _with_gap(best, lower, "the relaxation stopped unproven: the best validated plan", start, stop)
