"""The exact-sphere Optimum between the polyhedra (common/planning/sandwich.py, nlp.py).

* The sandwich's logic with stand-in solvers: every branch (relaxation infeasible, relaxed plan
  clear, NLP at the bound, NLP above it with the step below refuted, a plan found below, the
  restriction infeasible too and a plan by the horizon's end, time running out) returns a proof, a gap or nothing -- and only ever a plan that passed the
  validator stand-in.
* On real instances of the Table-2 workload at ``sigma_x0.2`` (where the exact sphere admits
  more UAVs than the dodecahedron): the sandwich proves the same optimal arrival as SCIP's
  global solve of the exact model, and every plan passes the independent validator with exact
  spheres on the airspace clock.
* The local NLP alone: its candidate is re-checked by the validator, and a plan through a
  committed UAV's sphere is never found.
* A deadline: a call given a fraction of a second returns by it (plus SCIP's overshoot).
* The screens of the realtime formulation: a target cube held by a committed region at the
  horizon end is refuted without a solve, and the realtime Dodecahedron answers as the fast path.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from atm4d.common import choices
from atm4d.common.choices import PlanChoice
from atm4d.common.planning import formulation as fm
from atm4d.common.planning import planner, sandwich
from atm4d.common.planning.bounds import prepare_turn
from atm4d.common.planning.clearance import target_blocked
from atm4d.common.planning.plans import plan_of
from atm4d.common.planning.motion import min_distance_m
from atm4d.common.planning.nlp import sphere_plan_nlp, sphere_rows
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.planning.polyhedra import polyhedron
from atm4d.common.planning.tracking import tracking_model
from atm4d.common.types import SolveResult, SolveStatus
from atm4d.common.validator import check_plans
from atm4d.reproduce.readings import parse_reading
from atm4d.scenarios.loader import load_scenario
from atm4d.scenarios.overrides import apply_overrides
from atm4d.common.budget import Budget

# --------------------------------------------------------------------------- stand-in solvers


def _plan(arrival: int, tag: str = "") -> SimpleNamespace:
    return SimpleNamespace(arrival_step=arrival, controls_n=np.ones((20, 3)), tag=tag)


def _res(status: SolveStatus, plan=None, message: str = "") -> SolveResult:
    return SolveResult(status, plans=(plan,) if plan is not None else (), message=message)


class Stand:
    """Stand-in solvers: ``relaxed`` gives the bound plan, ``safe`` the restriction's, the
    exact feasibility answers are looked up by arrival, ``bad`` are the tags the validator
    stand-in refuses, ``nlp`` maps an arrival to the tag of the plan the NLP returns from the
    relaxed plan, ``rest_nlp`` the same from rest (forces all zero)."""

    def __init__(self, relaxed, safe=None, feasible=None, bad=(), nlp=None, rest_nlp=None):
        self.relaxed, self.safe, self.feasible = relaxed, safe, feasible or {}
        self.bad, self.nlp, self.rest_nlp, self.calls = set(bad), nlp or {}, rest_nlp or {}, []

    def solvers(self) -> sandwich.Solvers:
        return sandwich.Solvers(
            relaxed=lambda s: self.relaxed,
            restricted=lambda s: (self.calls.append("restricted"), self.safe)[1],
            feasible_at=lambda k, s: (self.calls.append(("feasible_at", k)), self.feasible.get(
                k, _res(SolveStatus.TIME_LIMIT)))[1],
            plan_of=lambda u: self._last_candidate,
            violations=lambda p: ["inside a sphere"] if p.tag in self.bad else [],
        )

    def fake_nlp(self, request, vehicle, committed, params, arrival, guess, budget, limit, **kw):
        rest = not np.any(guess)
        self.calls.append(("nlp from rest" if rest else "nlp", arrival))
        tag = (self.rest_nlp if rest else self.nlp).get(arrival)
        if tag is None:
            self._last_candidate = self._relaxed_candidate
            return None
        self._last_candidate = _plan(arrival, tag)
        return np.zeros((20, 3))


def _run(stand: Stand, monkeypatch, time_limit_s: float = 10.0, unproven_nlp: bool = False):
    stand._relaxed_candidate = _plan(stand.relaxed.plans[0].arrival_step, "relaxed") \
        if stand.relaxed.has_plan else None
    stand._last_candidate = stand._relaxed_candidate
    monkeypatch.setattr(sandwich, "sphere_plan_nlp", stand.fake_nlp)
    params = SimpleNamespace(planning=SimpleNamespace(horizon_steps=20))
    return sandwich.plan_optimum(None, None, [], params, stand.solvers(),
                                 Budget.seconds(time_limit_s), time_limit_s,
                                 sep_margin_m=1e-4, target_margin_m=1e-5, unproven_nlp=unproven_nlp)


def test_an_infeasible_relaxation_proves_the_exact_problem_infeasible(monkeypatch):
    res = _run(Stand(_res(SolveStatus.INFEASIBLE, message="presolve")), monkeypatch)
    assert res.status is SolveStatus.INFEASIBLE and res.plans == ()


def test_an_unproven_relaxation_still_gives_the_safe_plan_if_there_is_one(monkeypatch):
    stand = Stand(_res(SolveStatus.TIME_LIMIT), safe=_res(SolveStatus.OPTIMAL, _plan(14, "safe")))
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans[0].tag == "safe"
    assert res.dual_bound == 0 and res.gap == 1.0  # no lower bound was proven
    stand = Stand(_res(SolveStatus.TIME_LIMIT), safe=_res(SolveStatus.TIME_LIMIT))
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans == ()


def _unproven(plan=None, dual: float = float("nan")) -> SolveResult:
    """A relaxation stopped on its time limit, with its incumbent and dual bound if it had one."""
    if plan is None:
        return SolveResult(SolveStatus.TIME_LIMIT)
    return SolveResult(SolveStatus.TIME_LIMIT, objective=plan.arrival_step - 1.0, dual_bound=dual, plans=(plan,))


def test_an_unproven_relaxation_gets_a_plan_from_the_nlp_at_the_horizon_end_first(monkeypatch):
    # after an unproven relaxation the time is short: the restriction rarely finds a plan in it,
    # the NLP at the horizon's end from the relaxation's incumbent usually does
    stand = Stand(_unproven(_plan(15), dual=12.0), safe=_res(SolveStatus.TIME_LIMIT), nlp={20: "nlp20", 15: "nlp15"})
    res = _run(stand, monkeypatch, unproven_nlp=True)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans[0].tag == "nlp15"
    assert res.objective == 14 and res.dual_bound == 12 and res.gap == pytest.approx(2 / 14)
    assert stand.calls == [("nlp", 20), ("nlp", 15), "restricted"]
    # the restriction, given the rest of the time, replaces the NLP's plan only by a better one
    stand = Stand(_unproven(_plan(15), dual=12.0), safe=_res(SolveStatus.OPTIMAL, _plan(14, "safe")), nlp={20: "nlp20"})
    res = _run(stand, monkeypatch, unproven_nlp=True)
    assert res.plans[0].tag == "safe" and res.objective == 13
    assert stand.calls == [("nlp", 20), ("nlp", 15), "restricted"]
    # a plan at the relaxation's dual bound is proven optimal: nothing more is asked
    stand = Stand(_unproven(_plan(15), dual=14.0), nlp={20: "nlp20", 15: "nlp15"})
    res = _run(stand, monkeypatch, unproven_nlp=True)
    assert res.status is SolveStatus.OPTIMAL and res.plans[0].tag == "nlp15" and res.gap == 0.0
    assert stand.calls == [("nlp", 20), ("nlp", 15)]


def test_an_unproven_relaxation_without_an_incumbent_starts_the_nlp_from_rest(monkeypatch):
    stand = Stand(_unproven(), safe=_res(SolveStatus.TIME_LIMIT), rest_nlp={20: "rest20"})
    res = _run(stand, monkeypatch, unproven_nlp=True)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans[0].tag == "rest20"
    assert res.dual_bound == 0 and res.gap == 1.0  # no lower bound was proven
    assert stand.calls == [("nlp from rest", 20), "restricted"]
    # the validator refuses the NLP's plan: no plan rather than an unchecked one
    stand = Stand(_unproven(), safe=_res(SolveStatus.TIME_LIMIT), rest_nlp={20: "rest20"}, bad={"rest20"})
    res = _run(stand, monkeypatch, unproven_nlp=True)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans == ()
    # without the option the restriction alone is asked
    stand = Stand(_unproven(), safe=_res(SolveStatus.TIME_LIMIT), rest_nlp={20: "rest20"})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.TIME_LIMIT and stand.calls == ["restricted"]


def test_a_relaxed_plan_that_keeps_clear_is_the_optimum(monkeypatch):
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)))
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.OPTIMAL and res.plans[0].tag == "relaxed" and res.objective == 10
    assert stand.calls == []  # no NLP, no restriction, no SCIP


def test_an_nlp_plan_at_the_bound_is_the_optimum_only_if_validated(monkeypatch):
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)), bad={"relaxed"}, nlp={11: "nlp11"})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.OPTIMAL and res.plans[0].tag == "nlp11"
    # the same candidate refused by the validator is never returned
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)), safe=_res(SolveStatus.OPTIMAL, _plan(13, "safe")),
                  bad={"relaxed", "nlp11"}, nlp={11: "nlp11"},
                  feasible={12: _res(SolveStatus.INFEASIBLE)})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.OPTIMAL and res.plans[0].tag == "safe"
    assert ("feasible_at", 12) in stand.calls and "restricted" in stand.calls


def test_an_nlp_plan_above_the_bound_is_optimal_once_the_step_below_is_refuted(monkeypatch):
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)), bad={"relaxed"}, nlp={12: "nlp12"},
                  feasible={11: _res(SolveStatus.INFEASIBLE)})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.OPTIMAL and res.plans[0].tag == "nlp12" and res.objective == 11
    assert stand.calls == [("nlp", 11), ("nlp", 12), ("feasible_at", 11)]  # no restriction needed


def test_a_plan_found_below_replaces_the_incumbent(monkeypatch):
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(10)), bad={"relaxed"}, nlp={12: "nlp12"},
                  feasible={11: _res(SolveStatus.OPTIMAL, _plan(11, "scip11")), 10: _res(SolveStatus.INFEASIBLE)})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.OPTIMAL and res.plans[0].tag == "scip11"


def test_when_the_restriction_is_infeasible_too_a_plan_by_the_horizon_end_starts_the_descent(monkeypatch):
    # the dodecahedron's extra volume can leave no plan where the sphere has one: the NLP at
    # the last step gives one
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)), safe=_res(SolveStatus.INFEASIBLE), bad={"relaxed"},
                  nlp={20: "nlp20"}, feasible={19: _res(SolveStatus.OPTIMAL, _plan(15, "scip15")),
                                               14: _res(SolveStatus.INFEASIBLE)})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.OPTIMAL and res.plans[0].tag == "scip15" and res.objective == 14
    assert stand.calls[:5] == [("nlp", 11), ("nlp", 12), ("nlp", 13), "restricted", ("nlp", 20)]
    assert stand.calls[5:] == [("feasible_at", 19), ("feasible_at", 14)]


def test_without_any_local_plan_scip_decides_the_last_arrival(monkeypatch):
    # its infeasibility there is a proof for every arrival (monotone under 'stay')
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)), safe=_res(SolveStatus.INFEASIBLE), bad={"relaxed"},
                  feasible={20: _res(SolveStatus.INFEASIBLE)})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.INFEASIBLE and res.plans == ()
    assert stand.calls[-3:] == [("nlp", 20), ("nlp from rest", 20), ("feasible_at", 20)]
    # a plan there is an incumbent like any other; unrefuted steps below leave a gap
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)), safe=_res(SolveStatus.INFEASIBLE), bad={"relaxed"},
                  feasible={20: _res(SolveStatus.OPTIMAL, _plan(18, "scip18"))})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans[0].tag == "scip18" and res.dual_bound == 10
    # and a plan the validator refuses is never the incumbent
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)), safe=_res(SolveStatus.INFEASIBLE),
                  bad={"relaxed", "nlp20"}, nlp={20: "nlp20"})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans == ()


def test_at_the_horizon_end_the_nlp_starts_from_rest_when_the_relaxed_plan_leads_nowhere(monkeypatch):
    # where SCIP's model at the last step finds no plan in the time left, the turn would end
    # without one
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)), safe=_res(SolveStatus.TIME_LIMIT), bad={"relaxed"},
                  rest_nlp={20: "rest20"}, feasible={19: _res(SolveStatus.INFEASIBLE)})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.OPTIMAL and res.plans[0].tag == "rest20" and res.objective == 19
    assert stand.calls == [("nlp", 11), ("nlp", 12), ("nlp", 13), "restricted", ("nlp", 20),
                           ("nlp from rest", 20), ("feasible_at", 19)]  # SCIP never searched at 20
    # a plan from rest is validated like any other
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(11)), safe=_res(SolveStatus.TIME_LIMIT),
                  bad={"relaxed", "rest20"}, rest_nlp={20: "rest20"})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans == ()


def test_when_time_runs_out_the_validated_plan_comes_with_its_gap(monkeypatch):
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(10)), bad={"relaxed"}, nlp={12: "nlp12"})  # SCIP: time limit
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans[0].tag == "nlp12"
    assert res.objective == 11 and res.dual_bound == 9 and res.gap == pytest.approx(2 / 11)
    # nothing validated and no restriction: no plan at all rather than an unchecked one
    stand = Stand(_res(SolveStatus.OPTIMAL, _plan(10)), safe=_res(SolveStatus.TIME_LIMIT),
                  bad={"relaxed", "nlp10"}, nlp={10: "nlp10"})
    res = _run(stand, monkeypatch)
    assert res.status is SolveStatus.TIME_LIMIT and res.plans == ()


# --------------------------------------------------------------------------- real instances


def _committed(seed: int, upto: str, params):
    """The plans of the UAVs before ``upto`` in seed ``seed``'s order (exact-sphere Optimum)."""
    sc = load_scenario("paper_6_1", seed=seed)
    committed = []
    for req in sc.requests:
        if req.uav_id == upto:
            return req, committed
        res = plan_distributed(req, committed, params, choice=PlanChoice("optimum", formulation="realtime"))
        assert res.status is SolveStatus.OPTIMAL, res.message
        committed.append(res.plans[0])
    raise AssertionError(upto)


