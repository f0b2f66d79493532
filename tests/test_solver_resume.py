"""``solver.resume``: a solve stopped at its time limit goes on where it stopped.

The Dodecahedron's constraint-generation round that outlives the NLP probe's first slice goes on
with the probe's plan as its incumbent (``FormulationOptions.resume_round``) instead of being
solved again from the start.
"""

from __future__ import annotations

import dataclasses

import pytest

from atm4d.common import choices
from atm4d.common.choices import PlanChoice
from atm4d.common.planning import formulation as fm
from atm4d.common.planning import bounds, models, single, solver
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.planning.polyhedra import polyhedron
from atm4d.common.types import SolveStatus
from atm4d.common.validator import check_plans
from atm4d.common.budget import Budget
from conftest import market_split, reading_chain


def test_a_resumed_solve_goes_on_for_the_time_given_from_where_it_stopped():
    m, xs = market_split()
    first = solver.solve(m, [xs], Budget.seconds(0.3))
    assert first.status is SolveStatus.TIME_LIMIT and first.stats.nodes > 0
    again = solver.resume(m, [xs], Budget.seconds(0.3), 0.3)
    assert again.status is SolveStatus.TIME_LIMIT
    assert 0.2 < again.solve_time_s < 1.0, again.solve_time_s  # this part's time, not the total
    assert again.stats.nodes > 0  # this part's nodes: the tree grew on
    assert m.getSolvingTime() >= 0.55  # one solve: the two parts


@pytest.mark.slow
def test_a_resumed_round_takes_a_plan_as_its_incumbent_in_the_solving_stage():
    """The full Eq.-17 model of a closed-loop turn, stopped almost at once, then resumed with
    no time at all and the optimal plan as the warm start: SCIP answers with that plan."""
    req, committed, params = reading_chain(4, "uav4", "closed_loop")
    best = plan_distributed(req, committed, params, choice=PlanChoice(formulation="fast"))
    assert best.status is SolveStatus.OPTIMAL
    opts, poly = choices.FAST, polyhedron("dodecahedron")
    model = solver.new_model("resume-start")
    uavs, objective = models.build_uavs(model, [req], params, opts)
    for obs in committed:
        fm.add_separation_fixed(model, uavs[0], obs, poly, params, opts)
    model.setObjective(fm.quicksum(objective), "minimize")
    first = solver.solve(model, [uavs[0].flat_controls()], Budget.seconds(0.02), heuristics="off")
    assert first.status is not SolveStatus.OPTIMAL
    start = models.warm_start_of(uavs, {req.uav_id: best.plans[0]})
    again = solver.resume(model, [uavs[0].flat_controls()], Budget.seconds(0.0), 0.0, warm_start=start)
    assert again.has_plan and again.objective == pytest.approx(best.objective)


@pytest.mark.slow
def test_the_resumed_nlp_probe_round_gives_the_same_proven_optimum(monkeypatch):
    """closed_loop seed 4 uav4: its first round outlives the NLP probe's slice. With the round
    resumed or solved again, realtime proves the optimum ``fast`` proves, and the plan passes the
    validator."""
    req, committed, params = reading_chain(4, "uav4", "closed_loop")
    ref = plan_distributed(req, committed, params, choice=PlanChoice(formulation="fast"))
    resumed = []
    real = single.resume
    monkeypatch.setattr(single, "resume", lambda *a, **k: resumed.append(1) or real(*a, **k))
    got = {}
    for on in (True, False):
        opts = dataclasses.replace(choices.FORMULATION_OPTIONS["realtime"], resume_round=on)
        monkeypatch.setitem(choices.FORMULATION_OPTIONS, "realtime", opts)
        bounds.clear_turn_caches()
        got[on] = plan_distributed(req, committed, params, choice=PlanChoice(formulation="realtime"))
        assert got[on].status is SolveStatus.OPTIMAL, got[on].message
        assert got[on].objective == ref.objective
        assert check_plans([got[on].plans[0]], params, against=committed) == []
        assert bool(resumed) is on
        resumed.clear()
