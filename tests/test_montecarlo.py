"""Tests of the vectorised Monte Carlo (common/montecarlo.py) on two-UAV plans of known geometry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from atm4d.common.planning import motion
from atm4d.common.errors import ConfigError
from atm4d.common.planning.montecarlo import MonteCarloResult, monte_carlo
from atm4d.common.params import Params
from atm4d.common.types import UavPlan
from atm4d.common.validator import check_plans, pair_last_step

T = 10
RUNS = 20_000


def make_params(**sections) -> Params:
    base = Params().replace(airspace={"edge_m": 200.0, "target_edge_m": 2.0}, planning={"horizon_steps": T})
    return base.replace(**sections) if sections else base


def make_plan(uav_id, start, controls, params, vehicle=None, target=None) -> UavPlan:
    vehicle = params.vehicle if vehicle is None else vehicle
    controls = np.asarray(controls, dtype=float)
    means = motion.propagate_means(np.asarray(start, dtype=float), controls, vehicle, params.planning.dt_s)
    radii = motion.safety_radii(vehicle, params.planning, params.safety)
    target = means[-1, :3] if target is None else np.asarray(target, dtype=float)
    inside = np.max(np.abs(means[:, :3] - target), axis=1) <= 0.5 * params.airspace.target_edge_m
    out = np.flatnonzero(~inside)
    arrival = 0 if out.size == 0 else int(out[-1]) + 1
    return UavPlan(uav_id, vehicle, tuple(start), tuple(target), controls, means, radii, arrival)


def straight(offset_y: float, params, sign: float = 1.0) -> UavPlan:
    """A UAV flying ~5 m along x with a bounded ramp of controls, at lateral offset y."""
    u = np.zeros((T, 3))
    u[:6, 0] = sign * np.array([1.0, 2.0, 3.0, 3.0, 2.0, 1.0])
    return make_plan(f"U{offset_y:g}", (-sign * 2.5, offset_y, 0.0, 0.0, 0.0, 0.0), u, params)


def test_far_apart_means_never_collide_and_geometry_is_recovered():
    params = make_params()
    a, b = straight(-20.0, params), straight(20.0, params)
    assert check_plans([a, b], params) == []
    res = monte_carlo([a, b], params, runs=RUNS, seed=1)
    assert isinstance(res, MonteCarloResult)
    assert res.pair_ids == ((a.uav_id, b.uav_id),)
    assert res.min_distance_m.shape == (RUNS, 1) and res.min_distance_m.dtype == np.float32
    assert res.collisions.tolist() == [0] and res.total_collisions == 0
    assert res.d_min_m.tolist() == [2.0]
    assert res.mean_min_distance_m[0] == pytest.approx(40.0)
    # at t = 0 both positions are exact: the minimum over steps never exceeds 40 m
    assert float(res.min_distance_m.max()) <= 40.0 + 1e-4
    assert float(np.median(res.min_distance_m)) == pytest.approx(40.0, abs=4.0)
    # the spheres never touch: 40 m - r_a - r_b needs a 7-sigma deviation along the x axis
    assert res.overall_min_distance_m > 40.0 - 2 * a.radii_m[-1]
    assert res.overall_min_distance_m == pytest.approx(float(res.min_distance_m.min()))
    assert res.bound_per_pair_step == pytest.approx(2 * params.safety.epsilon)
    text = res.summary()
    assert "20000 runs" in text and a.uav_id in text and "collisions" in text


def test_means_closer_than_d_min_collide():
    params = make_params()
    a, b = straight(0.0, params), straight(1.0, params)  # 1 m apart, d_min = 2 m
    assert {v.kind for v in check_plans([a, b], params)} == {"separation"}
    res = monte_carlo([a, b], params, runs=RUNS, seed=2)
    assert res.collisions[0] == RUNS  # at t = 0 they are exactly 1 m apart
    assert res.collisions_per_step[0, 0] == RUNS
    assert res.overall_min_distance_m < 2.0
    # later steps: noise spreads them, but 1 m means stay below 2 m in most runs
    assert 0 < res.collisions_per_step[0, T] < RUNS
    assert res.max_step_collision_rate == 1.0


def test_moderate_gap_collides_sometimes():
    """Means 4 m apart: safe at step 0 (r_0 = 0), noise makes a fraction of runs collide."""
    params = make_params()
    a, b = straight(0.0, params), straight(4.0, params)
    res = monte_carlo([a, b], params, runs=RUNS, seed=3)
    assert res.collisions_per_step[0, 0] == 0
    assert 0 < res.collisions[0] < RUNS
    assert res.max_step_collision_rate > 2 * params.safety.epsilon  # the plan is not safe


def test_outside_sphere_fraction_equals_eps_for_isotropic_noise():
    # with eps = 0.01 the fraction is measurable: the sphere equals the ellipsoid (isotropic Sigma)
    params = make_params(safety={"confidence": 0.99})
    a, b = straight(-20.0, params), straight(20.0, params)
    res = monte_carlo([a, b], params, runs=RUNS, seed=4)
    assert res.epsilon == pytest.approx(0.01)
    assert res.outside_fraction_uav == pytest.approx(0.01, rel=0.25)
    # at least one of two independent UAVs outside: 1 - (1 - eps)^2 <= 2 eps
    assert res.outside_fraction_pair == pytest.approx(1 - 0.99**2, rel=0.25)
    assert res.outside_fraction_pair <= res.bound_per_pair_step * 1.25


def test_outside_sphere_fraction_below_eps_for_anisotropic_noise():
    params = make_params(safety={"confidence": 0.99})
    veh = dataclasses.replace(params.vehicle, sigma_alpha_m_s2=(0.1, 0.01, 0.01))
    plan = make_plan("A", (0.0,) * 6, np.zeros((T, 3)), params, vehicle=veh, target=(0.0, 0.0, 0.0))
    res = monte_carlo([plan], params, runs=RUNS, seed=5)
    assert res.pair_ids == () and res.min_distance_m.shape == (RUNS, 0)
    # the sphere of radius sqrt(K lambda_max) encloses the ellipsoid: well below eps
    assert res.outside_fraction_uav < 0.5 * params.safety.epsilon


def test_default_eps_outside_fraction_is_of_eps_order():
    params = make_params()  # eps = 1e-5
    a, b = straight(-20.0, params), straight(20.0, params)
    res = monte_carlo([a, b], params, runs=RUNS, seed=6)
    assert res.outside_fraction_uav <= 5 * params.safety.epsilon
    assert res.outside_fraction_pair <= 5 * res.bound_per_pair_step


def test_deterministic_under_a_fixed_seed_and_progress():
    params = make_params()
    a, b = straight(0.0, params), straight(6.0, params)
    calls = []
    r1 = monte_carlo([a, b], params, runs=5_000, seed=11, chunk=2_000, progress=lambda d, n: calls.append((d, n)))
    r2 = monte_carlo([a, b], params, runs=5_000, seed=11, chunk=2_000)
    r3 = monte_carlo([a, b], params, runs=5_000, seed=12, chunk=2_000)
    assert calls == [(2_000, 5_000), (4_000, 5_000), (5_000, 5_000)]
    assert np.array_equal(r1.min_distance_m, r2.min_distance_m)
    assert np.array_equal(r1.collisions_per_step, r2.collisions_per_step)
    assert r1.outside_fraction_uav == r2.outside_fraction_uav
    assert not np.array_equal(r1.min_distance_m, r3.min_distance_m)


def test_scope_until_arrival_matches_the_validator():
    params = make_params()
    parked = make_plan("P", (0.0,) * 6, np.zeros((T, 3)), params, target=(0.0, 0.0, 0.0))
    u = np.zeros((T, 3))
    u[:, 0] = [1, 2, 3, 4, 5, 5, 4, 3, 2, 1]
    mover = make_plan("M", (-6.0, 0.0, 0.0, 0.0, 0.0, 0.0), u, params)  # -6 m -> +6.5 m: through P
    whole = monte_carlo([parked, mover], params, runs=2_000, seed=7)
    assert whole.collisions[0] > 0 and whole.last_step.tolist() == [T]
    until = params.replace(safety={"scope": "until_arrival"})
    res = monte_carlo([parked, mover], until, runs=2_000, seed=7)
    assert res.last_step.tolist() == [pair_last_step(parked, mover, until)] == [0]
    assert res.collisions.tolist() == [0]
    assert res.collisions_per_step[0, 1:].sum() == 0
    assert np.allclose(res.min_distance_m, 6.0)


def test_bad_arguments():
    params = make_params()
    a = straight(0.0, params)
    with pytest.raises(ConfigError):
        monte_carlo([a], params, runs=0)
    with pytest.raises(ConfigError):
        monte_carlo([], params, runs=10)
    short = make_plan("S", (0.0,) * 6, np.zeros((T - 2, 3)), params.replace(planning={"horizon_steps": T - 2}))
    with pytest.raises(ConfigError):
        monte_carlo([a, short], params, runs=10)
