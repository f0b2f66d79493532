"""Tests of the planner (common/planning/planner.py) and the solver adapter (common/planning/solver.py).

* Known answers: a single UAV on an axis reaches its target at the least step for which an
  independent 1-D linear program (CasADi + HiGHS, no SCIP, no atm4d.common.planning.formulation) is feasible.
* Infeasible requests give SolveStatus.INFEASIBLE, not a crash.
* Variant ordering on a small crossing (Bound <= Optimum <= Dodecahedron, distributed and
  centralized), centralized <= distributed, baseline == fast, every safe plan validated.
* Monte Carlo on the toy scenario: no collision in 100 000 runs.
* The solver adapter maps every outcome to our enum.
* The 'until_arrival' scope and the 'literal' arrival reading.

The small crossing ("CROSS"): l = 40 m, T = 12, two UAVs at rest 10 m from the centre on the x and
y axes, each flying 20 m through the centre; Sigma_alpha = 0.1 m/s^2 read as a standard
deviation (Vehicle.noise_reading = "std", i.e. variance 0.01). Every solve on it is OPTIMAL in a
few seconds; with the 'variance' reading the separation spheres are so large that the joint
non-convex Optimum does not close its gap within a minute.

Distributed ordering is compared with the *same* committed plan of the first UAV for every
variant (its obstacle-free optimum): the feasible sets of the second UAV are then nested
(outside the circumscribed dodecahedron => outside the sphere => outside the inscribed one), so
the ordering is a theorem. Re-planning the first UAV per variant could pick a different one of
its many optimal plans and make the second UAV's problems incomparable.
"""

from __future__ import annotations

import functools
import math
import time

import casadi as ca
import numpy as np
import pytest
from pyscipopt import quicksum

from atm4d.common.planning import solver
from atm4d.common.planning.montecarlo import monte_carlo
from atm4d.common.params import Params
from atm4d.common.choices import BASELINE, PlanChoice
from atm4d.common.planning.planner import plan_centralized, plan_distributed
from atm4d.common.planning.run import run_scenario
from atm4d.common.planning.polyhedra import polyhedron
from atm4d.common.types import SolveResult, SolveStats, SolveStatus, UavRequest
from atm4d.common.validator import check_plans, mean_trajectory, safety_radii_m
from atm4d.scenarios.loader import load_scenario
from atm4d.common.budget import Budget

TIME_LIMIT_S = 60.0
FORMULATIONS = ("baseline", "fast")

VARIANTS = ("bound", "optimum", "dodecahedron")


# --------------------------------------------------------------------------- independent 1-D LP


def lp_feasible(params: Params, p0: float, v0: float, goal: float, arrival: int, tighten: float = 0.0) -> bool:
    """Is there a 1-D plan that is in the target interval from step ``arrival`` to T?

    Variables u_0..u_{T-1}, p_1..p_T, v_1..v_T. Limits are shrunk by ``tighten`` (negative
    values relax them): |u_t| <= u_max, |u_t - u_{t-1}| <= du (t >= 1), |v_t| <= v_max,
    |p_t| <= l/2, |p_t - g| <= l_G/2 for t >= arrival; p_{t+1} = p_t + dt v_t,
    v_{t+1} = phi v_t + (dt/m) u_t.
    """
    veh, n, dt = params.vehicle, params.planning.horizon_steps, params.planning.dt_s
    nu, nx = n, n  # u_0..u_{n-1}; p_1..p_n; v_1..v_n
    iu, ip, iv = 0, nu, nu + nx
    nvar = nu + 2 * nx
    rows, lba, uba = [], [], []

    def row(entries: dict[int, float], lo: float, hi: float) -> None:
        r = np.zeros(nvar)
        for j, c in entries.items():
            r[j] += c
        rows.append(r)
        lba.append(lo)
        uba.append(hi)

    gamma = dt / veh.mass_kg
    for t in range(n):  # dynamics from step t to t + 1
        # v_{t+1} - phi v_t - gamma u_t = 0
        e = {iv + t: 1.0, iu + t: -gamma}
        rhs = 0.0
        if t == 0:
            rhs = veh.phi * v0
        else:
            e[iv + t - 1] = -veh.phi
        row(e, rhs, rhs)
        # p_{t+1} - p_t - dt v_t = 0
        e = {ip + t: 1.0}
        rhs = 0.0
        if t == 0:
            rhs = p0 + dt * v0
        else:
            e[ip + t - 1] = -1.0
            e[iv + t - 1] = -dt
        row(e, rhs, rhs)
    du = veh.du_max_n - tighten
    for t in range(1, n):
        row({iu + t: 1.0, iu + t - 1: -1.0}, -du, du)
    half = params.airspace.half_edge_m - tighten
    lg = 0.5 * params.airspace.target_edge_m - tighten
    lbx, ubx = np.full(nvar, -np.inf), np.full(nvar, np.inf)
    lbx[iu : iu + nu], ubx[iu : iu + nu] = -(veh.u_max_n - tighten), veh.u_max_n - tighten
    lbx[iv : iv + nx], ubx[iv : iv + nx] = -(veh.v_max_m_s - tighten), veh.v_max_m_s - tighten
    for t in range(1, n + 1):
        lo, hi = -half, half
        if t >= arrival:
            lo, hi = max(lo, goal - lg), min(hi, goal + lg)
        if lo > hi:
            return False
        lbx[ip + t - 1], ubx[ip + t - 1] = lo, hi
    a = ca.DM(np.array(rows))
    lp = ca.conic("lp1d", "highs", {"a": a.sparsity()}, {"error_on_fail": False, "highs": {"output_flag": False}})
    lp(g=ca.DM.zeros(nvar), a=a, lba=ca.DM(lba), uba=ca.DM(uba), lbx=ca.DM(lbx), ubx=ca.DM(ubx))
    status = lp.stats()["return_status"]
    assert status in ("Optimal", "Infeasible"), status  # anything else: the reference itself failed
    return status == "Optimal"


