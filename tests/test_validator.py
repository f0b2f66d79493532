"""Tests of the independent plan validator (common/validator.py).

Correct plans are built without the planner: controls are chosen by hand, the means are propagated
with atm4d.common.planning.motion, the radii come from atm4d.common.planning.motion.safety_radii and the target is put where the
UAV ends. Violations are then seeded one at a time and must be reported with the right kind, ids
and step.
"""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from atm4d.common.choices import PlanChoice
from atm4d.common.planning import motion
from atm4d.common import validator
from atm4d.common.params import Params, Vehicle
from atm4d.common.types import RunResult, UavOutcome, UavPlan, UavRequest
from atm4d.common.validator import Violation, check_plans, validate_run

T = 10


def make_params(**sections) -> Params:
    base = Params().replace(airspace={"edge_m": 200.0, "target_edge_m": 2.0}, planning={"horizon_steps": T})
    return base.replace(**sections) if sections else base


def ramp(axis: int = 0, sign: float = 1.0, n: int = T) -> np.ndarray:
    """Controls ramping up and down within du_max = 1 N: 1,2,3,3,2,1,0,... along one axis."""
    u = np.zeros((n, 3))
    prof = [1.0, 2.0, 3.0, 3.0, 2.0, 1.0] + [0.0] * max(0, n - 6)
    u[:, axis] = sign * np.array(prof[:n])
    return u


def arrival_of(pos: np.ndarray, target, half: float) -> int:
    inside = np.max(np.abs(pos - np.asarray(target)), axis=1) <= half
    out = np.flatnonzero(~inside)
    return 0 if out.size == 0 else int(out[-1]) + 1


def make_plan(uav_id, start, controls, params, vehicle=None, target=None) -> UavPlan:
    """A correct plan: means and radii from atm4d.common.planning.motion, target = final position unless given."""
    vehicle = params.vehicle if vehicle is None else vehicle
    controls = np.asarray(controls, dtype=float)
    means = motion.propagate_means(np.asarray(start, dtype=float), controls, vehicle, params.planning.dt_s)
    radii = motion.safety_radii(vehicle, dataclasses.replace(params.planning, horizon_steps=len(controls)),
                                params.safety)
    target = means[-1, :3] if target is None else np.asarray(target, dtype=float)
    arrival = arrival_of(means[:, :3], target, 0.5 * params.airspace.target_edge_m)
    return UavPlan(uav_id, vehicle, tuple(start), tuple(target), controls, means, radii, arrival)


def replace_arrays(plan: UavPlan, **changes) -> UavPlan:
    return dataclasses.replace(plan, **changes)


def two_far_plans(params):
    a = make_plan("A", (-20.0, 0, 0, 0, 0, 0), ramp(0, +1), params)
    b = make_plan("B", (20.0, 0, 0, 0, 0, 0), ramp(0, -1), params)
    return a, b


def kinds(vs):
    return sorted({v.kind for v in vs})


# ------------------------------------------------------------------------------------------------
# independence and the re-derived maths
# ------------------------------------------------------------------------------------------------


def test_validator_does_not_import_the_planner_stack():
    src = Path(validator.__file__).read_text()
    imported = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
            imported.update(a.name for a in node.names)
        elif isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
    for forbidden in ("motion", "formulation", "planner", "scipy"):
        assert not any(forbidden in name for name in imported), (forbidden, imported)


@pytest.mark.parametrize("conf", [1e-6, 0.01, 0.3, 0.5, 0.9, 0.99, 0.99999, 0.9999999])
def test_chi2_quantile_matches_motion_and_inverts_the_cdf(conf):
    k = validator.chi2_3_quantile(conf)
    assert k == pytest.approx(motion.k_epsilon(conf), rel=1e-9)
    assert motion.chi2_3_cdf(k) == pytest.approx(conf, rel=1e-12, abs=1e-15)
    if conf > 0.5:  # the upper tail is hit to full relative precision
        assert validator._chi2_3_sf(k) == pytest.approx(1.0 - conf, rel=1e-12)


def test_chi2_quantile_known_value_and_bad_input():
    assert validator.chi2_3_quantile(0.99999) == pytest.approx(25.90174974, abs=1e-7)
    with pytest.raises(ValueError):
        validator.chi2_3_quantile(1.0)


