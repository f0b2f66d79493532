"""Plans of a joint problem (Eq. 18) built from one-by-one solves: primal heuristics.

A set of Distributed plans (each UAV planned against the plans before it) keeps clear of
itself, so it is a plan of the joint problem; when its aggregate objective is a proven lower
bound it is the joint optimum. Two ways to find such sets quickly, each over a ``solve_one``
callable (one UAV against fixed plans, up to a time limit: the planner's Distributed solve):

* :func:`repair` -- from a relaxation's plans, re-plan a cover of their conflicts and keep the
  rest;
* :func:`order_search` -- chains in further orders, each abandoned once it cannot win.
"""

from __future__ import annotations

import math
import random
import zlib
from typing import Callable, Sequence

from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.budget import Budget
from atm4d.common.planning.clearance import separation_violations
from atm4d.common.types import SolveResult, UavPlan, UavRequest

#: ``(request, plans to avoid, limit in the budget's unit) -> SolveResult`` with at most one plan
SolveOne = Callable[[UavRequest, Sequence[UavPlan], float], SolveResult]

MIN_LEFT_S = 0.05  # no solve is started with less than this left (its work equivalent under work)


def aggregate(plans: Sequence[UavPlan]) -> float:
    """Eq. 18's objective of a plan set: the steps before arrival, summed over the UAVs."""
    return float(sum(max(p.arrival_step - 1, 0) for p in plans))


def repair(requests: Sequence[UavRequest], committed: Sequence[UavPlan], relaxed: Sequence[UavPlan], poly,
           params: Params, solve_one: SolveOne, budget: Budget, until: float, solve_cap: float,
           tries: int = 4) -> list[list[UavPlan]]:
    """Plan sets of Eq. 18 repaired from a relaxation's plans ``relaxed`` (one per request).

    The UAVs of a cover of the conflicts (every UAV that cuts into a committed plan, and one of
    each pair of relaxed plans that cut into each other) are re-planned one by one around the
    plans of the others, which keep clear of each other and of ``committed`` and stay. Up to
    ``tries`` covers; each solve at most ``solve_cap``, none started after ``until`` (a
    ``budget.clock()`` value). Returns the complete sets found, each in the requests' order.
    """
    k = len(requests)
    margin = fm.SEP_MARGIN_M - 1e-7
    must = {i for i in range(k) for obs in committed
            if len(separation_violations(relaxed[i], obs, poly, params, margin))}  # cut into a committed plan
    pairs = [(a, b) for a in range(k) for b in range(a + 1, k)
             if len(separation_violations(relaxed[b], relaxed[a], poly, params, margin))]
    degree = [sum(i in pr for pr in pairs) for i in range(k)]
    out: list[list[UavPlan]] = []
    covers: list[frozenset[int]] = []
    for flip in range(tries):
        # cover 0 takes from each conflicting pair not yet covered the UAV with more conflicts;
        # covers 1, 2 and 3 take the other one instead for the first, the second or both of the
        # first two pairs
        cover = set(must)
        for n_pair, (a, b) in enumerate(pairs):
            if a in cover or b in cover:
                continue
            more, fewer = (a, b) if degree[a] >= degree[b] else (b, a)
            cover.add(fewer if n_pair < 2 and (flip >> n_pair) & 1 else more)
        if frozenset(cover) in covers:
            continue
        covers.append(frozenset(cover))
        kept = [relaxed[i] for i in range(k) if i not in cover]
        plans = {i: relaxed[i] for i in range(k) if i not in cover}
        for idx in sorted(cover, key=lambda i: -degree[i]):
            left = until - budget.clock()
            if left <= budget.amount(MIN_LEFT_S):
                return out
            res = solve_one(requests[idx], list(committed) + kept, min(left, solve_cap))
            if not res.has_plan:
                break
            plans[idx] = res.plans[0]
            kept.append(res.plans[0])
        if len(plans) == k:
            out.append([plans[i] for i in range(k)])
    return out


def order_search(requests: Sequence[UavRequest], committed: Sequence[UavPlan], solve_one: SolveOne,
                 lone: Sequence[tuple[int, UavPlan | None]], best: list[UavPlan] | None, lower: float,
                 budget: Budget, until: float, solve_cap: float) -> tuple[list[UavPlan] | None, int]:
    """Distributed chains of ``requests`` in further orders until ``until`` (a
    ``budget.clock()`` value) or until one arrives at ``lower``: the best plans of Eq. 18
    found (in the requests' order; ``best`` if none beats it) and how many orders were tried.

    ``lone`` holds each request's obstacle-free arrival step and plan (the planner's
    ``free_arrival``): the first UAV of a chain with nothing committed flies that plan, and the
    steps bound each UAV's objective from below. A chain stops as soon as a UAV finds no plan or
    its UAVs so far plus those bounds for the rest cannot beat ``best``; the next order puts the
    UAV it stopped at first (the others keep theirs), or is a seeded random one when that was
    tried. Solves of a prefix already planned are not repeated; each takes at most ``solve_cap``.
    """
    k = len(requests)
    floor = [float(max(step - 1, 0)) for step, _ in lone]
    target = aggregate(best) if best is not None else math.inf
    rng = random.Random(zlib.crc32("|".join(r.uav_id for r in requests).encode()))
    seen: set[tuple[int, ...]] = set()
    planned: dict[tuple[int, ...], UavPlan | None] = {}  # prefix -> the plan of its last UAV
    order = tuple(range(k))
    while target > lower and len(seen) < math.factorial(min(k, 10)) and budget.clock() < until:
        while order in seen:
            order = tuple(rng.sample(range(k), k))
        seen.add(order)
        plans: list[UavPlan] = []
        spent, stop = 0.0, None
        for pos, idx in enumerate(order):
            key = order[: pos + 1]
            if key not in planned and not committed and not plans:
                planned[key] = lone[idx][1]
            if key not in planned:
                left = until - budget.clock()
                if left <= budget.amount(MIN_LEFT_S):
                    break
                res = solve_one(requests[idx], list(committed) + plans, min(left, solve_cap))
                planned[key] = res.plans[0] if res.has_plan else None
            plan = planned[key]
            if plan is None:
                stop = idx
                break
            plans.append(plan)
            spent += max(plan.arrival_step - 1, 0)
            if spent + sum(floor[j] for j in order[pos + 1:]) >= target:
                stop = idx  # this order cannot beat the best plans known
                break
        if len(plans) == k and spent < target:
            by_id = {p.uav_id: p for p in plans}
            best, target = [by_id[r.uav_id] for r in requests], spent
        if stop is not None:
            order = (stop,) + tuple(i for i in order if i != stop)
    return best, len(seen)
