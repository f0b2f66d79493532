"""Primal heuristics of constraint generation: plans of Eq. 17 with most face binaries fixed from a
reference plan (the obstacle-free optimum, or an exact-sphere NLP plan around the regions)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.budget import Budget
from atm4d.common.planning.models import build_uavs
from atm4d.common.planning.nlp import sphere_plan_nlp
from atm4d.common.planning.plans import plan_from_controls, plan_of, validate_plans
from atm4d.common.planning.solver import new_model, solve
from atm4d.common.types import UavPlan, UavRequest


def fixed_face_plan(req: UavRequest, committed: Sequence[UavPlan], params: Params, variant: str, poly,
                    opts: fm.FormulationOptions, reference: UavPlan, lower: int, budget: Budget,
                    limit: float) -> UavPlan | None:
    """A validated plan of Eq. 17 near ``reference``, or None: a primal heuristic.

    Every separation step (against every committed plan) where ``reference`` keeps clear keeps
    the face it satisfies most there; only the steps where it cuts in keep their face binaries,
    so the model is a restriction of Eq. 17 with few binaries left. The earliest arrival from
    ``lower`` on is sought. Its plan keeps clear of every committed plan at every step, so it is
    an incumbent for the relaxation a constraint-generation round solves (and the answer when it
    arrives at the round's proven lower bound). Fixing the face also where ``reference`` cuts in
    (the least violated one) found no plan on most slow solves; freeing the steps where it is
    within 1 m or 3 m of a region was slower (docs/architecture.md).
    """
    model = new_model(f"{variant}-faces-{req.uav_id}")
    uavs, objective = build_uavs(model, [req], params, opts)
    uv = uavs[0]
    fm.fix_not_arrived_before(model, uv, lower)
    for obs in committed:
        fm.add_separation_fixed(model, uv, obs, poly, params, opts)
    for g in uv.sep_groups:  # (all against committed plans: each has its obstacle_m)
        slack, values = fm.chosen_face(g.normals, g.needs_m, reference.positions_m[g.step] - g.obstacle_m, g.selection)
        if slack < 0:  # the reference is inside here: the face stays the solver's choice
            continue
        for var, value in zip(g.binaries, values):
            model.fixVar(var, value)
    model.setObjective(fm.quicksum(objective), "minimize")
    raw = solve(model, [uv.flat_controls()], budget, limit, cuts=opts.cuts,
                settings={**opts.solver_settings(), **dict(opts.probe_settings)}, heuristics=opts.single_heuristics)
    if not raw.has_plan:
        return None
    plan = plan_from_controls(uv, raw.values[0].reshape(-1, 3), params)
    return None if validate_plans([plan], params, committed, variant, [req]) else plan


#: the NLP reference's spheres, scaled: at 1.1 the face probe from its plan found plans for 12 of
#: the 25 closed-loop turns that ended with nothing at 1 s (16 from rest), at 1.0 for 12 (slower),
#: at the dodecahedron's circumradius (1.26) the NLP's plan itself for 10, all at the horizon's
#: end (docs/architecture.md)
NLP_PROBE_SCALE = 1.1
NLP_PROBE_CAP_S = 0.5  # per NLP (a success takes 0.05-0.3 s there, a failure up to the cap)


def nlp_face_plan(req: UavRequest, committed: Sequence[UavPlan], params: Params, variant: str, poly,
                  opts: fm.FormulationOptions, free_plan: UavPlan, lower: int,
                  budget: Budget, limit: float) -> UavPlan | None:
    """A validated plan of Eq. 17 by :func:`fixed_face_plan` from an NLP plan, or None.

    The obstacle-free plan is a poor reference where it cuts through several committed regions
    (its face probe keeps those steps' binaries free, and often finds nothing). An exact-sphere
    NLP (:func:`atm4d.common.planning.nlp.sphere_plan_nlp`, spheres scaled by
    ``NLP_PROBE_SCALE``) that may arrive as late as the horizon's end finds a plan around the
    regions more often; it starts from the obstacle-free plan and, if IPOPT gives up, from rest.
    Its plan keeps clear of the dodecahedra at most steps, so the face probe from it has few
    binaries left and seeks the earliest arrival from ``lower`` on.
    """
    t0 = budget.clock()
    vehicle = req.vehicle or params.vehicle
    n = params.planning.horizon_steps
    for start in (free_plan.controls_n, np.zeros_like(free_plan.controls_n)):
        left = limit - (budget.clock() - t0)
        if left <= 0:
            return None
        forces = sphere_plan_nlp(req, vehicle, committed, params, n, start, budget,
                                 min(budget.amount(NLP_PROBE_CAP_S), 0.5 * left), sep_margin_m=fm.SEP_MARGIN_M,
                                 target_margin_m=fm.TARGET_MARGIN_M, sphere_scale=NLP_PROBE_SCALE)
        if forces is None:
            continue
        left = limit - (budget.clock() - t0)
        if left <= 0:
            return None
        plan = fixed_face_plan(req, committed, params, variant, poly, opts, plan_of(req, vehicle, forces, params),
                               lower, budget, left)
        if plan is not None:
            return plan
    return None