@pytest.mark.parametrize(
    "vehicle",
    [
        Vehicle(),
        Vehicle(air_resistance=0.0, sigma_alpha_m_s2=(0.1, 0.3, 0.2)),
        Vehicle(noise_reading="std", air_resistance=0.35, mass_kg=1.3, sigma_alpha_m_s2=(0.2, 0.05, 0.1)),
    ],
)
@pytest.mark.parametrize("dt", [1.0, 0.4])
def test_dynamics_and_radii_agree_with_motion(vehicle, dt):
    rng = np.random.default_rng(7)
    params = Params().replace(planning={"dt_s": dt, "horizon_steps": 15})
    u = rng.normal(scale=3.0, size=(15, 3))
    x0 = rng.normal(scale=5.0, size=6)
    ours = validator.mean_trajectory(x0, u, vehicle, dt)
    np.testing.assert_allclose(ours, motion.propagate_means(x0, u, vehicle, dt), rtol=1e-12, atol=1e-12)
    r = validator.safety_radii_m(vehicle, params)
    ref = motion.safety_radii(vehicle, params.planning, params.safety)
    assert r[0] == 0.0
    np.testing.assert_allclose(r, ref, rtol=1e-10, atol=0)
    xi = motion.state_covariances(vehicle, dt, 15)
    np.testing.assert_allclose(validator.position_variances(vehicle, dt, 15),
                               np.diagonal(xi[:, :3, :3], axis1=1, axis2=2), rtol=1e-12, atol=1e-15)


# ------------------------------------------------------------------------------------------------
# correct plans pass
# ------------------------------------------------------------------------------------------------


def test_correct_far_apart_plans_pass():
    params = make_params()
    a, b = two_far_plans(params)
    assert a.arrival_step > 0 and b.arrival_step > 0
    assert check_plans([a, b], params) == []
    assert check_plans([a], params, against=[b]) == []


def test_tiny_numerical_noise_is_tolerated():
    params = make_params()
    a, b = two_far_plans(params)
    m = a.mean_states.copy()
    m[1:] += 1e-9
    assert check_plans([replace_arrays(a, mean_states=m), b], params) == []


def test_plans_with_their_own_vehicles_pass():
    params = make_params()
    heavy = Vehicle(mass_kg=5.0, sigma_alpha_m_s2=(0.3, 0.1, 0.2), chassis_radius_m=0.5)
    a = make_plan("A", (-20.0, 0, 0, 0, 0, 0), ramp(0, +1), params, vehicle=heavy)
    b = make_plan("B", (20.0, 0, 0, 0, 0, 0), ramp(0, -1), params)
    assert check_plans([a, b], params) == []
    # the same stored data with the default vehicle has different dynamics and radii
    wrong = dataclasses.replace(a, vehicle=params.vehicle)
    assert {"dynamics", "radii"} <= set(kinds(check_plans([wrong], params)))


# ------------------------------------------------------------------------------------------------
# seeded violations
# ------------------------------------------------------------------------------------------------


def test_shifted_mean_is_a_dynamics_violation_at_that_step():
    params = make_params()
    a, b = two_far_plans(params)
    m = a.mean_states.copy()
    m[4, 1] += 0.01
    vs = check_plans([replace_arrays(a, mean_states=m), b], params)
    assert [(v.kind, v.uav_ids, v.step) for v in vs] == [("dynamics", ("A",), 4)]
    assert vs[0].excess == pytest.approx(0.01, rel=1e-6)


def test_start_mismatch():
    params = make_params()
    a, _ = two_far_plans(params)
    m = a.mean_states.copy()
    m[0, 0] += 0.5
    vs = check_plans([replace_arrays(a, mean_states=m)], params)
    assert [(v.kind, v.step) for v in vs] == [("start", 0)]


def test_control_limit():
    params = make_params()
    u = np.zeros((T, 3))
    u[:, 2] = np.arange(2.0, 12.0)  # 2..11 N: rate 1 N each step, above u_max = 10 N at step 9
    a = make_plan("A", (0.0, 0, -50, 0, 0, 0), u, params)
    vs = check_plans([a], params)
    assert [(v.kind, v.uav_ids, v.step) for v in vs] == [("control", ("A",), 9)]
    assert vs[0].excess == pytest.approx(1.0)


