"""The NLP reference for the face probe (``probes.nlp_face_plan``, ``realtime`` only).

Under closed loop the obstacle-free plan often cuts through several committed regions, so the
face probe from it finds nothing, and a turn whose rounds need more than its deadline ends
with nothing. The face probe from an exact-sphere NLP plan around the regions gives those
turns a validated plan with its gap.
"""

from __future__ import annotations

import pytest

from atm4d.common import choices
from atm4d.common.choices import PlanChoice
from atm4d.common.planning import bounds, probes, single
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.planning.polyhedra import polyhedron
from atm4d.common.types import SolveStatus
from atm4d.common.validator import check_plans
from atm4d.common.budget import Budget
from conftest import reading_chain, rounds_time_out


@pytest.mark.slow
def test_the_nlp_reference_finds_a_plan_where_the_obstacle_free_one_does_not():
    """closed_loop seed 4 uav4, three plans committed: the probe from the obstacle-free plan
    finds none; the one from the NLP's plan finds a plan the validator accepts, no earlier
    than the proven optimum."""
    req, committed, params = reading_chain(4, "uav4", "closed_loop")
    poly, opts = polyhedron("dodecahedron"), choices.REALTIME
    free, free_plan = bounds.free_arrival(req, params.vehicle, params)
    assert probes.fixed_face_plan(req, committed, params, "dodecahedron", poly, opts, free_plan, free,
                                  Budget.seconds(5.0), 5.0) is None
    got = probes.nlp_face_plan(req, committed, params, "dodecahedron", poly, opts, free_plan, free,
                              Budget.seconds(5.0), 5.0)
    assert got is not None and check_plans([got], params, against=committed) == []
    best = plan_distributed(req, committed, params, choice=PlanChoice(formulation="fast"))
    assert best.status is SolveStatus.OPTIMAL
    assert got.arrival_step >= best.plans[0].arrival_step > free


@pytest.mark.slow
def test_a_turn_whose_rounds_run_out_of_time_answers_with_the_nlp_probes_plan(monkeypatch):
    """The same turn with every constraint-generation round stopped on its limit: realtime
    answers TIME_LIMIT with the NLP probe's validated plan and its gap; without that probe it
    ends with nothing."""
    req, committed, params = reading_chain(4, "uav4", "closed_loop")
    rounds_time_out(monkeypatch)
    got = plan_distributed(req, committed, params, choice=PlanChoice(formulation="realtime"))
    assert got.status is SolveStatus.TIME_LIMIT and got.has_plan and "face probe" in got.message, got.message
    assert got.dual_bound < got.objective and got.gap > 0
    assert check_plans([got.plans[0]], params, against=committed) == []
    monkeypatch.setattr(single, "nlp_face_plan", lambda *a, **k: None)
    none = plan_distributed(req, committed, params, choice=PlanChoice(formulation="realtime"))
    assert none.status is SolveStatus.TIME_LIMIT and not none.plans