def lp_min_arrival(params: Params, p0: float, v0: float, goal: float, tighten: float = 0.0) -> int:
    n = params.planning.horizon_steps
    for arrival in range(1, n + 1):
        if lp_feasible(params, p0, v0, goal, arrival, tighten):
            return arrival
    return n + 1


def test_lp_reference_sanity():
    """The reference LP itself: monotone in the arrival step, and a hand-checked bound: from rest
    the first step cannot move (p_1 = p_0), so a target 5 m away needs at least 3 steps."""
    params = Params().replace(airspace={"edge_m": 40.0}, planning={"horizon_steps": 12})
    feas = [lp_feasible(params, 10.0, 0.0, 0.0, a) for a in range(1, 13)]
    assert feas == sorted(feas)  # False..False True..True
    assert not lp_feasible(params, 5.0, 0.0, 0.0, 1)
    assert not lp_feasible(params, 5.0, 0.0, 0.0, 2)  # p_2 = p_1 + v_1 with |v_1| <= 10/3: 5 - 3.33 > 1
    assert lp_min_arrival(params, 0.0, 0.0, 0.0) == 1


# --------------------------------------------------------------------------- known answers

AXIS_CASES = [
    # (axis, start coordinate, initial speed along the axis, target coordinate)
    (0, 15.0, 0.0, -15.0),  # 30 m from rest
    (0, 20.0, -3.0, -10.0),  # from the face, already moving towards the target
    (2, 17.5, 2.0, -17.0),  # moving away first, towards the airspace wall (the bound matters)
]


@pytest.mark.parametrize("axis, x0, v0, goal", AXIS_CASES)
def test_single_uav_minimum_arrival_matches_1d_lp(axis, x0, v0, goal):
    params = Params().replace(airspace={"edge_m": 40.0}, planning={"horizon_steps": 20, "time_limit_s": TIME_LIMIT_S})
    expected = lp_min_arrival(params, x0, v0, goal)
    assert 2 <= expected <= 20
    # the reference answer is not on a knife edge: it survives the model's tiny safety margins
    assert lp_feasible(params, x0, v0, goal, expected, tighten=1e-3)
    assert not lp_feasible(params, x0, v0, goal, expected - 1, tighten=-1e-3)
    start = [0.0] * 6
    start[axis], start[3 + axis] = x0, v0
    target = [0.0] * 3
    target[axis] = goal
    req = UavRequest("solo", tuple(start), tuple(target))
    for formulation in FORMULATIONS:
        res = plan_distributed(req, [], params, choice=PlanChoice(formulation=formulation))
        assert res.status is SolveStatus.OPTIMAL, (formulation, res.message)
        (plan,) = res.plans
        assert plan.arrival_step == expected, formulation
        assert res.objective == pytest.approx(expected - 1, abs=1e-6)  # sum of b_t, t = 1..T
        assert check_plans([plan], params) == []