def _sigma_params(seed: int = 0, time_limit_s: float = 60.0):
    sc = load_scenario("paper_6_1", seed=seed)
    params = apply_overrides(sc.params, parse_reading("sigma_x0.2", sc.params.vehicle))
    return params.replace(planning={"time_limit_s": time_limit_s})


@pytest.mark.parametrize("seed, uav, branch", [(0, "uav4", "exact sphere infeasible at arrival 12"),
                                               (1, "uav5", "local NLP at the relaxation's arrival"),
                                               (0, "uav5", "the relaxation's plan keeps clear of the exact spheres")])
@pytest.mark.slow
def test_the_sandwich_proves_the_global_solve_s_optimum(seed, uav, branch):
    """seed 0 uav4: a plan above the relaxation's bound, the step below refuted by SCIP; seed 1
    uav5: the NLP's plan at the bound; seed 0 uav5: the relaxation's own plan (its face probe's,
    since the probe exists) keeps clear of the exact spheres. Which of the relaxation's equal
    optima SCIP returns decides the branch of the last two (with the directional supports in the
    relaxation's rows the two swapped: optima 10 and 14 either way); the arrival and objective
    are the global solve's either way, and each branch also has its fake-solver test above."""
    params = _sigma_params(seed)
    req, committed = _committed(seed, uav, params)
    fast = plan_distributed(req, committed, params, choice=PlanChoice("optimum", formulation="fast"))
    ours = plan_distributed(req, committed, params, choice=PlanChoice("optimum", formulation="realtime"))
    assert fast.status is SolveStatus.OPTIMAL and ours.status is SolveStatus.OPTIMAL, (fast.message, ours.message)
    assert ours.message.startswith(branch), ours.message
    assert ours.plans[0].arrival_step == fast.plans[0].arrival_step
    assert ours.objective == fast.objective
    assert check_plans(list(ours.plans), params, against=committed) == []
    bound = plan_distributed(req, committed, params, choice=PlanChoice("bound"))
    assert bound.plans[0].arrival_step <= ours.plans[0].arrival_step


