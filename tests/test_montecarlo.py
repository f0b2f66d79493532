"""Tests of the vectorised Monte Carlo (common/planning/montecarlo.py) on two-UAV plans of known geometry."""

from __future__ import annotations

import dataclasses
import hashlib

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


# --------------------------------------------------------------------------- closed loop, bounds


def closed(plan: UavPlan, params: Params) -> UavPlan:
    from atm4d.common.planning.tracking import with_policy

    p = with_policy(plan, params)
    from atm4d.common.planning.tracking import plan_radii

    return dataclasses.replace(p, radii_m=plan_radii(p.vehicle, params))


def test_closed_loop_spheres_hold_one_minus_eps():
    """With u_bar - K e the deviation is Gaussian with the closed-loop covariance, so the 1-eps
    sphere (exact for isotropic noise) is left in a fraction eps of the samples (eps = 1e-2)."""
    params = make_params(safety={"confidence": 0.99, "uncertainty": "closed_loop"})
    a, b = closed(straight(-20.0, params), params), closed(straight(20.0, params), params)
    assert check_plans([a, b], params) == []
    res = monte_carlo([a, b], params, runs=RUNS, seed=4)
    assert res.uncertainty == ("closed_loop", "closed_loop")
    assert res.outside_fraction_uav == pytest.approx(0.01, rel=0.1)
    assert res.outside_per_step[:, 0].sum() == 0 and res.outside_per_step[:, 1:].min() > 0
    assert res.saturated_fraction == 0.0  # |u_bar| <= 3 N, m_u ~ 2 N at 99 %: never near 10 N
    # the open-loop spheres of the same plan would be left far less often: they are larger
    assert a.radii_m[-1] < motion.safety_radii(a.vehicle, params.planning, params.safety)[-1]
    assert "closed loop" in res.summary()


def test_saturation_is_counted():
    """A plan flown at the force limit leaves the feedback no room: it is cut, and counted."""
    params = make_params(safety={"uncertainty": "closed_loop"}, vehicle={"u_max_n": 3.5})
    p = closed(straight(0.0, params), params)  # |u_bar| up to 3 N, u_max 3.5 N: 0.5 N for the feedback
    assert p.control_margin_n > 0.5  # (the planner would refuse these controls: m_u ~ 3 N)
    res = monte_carlo([p], params, runs=2000, seed=1)
    assert 0.0 < res.saturated_fraction < 1.0
    assert res.saturated_per_step[0, 2:4].min() > 0  # the 3 N steps
    assert "saturated feedback" in res.summary()


def test_clopper_pearson_bounds_and_verdicts():
    from atm4d.common.planning import binomial

    n = 10**6
    assert binomial.upper_bound(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-12)
    assert binomial.lower_bound(0, n) == 0.0
    for k, nn in [(1, n), (20, n), (50, 100), (3, 7)]:
        u, lo = binomial.upper_bound(k, nn), binomial.lower_bound(k, nn)
        assert lo < k / nn < u
        # P(X <= k; u) = 0.05 and P(X >= k; lo) = 0.05, from the binomial sum directly
        pmf = lambda p, i: np.exp(  # noqa: E731
            np.sum(np.log(np.arange(nn - i + 1, nn + 1))) - np.sum(np.log(np.arange(1, i + 1)))
            + i * np.log(p) + (nn - i) * np.log1p(-p))
        assert sum(pmf(u, i) for i in range(k + 1)) == pytest.approx(0.05, rel=1e-6)
        assert 1 - sum(pmf(lo, i) for i in range(k)) == pytest.approx(0.05, rel=1e-6)
    stats = pytest.importorskip("scipy.stats")
    assert binomial.upper_bound(20, n) == pytest.approx(stats.beta.ppf(0.95, 21, n - 20), rel=1e-8)
    assert binomial.verdict(0, n, 2e-5) == "consistent"
    assert binomial.verdict(0, 1000, 2e-5) == "undecided"
    assert binomial.verdict(100, n, 2e-5) == "above"
    assert binomial.runs_needed(2e-5) == 149_786