def test_infeasible_request_is_reported_not_raised():
    params = Params().replace(airspace={"edge_m": 60.0}, planning={"horizon_steps": 5, "time_limit_s": TIME_LIMIT_S})
    req = UavRequest("far", (30.0, 0.0, 0.0, 0.0, 0.0, 0.0), (-30.0, 0.0, 0.0))
    for formulation in FORMULATIONS:
        res = plan_distributed(req, [], params, choice=PlanChoice(formulation=formulation))
        assert res.status is SolveStatus.INFEASIBLE, (formulation, res.status, res.message)
        assert res.plans == ()
        other = UavRequest("near", (0.0, 10.0, 0.0, 0.0, 0.0, 0.0), (0.0, 8.0, 0.0))
        joint = plan_centralized([other, req], params, choice=PlanChoice(formulation=formulation))
        assert joint.status is SolveStatus.INFEASIBLE and joint.plans == ()
    run = run_scenario([req], params, mode="distributed")
    (outcome,) = run.outcomes
    assert not outcome.admitted and outcome.plan is None and outcome.reason.startswith("infeasible")


def test_start_conflict_is_infeasible():
    params = Params().replace(airspace={"edge_m": 40.0}, planning={"horizon_steps": 10})
    a = UavRequest("a", (0.0, 0.0, 0.0, 0, 0, 0), (5.0, 0.0, 0.0))
    b = UavRequest("b", (1.0, 0.0, 0.0, 0, 0, 0), (-5.0, 0.0, 0.0))  # 1 m < d_min = 2 m at t = 0
    res = plan_centralized([a, b], params)
    assert res.status is SolveStatus.INFEASIBLE and res.plans == ()


# --------------------------------------------------------------------------- the small crossing

CROSS = Params().replace(
    airspace={"edge_m": 40.0},
    vehicle={"sigma_alpha_m_s2": (0.1, 0.1, 0.1), "noise_reading": "std"},
    planning={"horizon_steps": 12, "time_limit_s": TIME_LIMIT_S},
)
REQ_A = UavRequest("uavA", (10.0, 0.0, 0.0, 0.0, 0.0, 0.0), (-10.0, 0.0, 0.0))
REQ_B = UavRequest("uavB", (0.0, 10.0, 0.0, 0.0, 0.0, 0.0), (0.0, -10.0, 0.0))


@functools.lru_cache(maxsize=None)
def first_plan(variant: str, formulation: str, params: Params = CROSS) -> SolveResult:
    return plan_distributed(REQ_A, [], params, choice=PlanChoice(variant, formulation=formulation))


@functools.lru_cache(maxsize=None)
def committed_a():
    res = first_plan("dodecahedron", "fast")
    assert res.status is SolveStatus.OPTIMAL, res.message
    return res.plans[0]


@functools.lru_cache(maxsize=None)
def second_plan(variant: str, formulation: str, params: Params = CROSS) -> SolveResult:
    return plan_distributed(REQ_B, [committed_a()], params, choice=PlanChoice(variant, formulation=formulation))


@functools.lru_cache(maxsize=None)
def joint_plan(variant: str, formulation: str, params: Params = CROSS) -> SolveResult:
    return plan_centralized([REQ_A, REQ_B], params, choice=PlanChoice(variant, formulation=formulation))


def _optimal(res: SolveResult, what: str) -> SolveResult:
    assert res.status is SolveStatus.OPTIMAL, (what, res.status, res.message)
    assert res.gap == 0.0
    return res


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.slow
def test_distributed_ordering_bound_optimum_dodecahedron(formulation):
    first = {v: _optimal(first_plan(v, formulation), f"A {v}") for v in VARIANTS}
    second = {v: _optimal(second_plan(v, formulation), f"B {v}") for v in VARIANTS}
    # alone in the airspace every variant is the same problem
    assert len({round(r.objective, 6) for r in first.values()}) == 1
    arr_b = {v: r.plans[0].arrival_step for v, r in second.items()}
    assert arr_b["bound"] <= arr_b["optimum"] <= arr_b["dodecahedron"], arr_b
    obj = {v: second[v].objective for v in VARIANTS}
    assert obj["bound"] <= obj["optimum"] + 1e-6 and obj["optimum"] <= obj["dodecahedron"] + 1e-6, obj
    # the conflict is real on this instance: avoiding the sphere costs the second UAV time
    free = first["dodecahedron"].plans[0].arrival_step
    assert free == lp_min_arrival(CROSS, 10.0, 0.0, -10.0) == 9  # the 1-D answer for 20 m from rest
    assert arr_b["dodecahedron"] > free


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.slow
def test_centralized_ordering_bound_optimum_dodecahedron(formulation):
    res = {v: _optimal(joint_plan(v, formulation), f"joint {v}") for v in VARIANTS}
    obj = {v: r.objective for v, r in res.items()}
    assert obj["bound"] <= obj["optimum"] + 1e-6 <= obj["dodecahedron"] + 2e-6, obj
    total = {v: sum(p.arrival_step for p in r.plans) for v, r in res.items()}
    assert total["bound"] <= total["optimum"] <= total["dodecahedron"], total
    for v, r in res.items():
        assert [p.uav_id for p in r.plans] == ["uavA", "uavB"]
        assert sum(p.arrival_step - 1 for p in r.plans) == pytest.approx(r.objective, abs=1e-6), v