def test_rate_limit():
    params = make_params()
    u = np.zeros((T, 3))
    u[3:5, 1] = 1.5  # jumps of 1.5 N at steps 3 (0 -> 1.5) and 5 (1.5 -> 0)
    a = make_plan("A", (0.0, 0, 0, 0, 0, 0), u, params)
    vs = check_plans([a], params)
    assert [(v.kind, v.step) for v in vs] == [("rate", 3), ("rate", 5)]
    assert all(v.excess == pytest.approx(0.5) for v in vs)


def test_first_control_rate_only_when_requested():
    params = make_params()
    u = ramp(0, +1)
    u[:, 0] += 1.0  # u_0 = 2 N; consecutive steps still differ by <= 1 N
    a = make_plan("A", (0.0, 0, 0, 0, 0, 0), u, params)
    prev = {"A": (0.0, 0.0, 0.0)}
    assert check_plans([a], params, prev_controls=prev) == []  # first_control = "free"
    strict = params.replace(planning={"first_control": "rate_from_previous"})
    vs = check_plans([a], strict, prev_controls=prev)
    assert [(v.kind, v.step) for v in vs] == [("rate", 0)]
    assert check_plans([a], strict, prev_controls={"A": (1.5, 0.0, 0.0)}) == []
    assert check_plans([a], strict) == []  # no previous control known: nothing to check


def test_speed_limit():
    params = make_params()
    slow = dataclasses.replace(params.vehicle, v_max_m_s=1.0)
    a = make_plan("A", (0.0, 0, 0, 0, 0, 0), ramp(0, +1), params, vehicle=slow)
    speeds = np.linalg.norm(a.mean_states[:, 3:], axis=1)
    expected = [t for t in range(1, T + 1) if speeds[t] > 1.0]
    assert expected  # the ramp reaches 1.2 m/s
    vs = check_plans([a], params)
    assert [(v.kind, v.step) for v in vs] == [("speed", t) for t in expected]


def test_airspace():
    params = make_params(airspace={"edge_m": 6.0, "target_edge_m": 2.0})
    a = make_plan("A", (0.0, 0, 0, 0, 0, 0), ramp(0, +1), params)  # flies to x ~ 5 m > 3 m
    xs = np.abs(a.mean_states[:, 0])
    expected = [t for t in range(T + 1) if xs[t] > 3.0]
    assert expected
    vs = check_plans([a], params)
    assert [(v.kind, v.step) for v in vs] == [("airspace", t) for t in expected]


def test_target_not_reached():
    params = make_params()
    a, _ = two_far_plans(params)
    far = dataclasses.replace(a, target_m=tuple(np.array(a.target_m) + (0.0, 5.0, 0.0)))
    vs = check_plans([far], params)
    assert [(v.kind, v.uav_ids, v.step) for v in vs] == [("target", ("A",), T)]
    assert vs[0].excess == pytest.approx(4.0)


def test_wrong_radii():
    params = make_params()
    a, b = two_far_plans(params)
    r = a.radii_m.copy()
    r[5] *= 1.01
    vs = check_plans([b, replace_arrays(a, radii_m=r)], params)
    assert [(v.kind, v.uav_ids, v.step) for v in vs] == [("radii", ("A",), 5)]
    r = a.radii_m.copy()
    r[5] *= 1 + 1e-8  # within the 1e-6 relative tolerance
    assert check_plans([replace_arrays(a, radii_m=r)], params) == []


@pytest.mark.parametrize("delta", [-1, 1])
def test_wrong_arrival_step(delta):
    params = make_params()
    a, _ = two_far_plans(params)
    bad = dataclasses.replace(a, arrival_step=a.arrival_step + delta)
    vs = check_plans([bad], params)
    assert [(v.kind, v.uav_ids) for v in vs] == [("arrival", ("A",))]


