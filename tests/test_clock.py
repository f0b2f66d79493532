"""One clock for the airspace: plans on absolute start steps, the 'dwell'
scope, and departure slots proven earliest against a brute-force probe of every slot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from atm4d.common import choices
from atm4d.common.errors import ConfigError
from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.planning import planner
from atm4d.common.planning.clearance import separation_violations
from atm4d.common.planning.polyhedra import polyhedron
from atm4d.common.choices import PlanChoice
from atm4d.common.planning.slots import free_slot, plan_first_slot, plan_request
from atm4d.common.planning.solver import new_model
from atm4d.common.planning.timeline import align, last_present_step
from atm4d.common.types import SolveStatus, UavRequest
from atm4d.common.validator import check_plans, last_in_air_step

P = Params().replace(airspace={"edge_m": 40.0})
WALL = P.replace(planning={"budget": "time"})  # a live turn's budgets in seconds
DWELL = P.replace(safety={"scope": "dwell", "dwell_steps": 2})
A = UavRequest("a", (-20, 0, 0, 0, 0, 0), (20, 0, 0))
B = UavRequest("b", (0, -20, 0, 0, 0, 0), (0, 20, 0))  # crosses A's lane at the origin


def _free(req, params=P):
    step, plan = planner.free_arrival(req, params.vehicle, params)
    assert plan is not None
    return plan


def _sep(viol):
    return [v for v in viol if v.kind == "separation"]


# ------------------------------------------------------------------ absolute-time separation


def test_crossing_plans_collide_together_and_clear_when_offset():
    """The two obstacle-free plans cross at the origin when they start together; B departing
    7 steps later passes behind A (accepted), 3 steps later still meets it (refused)."""
    pa, pb = _free(A), _free(B)
    assert _sep(check_plans([pb], P, against=[pa]))
    late = dataclasses.replace(pb, start_step=7)
    assert check_plans([late], P, against=[pa]) == []
    assert check_plans([pa], P, against=[late]) == []  # symmetric: A sees B shifted back
    near = dataclasses.replace(pb, start_step=3)
    bad = _sep(check_plans([near], P, against=[pa]))
    assert bad and all(3 <= v.step <= 20 for v in bad)  # reported on the absolute clock
    # the planner's own screen agrees with the independent validator on both offsets
    assert len(separation_violations(late, pa, None, P, 0.0)) == 0
    assert len(separation_violations(near, pa, None, P, 0.0)) > 0


def test_a_later_departure_sees_the_earlier_plan_shifted():
    """align: the obstacle's row t + shift at local row t, absent before its start and after
    its horizon; each plan keeps its own radii."""
    pa = _free(A)
    seen = align(pa, 5, 20, P.safety)
    assert seen.shift == 5 and seen.present[:16].all() and not seen.present[16:].any()
    np.testing.assert_array_equal(seen.positions_m[0], pa.positions_m[5])
    np.testing.assert_array_equal(seen.radii_m[3], pa.radii_m[8])
    early = align(dataclasses.replace(pa, start_step=4), 0, 20, P.safety)
    assert not early.present[:4].any() and early.present[4:].all()
    np.testing.assert_array_equal(early.positions_m[4], pa.positions_m[0])
    same = align(pa, 0, 20, P.safety)
    assert same.present.all() and np.array_equal(same.positions_m, pa.positions_m)


def test_separation_rows_only_on_the_overlapping_steps():
    """add_separation_fixed writes rows on the obstacle's absolute steps only; same start: all."""
    pa = _free(A)
    poly = polyhedron("dodecahedron", "circumscribed")
    opts = dataclasses.replace(choices.BASELINE)

    def rows_for(obstacle, start):
        model = new_model("t")
        uv = fm.add_uav(model, dataclasses.replace(B, start_step=start), P.vehicle, P)
        fm.add_dynamics(model, uv, P.planning.dt_s)
        fm.add_separation_fixed(model, uv, obstacle, poly, P, opts)
        return sorted({int(c.name.split(",")[2].rstrip("]")) for c in model.getConss() if c.name.startswith("sepsel[")})

    assert rows_for(pa, 0) == list(range(1, 21))
    assert rows_for(pa, 6) == list(range(1, 15))  # A's rows 7..20
    assert rows_for(dataclasses.replace(pa, start_step=9), 0) == list(range(9, 21))
    assert rows_for(pa, 20) == []  # A's last row meets B's row 0 only (the start check)