@pytest.mark.slow
def test_centralized_not_worse_than_distributed():
    dist = run_scenario([REQ_A, REQ_B], CROSS, mode="distributed")
    cent = run_scenario([REQ_A, REQ_B], CROSS, mode="centralized")
    assert all(o.admitted for o in dist.outcomes) and all(o.admitted for o in cent.outcomes)
    # the joint solve run_scenario makes is the (optimal) one of the ordering test
    joint = _optimal(joint_plan("dodecahedron", "fast"), "joint dodecahedron")
    assert cent.aggregate_flying_time_s == pytest.approx((joint.objective + 2) * CROSS.planning.dt_s, abs=1e-6)
    assert cent.aggregate_flying_time_s <= dist.aggregate_flying_time_s
    # the distributed plans together are a feasible joint plan, hence no better than the optimum
    assert dist.aggregate_flying_time_s == sum(o.plan.arrival_step for o in dist.outcomes) * CROSS.planning.dt_s
    for run in (dist, cent):
        assert check_plans([o.plan for o in run.outcomes], CROSS) == []


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.slow
def test_safe_plans_pass_the_independent_validator(formulation):
    a = committed_a()
    for variant in ("dodecahedron", "optimum"):
        (b,) = _optimal(second_plan(variant, formulation), variant).plans
        assert check_plans([b], CROSS, against=[a]) == [], variant
        assert check_plans([a, b], CROSS) == []
        joint = _optimal(joint_plan(variant, formulation), variant).plans
        assert check_plans(list(joint), CROSS) == [], variant
    # Bound plans are not safe plans: only their limits are checked, and they are never slower
    (bb,) = _optimal(second_plan("bound", formulation), "bound").plans
    assert check_plans([bb], CROSS, against=[a], separation=False) == []
    assert bb.arrival_step <= second_plan("dodecahedron", formulation).plans[0].arrival_step
    jb = _optimal(joint_plan("bound", formulation), "bound").plans
    assert check_plans(list(jb), CROSS, separation=False) == []


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.slow
def test_dodecahedron_plans_stay_outside_the_polyhedron(formulation):
    """Eq. 17h-17j / 18i-18k as stated, checked on the returned plans with numpy: at every step
    t >= 1 the second UAV is outside the circumscribed dodecahedron about the first (some face
    with n_k . (mu_B - mu_A) >= d_t). A pruning or big-M error shows up here."""
    poly = polyhedron("dodecahedron", "circumscribed")
    radii = safety_radii_m(CROSS.vehicle, CROSS)
    d = 2 * radii + CROSS.safety.separation_m
    pairs = [(committed_a(), _optimal(second_plan("dodecahedron", formulation), "B").plans[0])]
    pairs.append(tuple(_optimal(joint_plan("dodecahedron", formulation), "joint").plans))
    for pa, pb in pairs:
        diff = pb.positions_m - pa.positions_m
        best = (diff @ poly.normals.T - poly.offsets[None, :] * d[:, None]).max(axis=1)
        assert np.all(best[1:] >= -1e-6), best


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.slow
def test_baseline_and_fast_give_the_same_objective(variant):
    for getter, what in ((first_plan, "A alone"), (second_plan, "B against A"), (joint_plan, "joint")):
        base = _optimal(getter(variant, "baseline"), f"{what} baseline")
        fast = _optimal(getter(variant, "fast"), f"{what} fast")
        assert base.objective == pytest.approx(fast.objective, abs=1e-6), (variant, what)
        assert sum(p.arrival_step for p in base.plans) == sum(p.arrival_step for p in fast.plans), (variant, what)
        if what != "A alone" and variant != "optimum":  # the crossing plans meet: steps were generated
            assert "constraint generation: 1 round(s)" in fast.message, (variant, what, fast.message)