def test_arrival_step_must_stay_inside():
    """A UAV passing through its target and leaving again has not arrived at that pass."""
    params = make_params()
    u = np.zeros((T, 3))
    u[:4, 0] = [1.0, 2.0, 2.0, 1.0]  # out ...
    u[5:9, 0] = [-1.0, -2.0, -2.0, -1.0]  # ... and back near the start
    plan = make_plan("A", (0.0,) * 6, u, params)
    assert check_plans([plan], params) == []
    dev = np.max(np.abs(plan.mean_states[:, :3] - np.array(plan.target_m)), axis=1)
    assert dev[0] <= 1.0 and dev.max() > 1.0  # starts inside its target cube, leaves, comes back
    assert plan.arrival_step > 1
    vs = check_plans([dataclasses.replace(plan, arrival_step=0)], params)
    assert [v.kind for v in vs] == ["arrival"]


def test_too_close_pair_lists_both_ids_and_every_step():
    params = make_params()
    a = make_plan("A", (-20.0, 0, 0, 0, 0, 0), ramp(0, +1), params)
    b = make_plan("B", (-20.0, 3.0, 0, 0, 0, 0), ramp(0, +1), params)  # 3 m apart all along
    need = 2.0 * a.radii_m + params.safety.separation_m
    expected = [t for t in range(T + 1) if need[t] > 3.0]
    assert expected[0] == 1 and expected[-1] == T  # r_0 = 0: 3 m > 2 m at t = 0
    vs = check_plans([a, b], params)
    assert all(v.kind == "separation" and v.uav_ids == ("A", "B") for v in vs)
    assert [v.step for v in vs] == expected
    assert vs[-1].excess == pytest.approx(need[T] - 3.0, rel=1e-9)
    assert check_plans([a, b], params, separation=False) == []
    # against: the checked plan vs a committed one
    vs2 = check_plans([b], params, against=[a])
    assert [(v.uav_ids, v.step) for v in vs2] == [(("B", "A"), t) for t in expected]


def test_chassis_radius_enters_d_min():
    params = make_params(safety={"separation_m": 0.0})
    a = make_plan("A", (0.0, 0, 0, 0, 0, 0), np.zeros((T, 3)), params, target=(0.0, 0, 0))
    b = make_plan("B", (1.0, 0, 0, 0, 0, 0), np.zeros((T, 3)), params, target=(1.0, 0, 0))
    vs = check_plans([a, b], params)
    assert [v.step for v in vs] == list(range(1, T + 1))  # r_0 = 0 and d_min = 0: step 0 is fine
    # with a chassis radius of 1.2 m, d_min = 1.2 m > 1 m already at step 0
    fat = dataclasses.replace(params.vehicle, chassis_radius_m=1.2)
    a2 = make_plan("A", (0.0, 0, 0, 0, 0, 0), np.zeros((T, 3)), params, vehicle=fat, target=(0.0, 0, 0))
    vs = check_plans([a2, b], params)
    assert [v.step for v in vs] == list(range(0, T + 1))
    assert vs[0].excess == pytest.approx(0.2)


def test_scope_until_arrival_stops_checking_after_the_first_arrival():
    params = make_params()
    parked = make_plan("P", (-15.0, 0, 0, 0, 0, 0), np.zeros((T, 3)), params, target=(-15.0, 0, 0))
    assert parked.arrival_step == 0
    u = np.zeros((T, 3))
    u[:, 0] = [1, 2, 3, 4, 5, 5, 4, 3, 2, 1]
    mover = make_plan("M", (-21.0, 0, 0, 0, 0, 0), u, params)  # -21 m -> -8.5 m: through P
    vs = check_plans([parked, mover], params)
    assert vs and all(v.kind == "separation" and v.step > 0 for v in vs)
    until = params.replace(safety={"scope": "until_arrival"})
    assert check_plans([parked, mover], until) == []
    assert validator.pair_last_step(parked, mover, until) == 0
    assert validator.pair_last_step(parked, mover, params) == T


def test_horizon_mismatch_and_every_violation_listed():
    params = make_params()
    short = make_plan("S", (0.0, 0, 0, 0, 0, 0), ramp(0, +1, n=8), params)
    vs = check_plans([short], params)
    assert [v.kind for v in vs] == ["horizon"]
    a, b = two_far_plans(params)
    m = a.mean_states.copy()
    m[2] += 1.0
    r = a.radii_m.copy()
    r[3] = 0.0
    bad = dataclasses.replace(a, mean_states=m, radii_m=r, arrival_step=0)
    vs = check_plans([bad, b], params)
    assert kinds(vs) == ["arrival", "dynamics", "radii"]


