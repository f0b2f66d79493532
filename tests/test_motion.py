"""Tests of the motion model (common/planning/motion.py, Eq. 1-7) and the parameter validation (common/params.py).

Reference values are computed here independently: Eq. 2 is written out entry by entry, Eq. 4's
covariance is evaluated as the explicit sum with matrix powers, and K_eps is checked against a
numerical integration of the chi-square(3) density (numpy only).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atm4d.common.planning import motion
from atm4d.common.errors import ConfigError
from atm4d.common.params import Airspace, Params, Planning, Safety, Vehicle

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True)


# --------------------------------------------------------------------------- Eq. 2


@pytest.mark.parametrize("mass, eta, dt", [(3.0, 0.8, 1.0), (1.5, 0.25, 0.5), (7.0, 0.0, 2.0)])
def test_system_matrices_match_eq2(mass, eta, dt):
    veh = Vehicle(mass_kg=mass, air_resistance=eta)
    phi_mat, gamma_mat, g_mat = motion.system_matrices(veh, dt)
    assert phi_mat.shape == (6, 6) and gamma_mat.shape == (6, 3) and g_mat.shape == (6, 3)
    phi, gamma = 1.0 - eta, dt / mass
    exp_phi = np.zeros((6, 6))
    exp_gamma = np.zeros((6, 3))
    exp_g = np.zeros((6, 3))
    for k in range(3):
        exp_phi[k, k] = 1.0  # position keeps itself
        exp_phi[k, 3 + k] = dt  # ... plus dt * velocity
        exp_phi[3 + k, 3 + k] = phi  # velocity decays by phi = 1 - eta
        exp_gamma[3 + k, k] = gamma  # force enters the velocity through gamma = dt / m
        exp_g[k, k] = 0.5 * dt**2
        exp_g[3 + k, k] = dt
    np.testing.assert_array_equal(phi_mat, exp_phi)
    np.testing.assert_allclose(gamma_mat, exp_gamma, rtol=0, atol=1e-15)
    np.testing.assert_allclose(g_mat, exp_g, rtol=0, atol=1e-15)


def test_phi_property_is_one_minus_eta():
    assert Vehicle(air_resistance=0.8).phi == pytest.approx(0.2, abs=1e-15)
    assert Vehicle(air_resistance=0.0).phi == 1.0


# --------------------------------------------------------------------------- Eq. 3-4, means


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mean_map_equals_propagate_means(seed):
    rng = np.random.default_rng(seed)
    veh = Vehicle(mass_kg=float(rng.uniform(1, 5)), air_resistance=float(rng.uniform(0, 0.95)))
    dt = float(rng.uniform(0.2, 2.0))
    n = int(rng.integers(1, 25))
    x0 = rng.normal(scale=5.0, size=6)
    u = rng.normal(scale=4.0, size=(n, 3))
    a_x0, b_u = motion.mean_map(veh, dt, n)
    assert a_x0.shape == (n + 1, 6, 6) and b_u.shape == (n + 1, 6, 3 * n)
    affine = a_x0 @ x0 + b_u @ u.reshape(-1)
    rec = motion.propagate_means(x0, u, veh, dt)
    assert rec.shape == (n + 1, 6)
    np.testing.assert_allclose(affine, rec, rtol=1e-10, atol=1e-9)
    np.testing.assert_array_equal(rec[0], x0)


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_travel_bound_holds_for_random_admissible_controls(seed):
    rng = np.random.default_rng(seed)
    veh = Vehicle(air_resistance=float(rng.uniform(0.05, 0.95)), v_max_m_s=float(rng.uniform(3.0, 14.0)))
    n, dt = 25, 1.0
    v0 = rng.normal(size=3)
    v0 *= 2.0 / np.linalg.norm(v0)
    bound = motion.travel_bound_m(veh, dt, n, 2.0)
    worst = np.zeros(n + 1)
    for _ in range(200):
        u = rng.normal(size=(n, 3))
        u *= veh.u_max_n * rng.uniform(0.5, 1.0, size=(n, 1)) / np.linalg.norm(u, axis=1, keepdims=True)
        u[:] = u[0] if rng.random() < 0.3 else u  # some straight full-thrust runs
        x = motion.propagate_means(np.r_[np.zeros(3), v0], u, veh, dt)
        speed = np.linalg.norm(x[1:, 3:], axis=1)
        if np.any(speed > veh.v_max_m_s):  # only plans within v_max count
            continue
        worst = np.maximum(worst, np.linalg.norm(x[:, :3], axis=1))
    assert worst[-1] > 0.5 * bound[-1]  # the sample did explore
    assert np.all(worst <= bound + 1e-9)


def test_travel_bound_is_reached_by_straight_full_thrust():
    veh = Vehicle()  # the paper's set-up: phi = 0.2, steady speed 4.17 m/s < v_max
    n, dt = 25, 1.0
    u = np.tile([veh.u_max_n, 0.0, 0.0], (n, 1))
    x = motion.propagate_means(np.array([0, 0, 0, 3.0, 0, 0]), u, veh, dt)
    np.testing.assert_allclose(motion.travel_bound_m(veh, dt, n, 3.0), x[:, 0], rtol=1e-12)
    steady = dt * veh.u_max_n / veh.mass_kg / (1 - veh.phi)
    assert steady == pytest.approx(4.1667, abs=1e-4)
    assert x[-1, 3] == pytest.approx(steady, rel=1e-6)
    with pytest.raises(ConfigError):
        motion.travel_bound_m(veh, dt, -1, 0.0)


@pytest.mark.parametrize("seed", [3, 4])
def test_means_equal_eq4_sum(seed):
    """mu_t = Phi^t x0 + sum_{tau<t} Phi^tau Gamma u_{t-tau-1}, written out with matrix powers."""
    rng = np.random.default_rng(seed)
    veh = Vehicle(mass_kg=2.5, air_resistance=0.6)
    dt, n = 0.7, 12
    x0 = rng.normal(size=6)
    u = rng.normal(scale=3.0, size=(n, 3))
    phi_mat, gamma_mat, _ = motion.system_matrices(veh, dt)
    rec = motion.propagate_means(x0, u, veh, dt)
    for t in range(n + 1):
        mu = np.linalg.matrix_power(phi_mat, t) @ x0
        for tau in range(t):
            mu = mu + np.linalg.matrix_power(phi_mat, tau) @ gamma_mat @ u[t - tau - 1]
        np.testing.assert_allclose(rec[t], mu, rtol=1e-12, atol=1e-10)


def test_mean_map_block_structure():
    veh = Vehicle()
    n = 5
    _, b_u = motion.mean_map(veh, 1.0, n)
    # the control u_k cannot influence the mean before step k + 1 (causality)
    for t in range(n + 1):
        for k in range(n):
            block = b_u[t][:, 3 * k : 3 * k + 3]
            if k >= t:
                assert np.all(block == 0.0)
            else:
                assert np.any(block != 0.0)


# --------------------------------------------------------------------------- Eq. 4, covariance


@pytest.mark.parametrize(
    "sigma, reading, eta, dt, n",
    [((0.1, 0.1, 0.1), "variance", 0.8, 1.0, 20), ((0.3, 0.05, 0.2), "std", 0.4, 0.5, 9), ((1.0, 2.0, 0.0), "variance", 0.0, 1.5, 6)],
)
def test_state_covariances_equal_eq4_sum(sigma, reading, eta, dt, n):
    veh = Vehicle(sigma_alpha_m_s2=sigma, noise_reading=reading, air_resistance=eta)
    xi = motion.state_covariances(veh, dt, n)
    assert xi.shape == (n + 1, 6, 6)
    phi_mat, _, g_mat = motion.system_matrices(veh, dt)
    var = np.array(sigma) ** 2 if reading == "std" else np.array(sigma)
    q = g_mat @ np.diag(var) @ g_mat.T
    for t in range(n + 1):
        expected = np.zeros((6, 6))
        for tau in range(t):
            p = np.linalg.matrix_power(phi_mat, tau)
            expected += p @ q @ p.T
        np.testing.assert_allclose(xi[t], expected, rtol=1e-11, atol=1e-13)
    np.testing.assert_array_equal(xi[0], np.zeros((6, 6)))
    # symmetric positive semi-definite
    for t in range(n + 1):
        np.testing.assert_allclose(xi[t], xi[t].T, atol=1e-12)
        assert np.linalg.eigvalsh(xi[t]).min() >= -1e-10


def test_covariance_matches_simulated_noise():
    """Xi_t against the sample covariance of the noisy recursion Eq. 1 under a constant control
    (the control shifts the mean only), 200 000 seeded runs, 2 % tolerance."""
    veh = Vehicle(sigma_alpha_m_s2=(0.5, 0.2, 1.0))
    n, dt = 6, 1.0
    xi = motion.state_covariances(veh, dt, n)
    phi_mat, gamma_mat, g_mat = motion.system_matrices(veh, dt)
    rng = np.random.default_rng(7)
    runs = 200_000
    x = np.zeros((runs, 6))
    u = np.array([3.0, -1.0, 0.5])
    for _ in range(n):
        alpha = rng.normal(size=(runs, 3)) * np.sqrt(np.array(veh.noise_variances_m2_s4))
        x = x @ phi_mat.T + gamma_mat @ u + alpha @ g_mat.T
    emp = np.cov(x.T)
    np.testing.assert_allclose(emp, xi[n], rtol=0.02, atol=0.02 * np.abs(xi[n]).max())


# --------------------------------------------------------------------------- K_eps


def _chi2_3_upper_tail(x: float) -> float:
    """P(chi2_3 > x) by the trapezoid rule on the density over [x, x + 400]."""
    grid = np.linspace(x, x + 400.0, 4_000_001)
    dens = np.sqrt(grid) * np.exp(-grid / 2.0) / math.sqrt(2.0 * math.pi)
    return float(np.trapezoid(dens, grid))


def _chi2_3_lower(x: float) -> float:
    """P(chi2_3 <= x) by the trapezoid rule after x = y^2 (removes the sqrt at 0)."""
    y = np.linspace(0.0, math.sqrt(x), 2_000_001)
    dens = 2.0 * y * y * np.exp(-y * y / 2.0) / math.sqrt(2.0 * math.pi)
    return float(np.trapezoid(dens, y))


def test_k_epsilon_paper_value():
    k = motion.k_epsilon(0.99999)
    assert k == pytest.approx(25.9017497, abs=1e-6)  # chi2.ppf(0.99999, 3)
    assert _chi2_3_upper_tail(k) == pytest.approx(1e-5, rel=1e-6)
    assert 1.0 - _chi2_3_lower(k) == pytest.approx(1e-5, rel=1e-5)


@pytest.mark.parametrize("conf", [0.5, 0.9, 0.99, 0.999999])
def test_k_epsilon_inverts_the_cdf(conf):
    k = motion.k_epsilon(conf)
    if conf >= 0.9:
        assert _chi2_3_upper_tail(k) == pytest.approx(1.0 - conf, rel=1e-6)
    else:
        assert _chi2_3_lower(k) == pytest.approx(conf, rel=1e-8)


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, 1.5])
def test_k_epsilon_rejects_bad_confidence(bad):
    with pytest.raises(ConfigError, match="confidence"):
        motion.k_epsilon(bad)


# --------------------------------------------------------------------------- Eq. 5-7


def _planning(n: int = 20, dt: float = 1.0) -> Planning:
    return Planning(horizon_steps=n, dt_s=dt)


def test_safety_radii_start_at_zero_and_increase():
    for veh in (Vehicle(), Vehicle(sigma_alpha_m_s2=(0.3, 0.01, 0.2), air_resistance=0.3)):
        r = motion.safety_radii(veh, _planning(25), Safety())
        assert r.shape == (26,)
        assert r[0] == 0.0
        assert np.all(np.diff(r) > 0.0)


def test_safety_radii_equal_sqrt_k_lambda_max():
    """r_t = max_k sqrt(K_eps lambda_{t,k}) (Eq. 6), with M_t from the explicit Eq. 4 sum."""
    veh = Vehicle(sigma_alpha_m_s2=(0.05, 0.4, 0.1))
    planning, safety = _planning(10), Safety(confidence=0.999)
    phi_mat, _, g_mat = motion.system_matrices(veh, planning.dt_s)
    q = g_mat @ np.diag(veh.noise_variances_m2_s4) @ g_mat.T
    k = motion.k_epsilon(0.999)
    r = motion.safety_radii(veh, planning, safety)
    axes = motion.ellipsoid_semi_axes(veh, planning, safety)
    for t in range(11):
        m_t = sum((np.linalg.matrix_power(phi_mat, tau) @ q @ np.linalg.matrix_power(phi_mat, tau).T
                   for tau in range(t)), np.zeros((6, 6)))[:3, :3]
        lam = np.linalg.eigvalsh(m_t)
        np.testing.assert_allclose(np.sort(axes[t]), np.sort(np.sqrt(k * np.clip(lam, 0, None))), rtol=1e-9, atol=1e-12)
        assert r[t] == pytest.approx(math.sqrt(k * lam.max()) if t else 0.0, rel=1e-9, abs=1e-12)
    # the noise is largest on y, so the largest semi-axis is the y one (M_t is diagonal here)
    assert np.all(r[1:] == axes[1:].max(axis=1))


@given(s=st.floats(min_value=1e-3, max_value=3.0))
@SETTINGS
def test_equal_diagonal_noise_gives_a_sphere(s):
    veh = Vehicle(sigma_alpha_m_s2=(s, s, s))
    axes = motion.ellipsoid_semi_axes(veh, _planning(12), Safety())
    np.testing.assert_allclose(axes, np.repeat(axes[:, :1], 3, axis=1), rtol=1e-9, atol=1e-12)


def test_noise_reading_std_vs_variance():
    """The paper's 0.1 read as a std is a variance of 0.01: radii shrink by sqrt(0.1)."""
    planning, safety = _planning(20), Safety()
    r_var = motion.safety_radii(Vehicle(sigma_alpha_m_s2=(0.1, 0.1, 0.1), noise_reading="variance"), planning, safety)
    r_std = motion.safety_radii(Vehicle(sigma_alpha_m_s2=(0.1, 0.1, 0.1), noise_reading="std"), planning, safety)
    np.testing.assert_allclose(r_std, math.sqrt(0.1) * r_var, rtol=1e-10, atol=1e-14)
    assert Vehicle(sigma_alpha_m_s2=(0.1, 0.2, 0.3), noise_reading="std").noise_variances_m2_s4 == pytest.approx(
        (0.01, 0.04, 0.09), abs=1e-15)
    assert Vehicle(sigma_alpha_m_s2=(0.1, 0.2, 0.3)).noise_variances_m2_s4 == (0.1, 0.2, 0.3)