def test_a_verdict_never_says_consistent_beside_a_rate_above_the_bound():
    params = make_params()
    a, b = straight(0.0, params), straight(1.0, params)  # 1 m apart: certain collisions
    res = monte_carlo([a, b], params, runs=2000, seed=2)
    text = res.summary(per_step=True)
    assert "ABOVE the bound" in text
    for line in text.splitlines():
        if "step 0:" in line.strip()[:8]:
            assert "ABOVE" in line and "consistent" not in line
    assert "<= eps" not in text and "<= 2 eps" not in text
    far = monte_carlo([straight(-20.0, params), straight(20.0, params)], params, runs=200, seed=2)
    assert "too few runs to tell" in far.summary() and "consistent with the bound" not in far.summary().split("\n")[3]


def test_too_few_runs_says_how_many_a_verdict_needs():
    from atm4d.common.planning import binomial
    from atm4d.common.planning.montecarlo import runs_for_verdict

    params = make_params()
    far = monte_carlo([straight(-20.0, params), straight(20.0, params)], params, runs=200, seed=2)
    need = binomial.runs_needed(2.0 * params.safety.epsilon)
    assert "too few runs for any verdict: 200 runs" in far.summary()
    assert f"needs >= {need} runs without a collision (rerun with {runs_for_verdict(params.safety.epsilon)} runs)" \
        in far.summary()
    enough = monte_carlo([straight(-20.0, params), straight(20.0, params)], params, runs=need, seed=2)
    assert "too few runs for any verdict" not in enough.summary()


@pytest.mark.parametrize("eps", [1e-5, 1e-4, 3e-6, 0.01])
def test_the_default_run_count_gives_a_verdict_in_whole_chunks(eps):
    from atm4d.common.planning import binomial
    from atm4d.common.planning.montecarlo import CHUNK, runs_for_verdict

    runs = runs_for_verdict(eps)
    assert runs % CHUNK == 0 and runs - CHUNK < binomial.runs_needed(2 * eps) <= runs
    assert binomial.verdict(0, runs, 2 * eps) == "consistent"
    assert runs_for_verdict(1e-5) == 150_000


# --------------------------------------------------------------------------- plans that start apart


def _digest(res: MonteCarloResult) -> str:
    """sha256 of every field a result had before plans could start on different steps."""
    h = hashlib.sha256()
    for name in ("runs", "seed", "chunk", "scope", "uav_ids", "pair_ids", "d_min_m", "last_step",
                 "mean_min_distance_m", "min_distance_m", "collisions", "collisions_per_step",
                 "outside_fraction_uav", "outside_fraction_pair", "epsilon", "bound_per_pair_step",
                 "overall_min_distance_m", "uncertainty", "rate_limit", "outside_per_step", "saturated_per_step",
                 "obstacle_collisions_per_step", "obstacle_collision_runs", "obstacles_hit",
                 "overall_min_obstacle_clearance_m", "obstacle_steps_tested"):
        v = getattr(res, name)
        if isinstance(v, np.ndarray):
            a = np.ascontiguousarray(v)
            h.update(f"{name}{a.dtype}{a.shape}".encode())
            h.update(a.tobytes())
        else:
            h.update(f"{name}{v!r}".encode())
    return h.hexdigest()[:16]


def test_plans_that_start_together_give_the_numbers_of_the_shared_step_loop():
    """Bit for bit the results of the sampler that ran every UAV on one step loop (the digests
    were taken from it): open loop with a time-windowed obstacle; closed loop with saturation
    under the applied rate limit, scope dwell, pairs of different scopes, all departing on step 5."""
    from atm4d.common.obstacles import Obstacle

    p = make_params(airspace={"edge_m": 200.0, "target_edge_m": 2.0, "obstacles": (
        Obstacle.box("B", [-1.0, -24.0, -5.0], [1.0, -22.6, 5.0], active_steps=(3, 8)),)})
    a = monte_carlo([straight(0.0, p), straight(3.0, p), straight(-20.0, p)], p, runs=3000, seed=21, chunk=1100)
    assert (a.total_collisions, a.obstacle_collisions, a.obstacle_steps_tested) == (663, 52, 6)
    assert _digest(a) == "6c174563ce981bbc"
    q = make_params(safety={"confidence": 0.99, "uncertainty": "closed_loop", "scope": "dwell", "dwell_steps": 1},
                    vehicle={"u_max_n": 3.6}, tracking={"rate_limit": "applied"},
                    airspace={"edge_m": 200.0, "target_edge_m": 2.0, "obstacles": (
                        Obstacle.box("C", [-1.0, 4.0, -5.0], [1.0, 6.0, 5.0], active_steps=(9, 14)),)})
    parked = make_plan("P", (1.0, -2.0, 0.0, 0.0, 0.0, 0.0), np.zeros((T, 3)), q, target=(1.0, -2.0, 0.0))
    plans = [dataclasses.replace(closed(x, q), start_step=5)
             for x in (straight(0.0, q), straight(2.6, q, -1.0), straight(7.0, q), parked)]
    b = monte_carlo(plans, q, runs=2500, seed=22, chunk=1000)
    assert b.last_step.tolist() == [7, 7, 1, 7, 1, 1] and b.first_step.tolist() == [0] * 6
    assert (b.total_collisions, b.obstacle_collisions, int(b.outside_per_step.sum())) == (468, 320, 2875)
    assert b.saturated_fraction == 0.47837
    assert _digest(b) == "851f638814e1b626"
    assert b.origin_step == 5 and b.line_steps == T
    # and the summary (what atm4d montecarlo prints) word for word: local steps, as before
    for res, text in ((a, "5b9e8c34ffd4454c"), (b, "719ffb55a669136b")):
        assert hashlib.sha256(res.summary(per_step=True).encode()).hexdigest()[:16] == text
    assert "worst step 4: rate 0.116" in b.summary()