@pytest.mark.slow
def test_the_exact_sphere_proof_takes_its_formulation_s_scip_settings(monkeypatch):
    """seed 0 uav4 is refuted at arrival 12 by SCIP's exact-sphere model: under ``realtime`` that
    model gets ``sphere_settings`` (the nonlinear handler's cuts strengthened by efficacy);
    without them the same model is refuted too (the setting changes cuts, not the feasible set)."""
    params = _sigma_params(0)
    req, committed = _committed(0, "uav4", params)
    seen = []
    real_solve = planner.solve

    def spy(model, *args, **kwargs):
        raw = real_solve(model, *args, **kwargs)
        if "-arrive-" in model.getProbName():
            seen.append((model.getProbName(), (kwargs.get("settings") or {}).get("constraints/nonlinear/strongcutefficacy"),
                         raw.status))
        return raw

    monkeypatch.setattr(planner, "solve", spy)
    assert dict(choices.REALTIME.sphere_settings) == {"constraints/nonlinear/strongcutefficacy": True}
    for options, expected in ((choices.REALTIME, True), (dataclasses.replace(choices.REALTIME, sphere_settings=()), None)):
        monkeypatch.setitem(choices.FORMULATION_OPTIONS, "realtime", options)
        seen.clear()
        res = plan_distributed(req, committed, params, choice=PlanChoice("optimum", formulation="realtime"))
        assert res.status is SolveStatus.OPTIMAL and res.plans[0].arrival_step == 13, res.message
        assert seen == [("uav4-arrive-12", expected, SolveStatus.INFEASIBLE)], seen
    assert choices.FAST.sphere_settings == ()