@pytest.mark.slow
def test_planner_detours_when_together_and_flies_straight_when_offset():
    pa = _free(A)
    together = planner.plan_distributed(B, [pa], P)
    assert together.has_plan and together.plans[0].arrival_step > _free(B).arrival_step
    later = planner.plan_distributed(dataclasses.replace(B, start_step=9), [pa], P)
    assert later.has_plan and later.plans[0].start_step == 9
    assert later.plans[0].arrival_step == _free(B).arrival_step
    for res in (together, later):
        assert check_plans(res.plans, P, against=[pa]) == []


def test_overlap_refused_offset_accepted():
    """B starts on A's lane near A's target: refused while A approaches and holds its cube,
    accepted before and after (dwell scope: A leaves 2 steps after its arrival)."""
    pa = planner.plan_distributed(UavRequest("a", (-20, 0, 0, 0, 0, 0), (16, 0, 0)), [], DWELL).plans[0]
    b = UavRequest("b", (10, 0, 5, 0, 0, 0), (-10, 0, 18))
    assert planner.plan_distributed(b, [pa], DWELL).has_plan
    blocked = planner.plan_distributed(dataclasses.replace(b, start_step=8), [pa], DWELL)
    assert blocked.status is SolveStatus.INFEASIBLE
    after = planner.plan_distributed(dataclasses.replace(b, start_step=pa.arrival_step + 3), [pa], DWELL)
    assert after.has_plan and check_plans(after.plans, DWELL, against=[pa]) == []
    # under the paper's 'horizon' scope A holds its cube to the end of its horizon: still refused
    assert planner.plan_distributed(dataclasses.replace(b, start_step=pa.arrival_step + 3), [pa],
                                    P).status is SolveStatus.INFEASIBLE


def test_dwell_scope_is_until_arrival_plus_dwell():
    pa = _free(A)
    assert last_present_step(pa, P.safety) == 20 == last_in_air_step(pa, P)
    until = P.replace(safety={"scope": "until_arrival"})
    assert last_present_step(pa, until.safety) == pa.arrival_step == last_in_air_step(pa, until)
    dwell0 = P.replace(safety={"scope": "dwell", "dwell_steps": 0})
    assert last_present_step(pa, dwell0.safety) == pa.arrival_step == last_in_air_step(pa, dwell0)
    assert last_present_step(pa, DWELL.safety) == pa.arrival_step + 2 == last_in_air_step(pa, DWELL)
    # A's own path flown again right after A left: no common step in the air under 'dwell',
    # while under 'horizon' A still holds its target cube when the copy gets there
    again = dataclasses.replace(pa, uav_id="p", start_step=pa.arrival_step + 3)
    assert check_plans([again], DWELL, against=[pa]) == []
    assert _sep(check_plans([dataclasses.replace(again, start_step=20 - pa.arrival_step)], P, against=[pa]))
    with pytest.raises(ConfigError):
        P.replace(safety={"dwell_steps": -1})


@pytest.mark.slow
def test_joint_problem_on_the_airspace_clock(monkeypatch):
    """Centralized (Eq. 18) with B departing 3 steps after A: the lazy fast path and the full
    model (the fast path without constraint generation: every separation step modelled up
    front) agree on the optimum, their plans pass the validator on the absolute clock, and the
    joint optimum is no worse than either one-by-one order."""
    late_b = dataclasses.replace(B, start_step=3)
    lazy = planner.plan_centralized([A, late_b], P)
    eager = dataclasses.replace(choices.FAST, lazy=False, lazy_joint=False)
    monkeypatch.setitem(choices.FORMULATION_OPTIONS, choices.FAST.name, eager)
    full_model = PlanChoice(formulation=choices.FAST.name)
    assert full_model.options is eager
    full = planner.plan_centralized([A, late_b], P, choice=full_model)
    assert lazy.status is full.status is SolveStatus.OPTIMAL and lazy.objective == full.objective
    for res in (lazy, full):
        assert [p.start_step for p in res.plans] == [0, 3] and check_plans(res.plans, P) == []
    pa = planner.plan_distributed(A, [], P).plans[0]
    after_a = planner.plan_distributed(late_b, [pa], P).plans[0]
    pb = planner.plan_distributed(late_b, [], P).plans[0]
    after_b = planner.plan_distributed(A, [pb], P).plans[0]
    for one_by_one in ((pa, after_a), (pb, after_b)):
        assert lazy.objective <= sum(p.arrival_step - 1 for p in one_by_one)
    # the pair builders take the later departure as ui: a swapped call is refused, not mis-modelled
    model = new_model("t")
    ua, ub = (fm.add_uav(model, r, P.vehicle, P) for r in (A, late_b))
    with pytest.raises(ConfigError, match="departs after"):
        fm.add_separation_pair(model, ua, ub, polyhedron("dodecahedron", "circumscribed"), P, choices.FAST)
    assert fm.pair_order(0, 1, [0, 3]) == (1, 0) and fm.pair_order(0, 1, [2, 2]) == (0, 1)


