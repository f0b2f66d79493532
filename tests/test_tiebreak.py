"""The second stage of one UAV's solve (planning.tie_break, common/planning/tiebreak.py).

On the small crossing of test_planner (l = 40 m, T = 12; uavB crosses uavA's committed plan):
the arrival of the tie-broken plan is the first stage's, the plan passes the independent
validator, and it is the same plan whatever SCIP's random seeds (the permutation of rows and
columns, the seed shift) -- where the first stage's plan is the one SCIP's path finds first.
"""

from __future__ import annotations

import numpy as np
import pytest

from atm4d.common.choices import PlanChoice, TIE_BREAKS
from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning import solver, tiebreak
from atm4d.common.planning.bounds import clear_turn_caches
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.planning.tiebreak import obstacle_free_plan
from atm4d.common.types import SolveResult, SolveStatus, UavRequest
from atm4d.common.validator import check_plans

CROSS = Params().replace(
    airspace={"edge_m": 40.0},
    vehicle={"sigma_alpha_m_s2": (0.1, 0.1, 0.1), "noise_reading": "std"},
    planning={"horizon_steps": 12, "time_limit_s": 60.0},
)
REQ_A = UavRequest("uavA", (10.0, 0.0, 0.0, 0.0, 0.0, 0.0), (-10.0, 0.0, 0.0))
REQ_B = UavRequest("uavB", (0.0, 10.0, 0.0, 0.0, 0.0, 0.0), (0.0, -10.0, 0.0))
#: two settings of SCIP's randomisation: the order of rows and columns, and every random seed
SEEDS = ({"randomization/permutationseed": 0, "randomization/randomseedshift": 0},
         {"randomization/permutationseed": 7, "randomization/randomseedshift": 13,
          "randomization/permutevars": True, "randomization/permuteconss": True})
TOL_M = 1e-6


def _solve_pair(tie_break: str, seeds: dict, monkeypatch):
    """uavA alone, then uavB against it, every SCIP model made with ``seeds``; and uavB's
    first stage alone (no tie-break) against the same plan of uavA."""
    monkeypatch.setattr(solver, "BASE_SETTINGS", {**solver.BASE_SETTINGS, **seeds})
    clear_turn_caches()  # the cached obstacle-free solves would hide the seeds
    obstacle_free_plan.cache_clear()
    params = CROSS.replace(planning={"tie_break": tie_break})
    a = plan_distributed(REQ_A, [], params, choice=PlanChoice())
    assert a.status is SolveStatus.OPTIMAL, a.message
    b = plan_distributed(REQ_B, [a.plans[0]], params, choice=PlanChoice())
    assert b.status is SolveStatus.OPTIMAL, b.message
    b_first = plan_distributed(REQ_B, [a.plans[0]], CROSS, choice=PlanChoice())
    return a, b, b_first


@pytest.mark.parametrize("tie_break", [t for t in TIE_BREAKS if t != "none"])
def test_same_arrival_validated_and_seed_free(tie_break, monkeypatch):
    a_first = [plan_distributed(REQ_A, [], CROSS, choice=PlanChoice())]
    runs = [_solve_pair(tie_break, s, monkeypatch) for s in SEEDS]
    for a, b, b_first in runs:
        # the first objective is the first stage's, against the same committed plans
        assert a.objective == a_first[0].objective and a.plans[0].arrival_step == a_first[0].plans[0].arrival_step
        assert b.objective == b_first.objective and b.plans[0].arrival_step == b_first.plans[0].arrival_step
        assert f"tie-break {tie_break}: optimal" in b.message
        assert check_plans([a.plans[0]], CROSS) == []
        assert check_plans([b.plans[0]], CROSS, against=[a.plans[0]]) == []
    (a, b, _), (a2, b2, _) = runs
    assert np.abs(a.plans[0].positions_m - a2.plans[0].positions_m).max() <= TOL_M
    assert np.abs(b.plans[0].positions_m - b2.plans[0].positions_m).max() <= TOL_M


def test_without_tie_break_the_seeds_decide(monkeypatch):
    # the case above is one where SCIP's path picks the plan: without the second stage, the two
    # settings of its seeds give plans metres apart
    (a, b, _), (a2, b2, _) = [_solve_pair("none", s, monkeypatch) for s in SEEDS]
    assert a.plans[0].arrival_step == a2.plans[0].arrival_step
    gap_a = np.abs(a.plans[0].positions_m - a2.plans[0].positions_m).max()
    gap_b = np.abs(b.plans[0].positions_m - b2.plans[0].positions_m).max()
    assert max(gap_a, gap_b) > 0.1


def test_stopped_second_stage_keeps_the_first_stage_plan(monkeypatch):
    from atm4d.common.planning.bounds import clear_turn_caches

    clear_turn_caches()  # (the lone UAV's cached plan of the tests above came under other SCIP seeds)
    first = plan_distributed(REQ_A, [], CROSS, choice=PlanChoice())
    monkeypatch.setattr(tiebreak, "solve", lambda *a, **k: SolveResult.no_plan(SolveStatus.TIME_LIMIT))
    res = plan_distributed(REQ_A, [], CROSS.replace(planning={"tie_break": "energy"}), choice=PlanChoice())
    assert res.status is SolveStatus.OPTIMAL and res.objective == first.objective
    assert "tie-break energy: stopped at its time limit; the first stage's plan" in res.message
    np.testing.assert_array_equal(res.plans[0].controls_n, first.plans[0].controls_n)


def test_tie_break_is_a_checked_choice():
    with pytest.raises(ConfigError, match="tie_break"):
        CROSS.replace(planning={"tie_break": "fastest"})
    assert Params().planning.tie_break == TIE_BREAKS[0] == "none"


def test_plan_files_and_messages_name_the_tie_break_only_when_there_is_one():
    # "none" is the planner before the second stage: its files and messages stay as they were
    assert "tie_break" not in Params().to_dict()["planning"]
    assert Params().to_dict(full=True)["planning"]["tie_break"] == "none"
    energy = Params().replace(planning={"tie_break": "energy"})
    assert energy.to_dict()["planning"]["tie_break"] == "energy"
    assert Params.from_dict(energy.to_dict()) == energy