@pytest.mark.slow
def test_constraint_generation_matches_the_literal_formulation_against_many_obstacles():
    """Constraint generation (the fast path's separation steps added only where the current plan
    violates them) must end
    with the literal formulation's optimum, or its proof of infeasibility, for every UAV of a
    Section 6.1 instance planned against the same committed set -- and it must actually have
    generated constraints somewhere (the obstacle-free optimum is not always clear)."""
    sc = load_scenario("paper_6_1", seed=19)  # uav2's obstacle-free optimum meets uav1
    params = sc.params.replace(planning={"time_limit_s": TIME_LIMIT_S})
    committed, rounds = [], 0
    for req in sc.requests[:5]:
        base = plan_distributed(req, committed, params, choice=PlanChoice(formulation="baseline"))
        lazy = plan_distributed(req, committed, params, choice=PlanChoice(formulation="fast"))
        assert base.status in (SolveStatus.OPTIMAL, SolveStatus.INFEASIBLE), (req.uav_id, base.message)
        assert lazy.status is base.status, (req.uav_id, lazy.status, lazy.message)
        if base.status is SolveStatus.OPTIMAL:
            assert lazy.plans[0].arrival_step == base.plans[0].arrival_step, req.uav_id
            assert lazy.objective == pytest.approx(base.objective, abs=1e-6)
            assert check_plans(list(lazy.plans), params, against=committed) == []
            committed.append(base.plans[0])
        if "constraint generation" in lazy.message:
            rounds += int(lazy.message.split(":")[1].split("round")[0])
    assert len(committed) >= 2 and rounds >= 1, (len(committed), rounds)


# --------------------------------------------------------------------------- Monte Carlo on the toy


@pytest.mark.slow
def test_monte_carlo_on_the_toy_scenario_has_no_collision():
    """Toy of Section 6.2 (l = 60 m, T = 20, Section 6.1 noise). The first two UAVs are planned
    (the full four-UAV toy takes minutes); 100 000 noisy runs of their open-loop controls."""
    sc = load_scenario("toy_6_2")
    params = sc.params.replace(planning={"time_limit_s": TIME_LIMIT_S})
    run = run_scenario(sc.requests[:2], params, mode="distributed")
    plans = [o.plan for o in run.outcomes]
    assert all(o.admitted for o in run.outcomes), [o.reason for o in run.outcomes]
    assert check_plans(plans, params) == []
    mc = monte_carlo(plans, params, runs=100_000, seed=622)
    assert mc.runs == 100_000
    assert mc.total_collisions == 0
    assert mc.overall_min_distance_m >= params.safety.separation_m
    assert np.all(mc.min_distance_m.min(axis=0) >= mc.d_min_m)
    assert mc.outside_fraction_uav <= 3 * mc.epsilon + 1e-4  # loose: eps = 1e-5, ~4e6 samples


# --------------------------------------------------------------------------- solver adapter


# SCIP's own status words; our messages say "time limit", "node limit", ...
RAW_SCIP_LIMITS = ("timelimit", "nodelimit", "totalnodelimit", "stallnodelimit", "gaplimit", "sollimit",
                   "bestsollimit", "memlimit", "restartlimit", "userinterrupt")


def _hard_params(limit: float) -> Params:
    return Params().replace(airspace={"edge_m": 40.0}, planning={"horizon_steps": 20, "time_limit_s": limit,
                                                                 "budget": "time"})


@pytest.mark.slow
def test_joint_fallback_takes_the_distributed_sequence_when_the_completion_fails(monkeypatch):
    """realtime: when the new UAV of a warm-started joint call finds no plan around the hinted
    plans, the Distributed plans of all requests -- the new UAV first, then (if that chain
    breaks) the requests' own order -- are the incumbent, so the joint call answers with a
    validated plan; fast keeps the paper's behaviour (no such second try). The chain's decided
    solves are kept: a second call on the same sequence solves nothing again."""
    import atm4d.common.planning.planner as planner

    sc = load_scenario("paper_6_1", seed=0)
    # (fast's full joint model runs to its limit: 30 s, as the work budget's LP iterations take longer)
    params = sc.params.replace(planning={"time_limit_s": 30.0, "budget": "time"})
    reqs = list(sc.requests[:3])
    first_two = plan_centralized(reqs[:2], params).plans
    completions, chains, solves = [], [], []
    real_chain, real_distributed = planner._distributed_chain, planner._first_stage
    broken = set()  # chains (by their first UAV) made to find nothing

    def completion_fails(requests, *a, **kw):  # the completion of the warm start finds nothing
        completions.append([r.uav_id for r in requests])
        return []

    def chain(requests, *a, **kw):
        chains.append([r.uav_id for r in requests])
        return [] if requests[0].uav_id in broken else real_chain(requests, *a, **kw)

    def distributed(*a, **kw):
        solves.append(a[0].uav_id)
        return real_distributed(*a, **kw)

    monkeypatch.setattr(planner, "_sequential_plans", completion_fails)
    monkeypatch.setattr(planner, "_distributed_chain", chain)
    monkeypatch.setattr(planner, "_first_stage", distributed)  # (the chain's one-UAV solves)
    monkeypatch.setattr(planner, "_CHAIN", planner.OrderedDict())
    fast = plan_centralized(reqs, params, warm_start=first_two, choice=PlanChoice(formulation="fast"))
    assert completions == [["uav3"]] and chains == []  # fast: the full joint model decides
    res = plan_centralized(reqs, params, warm_start=first_two, choice=PlanChoice(formulation="realtime"))
    assert completions == [["uav3"]] * 2 and chains == [["uav3", "uav1", "uav2"]]
    assert res.has_plan and len(res.plans) == 3, res.message
    assert [p.uav_id for p in res.plans] == ["uav1", "uav2", "uav3"]  # the requests' order, as always
    assert check_plans(list(res.plans), params) == []
    if fast.status is SolveStatus.OPTIMAL and res.status is SolveStatus.OPTIMAL:
        assert sum(p.arrival_step for p in res.plans) == sum(p.arrival_step for p in fast.plans)
    assert solves == ["uav3", "uav1", "uav2"]
    again = plan_centralized(reqs, params, warm_start=first_two, choice=PlanChoice(formulation="realtime"))
    assert solves == ["uav3", "uav1", "uav2"]  # every solve of the chain was decided: reused
    assert again.has_plan and [p.arrival_step for p in again.plans] == [p.arrival_step for p in res.plans]
    # the new UAV's chain breaks: the requests' own order is tried next
    broken.add("uav3")
    chains.clear()
    other = plan_centralized(reqs, params, warm_start=first_two, choice=PlanChoice(formulation="realtime"))
    assert chains == [["uav3", "uav1", "uav2"], ["uav1", "uav2", "uav3"]]
    assert other.has_plan and check_plans(list(other.plans), params) == []