def test_request_window_is_checked():
    with pytest.raises(ConfigError):
        UavRequest("x", (0, 0, 0, 0, 0, 0), (1, 1, 1), start_step=5, latest_step=4)
    with pytest.raises(ConfigError):
        UavRequest("x", (0, 0, 0, 0, 0, 0), (1, 1, 1), start_step=-1)
    assert UavRequest("x", (0, 0, 0, 0, 0, 0), (1, 1, 1), start_step=3).last_departure_step == 3


# ------------------------------------------------------------------ departure slots


# (B's start, B's target, window): A flies (-20,0,0) -> (16,0,0) from step 0, scope dwell 2.
SLOT_CASES = [
    ((0, 6, 0), (0, -18, 0), (0, 19)),  # blocked from the earliest slot on
    ((14, 4, 0), (14, 18, 0), (6, 19)),  # blocked middle window
    ((10, 0, 5), (-10, 0, 18), (4, 19)),
    ((10, 0, 5), (-10, 0, 18), (5, 14)),  # no feasible slot in the window
]


@pytest.fixture(scope="module")
def obstacle_a():
    return planner.plan_distributed(UavRequest("a", (-20, 0, 0, 0, 0, 0), (16, 0, 0)), [], DWELL).plans[0]


@pytest.mark.parametrize("start,target,window", SLOT_CASES)
@pytest.mark.slow
def test_first_slot_is_the_earliest_feasible_by_brute_force(obstacle_a, start, target, window):
    req = UavRequest("b", start + (0, 0, 0), target)
    lo, hi = window
    probe = {k: planner.plan_distributed(dataclasses.replace(req, start_step=k), [obstacle_a], DWELL)
             for k in range(lo, hi + 1)}
    feasible = [k for k, r in probe.items() if r.has_plan]
    assert all(r.status in (SolveStatus.INFEASIBLE,) or r.has_plan for r in probe.values())
    got = plan_first_slot(req, [obstacle_a], DWELL, lo, hi)
    if not feasible:
        assert got.start_step is None and got.result.status is SolveStatus.INFEASIBLE
        assert got.result.message == f"no feasible slot in [{lo}, {hi}]"
        return
    assert feasible[0] > lo  # every case has a blocked earliest slot
    assert got.start_step == feasible[0] and got.delay_steps == feasible[0] - lo
    plan = got.result.plans[0]
    assert plan.start_step == feasible[0]
    assert plan.arrival_step == probe[feasible[0]].plans[0].arrival_step
    assert [k for k, _ in got.tried] == list(range(lo, feasible[0] + 1))
    assert check_plans([plan], DWELL, against=[obstacle_a]) == []


def test_slot_search_stops_once_alone_in_the_air():
    """Past every committed plan's presence all slots are one problem: an unreachable target is
    refused after that slot, not after probing the whole window."""
    short = DWELL.replace(planning={"horizon_steps": 10})
    obstacle = planner.plan_distributed(UavRequest("a", (-5, 0, 0, 0, 0, 0), (5, 0, 0)), [], short).plans[0]
    far = UavRequest("z", (-20, -20, -20, 0, 0, 0), (20, 20, 20))  # not reachable within T = 10
    assert planner.free_arrival(far, short.vehicle, short)[0] > 10
    got = plan_first_slot(far, [obstacle], short, 0, 500)
    assert got.start_step is None and got.result.message == "no feasible slot in [0, 500]"
    assert got.tried[-1][0] == obstacle.arrival_step + 2 + 1 < 500


