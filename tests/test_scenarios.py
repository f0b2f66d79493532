"""Scenario files and their loader (scenarios/loader.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.params import Params, Vehicle
from atm4d.scenarios.loader import Scenario, list_scenarios, load_scenario, pool_points

PACKAGED = ["faces_6_l100", "large_6_3_l100", "large_6_3_l70", "live_6_1", "paper_6_1", "toy_6_2", "two_uav_demo"]


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


UAV_OK = """
[[uav]]
id = "a"
start = [10.0, 0.0, 0.0]
target = [-10.0, 0.0, 0.0]
speed_m_s = 1.0
"""

GEN = """
seed = 3
[airspace]
edge_m = 30.0
[generator]
kind = "pool"
count = {count}
pool = "corners_edges_faces"
speed_min_m_s = {vmin}
speed_max_m_s = {vmax}
"""


def gen_file(tmp_path: Path, count: int = 8, vmin: float = 0.0, vmax: float = 5.0) -> Path:
    return write(tmp_path, GEN.format(count=count, vmin=vmin, vmax=vmax), f"gen{count}.toml")


# --------------------------------------------------------------------------- packaged files


def test_list_scenarios_has_every_packaged_file():
    assert set(PACKAGED) <= set(list_scenarios())


@pytest.mark.parametrize("name", PACKAGED)
def test_every_packaged_scenario_loads(name):
    sc = load_scenario(name)
    assert isinstance(sc, Scenario)
    assert sc.name == name and sc.description
    assert isinstance(sc.params, Params)
    assert sc.source is not None and sc.source.name == f"{name}.toml"
    h = sc.params.airspace.half_edge_m
    ids = [r.uav_id for r in sc.requests]
    assert len(set(ids)) == len(ids) >= 2
    for r in sc.requests:
        assert np.all(np.abs(r.start_state[:3]) <= h + 1e-9)
        assert np.all(np.abs(r.target_m) <= h + 1e-9)
        assert np.linalg.norm(r.start_state[3:]) <= 5.0 + 1e-12


def test_load_by_path_equals_load_by_name():
    sc = load_scenario("paper_6_1")
    again = load_scenario(sc.source)
    assert again.requests == sc.requests and again.params == sc.params


def test_paper_6_1_setup():
    sc = load_scenario("paper_6_1")
    assert sc.params.airspace.edge_m == 30.0
    assert sc.params.planning.horizon_steps == 20 and sc.params.planning.dt_s == 1.0
    assert len(sc.requests) == 8 and sc.seed == 0
    assert sc.params == Params()  # Section 6.1 is the default parameter set


@pytest.mark.parametrize("name,edge", [("large_6_3_l70", 70.0), ("large_6_3_l100", 100.0)])
def test_large_6_3(name, edge):
    sc = load_scenario(name)
    assert sc.params.airspace.edge_m == edge
    assert sc.params.planning.horizon_steps == 25
    assert len(sc.requests) == 25
    pool = {tuple(p) for p in pool_points("corners_edges_faces", edge)}
    assert all(tuple(r.start_state[:3]) in pool and tuple(r.target_m) in pool for r in sc.requests)


def test_toy_6_2_geometry():
    sc = load_scenario("toy_6_2")
    assert sc.params.airspace.edge_m == 60.0
    assert sc.params.safety.separation_m == 2.0
    assert sc.params.vehicle.chassis_radius_m == 0.0  # d_min = 0 + 0 + s = 2 m
    assert sc.params.planning.horizon_steps == 20
    assert [r.uav_id for r in sc.requests] == ["uav1", "uav2", "uav3", "uav4"]
    starts = [(30.0, 0.0, 0.0), (0.0, 30.0, 0.0), (-30.0, 0.0, 0.0), (0.0, -30.0, 0.0)]
    speeds = np.round(np.random.default_rng(622).uniform(0, 5, 4), 3)
    for r, p, s in zip(sc.requests, starts, speeds):
        assert r.start_state[:3] == p
        assert r.target_m == tuple(-c for c in p)  # the opposite face centre ...
        v = np.array(r.start_state[3:])
        assert np.linalg.norm(v) == pytest.approx(s, abs=1e-12)
        assert np.allclose(v, -s * np.array(p) / 30.0)  # ... and towards the centre
    # each target is the start of another UAV
    assert {r.target_m for r in sc.requests} == {tuple(r.start_state[:3]) for r in sc.requests}


def test_two_uav_demo_is_small():
    sc = load_scenario("two_uav_demo")
    assert len(sc.requests) == 2 and sc.params.planning.horizon_steps == 20
    assert sc.params.airspace.edge_m == 40.0
    a, b = sc.requests
    assert a.start_state[:3] == b.target_m and b.start_state[:3] == a.target_m
    assert b.start_state[3:] == (1.0, 0.0, 0.0)  # explicit velocity


# --------------------------------------------------------------------------- pool generator


def test_pool_is_26_points_of_the_cube():
    pts = pool_points("corners_edges_faces", 30.0)
    assert pts.shape == (26, 3)
    assert len({tuple(p) for p in pts}) == 26
    assert set(np.unique(pts)) == {-15.0, 0.0, 15.0}
    nonzero = (pts != 0).sum(axis=1)
    assert (nonzero == 3).sum() == 8 and (nonzero == 2).sum() == 12 and (nonzero == 1).sum() == 6
    assert pool_points("corners_faces", 30.0).shape == (14, 3)


@pytest.mark.parametrize("count", [1, 8, 25, 26])
@pytest.mark.parametrize("seed", [0, 1, 7])
def test_generator_rules(tmp_path, count, seed):
    sc = load_scenario(gen_file(tmp_path, count=count, vmin=1.0, vmax=4.0), seed=seed)
    assert len(sc.requests) == count
    assert [r.uav_id for r in sc.requests] == [f"uav{k + 1}" for k in range(count)]
    pool = {tuple(p) for p in pool_points("corners_edges_faces", 30.0)}
    starts = [tuple(r.start_state[:3]) for r in sc.requests]
    targets = [r.target_m for r in sc.requests]
    assert set(starts) <= pool and set(targets) <= pool
    assert len(set(starts)) == count  # distinct starts
    assert len(set(targets)) == count  # distinct targets
    assert all(s != t for s, t in zip(starts, targets))  # target != own start
    for r in sc.requests:
        p, v = np.array(r.start_state[:3]), np.array(r.start_state[3:])
        speed = np.linalg.norm(v)
        assert 1.0 <= speed <= 4.0
        assert np.allclose(v, -speed * p / np.linalg.norm(p))  # towards the centre


def test_generator_speeds_follow_the_documented_rule(tmp_path):
    """Starts, then targets, then speeds from one default_rng(seed), as documented."""
    sc = load_scenario(gen_file(tmp_path, count=5), seed=11)
    pool = pool_points("corners_edges_faces", 30.0)
    rng = np.random.default_rng(11)
    starts = rng.choice(26, size=5, replace=False)
    taken: set[int] = set()
    targets = []
    for s in starts:
        cands = [i for i in range(26) if i not in taken and i != s]
        t = cands[int(rng.integers(0, len(cands)))]
        taken.add(t)
        targets.append(t)
    speeds = rng.uniform(0.0, 5.0, size=5)
    for r, s, t, v in zip(sc.requests, starts, targets, speeds):
        assert r.start_state[:3] == tuple(pool[s])
        assert r.target_m == tuple(pool[t])
        assert np.linalg.norm(r.start_state[3:]) == pytest.approx(v)


def test_generator_is_deterministic_and_seed_dependent(tmp_path):
    path = gen_file(tmp_path, count=8)
    a, b = load_scenario(path), load_scenario(path)
    assert a.requests == b.requests and a.seed == 3
    c = load_scenario(path, seed=4)
    assert c.seed == 4 and c.requests != a.requests
    assert load_scenario(path, seed=3).requests == a.requests  # the argument overrides the file's seed


def test_paper_6_1_seed_override_changes_draw():
    base = load_scenario("paper_6_1")
    other = load_scenario("paper_6_1", seed=1)
    assert other.seed == 1 and other.requests != base.requests


def test_generator_zero_speed_range(tmp_path):
    sc = load_scenario(gen_file(tmp_path, count=4, vmin=0.0, vmax=0.0))
    assert all(r.start_state[3:] == (0.0, 0.0, 0.0) for r in sc.requests)


def test_generator_too_many_uavs(tmp_path):
    with pytest.raises(ConfigError, match="count 27"):
        load_scenario(gen_file(tmp_path, count=27))


def test_generator_follows_edge_override(tmp_path):
    sc = load_scenario(gen_file(tmp_path, count=4), overrides={"airspace": {"edge_m": 100.0}})
    assert sc.params.airspace.edge_m == 100.0
    assert {abs(c) for r in sc.requests for c in r.start_state[:3]} <= {0.0, 50.0}


# --------------------------------------------------------------------------- rejections


@pytest.mark.parametrize(
    "text,names",
    [
        ('colour = "red"\n' + UAV_OK, ["colour", "top level"]),
        ("[airspace]\nedge_m = 30.0\nheight_m = 3.0\n" + UAV_OK, ["height_m", "[airspace]"]),
        ("[vehicle]\nmass = 3.0\n" + UAV_OK, ["mass", "[vehicle]"]),
        ("[safety]\nepsilon = 0.1\n" + UAV_OK, ["epsilon", "[safety]"]),
        ("[planning]\nhorizon = 3\n" + UAV_OK, ["horizon", "[planning]"]),
        (UAV_OK + "colour = 3\n", ["colour", "[[uav]] #1", "'a'"]),
        (UAV_OK + "[uav.vehicle]\nmass_kg = 2.0\nwings = 4\n", ["wings", "[uav.vehicle]", "'a'"]),
        ("[generator]\ncount = 3\nshuffle = true\n", ["shuffle", "[generator]"]),
    ],
)
def test_unknown_keys_are_named(tmp_path, text, names):
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, text))
    for n in names:
        assert n in str(info.value)


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("", "exactly one of"),
        (UAV_OK + "[generator]\ncount = 2\n", "exactly one of"),
        (UAV_OK.replace("speed_m_s = 1.0", "speed_m_s = 1.0\nvelocity = [1.0, 0.0, 0.0]"), "not both"),
        (UAV_OK.replace("start = [10.0, 0.0, 0.0]", "start = [20.0, 0.0, 0.0]"), "outside the flying zone"),
        (UAV_OK.replace("target = [-10.0, 0.0, 0.0]", "target = [1.0, 2.0]"), "3 finite numbers"),
        (UAV_OK.replace('id = "a"', 'id = "a b"'), "uav id"),
        (UAV_OK + UAV_OK, "duplicate uav id"),
        (UAV_OK.replace("speed_m_s = 1.0", "speed_m_s = -1.0"), "speed_m_s"),
        (UAV_OK.replace('id = "a"\n', ""), "missing required key 'id'"),
        ("[planning]\nhorizon_steps = 0\n" + UAV_OK, "horizon_steps"),
        ('seed = "x"\n' + UAV_OK, "seed"),
        ('[generator]\ncount = 3\npool = "sphere"\n', "pool"),
        ('[generator]\ncount = 3\nkind = "grid"\n', "kind"),
        ("[generator]\ncount = 3\nspeed_min_m_s = 4.0\nspeed_max_m_s = 1.0\n", "speed_max_m_s"),
        ("[generator]\ncount = 3\ndistinct_starts = 1\n", "distinct_starts"),
        ("this is = not toml [", "invalid TOML"),
    ],
)
def test_invalid_files_raise_config_error(tmp_path, text, fragment):
    with pytest.raises(ConfigError) as info:
        load_scenario(write(tmp_path, "[airspace]\nedge_m = 30.0\n" + text if "[airspace]" not in text else text))
    assert fragment in str(info.value)


def test_unknown_scenario_name_lists_the_packaged_ones():
    with pytest.raises(ConfigError) as info:
        load_scenario("no_such_scenario")
    assert "no_such_scenario" in str(info.value) and "toy_6_2" in str(info.value)


def test_missing_file_path():
    with pytest.raises(ConfigError, match="not found"):
        load_scenario("/nonexistent/dir/x.toml")


# --------------------------------------------------------------------------- explicit UAVs


def test_explicit_uav_fields(tmp_path):
    text = """
