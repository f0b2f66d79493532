"""planning.budget: solves bounded by the solver's work are the same on any machine; the
wall-clock safety cap, when it fires, says so."""

from __future__ import annotations

import numpy as np
import pytest

from atm4d.common.budget import Budget
from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning import solver
from atm4d.common.planning.bounds import clear_turn_caches
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.types import SolveStatus
from atm4d.scenarios.loader import load_scenario
from conftest import market_split, reading_chain


def _work(lp_iterations: float, nodes: int = 10**9, cap_s: float = 600.0) -> Budget:
    return Budget("work", float(lp_iterations), nodes, 100, cap_s)


def test_a_solve_stopped_at_its_lp_iterations_is_a_work_limit_and_deterministic():
    m, xs = market_split("lp", seed=1)
    raw = solver.solve(m, [xs], _work(300))
    assert raw.status is SolveStatus.WORK_LIMIT, raw.message
    assert raw.deterministic and raw.nondeterminism == ""
    assert "LP iteration limit" in raw.message
    # stopped at the first check past the threshold: within one LP's iterations of it
    assert 300 <= m.getNLPIterations() < 300 + 200


def test_a_solve_stopped_at_its_nodes_is_a_work_limit_and_deterministic():
    m, xs = market_split("nodes", seed=1)
    raw = solver.solve(m, [xs], _work(10**9, nodes=20))
    assert raw.status is SolveStatus.WORK_LIMIT and raw.deterministic, raw.message
    assert m.getNTotalNodes() <= 21


def test_the_safety_cap_firing_marks_the_result_not_deterministic_with_the_reason():
    m, xs = market_split("cap", seed=1)
    raw = solver.solve(m, [xs], _work(10**12, cap_s=0.3))
    assert raw.status is SolveStatus.TIME_LIMIT
    assert not raw.deterministic and "0.3 s wall-clock safety cap" in raw.nondeterminism


def test_two_solves_of_one_model_under_work_limits_return_the_same_plan():
    runs = []
    for _ in range(2):
        m, xs = market_split("same", seed=3)
        raw = solver.solve(m, [xs], _work(2000))
        runs.append((raw.status, raw.objective, raw.stats.nodes, raw.values[0] if raw.has_plan else None,
                     m.getNLPIterations()))
    (s0, o0, n0, v0, lp0), (s1, o1, n1, v1, lp1) = runs
    assert s0 is s1 is SolveStatus.WORK_LIMIT
    assert (o0, n0, lp0) == (o1, n1, lp1)
    assert (v0 is None and v1 is None) or np.array_equal(v0, v1)


@pytest.mark.slow
def test_a_work_bounded_plan_is_the_same_twice_and_says_it_is_deterministic():
    """A planning call whose LP iterations run out (closed loop seed 4, uav4 against three
    committed plans: constraint generation with face probes) answers the same plan both times,
    caches cleared in between."""
    req, committed, params = reading_chain(4, "uav4", "closed_loop")
    params = params.replace(planning={"work_lp_iterations": 20_000})
    got = []
    for _ in range(2):
        clear_turn_caches()
        res = plan_distributed(req, committed, params)
        assert res.status is SolveStatus.WORK_LIMIT and res.has_plan, res.message
        assert res.deterministic, res.nondeterminism
        got.append((res.objective, res.plans[0].controls_n.tobytes()))
    assert got[0] == got[1]


def test_the_time_budget_says_its_answers_depend_on_the_wall_clock():
    sc = load_scenario("two_uav_demo")
    params = sc.params.replace(planning={"budget": "time"})
    res = plan_distributed(sc.requests[0], [], params)
    assert res.has_plan and not res.deterministic and "wall clock" in res.nondeterminism


def test_the_budget_of_the_parameters_and_its_units():
    work = Budget.of(Params().planning)
    assert work.work and work.unit == "LP iterations" and work.call_limit == Params().planning.work_lp_iterations
    assert work.amount(1.0) > 1.0  # a cap stated in seconds, as LP iterations
    time_ = Budget.of(Params().replace(planning={"budget": "time", "time_limit_s": 7.0}).planning)
    assert not time_.work and time_.call_limit == 7.0 and time_.amount(1.5) == 1.5
    for bad in ({"budget": "seconds"}, {"work_lp_iterations": 0}, {"work_nodes": 1.5}, {"work_cap_s": -1.0}):
        with pytest.raises(ConfigError):
            Params().replace(planning=bad)


def test_the_summary_names_the_budget_and_counts_the_decisions_that_are_not_deterministic():
    from atm4d.common.outputs.summary import budget_line
    from atm4d.common.types import RunResult, UavOutcome

    sc = load_scenario("two_uav_demo")
    a, b = sc.requests[:2]
    run = RunResult(sc.params, "distributed", ("alpha", "bravo"),
                    (UavOutcome(a, False, reason="x"),
                     UavOutcome(b, False, reason="y", nondeterminism="stopped by the 600 s wall-clock safety cap")))
    line = budget_line(run)
    assert line.startswith("budget: work: ") and "LP iterations per call" in line
    assert "1 of 2 decisions NOT deterministic" in line and "bravo stopped by the 600 s" in line
    assert run.nondeterministic == run.outcomes[1:]
    clean = RunResult(sc.params, "distributed", ("alpha",), (UavOutcome(a, False, reason="x"),))
    assert budget_line(clean).endswith("every decision deterministic")


def test_the_plan_file_keeps_a_decision_that_is_not_deterministic(tmp_path):
    from atm4d.common.outputs.planfile import read_plan_file, write_plan_file
    from atm4d.common.types import RunResult, UavOutcome

    sc = load_scenario("two_uav_demo")
    why = "stopped by the 600 s wall-clock safety cap"
    run = RunResult(sc.params, "distributed", ("alpha", "bravo"),
                    (UavOutcome(sc.requests[0], False, reason="x"),
                     UavOutcome(sc.requests[1], False, reason="y", nondeterminism=why)))
    path = tmp_path / "p.json"
    write_plan_file(run, path)
    text = path.read_text()
    assert text.count('"deterministic": false') == 1
    back = read_plan_file(path)
    assert [o.nondeterminism for o in back.outcomes] == ["", why]


def test_the_live_service_defaults_to_the_time_budget_and_an_explicit_choice_wins():
    from atm4d.scenarios.overrides import parse_overrides, with_budget_default, with_time_limit

    p = Params()
    assert with_budget_default(p, {}, "time").planning.budget == "time"
    assert with_budget_default(p, parse_overrides(["planning.budget=work"]), "time").planning.budget == "work"
    # --time-limit asks for seconds, unless a budget is chosen too
    assert with_time_limit({}, 5.0) == {"planning": {"time_limit_s": 5.0, "budget": "time"}}
    chosen = with_time_limit(parse_overrides(["planning.budget=work"]), 5.0)
    assert chosen["planning"]["budget"] == "work"
    assert with_time_limit({}, None) == {}