@pytest.mark.slow
def test_the_nlp_keeps_clear_of_the_spheres_or_returns_nothing():
    params = _sigma_params(0)
    req, committed = _committed(0, "uav5", params)
    bound = plan_distributed(req, committed, params, choice=PlanChoice("bound"))
    a = bound.plans[0].arrival_step
    rows = sphere_rows(req, params.vehicle, committed, params, a)
    assert rows  # the committed UAVs are in the air with it
    forces = sphere_plan_nlp(req, params.vehicle, committed, params, a, bound.plans[0].controls_n,
                             Budget.seconds(5.0), 5.0, sep_margin_m=fm.SEP_MARGIN_M, target_margin_m=fm.TARGET_MARGIN_M)
    assert forces is not None
    plan = plan_of(req, params.vehicle, forces, params)
    assert plan.arrival_step <= a and check_plans([plan], params, against=committed) == []
    for t, centre, dist in rows:
        assert np.linalg.norm(plan.positions_m[t] - centre) >= dist
    # a target inside a committed UAV's sphere for ever: the NLP finds nothing
    blocker = committed[0]
    trapped = type(req)(req.uav_id, req.start_state, tuple(blocker.positions_m[-1]))
    got = sphere_plan_nlp(trapped, params.vehicle, [blocker], params, params.planning.horizon_steps,
                          bound.plans[0].controls_n, Budget.seconds(2.0), 2.0, sep_margin_m=fm.SEP_MARGIN_M,
                          target_margin_m=fm.TARGET_MARGIN_M)
    assert got is None