def test_tiny_time_limit_gives_our_status():
    reqs = [UavRequest("a", (20.0, 0, 0, 0, 0, 0), (-20.0, 0, 0)), UavRequest("b", (0, 20.0, 0, 0, 0, 0), (0, -20.0, 0))]
    for formulation in FORMULATIONS:
        res = plan_centralized(reqs, _hard_params(0.05), choice=PlanChoice(formulation=formulation))
        assert isinstance(res.status, SolveStatus)
        assert res.status is SolveStatus.TIME_LIMIT, (formulation, res.status, res.message)
        assert res.status.value in {s.value for s in SolveStatus}
        assert not [tok for tok in RAW_SCIP_LIMITS if tok in res.message], res.message
        if not res.has_plan:
            assert res.plans == () and res.message == "no plan found within the time limit"
        else:
            assert len(res.plans) == 2 and res.gap >= 0.0


@pytest.mark.slow
def test_joint_time_limit_covers_the_warm_start(monkeypatch):
    """The one-by-one warm start comes out of the joint call's time limit: every solve is
    granted at most what is left of it (the obstacle-free bounds, one cached lone-UAV solve
    each, keep the full limit)."""
    import atm4d.common.planning.planner as planner

    sc = load_scenario("paper_6_1", seed=0)  # 3 UAVs: feasible, solved by constraint generation
    limit = 30.0
    params = sc.params.replace(planning={"time_limit_s": limit, "budget": "time"})
    granted = []
    real_solve = planner.solve

    def spy(model, groups, budget, limit_s, **kw):
        raw = real_solve(model, groups, budget, limit_s, **kw)
        if not model.getProbName().startswith("free-"):
            granted.append((limit_s, time.perf_counter()))
        return raw

    monkeypatch.setattr(planner, "solve", spy)
    planner.free_arrival.cache_clear()
    t0 = time.perf_counter()
    res = plan_centralized(sc.requests[:3], params, choice=PlanChoice(formulation="fast"))
    assert res.status is SolveStatus.OPTIMAL, res.message
    assert len(granted) >= 2  # the one-by-one plans and the joint rounds
    # each grant was computed after the previous solve had ended
    ends = [t0] + [end for _, end in granted]
    for (lim, _), before in zip(granted, ends):
        assert lim <= limit - (before - t0) + 1e-3, (before - t0, lim)
    # past its deadline, the one-by-one warm start starts no solve
    n = len(granted)
    assert planner._sequential_plans(sc.requests[:2], [], params, PlanChoice(), Budget.of(params.planning),
                                     deadline=time.perf_counter()) == []
    assert len(granted) == n


def _tiny_model(kind: str):
    m = solver.new_model(kind)
    x = m.addVar("x", lb=None if kind == "unbounded" else 0.0, ub=None if kind == "unbounded" else 4.0)
    y = m.addVar("y", vtype="B")
    if kind == "infeasible":
        m.addCons(x + y >= 10.0, name="c_inf")
    else:
        m.addCons(x + 2 * y >= 1.5, name="c_ok")
    m.setObjective(-x + y if kind == "unbounded" else x + y, "minimize")
    return m, [x, y]