name = "custom"
seed = 5
[airspace]
edge_m = 30.0
[vehicle]
mass_kg = 4.0
[[uav]]
id = "a"
start = [15.0, 15.0, 0.0]
target = [-15.0, -15.0, 0.0]
speed_m_s = 2.0
prev_control_n = [1.0, 0.0, 0.0]
[uav.vehicle]
u_max_n = 5.0
[[uav]]
id = "b"
start = [0.0, 0.0, 0.0]
target = [0.0, 0.0, 15.0]
"""
    sc = load_scenario(write(tmp_path, text))
    assert sc.name == "custom" and sc.seed == 5 and sc.description == ""
    a, b = sc.requests
    assert np.allclose(a.start_state[3:], (-math.sqrt(2), -math.sqrt(2), 0.0))
    assert a.prev_control_n == (1.0, 0.0, 0.0)
    # per-UAV overrides extend the scenario's [vehicle]
    assert a.vehicle == Vehicle(mass_kg=4.0, u_max_n=5.0)
    assert b.vehicle is None and b.start_state[3:] == (0.0, 0.0, 0.0) and b.prev_control_n is None
    assert sc.params.vehicle.mass_kg == 4.0


def test_name_defaults_to_file_stem(tmp_path):
    sc = load_scenario(write(tmp_path, "[airspace]\nedge_m = 30.0\n" + UAV_OK, "my_case.toml"))
    assert sc.name == "my_case"


def test_overrides_reject_unknown_fields(tmp_path):
    path = write(tmp_path, "[airspace]\nedge_m = 30.0\n" + UAV_OK)
    with pytest.raises(ConfigError, match="bogus"):
        load_scenario(path, overrides={"planning": {"bogus": 1}})
    with pytest.raises(ConfigError, match="nosuch"):
        load_scenario(path, overrides={"nosuch": {"x": 1}})
    sc = load_scenario(path, overrides={"planning": {"time_limit_s": 5}, "vehicle": {"sigma_alpha_m_s2": [0.2, 0.2, 0.2]}})
    assert sc.params.planning.time_limit_s == 5
    assert sc.params.vehicle.sigma_alpha_m_s2 == (0.2, 0.2, 0.2)


def test_the_traffic_table_is_validated_and_read(tmp_path):
    sc = load_scenario("live_6_1")
    assert sc.traffic == {"rate_per_min": 44.0, "duration_s": 600.0, "max_delay_s": 60.0, "pads": 4}
    assert load_scenario("paper_6_1").traffic == {}
    base = ("name = \"t\"\ndescription = \"t\"\n[airspace]\nedge_m = 30.0\n[[uav]]\nid = \"a\"\n"
            "start = [15.0, 15.0, 15.0]\ntarget = [-15.0, -15.0, -15.0]\n[[uav]]\nid = \"b\"\n"
            "start = [-15.0, 15.0, -15.0]\ntarget = [15.0, -15.0, 15.0]\n")
    for bad, fragment in (("rate_per_min = 0", "rate_per_min"), ("pads = 1", "pads"), ("speed = 3", "unknown"),
                          ("plant = \"gusty\"", "--plant"), ("times_s = [-1.0]", "times_s"),
                          ("plant_share = 1.5", "plant_share")):
        with pytest.raises(ConfigError, match=fragment):
            load_scenario(write(tmp_path, base + f"[traffic]\n{bad}\n"))
    ok = load_scenario(write(tmp_path, base + "[traffic]\ntimes_s = [0.0, 2.5]\nplant = \"drag=0.3,gust=3m/s\"\n"))
    assert ok.traffic == {"times_s": [0.0, 2.5], "plant": "drag=0.3,gust=3m/s"}