def test_nan_and_duplicates():
    params = make_params()
    a, b = two_far_plans(params)
    m = a.mean_states.copy()
    m[3, 0] = math.nan
    vs = check_plans([replace_arrays(a, mean_states=m), b], params)
    assert [(v.kind, v.uav_ids) for v in vs] == [("finite", ("A",))]
    vs = check_plans([a, a], params)
    assert "duplicate" in kinds(vs)
    assert "duplicate" in kinds(check_plans([a], params, against=[a]))


def test_against_plans_are_not_checked_themselves():
    params = make_params()
    a, b = two_far_plans(params)
    r = b.radii_m.copy()
    r[4] = 99.0  # wrong, but b is only an obstacle here
    assert check_plans([a], params, against=[replace_arrays(b, radii_m=r)]) == []


def test_violation_str_is_readable():
    v = Violation("separation", ("A", "B"), 7, "distance 3 m < 5 m", 2.0)
    s = str(v)
    assert "separation" in s and "A" in s and "B" in s and "step 7" in s and "3 m < 5 m" in s
    assert "step" not in str(Violation("arrival", ("A",), None, "x", 1.0))


# ------------------------------------------------------------------------------------------------
# validate_run
# ------------------------------------------------------------------------------------------------


def _run(plans, params, variant, prev=None):
    outs = []
    for p in plans:
        veh = None if p.vehicle == params.vehicle else p.vehicle
        req = UavRequest(p.uav_id, p.start_state, p.target_m, vehicle=veh,
                         prev_control_n=None if prev is None else prev.get(p.uav_id))
        outs.append(UavOutcome(req, True, p, "", 0.1))
    rejected = UavRequest("R", (0.0,) * 6, (1.0, 1.0, 1.0))
    outs.append(UavOutcome(rejected, False, None, "infeasible", 0.2))
    return RunResult(params, "distributed", tuple(o.request.uav_id for o in outs), tuple(outs), PlanChoice(variant))


def test_validate_run_skips_separation_only_for_bound():
    params = make_params()
    a = make_plan("A", (-20.0, 0, 0, 0, 0, 0), ramp(0, +1), params)
    b = make_plan("B", (-20.0, 3.0, 0, 0, 0, 0), ramp(0, +1), params)
    far_a, far_b = two_far_plans(params)
    assert validate_run(_run([far_a, far_b], params, "dodecahedron")) == []
    assert kinds(validate_run(_run([a, b], params, "dodecahedron"))) == ["separation"]
    assert kinds(validate_run(_run([a, b], params, "optimum"))) == ["separation"]
    assert validate_run(_run([a, b], params, "bound")) == []
    # non-separation checks still run for bound plans
    r = a.radii_m.copy()
    r[2] += 1.0
    assert kinds(validate_run(_run([replace_arrays(a, radii_m=r), b], params, "bound"))) == ["radii"]


def test_validate_run_uses_request_prev_controls_and_consistency():
    params = make_params(planning={"horizon_steps": T, "first_control": "rate_from_previous"})
    u = ramp(0, +1)
    u[:, 0] += 1.0
    a = make_plan("A", (0.0, 0, 0, 0, 0, 0), u, params)
    vs = validate_run(_run([a], params, "dodecahedron", prev={"A": (0.0, 0.0, 0.0)}))
    assert [(v.kind, v.step) for v in vs] == [("rate", 0)]
    run = _run([a], params, "dodecahedron")
    bad = dataclasses.replace(run.outcomes[0], plan=None)
    run2 = dataclasses.replace(run, outcomes=(bad,) + run.outcomes[1:])
    assert [v.kind for v in validate_run(run2)] == ["request"]
    moved = dataclasses.replace(run.outcomes[0], request=dataclasses.replace(run.outcomes[0].request,
                                                                              target_m=(9.0, 9.0, 9.0)))
    run3 = dataclasses.replace(run, outcomes=(moved,) + run.outcomes[1:])
    assert [v.kind for v in validate_run(run3)] == ["request"]
