"""Closed-loop tracking (common/planning/tracking.py): the gain, the covariance, radii, margins,
their independent re-derivation in the validator, the parameters, the planner and the plan file.

Independent checks: the Riccati gain against scipy's DARE solver when scipy is importable and,
always, against the Riccati fixed point and the validator's per-axis doubling algorithm; the
closed-loop covariance against a sample covariance of simulated deviations.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from atm4d.common.errors import ConfigError, PlanFormatError
from atm4d.common.outputs.planfile import run_from_dict, run_to_dict
from atm4d.common.params import Params, Tracking, Vehicle
from atm4d.common.planning import motion, tracking
from atm4d.common.planning.run import run_scenario
from atm4d.common.types import UavRequest
from atm4d.common import validator

CLOSED = Params().replace(safety={"uncertainty": "closed_loop"})
VEHICLES = [Vehicle(), Vehicle(mass_kg=1.5, air_resistance=0.25, sigma_alpha_m_s2=(0.05, 0.2, 0.1)),
            Vehicle(mass_kg=7.0, air_resistance=0.0, noise_reading="std")]
WEIGHTS = [(1.0, 1.0, 1.0), (10.0, 0.0, 3.0), (0.5, 2.0, 0.1)]


def _riccati_residual(vehicle: Vehicle, dt: float, qp: float, qv: float, r: float, k: np.ndarray) -> float:
    """|P - (Q + A'PA - A'PB K)| for the P that K implies, with K = (R + B'PB)^-1 B'PA solved for P
    by iterating the (stabilising) closed-loop Lyapunov equation P = Q + K'RK + Acl' P Acl."""
    a, b, _ = motion.system_matrices(vehicle, dt)
    q = np.diag([qp] * 3 + [qv] * 3)
    rm = r * np.eye(3)
    acl = a - b @ k
    p = np.zeros((6, 6))
    for _ in range(20000):
        p = q + k.T @ rm @ k + acl.T @ p @ acl
    k_again = np.linalg.solve(rm + b.T @ p @ b, b.T @ p @ a)
    return float(np.max(np.abs(k_again - k)))


@pytest.mark.parametrize("vehicle", VEHICLES)
@pytest.mark.parametrize("weights", WEIGHTS)
def test_lqr_gain_is_the_riccati_fixed_point(vehicle, weights):
    k = tracking.lqr_gain(vehicle, 1.0, *weights)
    assert k.shape == (3, 6)
    assert _riccati_residual(vehicle, 1.0, *weights, k) < 1e-8
    a, b, _ = motion.system_matrices(vehicle, 1.0)
    assert np.max(np.abs(np.linalg.eigvals(a - b @ k))) < 1.0


@pytest.mark.parametrize("vehicle", VEHICLES)
@pytest.mark.parametrize("weights", WEIGHTS)
def test_lqr_gain_matches_scipy(vehicle, weights):
    sl = pytest.importorskip("scipy.linalg")
    qp, qv, r = weights
    a, b, _ = motion.system_matrices(vehicle, 0.5)
    p = sl.solve_discrete_are(a, b, np.diag([qp] * 3 + [qv] * 3), r * np.eye(3))
    want = np.linalg.solve(r * np.eye(3) + b.T @ p @ b, b.T @ p @ a)
    np.testing.assert_allclose(tracking.lqr_gain(vehicle, 0.5, *weights), want, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("vehicle", VEHICLES)
@pytest.mark.parametrize("weights", WEIGHTS)
@pytest.mark.parametrize("rate_limit", ["planned", "applied"])
def test_validator_rederives_gain_radii_and_margins(vehicle, weights, rate_limit):
    qp, qv, r = weights
    params = CLOSED.replace(tracking={"q_position": qp, "q_velocity": qv, "r_force": r, "rate_limit": rate_limit})
    mine = tracking.tracking_model(vehicle, params)
    theirs = validator.closed_loop_model(vehicle, params)
    np.testing.assert_allclose(theirs.gain, mine.gain, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(theirs.radii_m, mine.radii_m, rtol=1e-8, atol=1e-10)
    assert theirs.control_margin_n == pytest.approx(mine.control_margin_n, rel=1e-8)
    assert theirs.rate_margin_n == pytest.approx(mine.rate_margin_n, rel=1e-8, abs=1e-12)
    if rate_limit == "planned":
        assert mine.rate_margin_n == 0.0
    else:
        assert 0 < mine.rate_margin_n <= params.tracking.rate_share_max * vehicle.du_max_n
        assert mine.rate_margin_n == pytest.approx(min(mine.rate_cover_n, 0.5 * vehicle.du_max_n))


def test_paper_numbers_closed_loop_radius_levels_off():
    """Section 6.1 vehicle, LQR Q = I, R = I: r_t levels off near 3.75 m (open loop r_20 = 12.19 m)."""
    m = tracking.tracking_model(CLOSED.vehicle, CLOSED)
    open_r = motion.safety_radii(CLOSED.vehicle, CLOSED.planning, CLOSED.safety)
    assert open_r[20] == pytest.approx(12.19, abs=0.01)
    assert m.radii_m[0] == 0.0
    assert m.radii_m.max() == pytest.approx(3.75, abs=0.01)
    assert np.all(np.diff(m.radii_m) >= -1e-12)  # from Xi_0 = 0 the covariance only grows to its limit
    assert m.radii_m[20] - m.radii_m[10] < 5e-3  # ... and has converged
    assert m.control_margin_n == pytest.approx(3.01, abs=0.01)
    assert m.rate_cover_n == pytest.approx(2.49, abs=0.01)  # > Delta-u = 1 N: cannot be subtracted


def test_closed_loop_covariance_matches_simulated_deviations():
    veh = VEHICLES[1]
    k = tracking.feedback_gain(veh, CLOSED)
    xi = tracking.closed_loop_covariances(veh, 1.0, 8, k)
    a, b, g = motion.system_matrices(veh, 1.0)
    rng = np.random.default_rng(5)
    e = np.zeros((200_000, 6))
    std = np.sqrt(veh.noise_variances_m2_s4)
    for _ in range(8):
        e = e @ (a - b @ k).T + (rng.standard_normal((len(e), 3)) * std) @ g.T
    np.testing.assert_allclose(np.cov(e.T), xi[8], rtol=0.03, atol=5e-3)  # sampling error ~0.003


def test_explicit_gain_is_used_and_checked():
    k = np.hstack([0.5 * np.eye(3), 0.7 * np.eye(3)])
    params = CLOSED.replace(tracking={"gain": k.tolist()})
    m = tracking.tracking_model(params.vehicle, params)
    np.testing.assert_array_equal(m.gain, k)
    np.testing.assert_array_equal(validator.feedback_gain_n(params.vehicle, params), k)
    unstable = CLOSED.replace(tracking={"gain": (-np.hstack([np.eye(3), np.eye(3)])).tolist()})
    with pytest.raises(ConfigError, match="not stable"):
        tracking.tracking_model(unstable.vehicle, unstable)
    huge = CLOSED.replace(vehicle={"sigma_alpha_m_s2": (10.0, 10.0, 10.0)})  # m_u ~ 30 N > u_max
    with pytest.raises(ConfigError, match="no force"):
        tracking.tracking_model(huge.vehicle, huge)


@pytest.mark.parametrize("bad", [
    {"q_position": -1.0}, {"r_force": 0.0}, {"margin_confidence": 1.0}, {"rate_limit": "both"},
    {"rate_share_max": 1.0}, {"rate_share_max": 0.0}, {"gain": [[1.0] * 6] * 2}, {"gain": [[1.0] * 5] * 3},
    {"gain": [[float("nan")] * 6] * 3}, {"gain": "K"},
])
def test_tracking_params_are_validated(bad):
    with pytest.raises(ConfigError, match="Tracking"):
        Tracking(**bad)


def test_uncertainty_is_validated_and_open_loop_dict_is_unchanged():
    with pytest.raises(ConfigError, match="uncertainty"):
        Params().replace(safety={"uncertainty": "feedback"})
    d = Params().to_dict()
    assert set(d) == {"airspace", "vehicle", "safety", "planning"} and "uncertainty" not in d["safety"]
    assert Params.from_dict(d) == Params()
    c = CLOSED.replace(tracking={"gain": np.hstack([np.eye(3), np.eye(3)]).tolist(), "rate_limit": "applied"})
    dc = c.to_dict()
    assert dc["safety"]["uncertainty"] == "closed_loop" and dc["tracking"]["rate_limit"] == "applied"
    assert Params.from_dict(dc) == c
    assert set(Params().to_dict(full=True)) == {"airspace", "vehicle", "safety", "planning", "tracking"}


def test_applied_force_saturation():
    veh = Vehicle()
    rng = np.random.default_rng(1)
    nominal = rng.normal(size=(5000, 3)) * 4
    feedback = rng.normal(size=(5000, 3)) * 4
    prev = rng.normal(size=(5000, 3))
    prev *= np.minimum(1.0, veh.u_max_n / np.linalg.norm(prev, axis=1))[:, None]
    force, cut = tracking.applied_force(nominal, feedback, prev, veh, rate_bound=True)
    assert np.all(np.linalg.norm(force, axis=1) <= veh.u_max_n + 1e-9)
    assert np.all(np.linalg.norm(force - prev, axis=1) <= veh.du_max_n + 1e-9)
    untouched = ~cut
    np.testing.assert_array_equal(force[untouched], (nominal + feedback)[untouched])
    assert cut.any() and untouched.any()
    f2, cut2 = tracking.applied_force(np.zeros((1, 3)), np.array([[0.1, 0, 0]]), None, veh, rate_bound=False)
    assert not cut2.any() and np.array_equal(f2, [[0.1, 0, 0]])


@pytest.fixture(scope="module")
def closed_run():
    reqs = [UavRequest("a", (-12, 0, 0, 1, 0, 0), (12, 0, 0)), UavRequest("b", (12, 0.5, 0, -1, 0, 0), (-12, 0, 0))]
    params = CLOSED.replace(planning={"time_limit_s": 30.0})
    return run_scenario(reqs, params, mode="distributed")


@pytest.mark.slow
def test_planner_uses_closed_loop_radii_and_tightened_limits(closed_run):
    assert len(closed_run.admitted) == 2
    veh = closed_run.params.vehicle
    m = tracking.tracking_model(veh, closed_run.params)
    for o in closed_run.admitted:
        p = o.plan
        assert p.uncertainty == "closed_loop"
        np.testing.assert_array_equal(p.radii_m, m.radii_m)
        np.testing.assert_array_equal(p.feedback_gain, m.gain)
        assert np.linalg.norm(p.controls_n, axis=1).max() <= veh.u_max_n - m.control_margin_n + 1e-6
    assert validator.validate_run(closed_run) == []


@pytest.mark.slow
def test_validator_refuses_a_plan_that_breaks_the_closed_loop_model(closed_run):
    p = closed_run.admitted[0].plan
    params = closed_run.params
    wrong_gain = dataclasses.replace(p, feedback_gain=p.feedback_gain * 1.01)
    kinds = {v.kind for v in validator.check_plans([wrong_gain], params)}
    assert "tracking" in kinds
    wrong_margin = dataclasses.replace(p, control_margin_n=0.0)
    assert "tracking" in {v.kind for v in validator.check_plans([wrong_margin], params)}
    open_radii = dataclasses.replace(p, radii_m=motion.safety_radii(p.vehicle, params.planning, params.safety))
    assert "radii" in {v.kind for v in validator.check_plans([open_radii], params)}
    # the open-loop run's params do not accept a closed-loop plan
    assert "tracking" in {v.kind for v in validator.check_plans([p], Params())}
    # a nominal force inside u_max but inside the feedback margin is refused
    m = tracking.tracking_model(p.vehicle, params)
    u = np.array(p.controls_n)
    u[3] = [p.vehicle.u_max_n - 0.5 * m.control_margin_n, 0.0, 0.0]
    means = motion.propagate_means(np.array(p.start_state), u, p.vehicle, 1.0)
    strong = dataclasses.replace(p, controls_n=u, mean_states=means)
    bad = [v for v in validator.check_plans([strong], params) if v.kind == "control"]
    assert bad and bad[0].step == 3 and "margin" in bad[0].detail


@pytest.mark.slow
def test_plan_file_round_trip_with_tracking_fields(closed_run):
    d = run_to_dict(closed_run)
    entry = d["uavs"][0]
    assert entry["uncertainty"] == "closed_loop" and len(entry["feedback_gain"]) == 3
    assert entry["control_margin_n"] > 0 and entry["rate_margin_n"] == 0.0
    back = run_from_dict(d)
    p0, p1 = closed_run.admitted[0].plan, back.admitted[0].plan
    np.testing.assert_array_equal(p0.feedback_gain, p1.feedback_gain)
    assert p1.control_margin_n == p0.control_margin_n and p1.uncertainty == "closed_loop"
    del entry["rate_margin_n"]
    with pytest.raises(PlanFormatError, match="rate_margin_n"):
        run_from_dict(d)


def test_swarm_summary_reports_deviation_over_radius():
    from atm4d.swarm.result import AgentInfo, SwarmResult

    agents = []
    for i, ratio in enumerate((0.4, 0.73)):
        a = AgentInfo(f"u{i}", i, 100 + i, returncode=0)
        a.take_summary({"status": "flown", "uncertainty": "closed_loop", "max_deviation_m": 2.0 + i,
                        "max_deviation_ratio": ratio, "saturated_steps": i})
        agents.append(a)
    res = SwarmResult(True, None, agents, 1, 0, {}, 1.0, 0.5, [])
    (line,) = [x for x in res.summary_lines() if x.startswith("flown:")]
    assert "closed_loop" in line and "0.730 (u1)" in line and "3.000 m" in line and "steps 1" in line


def test_a_gain_without_room_is_refused_when_the_scenario_loads():
    from atm4d.scenarios.loader import load_scenario

    with pytest.raises(ConfigError, match="no force"):
        load_scenario("toy_6_2", overrides={"safety": {"uncertainty": "closed_loop"},
                                            "vehicle": {"sigma_alpha_m_s2": [10.0, 10.0, 10.0]}})
    with pytest.raises(ConfigError, match="not stable"):
        load_scenario("toy_6_2", overrides={"safety": {"uncertainty": "closed_loop"},
                                            "tracking": {"gain": [[-1.0] * 6] * 3}})
    load_scenario("toy_6_2", overrides={"vehicle": {"sigma_alpha_m_s2": [10.0, 10.0, 10.0]}})  # open loop: no gain


def test_the_plan_reaches_only_as_far_as_the_force_it_may_use():
    from atm4d.common.planning.motion import top_speed_m_s, travel_bound_m
    from atm4d.common.planning.tracking import planning_vehicle, tracking_model

    p = Params()
    assert planning_vehicle(p.vehicle, p) is p.vehicle  # open loop: the paper's limits, its reach unchanged
    cl = p.replace(safety={"uncertainty": "closed_loop"})
    v = planning_vehicle(cl.vehicle, cl)
    m_u = tracking_model(cl.vehicle, cl).control_margin_n
    assert v.u_max_n == pytest.approx(cl.vehicle.u_max_n - m_u) and v.du_max_n == cl.vehicle.du_max_n  # planned
    assert top_speed_m_s(v, 1.0) == pytest.approx(2.91, abs=0.01)  # 4.17 m/s with the full 10 N
    assert travel_bound_m(v, 1.0, 25, 0.0)[-1] < travel_bound_m(cl.vehicle, 1.0, 25, 0.0)[-1]