@pytest.mark.parametrize("params,stop", [(P, SolveStatus.WORK_LIMIT), (WALL, SolveStatus.TIME_LIMIT)])
def test_a_slot_search_with_undecided_slots_ends_with_its_budgets_stop(obstacle_a, params, stop):
    """A slot whose solve stopped undecided makes the window's answer the budget's own stop (a
    work limit under the work budget, a time limit under seconds), without a fallback plan."""
    from atm4d.common.types import SolveResult

    def undecided(req, committed, params, limit=None, **kw):
        return SolveResult.no_plan(stop)

    req = UavRequest("b", (14, 4, 0, 0, 0, 0), (14, 18, 0))
    got = plan_first_slot(req, [obstacle_a], params, 3, 5, solve_one=undecided)
    assert got.start_step is None and got.result.status is stop
    assert got.result.message == "no feasible slot in [3, 5] (3 slot(s) undecided)"


def test_plan_request_uses_the_window_only_when_given(obstacle_a):
    req = UavRequest("b", (14, 4, 0, 0, 0, 0), (14, 18, 0), start_step=6)
    assert plan_request(req, [obstacle_a], DWELL).status is SolveStatus.INFEASIBLE
    res = plan_request(dataclasses.replace(req, latest_step=19), [obstacle_a], DWELL)
    assert res.has_plan and res.plans[0].start_step > 6
    with pytest.raises(ConfigError):
        plan_first_slot(req, [], DWELL, 5, 4)


@pytest.mark.slow
def test_first_slot_against_brute_force_on_random_instances(obstacle_a):
    """12 seeded instances (B near A's lane, an 11-slot window each): the slot search returns
    exactly the first slot the brute-force probe finds feasible (or refuses when none is), and
    feasibility need not be monotone in the slot (which is why every slot is probed in order)."""
    rng = np.random.default_rng(13)
    blocked = non_monotone = 0
    for i in range(12):
        x = rng.uniform(-14, 18)
        y, z = rng.uniform(-7, 7, 2)
        req = UavRequest(f"b{i}", (x, y, z, 0, 0, 0), tuple(rng.uniform(-18, 18, 3)))
        lo = int(rng.integers(0, 8))
        hi = lo + 10
        ok = [planner.plan_distributed(dataclasses.replace(req, start_step=k), [obstacle_a], DWELL).has_plan
              for k in range(lo, hi + 1)]
        got = plan_first_slot(req, [obstacle_a], DWELL, lo, hi)
        first = next((lo + j for j, f in enumerate(ok) if f), None)
        assert got.start_step == first, (i, ok)
        if first is not None:
            assert check_plans(got.result.plans, DWELL, against=[obstacle_a]) == []
            blocked += first > lo
            non_monotone += not all(ok[first - lo:])
    assert blocked >= 3 and non_monotone >= 1  # the family exercises what it claims to


def test_validate_run_checks_the_departure_window():
    from atm4d.common.types import RunResult, UavOutcome
    from atm4d.common.validator import validate_run

    plan = dataclasses.replace(_free(B), start_step=4)
    inside = dataclasses.replace(B, start_step=2, latest_step=6)
    run = RunResult(P, "distributed", ("b",), (UavOutcome(inside, True, plan),))
    assert validate_run(run) == []
    outside = dataclasses.replace(B, start_step=5, latest_step=9)
    bad = dataclasses.replace(run, outcomes=(UavOutcome(outside, True, plan),))
    assert [v.kind for v in validate_run(bad)] == ["request"]


def test_plan_file_keeps_the_clock_and_batch_files_unchanged():
    from atm4d.common.errors import PlanFormatError
    from atm4d.common.outputs.planfile import run_from_dict, run_to_dict
    from atm4d.common.types import RunResult, UavOutcome

    pa = _free(A)
    batch = RunResult(P, "distributed", ("a",), (UavOutcome(A, True, pa),))
    d = run_to_dict(batch)
    assert not {"start_step", "earliest_step", "latest_step"} & set(d["uavs"][0])  # additive
    late = dataclasses.replace(pa, start_step=7)
    req = dataclasses.replace(A, start_step=3, latest_step=9)
    run = dataclasses.replace(batch, outcomes=(UavOutcome(req, True, late),))
    d = run_to_dict(run)
    assert (d["uavs"][0]["earliest_step"], d["uavs"][0]["latest_step"], d["uavs"][0]["start_step"]) == (3, 9, 7)
    back = run_from_dict(d)
    assert back.outcomes[0].plan.start_step == 7 and back.outcomes[0].request == req
    for key, value in (("start_step", -1), ("latest_step", 2), ("earliest_step", "x")):
        broken = run_to_dict(run)
        broken["uavs"][0][key] = value
        with pytest.raises(PlanFormatError):
            run_from_dict(broken)


