"""Directional reach supports (common/planning/support.py): outer bounds of what a plan can
reach along a direction, tighter than the reach boxes, and used by ``realtime``'s rows.

Soundness is checked against the full three-axis problem (SCIP maximising ``n . p_t`` over the
dynamics, both control cones and the target at the horizon end, which the one-axis LP relaxes)
and against the plans ``fast`` returns (built without the supports)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from atm4d.common.choices import PlanChoice
from atm4d.common import choices
from atm4d.common.planning import formulation as fm
from atm4d.common.planning.bounds import prepare_turn
from atm4d.common.planning.models import build_uavs
from atm4d.common.planning.planner import plan_distributed
from atm4d.common.planning.polyhedra import polyhedron
from atm4d.common.planning.reach import reach_boxes
from atm4d.common.planning.solver import new_model, solve
from atm4d.common.planning.support import PAD_M, axis_supports, face_supports, reach_supports
from atm4d.common.types import SolveStatus
from atm4d.reproduce.readings import parse_reading
from atm4d.scenarios.loader import load_scenario
from atm4d.scenarios.overrides import apply_overrides
from atm4d.common.budget import Budget

POLY = polyhedron("dodecahedron", "circumscribed")


def _setup(reading: str, seed: int = 27):
    sc = load_scenario("paper_6_1", seed=seed)
    params = apply_overrides(sc.params, parse_reading(reading, sc.params.vehicle))
    return sc, params.replace(planning={"time_limit_s": 20.0})


def _max_along(req, params, direction, t: int) -> float:
    """The largest ``direction . p_t`` of the three-axis problem without obstacles, in its target
    at the horizon end (b_t = 1 before it: the one-axis LP's end condition; a convex QCP)."""
    model = new_model("max-along")
    opts = dataclasses.replace(choices.REALTIME, directional_reach=False)
    uavs, _ = build_uavs(model, [req], params, opts)
    uv = uavs[0]
    fm.fix_not_arrived_before(model, uv, params.planning.horizon_steps)
    model.setObjective(fm.quicksum(float(direction[k]) * uv.p[t][k] for k in range(3)), "maximize")
    raw = solve(model, [uv.flat_controls()], Budget.seconds(30.0), cuts=False, settings=opts.solver_settings())
    assert raw.status is SolveStatus.OPTIMAL
    return float(raw.objective)


@pytest.mark.parametrize("reading", ["sigma_x0.2", "closed_loop"])
@pytest.mark.slow
def test_supports_bound_the_three_axis_problem_and_are_tighter_than_the_boxes(reading: str) -> None:
    sc, params = _setup(reading)
    req = sc.requests[5]  # seed 27 uav6: from the top face to a far corner
    vehicle = req.vehicle or params.vehicle
    lo_f, hi_f = face_supports(req, vehicle, params, POLY.normals)
    lo_a, hi_a = axis_supports(req, vehicle, params)
    box_lo, box_hi = reach_boxes(req, vehicle, params)
    for t in (3, 8, 14):
        for k in (0, 5, 9):  # three face normals, each way
            n = POLY.normals[k]
            assert _max_along(req, params, n, t) <= hi_f[k, t] + 1e-6
            assert -_max_along(req, params, -n, t) >= lo_f[k, t] - 1e-6
        for axis in range(3):
            e = np.eye(3)[axis]
            assert _max_along(req, params, e, t) <= hi_a[t, axis] + 1e-6
    # outer bounds of the boxes' own sets, and tighter mid-flight (the rate limit keeps a plan
    # from turning back in time; the ball's projection gives 1/1.38 of the box's reach along n)
    assert np.all(lo_a >= box_lo - PAD_M - 1e-9) and np.all(hi_a <= box_hi + PAD_M + 1e-9)
    assert (hi_a - lo_a)[9].max() < 0.95 * (box_hi - box_lo)[9].max()
    over_box = np.where(POLY.normals > 0, POLY.normals * box_hi[9], POLY.normals * box_lo[9]).sum(axis=1)
    # (some normals end at the airspace's own bound there; most are more than a metre inside it)
    assert np.all(hi_f[:, 9] <= over_box + PAD_M + 1e-9) and np.sum(hi_f[:, 9] < over_box - 1.0) >= 8


@pytest.mark.slow
def test_supports_hold_for_every_fast_plan_of_an_admission_sequence() -> None:
    """``fast`` never uses the supports: each plan it admits lies within them at every step."""
    sc, params = _setup("sigma_x0.2", seed=3)
    committed = []
    checked = 0
    for req in sc.requests[:5]:
        res = plan_distributed(req, committed, params, choice=PlanChoice("dodecahedron", formulation="fast"))
        if not res.plans:
            continue
        plan = res.plans[0]
        vehicle = req.vehicle or params.vehicle
        lo_f, hi_f = face_supports(req, vehicle, params, POLY.normals)
        lo_a, hi_a = axis_supports(req, vehicle, params)
        along = plan.positions_m @ POLY.normals.T  # (T+1, faces)
        assert np.all(along[1:] <= hi_f.T[1:] + 1e-6) and np.all(along[1:] >= lo_f.T[1:] - 1e-6)
        assert np.all(plan.positions_m[1:] <= hi_a[1:] + 1e-6) and np.all(plan.positions_m[1:] >= lo_a[1:] - 1e-6)
        committed.append(plan)
        checked += 1
    assert checked >= 4


def test_supports_ignore_the_clock_and_are_cached_per_request() -> None:
    sc, params = _setup("sigma_x0.2")
    req = sc.requests[2]
    vehicle = req.vehicle or params.vehicle
    reach_supports.cache_clear()
    step = prepare_turn(req, params)  # an agent's warm-up: the bound and both sets of supports
    assert step >= 1 and reach_supports.cache_info().misses == 2
    later = dataclasses.replace(req, start_step=7, latest_step=12)
    a = face_supports(later, vehicle, params, POLY.normals)
    b = face_supports(req, vehicle, params, POLY.normals)
    assert reach_supports.cache_info().misses == 2 and all(np.array_equal(x, y) for x, y in zip(a, b))
    prepare_turn(sc.requests[3], params, PlanChoice(formulation="fast"))  # a formulation without them: the bound alone
    assert reach_supports.cache_info().misses == 2


@pytest.mark.slow
def test_realtime_rows_take_their_big_m_from_the_supports() -> None:
    """The same separation rows with and without the supports: the supports drop steps or faces
    (fewer face binaries) and shrink the big-Ms."""
    sc, params = _setup("sigma_x0.2")
    req = sc.requests[5]
    committed = []
    for r in sc.requests[:5]:
        res = plan_distributed(r, committed, params, choice=PlanChoice("dodecahedron", formulation="fast"))
        committed += list(res.plans)
    measured = {}
    for flag in (False, True):
        opts = dataclasses.replace(choices.REALTIME, directional_reach=flag)
        model = new_model("rows")
        uavs, _ = build_uavs(model, [req], params, opts)
        for obs in committed:
            fm.add_separation_fixed(model, uavs[0], obs, POLY, params, opts)
        big_m = [abs(coef) for cons in model.getConss() if cons.name.startswith("sep[")
                 for var, coef in model.getValsLinear(cons).items() if var.startswith("sep")]
        measured[flag] = (model.getNBinVars(), sum(big_m), len(big_m))
    (bins_box, m_box, rows_box), (bins_dir, m_dir, rows_dir) = measured[False], measured[True]
    assert bins_dir <= bins_box and rows_dir <= rows_box
    assert m_dir / max(rows_dir, 1) < m_box / max(rows_box, 1)
    assert choices.REALTIME.directional_reach and not choices.FAST.directional_reach