def test_solver_adapter_outcomes():
    m, xs = _tiny_model("optimal")
    raw = solver.solve(m, [xs], Budget.seconds(10.0))
    assert raw.status is SolveStatus.OPTIMAL
    assert raw.objective == pytest.approx(1.0, abs=1e-6)  # y = 1, x = 0 (2y >= 1.5 needs y = 1)
    assert raw.gap == 0.0 and raw.stats.n_binaries == 1 and raw.stats.n_constraints == 1
    del m, xs  # values are copied out: usable after the model is gone
    import gc

    gc.collect()
    np.testing.assert_allclose(raw.values[0], [0.0, 1.0], atol=1e-6)

    m, xs = _tiny_model("infeasible")
    raw = solver.solve(m, [xs], Budget.seconds(10.0))
    assert raw.status is SolveStatus.INFEASIBLE and raw.values == () and not raw.has_plan

    m, xs = _tiny_model("unbounded")
    raw = solver.solve(m, [xs], Budget.seconds(10.0))
    assert isinstance(raw.status, SolveStatus)
    assert raw.status is SolveStatus.ERROR  # unbounded is no outcome of ours: an error, with a message
    assert raw.message and "inforunbd" not in raw.message


def test_every_scip_status_has_one_outcome_and_words_for_its_stops():
    """solver.STATUS_MAP covers every string PySCIPOpt's getStatus returns; each stop names its
    limit, and the limits of the solver's work are not the time limit."""
    scip = {"optimal", "timelimit", "infeasible", "unbounded", "userinterrupt", "inforunbd", "nodelimit",
            "totalnodelimit", "stallnodelimit", "gaplimit", "memlimit", "sollimit", "bestsollimit", "restartlimit",
            "primallimit", "duallimit", "unknown"}
    assert set(solver.STATUS_MAP) == scip
    for name, outcome in solver.STATUS_MAP.items():
        assert outcome.status.stopped == bool(outcome.words) or outcome.status is SolveStatus.ERROR, name
    assert solver.STATUS_MAP["timelimit"].status is SolveStatus.TIME_LIMIT
    assert {solver.STATUS_MAP[s].status for s in ("nodelimit", "gaplimit", "sollimit", "memlimit")} == \
        {SolveStatus.WORK_LIMIT}
    assert solver.STATUS_MAP["userinterrupt"].status is SolveStatus.INTERRUPTED


def test_solve_stats_add_up_and_results_say_whether_they_hold_a_plan():
    a, b = SolveStats(1.5, 10, 4, 30), SolveStats(0.5, 2, 7, 20)
    assert a + b == SolveStats(2.0, 12, 7, 30) and (a + b).timed(9.0) == SolveStats(9.0, 12, 7, 30)
    none = SolveResult.no_plan(SolveStatus.WORK_LIMIT, a)
    assert not none.has_plan and none.message == "no plan found within the work limit" and none.solve_time_s == 1.5
    assert SolveResult.no_plan().message == "no plan found within the time limit"
    with pytest.raises(ValueError):
        SolveResult(SolveStatus.INFEASIBLE, values=(np.zeros(3),))


@pytest.mark.slow
def test_node_limit_is_a_limit_status():
    """A limit on the solver's work (SCIP 'nodelimit') is WORK_LIMIT, kept apart from the time limit,
    with or without a plan."""
    params = _hard_params(TIME_LIMIT_S)
    from atm4d.common.planning import formulation as fm

    m = solver.new_model("nodes")
    reqs = [UavRequest("a", (20.0, 0, 0, 0, 0, 0), (-20.0, 0, 0)), UavRequest("b", (0, 20.0, 0, 0, 0, 0), (0, -20.0, 0))]
    uavs, obj = [], []
    for r in reqs:
        uv = fm.add_uav(m, r, params.vehicle, params)
        fm.add_dynamics(m, uv, 1.0)
        fm.add_control_limits(m, uv, "free")
        fm.add_speed_limits(m, uv)
        obj += fm.add_target(m, uv, params, BASELINE)
        uavs.append(uv)
    fm.add_separation_pair(m, uavs[0], uavs[1], polyhedron(), params, BASELINE)
    m.setObjective(quicksum(obj), "minimize")
    raw = solver.solve(m, [uv.flat_controls() for uv in uavs], Budget.seconds(TIME_LIMIT_S), settings={"limits/nodes": 1})
    assert raw.status is SolveStatus.WORK_LIMIT, (raw.status, raw.message)
    assert not [tok for tok in RAW_SCIP_LIMITS if tok in raw.message], raw.message
    assert raw.message == ("stopped at the node limit with a plan" if raw.has_plan else "no plan found within the node limit")
    if raw.has_plan:
        assert len(raw.values) == 2 and raw.values[0].shape == (60,)
        assert raw.gap > 0.0 and raw.dual_bound <= raw.objective + 1e-9