def test_scenario_windows_and_their_refusals(tmp_path):
    from atm4d.common.planning.run import run_scenario
    from atm4d.scenarios.loader import load_scenario

    base = ('[airspace]\nedge_m = 40.0\n[[uav]]\nid = "a"\nstart = [-20, 0, 0]\ntarget = [20, 0, 0]\n'
            '[[uav]]\nid = "b"\nstart = [0, -20, 0]\ntarget = [0, 20, 0]\n')
    path = tmp_path / "s.toml"
    path.write_text(base + "earliest_step = 2\nlatest_step = 12\n")
    sc = load_scenario(str(path))
    assert (sc.requests[1].start_step, sc.requests[1].latest_step) == (2, 12)
    assert (sc.requests[0].start_step, sc.requests[0].latest_step) == (0, None)
    with pytest.raises(ConfigError, match="need mode distributed"):
        run_scenario(sc.requests, sc.params, mode="centralized")
    for bad in ("earliest_step = 4\nlatest_step = 3\n", "earliest_step = -1\n", "latest_step = 1.5\n"):
        path.write_text(base + bad)
        with pytest.raises(ConfigError):
            load_scenario(str(path))


def test_a_planned_uav_stops_constraining_dwell_steps_after_its_own_arrival():
    """C departs from next to B's target at step k. Under 'dwell' (2 steps) B, arriving at 14
    at the earliest, has left by 17: its obstacle-free plan is accepted; at k = 15 it has not
    (refused: the presence binaries b_{t-1-dwell} of the model). Under the paper's 'horizon'
    scope B holds its target to T = 20, so even k = 17 is refused."""
    for k, scope, ok in ((17, DWELL, True), (15, DWELL, False), (17, P, False)):
        c = planner.plan_distributed(UavRequest("c", (2, 19, 0, 0, 0, 0), (-15, 0, 10), start_step=k), [],
                                     DWELL).plans[0]
        res = planner.plan_distributed(B, [c], scope)
        assert res.has_plan is ok, (k, scope.safety.scope)
        if ok:
            assert res.plans[0].arrival_step == _free(B).arrival_step
            assert check_plans(res.plans, scope, against=[c]) == []
            assert _sep(check_plans(res.plans, P, against=[c]))  # the same plans under 'horizon'


def test_slot_search_keeps_to_its_budget():
    """An NM turn has a deadline: with a budget the search stops in time and says which slots
    it did not probe (a time limit, not a proof that none is feasible)."""
    import time

    from atm4d.common.types import SolveResult

    calls = []

    def slow_refusal(req, committed, params, **kw):
        calls.append((req.start_step, kw.get("limit")))
        time.sleep(0.1)
        return SolveResult(SolveStatus.INFEASIBLE)

    obstacle = dataclasses.replace(_free(A), start_step=0)
    P = WALL  # a turn's budget in seconds of the wall clock
    got = plan_first_slot(B, [obstacle], P, 0, 15, solve_one=slow_refusal, budget_s=0.35, fallback=False)
    assert got.start_step is None and got.result.status is SolveStatus.TIME_LIMIT
    assert 2 <= len(calls) <= 5 and f"slots {len(calls)}..15 not probed" in got.result.message
    assert all(limit <= 0.35 for _, limit in calls)  # each solve got at most what was left
    # a request without a window is one solve, and it too ends by the turn's budget when that
    # is shorter than the parameters' limit (and keeps the parameters' limit otherwise)
    calls.clear()
    plan_request(B, [obstacle], P, solve_one=slow_refusal, budget_s=0.35)
    plan_request(B, [obstacle], P, solve_one=slow_refusal, budget_s=10 * P.planning.time_limit_s)
    plan_request(B, [obstacle], P, solve_one=slow_refusal)
    assert [limit for _, limit in calls] == [0.35, None, None]