@pytest.mark.slow
def test_the_nlp_holds_the_force_rate_and_speed_limits_from_the_previous_force():
    """seed 1 uav5 under first_control='rate_from_previous', started from a guess whose first force
    is 1.5 rate limits away from the previous one: the NLP's plan must move it within the limit."""
    params = _sigma_params(1)
    req, committed = _committed(1, "uav5", params)
    free = plan_distributed(req, committed, params, choice=PlanChoice("bound"))
    a, guess = free.plans[0].arrival_step, np.asarray(free.plans[0].controls_n)
    track = tracking_model(params.vehicle, params)
    u_max, du_max = track.nominal_u_max_n(params.vehicle), track.nominal_du_max_n(params.vehicle)
    prev = guess[0] + np.array([1.5 * du_max, 0.0, 0.0])
    req = dataclasses.replace(req, prev_control_n=tuple(prev))
    params = params.replace(planning={"first_control": "rate_from_previous"})
    forces = sphere_plan_nlp(req, params.vehicle, committed, params, a, guess, Budget.seconds(5.0), 5.0,
                             sep_margin_m=fm.SEP_MARGIN_M, target_margin_m=fm.TARGET_MARGIN_M)
    assert forces is not None
    steps = np.diff(np.vstack([prev, forces]), axis=0)
    assert np.linalg.norm(steps, axis=1).max() <= du_max and np.linalg.norm(forces, axis=1).max() <= u_max
    plan = plan_of(req, params.vehicle, forces, params)
    assert np.linalg.norm(plan.mean_states[:, 3:], axis=1).max() <= params.vehicle.v_max_m_s
    assert plan.arrival_step <= a and check_plans([plan], params, against=committed) == []