@given(base=st.floats(min_value=0.01, max_value=1.0), scale=st.floats(min_value=0.1, max_value=10.0))
@SETTINGS
def test_radii_scale_with_std_and_sqrt_of_variance(base, scale):
    planning, safety = _planning(8), Safety()
    r1 = motion.safety_radii(Vehicle(sigma_alpha_m_s2=(base,) * 3, noise_reading="std"), planning, safety)
    r2 = motion.safety_radii(Vehicle(sigma_alpha_m_s2=(base * scale,) * 3, noise_reading="std"), planning, safety)
    np.testing.assert_allclose(r2, scale * r1, rtol=1e-9, atol=1e-14)
    v1 = motion.safety_radii(Vehicle(sigma_alpha_m_s2=(base,) * 3), planning, safety)
    v2 = motion.safety_radii(Vehicle(sigma_alpha_m_s2=(base * scale,) * 3), planning, safety)
    np.testing.assert_allclose(v2, math.sqrt(scale) * v1, rtol=1e-9, atol=1e-14)


def test_radii_agree_with_the_independent_validator():
    from atm4d.common.validator import safety_radii_m

    for veh in (Vehicle(), Vehicle(sigma_alpha_m_s2=(0.2, 0.05, 0.3), noise_reading="std", air_resistance=0.5)):
        params = Params(vehicle=veh, planning=_planning(20))
        np.testing.assert_allclose(motion.safety_radii(veh, params.planning, params.safety),
                                   safety_radii_m(veh, params), rtol=1e-9, atol=1e-12)