SLOW_NOISE = {"sigma_alpha_m_s2": (0.001, 0.001, 0.001)}  # r_T ~ 0.8 m: the geometry decides


def cruise(uav_id: str, start_xy, heading_xy, params: Params, start_step: int = 0) -> UavPlan:
    """2 m per step along ``heading_xy`` (a unit axis) from ``start_xy``: the force that holds the
    speed against the air resistance (v = u dt / (m a_r))."""
    veh = params.vehicle
    speed = 2.0
    force = speed * veh.mass_kg * veh.air_resistance / params.planning.dt_s
    h = np.array([*heading_xy, 0.0])
    u = np.tile(force * h, (T, 1))
    start = (*start_xy, 0.0, *(speed * h))
    return dataclasses.replace(make_plan(uav_id, start, u, params), start_step=start_step)


def test_a_later_departure_is_compared_at_the_same_absolute_steps():
    """A crosses the origin along x at step 5; B, departing 4 steps later, along y at its local
    step 5 (absolute 9): 5.7 m apart at the closest, no collision, though row for row they meet.
    C, departing as late, crosses at its local step 1 = absolute 5, with A: every run collides,
    at the absolute step the validator names, though row for row they are 5.7 m apart."""
    params = make_params(vehicle=SLOW_NOISE)
    a = cruise("A", (-10.0, 0.0), (1.0, 0.0), params)
    b = cruise("B", (0.0, -10.0), (0.0, 1.0), params, start_step=4)
    c = cruise("C", (0.0, -2.0), (0.0, 1.0), params, start_step=4)
    apart = monte_carlo([a, b], params, runs=2000, seed=1)
    assert check_plans([a, b], params) == []
    assert apart.total_collisions == 0 and apart.collisions_per_step.sum() == 0
    assert (apart.first_step.tolist(), apart.last_step.tolist(), apart.line_steps) == ([4], [T], T + 4)
    assert apart.mean_min_distance_m[0] == pytest.approx(np.hypot(4.0, 4.0))
    met = monte_carlo([a, c], params, runs=2000, seed=1)
    bad = check_plans([a, c], params)
    assert met.total_collisions == 2000
    assert {v.kind for v in bad} == {"separation"}
    worst = int(np.argmax(met.collisions_per_step[0]))
    assert met.collisions_per_step[0, worst] == 2000 and met.origin_step + worst == 5
    assert 5 in {v.step for v in bad}
    assert "worst absolute step 5" in met.summary()
    # the same plans with the shift ignored: the other way round
    together = [dataclasses.replace(p, start_step=0) for p in (a, b, c)]
    row = monte_carlo(together, params, runs=2000, seed=1)
    assert row.collisions.tolist() == [2000, 0, 0]  # A-B meet row for row; A-C and B-C do not