def _clear_slots(req, obstacle, lo, hi, params=P):
    """Brute force: the slots at which ``req``'s obstacle-free optimum, departing then, passes the
    independent validator against ``obstacle`` (exact spheres)."""
    plan = _free(req, params)
    return [k for k in range(lo, hi + 1)
            if check_plans([dataclasses.replace(plan, start_step=k)], params, against=[obstacle]) == []]


def test_a_budgeted_search_that_decides_no_slot_answers_with_the_first_clear_one():
    """Anytime: when a turn's budget ends before any slot is decided, the
    answer is the first slot at which the obstacle-free optimum keeps clear -- a safe plan,
    the budget's stop with that plan (the earlier slots are undecided), never nothing when such a slot exists."""
    import time

    from atm4d.common.types import SolveResult

    def undecided(req, committed, params, **kw):
        time.sleep(min(0.05, kw.get("time_limit_s") or 0.05))
        return SolveResult(SolveStatus.TIME_LIMIT)

    obstacle = dataclasses.replace(_free(A, DWELL), start_step=0)  # A lands: B may cross later
    clear = _clear_slots(B, obstacle, 0, 15, DWELL)
    assert clear and clear[0] > 0  # B's lone optimum crosses A's lane at slot 0, not later
    got = plan_first_slot(B, [obstacle], DWELL, 0, 15, solve_one=undecided, budget_s=0.2)
    # (DWELL's budget is work: the search's own stop is a work limit, whatever its probes said)
    assert got.fallback and got.result.status is SolveStatus.WORK_LIMIT and got.result.has_plan
    assert clear[0] <= got.start_step <= clear[-1]  # the dodecahedron's check is stricter than the sphere's
    plan = got.result.plans[0]
    assert plan.start_step == got.start_step and plan.arrival_step == _free(B, DWELL).arrival_step
    assert check_plans([plan], DWELL, against=[obstacle]) == []
    assert "undecided" in got.result.message and got.tried[-1] == (got.start_step, SolveStatus.WORK_LIMIT)
    # the first such slot: one step earlier the lone optimum enters the dodecahedron about A
    assert free_slot(B, [obstacle], DWELL, 0, got.start_step - 1) is None
    # exactly the earliest feasible slot (OPTIMAL) when every slot before it was refuted
    first = got.start_step

    def refuted_then_stuck(req, committed, params, **kw):
        if req.start_step < first:
            return SolveResult(SolveStatus.INFEASIBLE)
        time.sleep(0.3)
        return SolveResult(SolveStatus.TIME_LIMIT)

    got = plan_first_slot(B, [obstacle], DWELL, 0, 15, solve_one=refuted_then_stuck, budget_s=0.2)
    assert got.start_step == first and got.result.status is SolveStatus.OPTIMAL
    # a slot the clock has (nearly) reached is never the answer; nor is a window without a clear slot
    got = plan_first_slot(B, [obstacle], DWELL, 0, 15, solve_one=undecided, budget_s=0.2, not_before=lambda: first + 3)
    assert got.start_step == first + 3 and got.fallback
    got = plan_first_slot(B, [obstacle], DWELL, 0, first - 1, solve_one=undecided, budget_s=0.2)
    assert got.start_step is None and got.result.status is SolveStatus.WORK_LIMIT and not got.fallback
    # without a budget (a batch run) or for the bound variant (its plans are not safe): no fallback
    assert free_slot(B, [obstacle], DWELL, 0, 15, choice=PlanChoice("bound")) is None
    got = plan_first_slot(B, [obstacle], DWELL, 0, 15, solve_one=undecided)
    assert got.start_step is None and not got.fallback


@pytest.mark.slow
def test_improve_share_probes_the_slots_before_the_fallback_downwards():
    """benchmarks.planner --improve-share: part of the budget is kept back; when the probes in
    increasing order decide nothing, the slots just before the fallback's are probed downwards
    while each has a plan, and the lowest one is the answer (TIME_LIMIT with its plan, safe)."""
    import time

    from atm4d.common.types import SolveResult

    obstacle = dataclasses.replace(_free(A, DWELL), start_step=0)
    fallback = free_slot(B, [obstacle], DWELL, 0, 15)[0]
    assert fallback >= 10  # B's lone optimum is clear of A only late (test_a_budgeted_search_...)
    low = fallback - 3
    calls = []

    def hard_early(req, committed, params, **kw):
        calls.append(req.start_step)
        if req.start_step == 0:
            time.sleep(kw["limit"])  # the forward probe uses all it is given
        if req.start_step < low:
            return SolveResult(SolveStatus.TIME_LIMIT)
        return planner.plan_distributed(req, committed, params, **kw)

    wall = DWELL.replace(planning={"budget": "time"})  # the budget in seconds of the wall clock
    got = plan_first_slot(B, [obstacle], wall, 0, 15, solve_one=hard_early, budget_s=6.0, improve_share=0.8)
    assert calls == [0, *range(fallback - 1, low - 2, -1)]  # down to the first slot without a plan
    assert got.start_step == low and got.fallback and got.result.status is SolveStatus.TIME_LIMIT
    plan = got.result.plans[0]
    assert plan.start_step == low and check_plans([plan], DWELL, against=[obstacle]) == []
    assert [s for s, _ in got.tried] == [0, fallback, *range(fallback - 1, low - 2, -1)]