def test_min_distance_and_separation_distances():
    vi = Vehicle(chassis_radius_m=0.3)
    vj = Vehicle(chassis_radius_m=0.45)
    safety = Safety(separation_m=1.25)
    assert motion.min_distance_m(vi, vj, safety) == pytest.approx(2.0, abs=1e-15)
    ri, rj = np.array([0.0, 1.0, 2.5]), np.array([0.0, 0.5, 0.75])
    np.testing.assert_allclose(motion.separation_distances(ri, rj, 2.0), [2.0, 3.5, 5.25])


# --------------------------------------------------------------------------- params validation

BAD_NUMBERS = st.one_of(
    st.floats(max_value=0.0, allow_nan=False),
    st.just(float("nan")),
    st.just(float("inf")),
    st.just(-float("inf")),
    st.just(True),
    st.text(max_size=3),
    st.none(),
)


@pytest.mark.parametrize(
    "cls, field",
    [
        (Airspace, "edge_m"),
        (Airspace, "target_edge_m"),
        (Vehicle, "mass_kg"),
        (Vehicle, "u_max_n"),
        (Vehicle, "du_max_n"),
        (Vehicle, "v_max_m_s"),
        (Planning, "dt_s"),
        (Planning, "time_limit_s"),
    ],
)
@given(value=BAD_NUMBERS)
@SETTINGS
def test_non_positive_fields_raise_config_error_naming_the_field(cls, field, value):
    with pytest.raises(ConfigError, match=field):
        cls(**{field: value})


