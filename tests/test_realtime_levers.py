"""Tests of the real-time levers of one UAV's and joint plans (formulation ``realtime``).

* The face probe: its plan is the answer at the proven bound, and the anytime answer (TIME_LIMIT with a plan,
  with its gap) when the constraint-generation rounds run out of time.
* Joint problems: the repair of a relaxation's conflicts and the order search over Distributed
  chains (common/planning/chains.py).
* SCIP settings per model kind: the 'fast' heuristic emphasis and no strong branching on one
  UAV's probes, SCIP's heuristics off in warm-started joint rounds.

Each compares with ``fast`` on the same instance: the same proven optimum, validated plans.
"""

from __future__ import annotations

import time

import pytest

from atm4d.common.choices import PlanChoice
from atm4d.common.errors import ConfigError
from atm4d.common.planning.planner import plan_centralized, plan_distributed
from atm4d.common.types import SolveResult, SolveStatus
from atm4d.common.validator import check_plans
from atm4d.scenarios.loader import load_scenario
from atm4d.common.budget import Budget
from conftest import reading_chain, rounds_time_out


@pytest.mark.slow
def test_face_probe_answers_at_the_proven_bound():
    """seed 0 uav5: the probe's plan (faces of the obstacle-free plan where it keeps clear)
    arrives at the obstacle-free bound, so no constraint-generation round is solved; the same
    optimum as the fast path, and a plan the validator accepts."""
    req, committed, params = reading_chain(0, "uav5")
    ref = plan_distributed(req, committed, params, choice=PlanChoice(formulation="fast"))
    got = plan_distributed(req, committed, params, choice=PlanChoice(formulation="realtime"))
    assert got.status is SolveStatus.OPTIMAL and got.objective == ref.objective
    assert "face probe" in got.message and "0 round(s)" in got.message
    assert check_plans([got.plans[0]], params, against=committed) == []


@pytest.mark.slow
def test_face_probe_plan_is_the_answer_when_the_rounds_run_out_of_time(monkeypatch):
    """seed 0 uav4: the probe finds a plan two steps above the proven bound; if the round's solve
    stops on its limit, that validated plan comes back (TIME_LIMIT) with its gap, not nothing."""
    req, committed, params = reading_chain(0, "uav4")
    best = plan_distributed(req, committed, params, choice=PlanChoice(formulation="realtime"))
    rounds_time_out(monkeypatch)
    got = plan_distributed(req, committed, params, choice=PlanChoice(formulation="realtime"))
    assert got.status is SolveStatus.TIME_LIMIT and got.has_plan and "face probe" in got.message
    assert got.objective >= best.objective and got.dual_bound < got.objective and got.gap > 0
    assert check_plans([got.plans[0]], params, against=committed) == []


@pytest.mark.slow
def test_joint_repair_answers_at_the_relaxation_bound(monkeypatch):
    """sigma_x0.2 seed 19, 3 UAVs jointly: the first relaxation's plans cut into each other;
    re-planning a cover of the conflicts one by one around the others gives plans at the
    relaxation's bound, so realtime answers after one round with a proven optimum -- the fast
    path's objective -- and plans the validator accepts."""
    from atm4d.common.planning import chains
    from atm4d.reproduce.readings import parse_reading
    from atm4d.scenarios.overrides import apply_overrides

    sc = load_scenario("paper_6_1", seed=19)
    params = apply_overrides(sc.params, parse_reading("sigma_x0.2", sc.params.vehicle))
    repaired = []
    real = chains.repair

    def spy(*a, **kw):
        out = real(*a, **kw)
        repaired.extend(chains.aggregate(p) for p in out)
        return out

    monkeypatch.setattr(chains, "repair", spy)
    got = plan_centralized(sc.requests[:3], params, choice=PlanChoice(formulation="realtime"))
    ref = plan_centralized(sc.requests[:3], params, choice=PlanChoice(formulation="fast"))
    assert ref.status is SolveStatus.OPTIMAL and got.status is SolveStatus.OPTIMAL, (ref.message, got.message)
    assert got.objective == ref.objective and got.objective in repaired
    assert "proven bound after 1 round(s)" in got.message
    assert check_plans(list(got.plans), params) == []


