"""The flown plants (common/planning/plants.py): the nominal plant is Eq. 1, the others add what their spec names."""

from __future__ import annotations

import numpy as np
import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.params import Vehicle
from atm4d.common.planning.motion import propagate_means, system_matrices
from atm4d.common.planning.plants import NOMINAL, PlantSpec, fly_open_loop, parse_plant_spec, wind_series

V = Vehicle()
DT = 1.0
X0 = np.array([10.0, -5.0, 3.0, 0.5, 0.0, -0.2])
U = np.random.default_rng(1).uniform(-3, 3, (20, 3))


def test_the_nominal_plant_is_the_planning_model_with_the_same_noise():
    flown = fly_open_loop(X0, U, V, DT, NOMINAL, np.random.default_rng(5))
    rng = np.random.default_rng(5)  # the same draws, applied by hand with Eq. 1
    phi, gamma, g = system_matrices(V, DT)
    alphas = rng.normal(0.0, 1.0, (len(U), 3)) * np.sqrt(V.noise_variances_m2_s4)
    x = X0.copy()
    for t, u in enumerate(U):
        x = phi @ x + gamma @ u + g @ alphas[t]
        np.testing.assert_allclose(flown[t + 1], x, atol=1e-9)
    quiet = fly_open_loop(X0, U, V, DT, NOMINAL, np.random.default_rng(0), noise=False)
    np.testing.assert_allclose(quiet, propagate_means(X0, U, V, DT), atol=1e-9)
    assert NOMINAL.nominal and not PlantSpec(gust_m_s=1.0).nominal


def test_quadratic_drag_slows_the_uav_and_wind_pushes_it():
    push = np.tile([4.0, 0.0, 0.0], (20, 1))  # full ahead along x
    x0 = np.zeros(6)
    free = fly_open_loop(x0, push, V, DT, NOMINAL, np.random.default_rng(0), noise=False)
    drag = fly_open_loop(x0, push, V, DT, PlantSpec(drag_n_s2_m2=0.5), np.random.default_rng(0), noise=False)
    assert np.all(np.linalg.norm(drag[2:, 3:], axis=1) < np.linalg.norm(free[2:, 3:], axis=1))
    calm = fly_open_loop(x0, np.zeros((20, 3)), V, DT, PlantSpec(drag_n_s2_m2=0.5), np.random.default_rng(0), noise=False)
    windy = fly_open_loop(x0, np.zeros((20, 3)), V, DT, PlantSpec(drag_n_s2_m2=0.5, wind_m_s=(0.0, 3.0, 0.0)),
                          np.random.default_rng(0), noise=False)
    np.testing.assert_allclose(calm, 0.0, atol=1e-12)  # no force, no wind: stays put
    assert windy[-1, 1] > 5.0 and abs(windy[-1, 0]) < 1e-9  # carried downwind, along y only


def test_degraded_thrust_changes_nothing_before_its_step():
    k = 8
    spec = PlantSpec(thrust_factor=0.3, thrust_from_step=k)
    nominal = fly_open_loop(X0, U, V, DT, NOMINAL, np.random.default_rng(3))
    faulty = fly_open_loop(X0, U, V, DT, spec, np.random.default_rng(3))
    np.testing.assert_allclose(faulty[: k + 1], nominal[: k + 1], atol=1e-12)
    assert np.linalg.norm(faulty[k + 2] - nominal[k + 2]) > 1e-3


def test_gusts_are_seeded_and_have_the_stated_spread():
    spec = PlantSpec(gust_m_s=3.0, gust_tau_s=4.0, wind_m_s=(1.0, 0.0, -1.0))
    a = wind_series(spec, DT, 20_000, np.random.default_rng(11))
    b = wind_series(spec, DT, 20_000, np.random.default_rng(11))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a.mean(axis=0), [1.0, 0.0, -1.0], atol=0.25)
    np.testing.assert_allclose(a.std(axis=0), 3.0, rtol=0.1)
    lag1 = np.corrcoef(a[:-1, 0], a[1:, 0])[0, 1]
    assert abs(lag1 - np.exp(-DT / 4.0)) < 0.05  # the stated correlation time


def test_specs_from_the_command_line_and_the_scenario():
    uav, spec = parse_plant_spec("uav3:gust=3m/s,drag=0.05,thrust=0.5@10,wind=2/0/-1,tau=5s")
    assert uav == "uav3" and spec == PlantSpec(drag_n_s2_m2=0.05, wind_m_s=(2.0, 0.0, -1.0), gust_m_s=3.0,
                                              gust_tau_s=5.0, thrust_factor=0.5, thrust_from_step=10)


@pytest.mark.parametrize("bad", ["uav3", "uav3:", "uav3:gust", "uav3:speed=3", "uav3:gust=x", "uav3:thrust=2",
                                 "uav3:thrust=0.5@-1", "uav3:wind=1/2", "bad id!:gust=1", "uav3:gust=-1",
                                 "uav3:tau=0", "uav3:gust=nan"])
def test_bad_specs_are_refused(bad):
    with pytest.raises(ConfigError):
        parse_plant_spec(bad)