@given(value=st.one_of(st.floats(min_value=1.0), st.floats(max_value=-1e-12, allow_nan=False), st.just(float("nan")), st.text(max_size=2)))
@SETTINGS
def test_air_resistance_must_be_in_unit_interval(value):
    with pytest.raises(ConfigError, match="air_resistance"):
        Vehicle(air_resistance=value)


@given(value=st.one_of(st.floats(min_value=1.0), st.floats(max_value=0.0), st.just(float("nan")), st.just(True)))
@SETTINGS
def test_confidence_must_be_in_open_unit_interval(value):
    with pytest.raises(ConfigError, match="confidence"):
        Safety(confidence=value)


@given(value=st.one_of(st.integers(max_value=0), st.integers(min_value=1001), st.floats(allow_nan=True), st.just(True)))
@SETTINGS
def test_horizon_must_be_a_small_positive_int(value):
    with pytest.raises(ConfigError, match="horizon_steps"):
        Planning(horizon_steps=value)


@given(entries=st.one_of(
    st.lists(st.floats(min_value=0, max_value=1), min_size=0, max_size=2),
    st.lists(st.floats(min_value=0, max_value=1), min_size=4, max_size=6),
    st.tuples(st.floats(max_value=-1e-9, allow_nan=False), st.just(0.1), st.just(0.1)),
    st.tuples(st.just(0.1), st.just(float("nan")), st.just(0.1)),
))
@SETTINGS
def test_sigma_alpha_needs_three_finite_non_negative_entries(entries):
    with pytest.raises(ConfigError, match="sigma_alpha_m_s2"):
        Vehicle(sigma_alpha_m_s2=tuple(entries))


