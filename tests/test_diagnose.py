"""Rejection reasons (common/planning/diagnose.py), the summary lines built on them, the solver's
status in outcomes and plan files, and the live progress line."""

from __future__ import annotations

import io
import math
import time

import pytest

from atm4d.common.choices import DESCRIPTIONS, REASONS
from atm4d.common.outputs.live import LiveLine, progress_text
from atm4d.common.outputs.planfile import run_from_dict, run_to_dict
from atm4d.common.outputs.summary import count_reasons, reason_lines, solve_text, status_line
from atm4d.common.params import Params
from atm4d.common.planning import planner, solver
from atm4d.common.planning.diagnose import diagnose, reach_gap
from atm4d.common.planning.run import run_scenario
from atm4d.common.types import SolveStatus, UavRequest
from atm4d.common.budget import Budget
from conftest import tiny_model

PARAMS = Params().replace(airspace={"edge_m": 40.0}, planning={"time_limit_s": 20.0})
A = UavRequest("a", (20, 0, 0, 0, 0, 0), (-20, 0, 0))


@pytest.fixture(scope="module")
def plan_a():
    res = planner.plan_distributed(A, [], PARAMS)
    assert res.has_plan
    return res.plans[0]


def test_every_reason_says_what_to_do():
    assert set(DESCRIPTIONS["reason"]) == set(REASONS)


def test_target_inside_a_committed_sphere_is_target_blocked(plan_a):
    b = UavRequest("b", (20, 10, 0, 0, 0, 0), (-20, 10, 0))  # its target 10 m from a's, d_20 ~ 26 m
    res = planner.plan_distributed(b, [plan_a], PARAMS)
    assert res.status is SolveStatus.INFEASIBLE  # the diagnosis explains a real refusal
    d = diagnose(b, res.status, res.message, PARAMS, fixed=[plan_a])
    assert d.code == "target_blocked" and d.blocker == "a" and 1 <= d.step <= 20
    assert "a's committed safety dodecahedron" in d.text and f"from step {d.step} on" in d.text
    # under the until_arrival scope a's region is gone once it has arrived: no longer blocked
    p2 = PARAMS.replace(safety={"scope": "until_arrival"})
    assert diagnose(b, SolveStatus.INFEASIBLE, "", p2, fixed=[plan_a]).code != "target_blocked"


def test_far_target_is_beyond_reach_with_the_bound_in_metres():
    params = Params().replace(airspace={"edge_m": 400.0}, planning={"horizon_steps": 10})
    far = UavRequest("far", (190, 0, 0, 0, 0, 0), (-190, 0, 0))
    need, reach, _ = reach_gap(far, params)
    assert need > reach > 0
    res = planner.plan_distributed(far, [], params)
    assert res.status is SolveStatus.INFEASIBLE
    d = diagnose(far, res.status, res.message, params)
    assert d.code == "beyond_reach"
    assert f"{reach:.1f} m" in d.text and f"{need:.1f} m" in d.text and "10 steps" in d.text


def test_start_within_d_min_of_a_committed_start(plan_a):
    twin = UavRequest("twin", (20, 0.5, 0, 0, 0, 0), (-20, 10, 0))
    d = diagnose(twin, SolveStatus.INFEASIBLE, "", PARAMS, fixed=[plan_a])
    assert d.code == "start_conflict" and d.blocker == "a" and "0.50 m" in d.text


def test_joint_targets_too_close_are_blocked_even_though_plans_can_move():
    b = UavRequest("b", (-20, 0, 0, 0, 0, 0), (-20, 3, 0))
    d = diagnose(b, SolveStatus.INFEASIBLE, "", PARAMS, joint=[A, b])
    assert d.code == "target_blocked" and d.blocker == "a"


def test_otherwise_no_gap_and_time_limit_and_error(plan_a):
    c = UavRequest("c", (-20, 0, 10, 0, 0, 0), (20, 0, -18))
    d = diagnose(c, SolveStatus.INFEASIBLE, "refuted in presolve", PARAMS, fixed=[plan_a])
    assert d.code == "no_gap" and "its target cube is clear at step 20" in d.text
    # 30.5 m below a's end (in a bigger airspace): the dodecahedron about a reaches only part of the cube
    near = UavRequest("near", (-20, 0, 10, 0, 0, 0), (-19.5, 0, -30.5))
    d = diagnose(near, SolveStatus.INFEASIBLE, "", PARAMS.replace(airspace={"edge_m": 80.0}), fixed=[plan_a])
    assert d.code == "no_gap" and "the safety region of a covers part of its target cube" in d.text
    t = diagnose(c, SolveStatus.TIME_LIMIT, "", PARAMS)
    assert t.code == "time_limit" and "20 s time limit" in t.text
    assert diagnose(c, SolveStatus.ERROR, "boom", PARAMS).code == "error"