def test_order_search_puts_the_uav_a_chain_stops_at_first():
    """A chain that stops at a UAV (no plan) is followed by the order with that UAV first;
    solves of a planned prefix are not repeated, and the search ends at the lower bound."""
    from types import SimpleNamespace

    from atm4d.common.planning import chains

    reqs = [SimpleNamespace(uav_id=u) for u in ("a", "b", "c")]
    calls = []

    def plan(uav_id):
        return SimpleNamespace(uav_id=uav_id, arrival_step=5)

    def solve_one(req, avoid, limit_s):
        calls.append((req.uav_id, tuple(p.uav_id for p in avoid)))
        if req.uav_id == "c" and avoid:  # c finds a plan only when it goes first
            return SolveResult(SolveStatus.INFEASIBLE)
        return SolveResult(SolveStatus.OPTIMAL, objective=4.0, plans=(plan(req.uav_id),))

    lone = [(5, plan(r.uav_id)) for r in reqs]  # the obstacle-free arrival and plan of each
    until = time.perf_counter() + 30
    best, tried = chains.order_search(reqs, [], solve_one, lone, None, 12.0, Budget.seconds(30), until, 2.0)
    assert tried == 2 and [p.uav_id for p in best] == ["a", "b", "c"]  # the requests' order, as always
    assert chains.aggregate(best) == 12.0
    # order (a, b, c): a flies its lone plan, b and c solved; then (c, a, b): c lone, a and b solved
    assert calls == [("b", ("a",)), ("c", ("a", "b")), ("a", ("c",)), ("b", ("c", "a"))]
    # at the lower bound already: nothing is tried
    calls.clear()
    same, tried = chains.order_search(reqs, [], solve_one, lone, best, 12.0, Budget.seconds(30), until, 2.0)
    assert same is best and tried == 0 and calls == []
    # a chain that cannot beat the best known is abandoned: every solve here costs 12 steps, so
    # each order stops right after its second UAV (its lone first UAV costs 4), never completes
    calls.clear()

    def slow(req, avoid, limit_s):
        calls.append((req.uav_id, tuple(p.uav_id for p in avoid)))
        return SolveResult(SolveStatus.OPTIMAL, objective=12.0,
                           plans=(SimpleNamespace(uav_id=req.uav_id, arrival_step=13),))

    floors = [(1, plan(r.uav_id)) for r in reqs]  # bounds of 0: the lower bound 0 is never reached
    kept, tried = chains.order_search(reqs, [], slow, floors, best, 0.0, Budget.seconds(30),
                                      time.perf_counter() + 30, 2.0)
    assert kept is best and tried == 6  # every order of three tried, none better
    assert calls and all(len(avoid) == 1 for _, avoid in calls)
    assert len(calls) == len(set(calls))  # a planned prefix is not solved again


@pytest.mark.slow
def test_realtime_one_uav_models_use_scips_fast_heuristics(monkeypatch):
    """seed 0 uav4 at ``sigma_x0.2`` (a face probe and a constraint-generation round): under
    ``realtime`` both models are solved with SCIP's 'fast' heuristic emphasis (read back from
    SCIP: RENS and the sub-NLP heuristic off, and multistart and mpec still off) and the probe
    without strong branching (reliability 0; the round keeps SCIP's 5), under ``fast`` with SCIP's
    defaults; the same optimum either way, and a bad emphasis name is refused (for the joint
    rounds too)."""
    from atm4d.common.choices import FormulationOptions
    from atm4d.common.planning import probes, single

    req, committed, params = reading_chain(0, "uav4")
    seen: list[tuple[str, int, int, int, int]] = []
    reliable: dict[str, set[float]] = {}

    def spy(real):
        def solve(model, groups, *a, **kw):
            raw = real(model, groups, *a, **kw)
            seen.append((model.getProbName(), *(model.getParam(f"heuristics/{h}/freq")
                                                for h in ("rens", "subnlp", "multistart", "mpec"))))
            kind = "probe" if "-faces-" in model.getProbName() else "round"
            reliable.setdefault(kind, set()).add(model.getParam("branching/relpscost/maxreliable"))
            return raw
        return solve

    monkeypatch.setattr(single, "solve", spy(single.solve))
    monkeypatch.setattr(probes, "solve", spy(probes.solve))
    got = {}
    for name in ("fast", "realtime"):
        seen.clear()
        reliable.clear()
        got[name] = plan_distributed(req, committed, params, choice=PlanChoice(formulation=name))
        assert reliable["round"] == {5.0}
        if name == "realtime":
            assert reliable["probe"] == {0.0}
        else:
            assert "probe" not in reliable  # fast has no face probe
        rows = [s for s in seen if "-lazy-" in s[0] or "-faces-" in s[0]]
        assert rows, name
        expected = (-1, -1, -1, -1) if name == "realtime" else (0, 1, -1, -1)
        assert all(s[1:] == expected for s in rows), (name, rows)
        if name == "realtime":
            assert {"-lazy-" in s[0] for s in rows} == {True, False}  # a round and a probe
    assert got["realtime"].status is got["fast"].status is SolveStatus.OPTIMAL
    assert got["realtime"].objective == got["fast"].objective
    for field in ("single_heuristics", "joint_heuristics"):
        with pytest.raises(ConfigError, match=field):
            FormulationOptions(name="fast", **{field: "aggressive"})


@pytest.mark.slow
def test_warm_started_joint_rounds_run_without_scip_heuristics_in_realtime(monkeypatch):
    """sigma_x0.2 seed 19, 3 UAVs: realtime's joint rounds that start from a known plan of
    Eq. 18 switch SCIP's primal heuristics off (it only has to prove or improve on that plan);
    fast keeps them, and both prove the same optimum."""
    from atm4d.common.planning import planner
    from atm4d.reproduce.readings import parse_reading
    from atm4d.scenarios.overrides import apply_overrides

    sc = load_scenario("paper_6_1", seed=19)
    params = apply_overrides(sc.params, parse_reading("sigma_x0.2", sc.params.vehicle))
    seen = []
    real = planner.solve

    def spy(model, groups, *a, **kw):
        if "-lazy-3-" in model.getProbName():
            seen.append((kw.get("warm_start") is not None, kw.get("heuristics", "default")))
        return real(model, groups, *a, **kw)

    monkeypatch.setattr(planner, "solve", spy)
    got = plan_centralized(sc.requests[:3], params, choice=PlanChoice(formulation="realtime"))
    rt, seen[:] = list(seen), []
    ref = plan_centralized(sc.requests[:3], params, choice=PlanChoice(formulation="fast"))
    assert got.status is SolveStatus.OPTIMAL and ref.status is SolveStatus.OPTIMAL
    assert got.objective == ref.objective
    assert rt and all(h == ("off" if started else "default") for started, h in rt) and any(s for s, _ in rt), rt
    assert seen and all(h == "default" for _, h in seen), seen