@pytest.mark.parametrize("value", [0.1, 1, None])
def test_scalar_sigma_alpha_raises_config_error(value):
    """A scalar (or missing) Sigma_alpha, e.g. ``sigma_alpha_m_s2 = 0.1`` in a scenario file, must be
    a ConfigError naming the field, not a bare TypeError from ``tuple(0.1)``."""
    with pytest.raises(ConfigError, match="sigma_alpha_m_s2"):
        Vehicle(sigma_alpha_m_s2=value)


@pytest.mark.parametrize(
    "cls, field, value",
    [(Vehicle, "noise_reading", "stdev"), (Safety, "scope", "forever"), (Planning, "first_control", "rate"),
     (Planning, "arrival", "first"), (Vehicle, "chassis_radius_m", -0.1), (Safety, "separation_m", -1.0)],
)
def test_choices_and_non_negative_fields(cls, field, value):
    with pytest.raises(ConfigError, match=field):
        cls(**{field: value})


def test_zero_allowed_where_documented():
    assert Vehicle(chassis_radius_m=0.0).chassis_radius_m == 0.0
    assert Safety(separation_m=0.0).separation_m == 0.0
    assert Vehicle(air_resistance=0.0).phi == 1.0


def test_defaults_are_section_6_1():
    p = Params()
    assert (p.airspace.edge_m, p.airspace.target_edge_m) == (30.0, 2.0)
    assert (p.planning.dt_s, p.planning.horizon_steps) == (1.0, 20)
    v = p.vehicle
    assert (v.du_max_n, v.u_max_n, v.v_max_m_s, v.mass_kg, v.air_resistance) == (1.0, 10.0, 14.0, 3.0, 0.8)
    assert v.sigma_alpha_m_s2 == (0.1, 0.1, 0.1) and v.noise_reading == "variance"
    assert p.safety.confidence == 0.99999 and p.safety.separation_m == 2.0 and p.safety.scope == "horizon"
    assert p.planning.first_control == "free"


def test_params_are_frozen_and_round_trip():
    p = Params().replace(airspace={"edge_m": 60.0}, vehicle={"sigma_alpha_m_s2": (0.1, 0.2, 0.3)})
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.airspace.edge_m = 5.0  # type: ignore[misc]
    assert Params.from_dict(p.to_dict()) == p
    with pytest.raises(ConfigError, match="edge_mm"):
        Params.from_dict({"airspace": {"edge_mm": 3.0}})