@pytest.mark.slow
def test_probe_cap_leaves_a_hard_slot_undecided_and_takes_the_next_decided_one():
    """benchmarks.planner --probe-cap: a slot's solve gets at most the cap; one that stops on it is undecided (the
    answer is the earliest *decided* slot, and not a proven earliest), the next slot gets the
    rest of the budget."""
    from atm4d.common.types import SolveResult

    calls = []

    def hard_first(req, committed, params, **kw):
        calls.append((req.start_step, kw.get("limit")))
        if req.start_step < 2:  # as SCIP on a hard slot: it would need more than any cap
            return SolveResult(SolveStatus.TIME_LIMIT)
        return planner.plan_distributed(req, committed, params)  # an easy slot: decided within the cap

    obstacle = dataclasses.replace(_free(A), start_step=0)
    P = WALL  # the cap in seconds of the wall clock
    got = plan_first_slot(B, [obstacle], P, 0, 15, solve_one=hard_first, budget_s=30.0, probe_cap_s=0.25)
    assert got.start_step == 2 and got.result.has_plan
    assert [(s, st) for s, st in got.tried] == [(0, SolveStatus.TIME_LIMIT), (1, SolveStatus.TIME_LIMIT),
                                                 (2, got.result.status)]
    assert all(limit <= 0.25 for _, limit in calls)
    assert check_plans([dataclasses.replace(got.result.plans[0], start_step=2)], P, against=[obstacle]) == []
    # without the cap the first probe may take the whole budget
    calls.clear()
    plan_first_slot(B, [obstacle], P, 0, 15, solve_one=hard_first, budget_s=30.0)
    assert calls[0][1] > 0.25


def test_a_pad_shared_at_other_departures_is_a_scenario():
    """Two UAVs from one pad: refused when they depart together, planned when the second
    waits for a slot (it departs once the first is clear of the pad)."""
    from atm4d.common.planning.run import run_scenario
    from atm4d.scenarios.loader import scenario_from_dict

    def scenario(extra):
        return scenario_from_dict({"airspace": {"edge_m": 40.0}, "uav": [
            {"id": "a", "start": [0, -20, 0], "target": [0, 20, 0]},
            {"id": "b", "start": [0, -20, 0], "target": [15, 15, 0], **extra}]}, default_name="pad")

    with pytest.raises(ConfigError, match="within d_min"):
        scenario({})
    sc = scenario({"latest_step": 10})
    run = run_scenario(sc.requests, sc.params)
    b = run.outcomes[1]
    assert b.admitted and b.plan.start_step > 0
    assert check_plans([b.plan], sc.params, against=[run.outcomes[0].plan]) == []


def test_the_obstacle_free_optimum_is_one_cache_entry_for_every_slot_and_window():
    """The lone UAV's optimum does not depend on the departure: a request with another start
    step or a departure window finds the entry of the plain request (an agent's solve before
    its turn serves the turn's), and gets the plan on its own clock."""
    planner.free_arrival.cache_clear()
    step, plan = planner.free_arrival(A, P.vehicle, P)
    later = dataclasses.replace(A, start_step=5, latest_step=9)
    step_l, plan_l = planner.free_arrival(later, P.vehicle, P)
    info = planner.free_arrival.cache_info()
    assert (step_l, plan_l.start_step, plan.start_step) == (step, 5, 0)
    assert np.array_equal(plan_l.controls_n, plan.controls_n)
    assert info.misses == 2 and info.hits == 1  # `later` itself and the shared entry, found once