def test_a_uav_not_yet_departed_or_landed_is_no_partner():
    """P waits at the origin: departing on step 7, it is not in the air when A crosses the origin at
    step 5; parked there from step 0 under scope until_arrival, it has landed (arrived at its
    step 0) before A, departing on step 2, comes by -- as the validator says in both cases."""
    params = make_params(vehicle=SLOW_NOISE)
    a = cruise("A", (-10.0, 0.0), (1.0, 0.0), params)
    parked = make_plan("P", (0.0,) * 6, np.zeros((T, 3)), params, target=(0.0, 0.0, 0.0))
    late = dataclasses.replace(parked, start_step=7)
    res = monte_carlo([a, late], params, runs=2000, seed=3)
    assert check_plans([a, late], params) == []
    assert res.total_collisions == 0 and res.first_step.tolist() == [7]
    early = dataclasses.replace(parked, start_step=0)
    assert monte_carlo([a, early], params, runs=2000, seed=3).total_collisions == 2000  # both in the air at 5
    until = params.replace(safety={"scope": "until_arrival"})
    moved = dataclasses.replace(a, start_step=2)
    landed = monte_carlo([early, moved], until, runs=2000, seed=3)
    assert check_plans([early, moved], until) == []
    assert landed.pairs_never_together == (("P", "A"),) and landed.total_collisions == 0
    assert landed.first_step.tolist() == [2] and landed.last_step.tolist() == [0]
    assert np.isinf(landed.min_distance_m).all()
    assert "1 pair(s) never in the air on the same step, not compared: P - A" in landed.summary()
    horizon = monte_carlo([early, moved], params, runs=2000, seed=3)
    assert horizon.total_collisions == 2000 and {v.kind for v in check_plans([early, moved], params)} == {"separation"}


def test_each_uav_leaves_its_sphere_at_eps_on_its_own_steps():
    params = make_params(safety={"confidence": 0.99})
    k = 4
    a = dataclasses.replace(straight(-20.0, params), start_step=3)
    b = dataclasses.replace(straight(20.0, params), start_step=3 + k)
    res = monte_carlo([a, b], params, runs=RUNS, seed=4)
    assert res.origin_step == 3 and res.outside_per_step.shape == (2, T + k + 1)
    per_uav = res.outside_per_step.sum(axis=1) / (RUNS * T)
    assert per_uav == pytest.approx([0.01, 0.01], rel=0.15)
    assert res.outside_fraction_uav == pytest.approx(0.01, rel=0.1)
    # counted only on each UAV's own local steps 1..T
    assert res.outside_per_step[0, T + 1:].sum() == 0 and res.outside_per_step[0, 1:T + 1].min() > 0
    assert res.outside_per_step[1, : k + 1].sum() == 0 and res.outside_per_step[1, k + 1:].min() > 0
    # the pair's samples: the steps both are in the air; B's first one has only A's noise
    assert 0.01 < res.outside_fraction_pair < 1 - 0.99**2
    assert res.outside_fraction_pair == pytest.approx(1 - 0.99**2, rel=0.25)
    assert f"of {2 * RUNS * T} UAV samples" in res.summary()


def test_atm4d_montecarlo_reads_a_plan_file_of_staggered_departures(tmp_path, capsys):
    from atm4d.cli import main
    from atm4d.common.choices import MODES
    from atm4d.common.outputs.planfile import write_plan_file
    from atm4d.common.types import RunResult, UavOutcome, UavRequest

    params = make_params(vehicle=SLOW_NOISE)

    def plan_file(name, *plans):
        outcomes = tuple(UavOutcome(UavRequest(p.uav_id, p.start_state, p.target_m, start_step=p.start_step), True, p)
                         for p in plans)
        path = tmp_path / name
        write_plan_file(RunResult(params, MODES[0], tuple(p.uav_id for p in plans), outcomes), path)
        return str(path)

    a = cruise("A", (-10.0, 0.0), (1.0, 0.0), params)
    crossing = plan_file("crossing.json", a, cruise("B", (0.0, -10.0), (0.0, 1.0), params, start_step=4))
    assert main(["validate", crossing]) == 0
    capsys.readouterr()
    png = tmp_path / "h.png"
    assert main(["montecarlo", crossing, "--runs", "2000", "--out-png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "collisions (distance < d_min): 0 in 2000 runs" in out and "A - B: " in out and "worst absolute step 4" in out
    assert png.is_file()
    later = plan_file("later.json", a, cruise("B", (0.0, -10.0), (0.0, 1.0), params, start_step=T + 1))
    assert main(["montecarlo", later, "--runs", "200", "--out-png", str(png)]) == 0
    out = capsys.readouterr().out
    assert "1 pair(s) never in the air on the same step, not compared: A - B" in out
    assert "no pair of UAVs is in the air on the same step" in out