def test_run_records_reasons_statuses_and_the_plan_file_keeps_them():
    b = UavRequest("b", (20, 10, 0, 0, 0, 0), (-20, 10, 0))
    run = run_scenario([A, b], PARAMS)
    oa, ob = run.outcomes
    assert oa.admitted and oa.solve_status == "optimal" and oa.solve_gap == 0.0
    assert not ob.admitted and ob.reason_code == "target_blocked" and ob.solve_status == "infeasible"
    assert ob.reason.startswith("infeasible: its target cube lies inside a's")
    back = run_from_dict(run_to_dict(run))
    assert [(o.reason_code, o.solve_status) for o in back.outcomes] == [("", "optimal"), ("target_blocked", "infeasible")]
    lines = reason_lines(run.outcomes)
    assert "1 rejected: target_blocked 1" in lines and any(line.startswith("b: infeasible: ") for line in lines)
    assert status_line(run.outcomes).startswith("solver: every admitted plan proven optimal")


def test_summary_words():
    assert count_reasons(["no_gap", "target_blocked", "target_blocked"]) == "3 rejected: target_blocked 2, no_gap 1"
    assert count_reasons([]) == ""

    class O:
        admitted, solve_status, solve_gap = True, "feasible", 0.027
        request = UavRequest("x", (0, 0, 0, 0, 0, 0), (1, 1, 1))

    assert solve_text(O()) == "feasible gap 2.7%"  # a file written before the stops were told apart
    assert "NOT proven optimal" in status_line([O()]) and "x feasible gap 2.7%" in status_line([O()])

    class Stopped(O):
        solve_status = "work_limit"

    class NoPlan(O):
        admitted, solve_status = False, "time_limit"

    assert solve_text(Stopped()) == "work_limit gap 2.7%" and "x work_limit gap 2.7%" in status_line([Stopped()])
    assert solve_text(NoPlan()) == "time_limit"


def test_watch_solves_reports_incumbent_and_bound():
    seen = []
    with solver.watch_solves(lambda name, inc, bound: seen.append((name, inc, bound))):
        m, xy = tiny_model("tiny")
        raw = solver.solve(m, [xy], Budget.seconds(10))
    assert raw.status is SolveStatus.OPTIMAL
    assert seen and all(name == "tiny" for name, _, _ in seen)
    incumbents = [inc for _, inc, _ in seen if not math.isnan(inc)]
    assert incumbents and all(inc >= 3.0 - 1e-9 for inc in incumbents)  # feasible values: upper bounds
    seen.clear()
    solver.new_model("unwatched")  # outside the block: no watcher
    assert not seen


def test_live_line_prints_only_after_the_delay():
    out = io.StringIO()
    with LiveLine(out, after_s=0.3, every_s=0.1, tty=False) as live:
        live.begin("[1/2] planning b")
        time.sleep(0.15)
        assert out.getvalue() == ""
        live.update("m", 20.0, 18.0)
        time.sleep(0.5)
    text = out.getvalue()
    assert "[1/2] planning b: " in text and "incumbent 20, bound 18, gap 10.0%" in text
    assert progress_text("x", 1.0, "m", math.nan, 3.0) == "x: 1.0 s; SCIP model m: no incumbent yet, bound 3"


def test_an_interrupted_solve_is_diagnosed_as_such():
    """By its status, whatever its message says; a work limit keeps its own code too."""
    d = diagnose(A, SolveStatus.INTERRUPTED, "", PARAMS)
    assert d.code == "interrupted" and "interrupted" in d.text
    d = diagnose(A, SolveStatus.WORK_LIMIT, "no plan found within the node limit", PARAMS)
    assert d.code == "work_limit" and d.text == "no plan found within the node limit"
    d = diagnose(A, SolveStatus.TIME_LIMIT, "no plan found within the time limit", PARAMS)
    assert d.code == "time_limit" and "--time-limit" in d.text