# --------------------------------------------------------------------------- readings of the paper


@pytest.mark.slow
def test_until_arrival_scope_never_arrives_later():
    """Scope 'until_arrival' only drops separation rows, so (against the same committed plan) it
    can never arrive later than scope 'horizon'; its plans pass the validator under that scope."""
    until = CROSS.replace(safety={"scope": "until_arrival"})
    a = committed_a()
    horizon_b = _optimal(second_plan("dodecahedron", "fast"), "B horizon").plans[0]
    joint_h = _optimal(joint_plan("dodecahedron", "fast"), "joint horizon")
    objectives = {}
    for formulation in FORMULATIONS:
        res = _optimal(plan_distributed(REQ_B, [a], until, choice=PlanChoice(formulation=formulation)), f"B until {formulation}")
        (b,) = res.plans
        assert check_plans([b], until, against=[a]) == []
        assert b.arrival_step <= horizon_b.arrival_step
        joint = _optimal(plan_centralized([REQ_A, REQ_B], until, choice=PlanChoice(formulation=formulation)), f"joint until {formulation}")
        assert check_plans(list(joint.plans), until) == []
        assert joint.objective <= joint_h.objective + 1e-6
        objectives[formulation] = (round(res.objective, 6), round(joint.objective, 6))
    assert len(set(objectives.values())) == 1, objectives  # baseline == fast


@pytest.mark.slow
def test_literal_arrival_reading():
    """Eq. 17 as printed: the objective counts the steps outside the target (the UAV may leave
    it again); it is a relaxation of the 'stay' reading, and plans still end in the target."""
    literal = CROSS.replace(planning={"arrival": "literal"})
    a = committed_a()
    stay_b = _optimal(second_plan("dodecahedron", "fast"), "B stay")
    objectives = {}
    for formulation in FORMULATIONS:
        alone = _optimal(plan_distributed(REQ_A, [], literal, choice=PlanChoice(formulation=formulation)), "A literal")
        res = _optimal(plan_distributed(REQ_B, [a], literal, choice=PlanChoice(formulation=formulation)), "B literal")
        for r, against in ((alone, []), (res, [a])):
            (plan,) = r.plans
            assert check_plans([plan], literal, against=against) == []
            dev = np.abs(mean_trajectory(plan.start_state, plan.controls_n, plan.vehicle, 1.0)[1:, :3]
                         - np.array(plan.target_m)).max(axis=1)
            outside_strict = int(np.sum(dev > 1.0 + 1e-6))
            outside_loose = int(np.sum(dev > 1.0 - 1e-4))
            assert outside_strict <= r.objective + 1e-6 and r.objective <= outside_loose + 1e-6
            assert r.objective <= plan.arrival_step - 1 + 1e-6
        assert res.objective <= stay_b.objective + 1e-6
        assert alone.objective == pytest.approx(first_plan("dodecahedron", "fast").objective, abs=1e-6)
        objectives[formulation] = round(res.objective, 6)
    assert len(set(objectives.values())) == 1, objectives  # baseline == fast


def test_run_scenario_timing_is_reported():
    t0 = time.perf_counter()
    run = run_scenario([REQ_A], CROSS, mode="distributed")
    wall = time.perf_counter() - t0
    assert 0.0 <= run.wall_time_s <= wall + 1e-6
    assert run.order == ("uavA",) and run.aggregate_flying_time_s == 9.0 * CROSS.planning.dt_s
    assert not math.isnan(run.outcomes[0].solve_time_s)


def test_realtime_lone_uav_is_the_cached_obstacle_free_optimum():
    """With nothing committed, ``realtime`` answers with the obstacle-free optimum (the plan
    ``fast`` solves for itself), from the planner's cache when an agent solved it before its
    turn: no second solve."""
    from atm4d.common.planning.bounds import free_arrival

    ref = plan_distributed(REQ_A, [], CROSS, choice=PlanChoice(formulation="fast"))
    free_arrival.cache_clear()
    free_arrival(REQ_A, CROSS.vehicle, CROSS)  # what the agent's warm-up does
    before = free_arrival.cache_info()
    res = plan_distributed(REQ_A, [], CROSS, choice=PlanChoice(formulation="realtime"))
    after = free_arrival.cache_info()
    assert after.misses == before.misses and after.hits > before.hits  # taken from the cache, not solved again
    assert res.status is ref.status is SolveStatus.OPTIMAL and res.objective == ref.objective
    assert np.array_equal(res.plans[0].controls_n, ref.plans[0].controls_n)
    assert res.message == "obstacle-free optimum is clear"