def test_a_deadline_is_handed_to_every_solve_and_whatever_comes_back_is_validated(monkeypatch):
    """Under the time budget, once the turn is prepared (what depends on the request alone, which
    an agent solves before its turn and which does not depend on the call's limit), every SCIP
    solve and every IPOPT run of the call gets a wall-clock limit within the call's own. How far
    SCIP and IPOPT overshoot their limits is theirs and is not measured: no timing assert."""
    import casadi
    from atm4d.common.planning import solver

    given: list[tuple[str, float]] = []
    set_limits, nlpsol = solver._set_limits, casadi.nlpsol

    def spy_limits(model, budget, limit, resumed):
        given.append(("scip", float(limit)))
        return set_limits(model, budget, limit, resumed)

    def spy_nlpsol(name, plugin, problem, opts=None):
        given.append(("ipopt", float((opts or {}).get("ipopt", {}).get("max_wall_time", float("inf")))))
        return nlpsol(name, plugin, problem, opts or {})

    monkeypatch.setattr(solver, "_set_limits", spy_limits)
    monkeypatch.setattr(casadi, "nlpsol", spy_nlpsol)
    params = _sigma_params(0)
    req, committed = _committed(0, "uav4", params)
    params = params.replace(planning={"budget": "time"})
    choice = PlanChoice("optimum", formulation="realtime")
    prepare_turn(req, params, choice)
    for limit in (0.05, 0.3):
        given.clear()
        res = plan_distributed(req, committed, params, choice=choice, limit=limit)
        assert any(kind == "scip" for kind, _ in given), given
        assert all(0.0 <= s <= limit + 1e-9 for _, s in given), (limit, given)
        assert res.status in (SolveStatus.OPTIMAL, SolveStatus.TIME_LIMIT)
        if res.has_plan:
            assert check_plans(list(res.plans), params, against=committed) == []


# --------------------------------------------------------------------------- the other screens


def test_a_target_held_by_a_committed_region_is_refuted_without_a_solve():
    sc = load_scenario("paper_6_1", seed=0)
    params = sc.params  # the paper's reading: large regions at the horizon end
    first = plan_distributed(sc.requests[0], [], params).plans[0]
    poly = polyhedron("dodecahedron", "circumscribed")
    parked = type(sc.requests[1])("parked", sc.requests[1].start_state, tuple(first.positions_m[-1]))
    assert target_blocked(parked, params.vehicle, [first], poly, params) == first.uav_id
    assert target_blocked(parked, params.vehicle, [first], None, params) == first.uav_id
    # a UAV that leaves after its arrival (scope dwell) holds nothing at the horizon end
    dwell = params.replace(safety={"scope": "dwell", "dwell_steps": 2})
    assert target_blocked(parked, params.vehicle, [first], poly, dwell) == ""
    # a cube whose centre is on the sphere's surface has corners outside every region: not blocked
    d_end = 2 * first.radii_m[-1] + min_distance_m(params.vehicle, params.vehicle, params.safety)
    edge = type(parked)("edge", parked.start_state, tuple(np.asarray(first.positions_m[-1]) + [0.0, 0.0, d_end]))
    assert target_blocked(edge, params.vehicle, [first], None, params) == ""
    # (the circumscribed dodecahedron reaches 1.26 d out at its vertices)
    far = type(parked)("far", parked.start_state, tuple(np.asarray(first.positions_m[-1]) + [0.0, 0.0, 1.3 * d_end]))
    assert target_blocked(far, params.vehicle, [first], poly, params) == ""
    for formulation in ("fast", "realtime"):
        res = plan_distributed(parked, [first], params, choice=PlanChoice(formulation=formulation))
        assert res.status is SolveStatus.INFEASIBLE, (formulation, res.message)
    assert "target cube inside" in res.message


@pytest.mark.parametrize("reading", ["baseline", "sigma_x0.2"])
@pytest.mark.slow
def test_realtime_dodecahedron_gives_the_fast_path_s_answers(reading):
    """The screens change how an answer is found, never the answer: the same arrival (or the
    same refusal) as the fast path for every UAV of a seed, against the same committed plans."""
    sc = load_scenario("paper_6_1", seed=2)
    params = apply_overrides(sc.params, parse_reading(reading, sc.params.vehicle)).replace(
        planning={"time_limit_s": 60.0})
    committed, refused = [], 0
    for req in sc.requests:
        fast = plan_distributed(req, committed, params, choice=PlanChoice(formulation="fast"))
        ours = plan_distributed(req, committed, params, choice=PlanChoice(formulation="realtime"))
        assert fast.status is ours.status and fast.objective == ours.objective or \
            (not fast.has_plan and not ours.has_plan and fast.status is ours.status), (req.uav_id,)
        if ours.has_plan:
            assert check_plans(list(ours.plans), params, against=committed) == []
            committed.append(fast.plans[0])
        else:
            refused += 1
    assert committed and (refused or reading == "sigma_x0.2")
