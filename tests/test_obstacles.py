"""Static obstacles and geofences through the layers: geometry, scenario parsing, the planner's
face disjunctions (distributed, joint, windowed, exempt, pruned), the validator, the plan file,
the rejection reason and the Monte Carlo's obstacle collisions.

The setting ("LINE"): l = 40 m, T = 20, Sigma_alpha read as standard deviations; one UAV at rest
flies 30 m along the x axis through the centre, where the tests put a building or a zone."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from atm4d.common.choices import PlanChoice
from atm4d.common.errors import ConfigError
from atm4d.common.obstacles import Obstacle, obstacle_from_dict
from atm4d.common.outputs.planfile import read_plan_file, write_plan_file
from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.budget import Budget
from atm4d.common.planning.bounds import add_request, free_arrival
from atm4d.common.planning.clearance import obstacle_violations
from atm4d.common.planning.diagnose import diagnose
from atm4d.common.planning.montecarlo import monte_carlo
from atm4d.common.planning.planner import plan_centralized, plan_distributed
from atm4d.common.planning.run import run_scenario
from atm4d.common.planning.plans import plan_from_controls
from atm4d.common.planning.solver import new_model, solve
from atm4d.common.choices import FAST
from atm4d.common.types import SolveStatus, UavRequest
from atm4d.common.validator import check_plans, validate_run
from atm4d.scenarios.loader import load_scenario, scenario_from_dict

BASE = Params().replace(airspace={"edge_m": 40.0}, planning={"horizon_steps": 20, "time_limit_s": 60.0},
                        vehicle={"noise_reading": "std"})
REQ = UavRequest("a", (15.0, 0.0, 0.0, 0.0, 0.0, 0.0), (-15.0, 0.0, 0.0))
BUILDING = Obstacle.box("b1", [-3.0, -4.0, -20.0], [3.0, 4.0, 5.0])
#: a wall across the whole airspace between start and target
WALL = dict(id="WALL-1", kind="prism", polygon_m=((-2.0, -20.0), (2.0, -20.0), (2.0, 20.0), (-2.0, 20.0)),
            z_min_m=-20.0, z_max_m=20.0)


def with_obstacles(*obstacles: Obstacle) -> Params:
    return BASE.replace(airspace={"obstacles": obstacles})


def keep_m(plan, t: int) -> float:
    return float(plan.radii_m[t] + plan.vehicle.chassis_radius_m)


# --------------------------------------------------------------------------- geometry


def test_signed_distance_is_exact_against_a_dense_sampling_of_the_surface():
    prism = Obstacle("p", "prism", [[0.0, 0.0], [4.0, 1.0], [3.0, 4.0], [-1.0, 2.0]], -1.0, 2.0)
    rng = np.random.default_rng(1)
    # the surface, sampled: the side faces on a grid of heights, the top and bottom on the footprint
    xy = np.array(prism.polygon_m)
    surf = []
    for a, b in zip(xy, np.roll(xy, -1, axis=0)):
        for s in np.linspace(0, 1, 200):
            for z in np.linspace(-1.0, 2.0, 60):
                surf.append([*(a + s * (b - a)), z])
    inside_xy = [p for p in rng.uniform(-1, 4, size=(20000, 2))
                 if prism.signed_distance_m(np.array([[*p, 0.5]]))[0] < 0]
    surf += [[*p, z] for p in inside_xy for z in (-1.0, 2.0)]
    surf = np.array(surf)
    points = rng.uniform(-4, 7, size=(200, 3))
    exact = prism.signed_distance_m(points)
    sampled = np.linalg.norm(points[:, None, :] - surf[None, :, :], axis=2).min(axis=1)
    assert np.all(np.abs(np.abs(exact) - sampled) < 0.05)
    normals, offsets = prism.half_spaces()
    inside = np.all(points @ normals.T <= offsets, axis=1)
    assert np.array_equal(inside, exact < 0)
    assert inside.any() and (~inside).any()


def test_a_point_beyond_a_pushed_out_face_is_that_far_from_the_solid():
    normals, offsets = BUILDING.half_spaces()
    rng = np.random.default_rng(2)
    points = rng.uniform(-15, 15, size=(5000, 3))
    beyond = (points @ normals.T - offsets).max(axis=1)  # the largest face value
    d = BUILDING.signed_distance_m(points)
    assert np.all(d >= beyond - 1e-9)


@pytest.mark.parametrize("entry, words", [
    ({"id": "x", "kind": "prism", "polygon_m": [[0, 0], [2, 0], [1, 0.2], [1, 2]], "z_min_m": 0, "z_max_m": 1},
     "convex"),
    ({"id": "x", "kind": "box", "min_m": [0, 0, 5], "max_m": [1, 1, 4]}, "min_m z"),
    ({"id": "x", "kind": "prism", "polygon_m": [[0, 0], [1, 0], [0, 1]], "z_min_m": 3, "z_max_m": 1}, "not below"),
    ({"id": "x", "kind": "box", "min_m": [0, 0, 0], "max_m": [1, 1, 1], "height_m": 3}, "unknown key"),
    ({"id": "x", "kind": "cylinder"}, "kind"),
])
def test_bad_obstacle_tables_are_refused_naming_the_entry(entry, words):
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(_line_scenario(obstacle=[entry]))
    assert "[[obstacle]] #1 (id 'x')" in str(err.value) and words in str(err.value)


@pytest.mark.parametrize("zone, words", [
    ({**WALL, "restriction": "PROHIBITED", "active_steps": [[5, 2]]}, "ends before it starts"),
    ({**WALL, "restriction": "FORBIDDEN"}, "restriction"),
    ({**WALL, "restriction": "PROHIBITED", "authorised": ["a"]}, "REQ_AUTHORISATION"),
    ({**WALL, "restriction": "PROHIBITED", "circle_radius_m": 3.0}, "exactly one of"),
    ({**WALL, "restriction": "PROHIBITED", "colour": "red"}, "unknown key"),
])
def test_bad_zone_tables_are_refused_naming_the_entry(zone, words):
    del zone["kind"]
    with pytest.raises(ConfigError) as err:
        scenario_from_dict(_line_scenario(zone=[zone]))
    assert "[[zone]] #1 (id 'WALL-1')" in str(err.value) and words in str(err.value)


def test_zones_become_one_obstacle_per_window_and_only_when_they_constrain():
    zones = [{"id": "H", "name": "Hospital", "restriction": "REQ_AUTHORISATION", "authorised": ["a"],
              "circle_centre_m": [0.0, 10.0], "circle_radius_m": 3.0, "z_min_m": -20.0, "z_max_m": 0.0,
              "active_steps": [[0, 4], [10, 12]]},
             {"id": "C", "restriction": "CONDITIONAL", "polygon_m": [[5, 5], [6, 5], [6, 6]], "z_min_m": 0,
              "z_max_m": 1},
             {"id": "N", "restriction": "NO_RESTRICTION", "polygon_m": [[5, 5], [6, 5], [6, 6]], "z_min_m": 0,
              "z_max_m": 1}]
    sc = scenario_from_dict(_line_scenario(zone=zones, obstacle=[
        {"id": "b1", "kind": "box", "min_m": [-3, -4, -20], "max_m": [3, 4, 5]}]))
    obs = sc.params.airspace.obstacles
    assert [o.id for o in obs] == ["b1", "H", "H#2"]
    assert [o.active_steps for o in obs] == [None, (0, 4), (10, 12)]
    assert obs[1].exempt == ("a",) and obs[1].source == "zone REQ_AUTHORISATION" and obs[0].source == "building"
    assert sc.params.airspace.binding("a") == (obs[0],)
    # the 16-gon holds the circle: its nearest boundary point is 3 m (the apothem) from the centre
    assert obs[1].signed_distance_m(np.array([[0.0, 10.0, -5.0]]))[0] == pytest.approx(-3.0)


def test_a_start_inside_a_building_is_refused_when_the_scenario_loads():
    with pytest.raises(ConfigError, match="start .* inside obstacle 'b1'"):
        scenario_from_dict(_line_scenario(obstacle=[{"id": "b1", "kind": "box", "min_m": [10, -4, -20],
                                                     "max_m": [18, 4, 5]}]))


# --------------------------------------------------------------------------- planning


def test_a_straight_path_through_a_building_goes_around_or_over_it():
    free = plan_distributed(REQ, [], BASE)
    assert free.status is SolveStatus.OPTIMAL
    assert any(v.kind == "obstacle" and "'b1'" in v.detail
               for v in check_plans(free.plans, with_obstacles(BUILDING)))  # the straight plan cuts through
    params = with_obstacles(BUILDING)
    res = plan_distributed(REQ, [], params)
    assert res.status is SolveStatus.OPTIMAL
    plan = res.plans[0]
    assert check_plans(res.plans, params) == []
    assert not np.allclose(plan.positions_m, free.plans[0].positions_m)
    dist = BUILDING.signed_distance_m(plan.positions_m[1:])
    assert np.all(dist >= plan.radii_m[1:] - 1e-6)
    assert plan.arrival_step >= free.plans[0].arrival_step


def test_the_joint_model_keeps_both_uavs_out_of_the_building():
    # b crosses above the building, a through it: the joint model must route a around or over
    other = UavRequest("b", (-15.0, 2.0, 12.0, 0.0, 0.0, 0.0), (15.0, 2.0, 12.0))
    params = with_obstacles(BUILDING)
    res = plan_centralized([REQ, other], params)
    assert res.status is SolveStatus.OPTIMAL, res.message
    assert check_plans(res.plans, params) == []
    for plan in res.plans:
        assert np.all(BUILDING.signed_distance_m(plan.positions_m[1:]) >= plan.radii_m[1:] - 1e-6)


def test_an_authorised_uav_flies_through_the_zone():
    zone = Obstacle("WALL-1", "prism", WALL["polygon_m"], -20.0, 20.0, exempt=("a",), source="zone REQ_AUTHORISATION")
    free = plan_distributed(REQ, [], BASE)
    res = plan_distributed(REQ, [], with_obstacles(zone))
    assert res.status is SolveStatus.OPTIMAL and check_plans(res.plans, with_obstacles(zone)) == []
    assert res.plans[0].arrival_step == free.plans[0].arrival_step
    assert np.min(zone.signed_distance_m(res.plans[0].positions_m)) < 0  # it crosses the wall
    other = dataclasses.replace(REQ, uav_id="z")
    assert plan_distributed(other, [], with_obstacles(zone)).status is SolveStatus.INFEASIBLE


def test_a_prohibited_window_on_the_only_route_delays_the_crossing():
    free = plan_distributed(REQ, [], BASE).plans[0]
    cross = int(np.argmax(free.positions_m[:, 0] < 2.0))  # the first step past the wall's near face
    window = (0, cross + 2)
    zone = Obstacle("WALL-1", "prism", WALL["polygon_m"], -20.0, 20.0, active_steps=window, source="zone PROHIBITED")
    params = with_obstacles(zone)
    res = plan_distributed(REQ, [], params)
    assert res.status is SolveStatus.OPTIMAL and check_plans(res.plans, params) == []
    plan = res.plans[0]
    assert plan.arrival_step > free.arrival_step
    # while the zone is active the UAV stays on the start side, kept r_t + chassis from it
    x = plan.positions_m[1:window[1] + 1, 0]
    assert np.all(x - 2.0 >= plan.radii_m[1:window[1] + 1] - 1e-6)
    # departing later on the airspace clock, past the window, it flies as if the zone were not there
    late = dataclasses.replace(REQ, start_step=window[1])
    assert plan_distributed(late, [], params).plans[0].arrival_step == free.arrival_step


def test_a_uav_whose_only_route_is_closed_for_the_whole_horizon_is_refused_naming_the_zone():
    zone = Obstacle("WALL-1", "prism", WALL["polygon_m"], -20.0, 20.0, active_steps=(0, 40), source="zone PROHIBITED")
    params = with_obstacles(BUILDING, zone)
    res = plan_distributed(REQ, [], params)
    assert res.status is SolveStatus.INFEASIBLE
    why = diagnose(REQ, res.status, res.message, params)
    assert why.code == "blocked" and why.blocker == "WALL-1" and "WALL-1" in why.text
    # without solves of its own (the NM's diagnosis) it says only that obstacles bind it
    quick = diagnose(REQ, res.status, res.message, params, obstacle_solves=False)
    assert quick.code == "beyond_reach" and "2 static obstacle(s) that bind it" in quick.text


def _count_vars(params: Params, req: UavRequest = REQ) -> tuple[int, int]:
    model = new_model("count")
    add_request(model, req, params, FAST, joint=False)
    return model.getNVars(), model.getNConss()


def test_an_obstacle_beyond_reach_adds_no_binaries():
    # 44 m off the line in y and z: it would take more than the 20 steps at the steady speed of
    # full thrust (4.2 m/s) to get there and back to the target
    wide = BASE.replace(airspace={"edge_m": 100.0})
    far = Obstacle.box("far", [-10.0, 44.0, 44.0], [10.0, 48.0, 48.0])
    assert _count_vars(wide.replace(airspace={"obstacles": (far,)})) == _count_vars(wide)
    assert _count_vars(with_obstacles(BUILDING))[0] > _count_vars(BASE)[0]
    # a zone active only before the UAV departs costs nothing either
    zone = Obstacle("WALL-1", "prism", WALL["polygon_m"], -20.0, 20.0, active_steps=(0, 3))
    assert _count_vars(with_obstacles(zone), dataclasses.replace(REQ, start_step=4)) == _count_vars(BASE)


def test_a_ceiling_bounds_the_mean_by_its_radius_and_chassis():
    params = BASE.replace(airspace={"ceiling_m": 0.0, "obstacles": (BUILDING,)},
                          vehicle={"noise_reading": "std", "chassis_radius_m": 0.3})
    req = UavRequest("a", (15.0, 0.0, -8.0, 0.0, 0.0, 0.0), (-15.0, 0.0, -8.0))
    res = plan_distributed(req, [], params)
    assert res.status is SolveStatus.OPTIMAL and check_plans(res.plans, params) == []
    plan = res.plans[0]
    assert np.all(plan.positions_m[1:, 2] <= -(plan.radii_m[1:] + 0.3) + 1e-6)
    lifted = dataclasses.replace(plan, mean_states=plan.mean_states + np.array([0, 0, 7.9, 0, 0, 0]),
                                 start_state=tuple(np.add(plan.start_state, [0, 0, 7.9, 0, 0, 0])))
    assert any(v.kind == "altitude" for v in check_plans([lifted], params))


# --------------------------------------------------------------------------- validator, plan file, Monte Carlo


def test_the_validator_names_the_box_a_hand_made_plan_flies_through():
    plan = plan_distributed(REQ, [], BASE).plans[0]
    bad = [v for v in check_plans([plan], with_obstacles(BUILDING)) if v.kind == "obstacle"]
    inside = np.flatnonzero(BUILDING.signed_distance_m(plan.positions_m) < 0)
    assert bad and {v.step for v in bad} >= set(inside.tolist())
    assert all("'b1'" in v.detail and v.uav_ids == ("a",) for v in bad)
    # an exempt UAV or a window that is over pass
    exempt = dataclasses.replace(BUILDING, exempt=("a",))
    assert check_plans([plan], with_obstacles(exempt)) == []
    over = dataclasses.replace(BUILDING, active_steps=(0, 0))
    assert check_plans([plan], with_obstacles(over)) == []


def test_the_plan_file_records_the_obstacles_and_is_checked_on_its_own(tmp_path):
    zone = Obstacle("Z", "prism", ((10.0, 10.0), (14.0, 10.0), (12.0, 14.0)), 0.0, 20.0, active_steps=(2, 9),
                    exempt=("q",), source="zone REQ_AUTHORISATION")
    sc = scenario_from_dict(_line_scenario(obstacle=[{"id": "b1", "kind": "box", "min_m": [-3, -4, -20],
                                                      "max_m": [3, 4, 5]}]))
    sc = dataclasses.replace(sc, params=sc.params.replace(airspace={"obstacles": sc.params.airspace.obstacles + (zone,),
                                                                     "floor_m": -19.0}))
    run = run_scenario(sc.requests, sc.params)
    path = tmp_path / "p.json"
    write_plan_file(run, path)
    data = json.loads(path.read_text())
    assert data["params"]["airspace"]["obstacles"] == [
        {"id": "b1", "kind": "box", "min_m": [-3.0, -4.0, -20.0], "max_m": [3.0, 4.0, 5.0], "active_steps": None,
         "exempt": [], "source": "building"},
        {"id": "Z", "kind": "prism", "polygon_m": [[10.0, 10.0], [14.0, 10.0], [12.0, 14.0]], "z_min_m": 0.0,
         "z_max_m": 20.0, "active_steps": [2, 9], "exempt": ["q"], "source": "zone REQ_AUTHORISATION"}]
    back = read_plan_file(path)
    assert back.params == run.params
    assert validate_run(back) == []
    # the file alone catches a plan through the building: drop the obstacles from the run it was made in
    free = run_scenario(sc.requests, sc.params.replace(airspace={"obstacles": ()}))
    write_plan_file(dataclasses.replace(free, params=run.params), path)
    assert any(v.kind == "obstacle" for v in validate_run(read_plan_file(path)))


def test_a_malformed_obstacle_in_a_plan_file_is_a_config_error():
    with pytest.raises(ConfigError, match=r"obstacles\[0\].*min_m"):
        Params.from_dict({"airspace": {"edge_m": 40.0, "obstacles": [{"id": "b", "kind": "box", "min_m": [0, 0],
                                                                       "max_m": [1, 1, 1]}]}})
    with pytest.raises(ConfigError):
        obstacle_from_dict(["b"], "x")


def test_monte_carlo_counts_obstacle_collisions_apart_from_pairs():
    params = with_obstacles(BUILDING)
    safe = plan_distributed(REQ, [], params).plans
    free = plan_distributed(REQ, [], BASE).plans
    ok = monte_carlo(safe, params, runs=2000, seed=0)
    hit = monte_carlo(free, params, runs=2000, seed=0)
    assert ok.obstacle_collisions == 0 and ok.total_collisions == 0
    assert hit.obstacle_collisions == 2000 and hit.total_collisions == 0
    assert ok.obstacle_rate_upper_95 < 2e-3
    assert hit.obstacles_hit == ("b1",)


def _line_scenario(**tables) -> dict:
    data = {"name": "line", "airspace": {"edge_m": 40.0}, "planning": {"horizon_steps": 20},
            "vehicle": {"noise_reading": "std"},
            "uav": [{"id": "a", "start": [15.0, 0.0, 0.0], "target": [-15.0, 0.0, 0.0]}]}
    data.update(tables)
    return data


def test_a_scenario_without_obstacles_writes_its_airspace_as_before():
    params = load_scenario("paper_6_1").params
    assert params.airspace.obstacles == ()
    assert params.to_dict()["airspace"] == {"edge_m": 30.0, "target_edge_m": 2.0}


# --------------------------------------------------------------------------- records, Rerun, picture


def test_the_airspace_record_carries_the_obstacles_and_old_records_stay_as_they_were():
    from atm4d.common.outputs.records import AirspaceRecord, record_from_dict, record_to_dict

    zone = Obstacle("Z", "prism", ((5.0, 5.0), (8.0, 5.0), (6.0, 8.0)), 0.0, 10.0, active_steps=(3, 6),
                    source="zone PROHIBITED")
    rec = AirspaceRecord.of(with_obstacles(BUILDING, zone).airspace)
    assert record_from_dict(record_to_dict(rec)) == rec
    assert record_to_dict(rec)["obstacles"][1]["active_steps"] == [3, 6]
    assert record_to_dict(AirspaceRecord(30.0)) == {"kind": "airspace", "edge_m": 30.0}
    with pytest.raises(ConfigError, match="obstacles"):
        record_from_dict({"kind": "airspace", "edge_m": 30.0, "obstacles": [{"id": "x", "kind": "box"}]})


def test_rerun_draws_buildings_always_and_a_zone_only_in_its_window(tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from atm4d.common.outputs.records import AirspaceRecord
    from atm4d.common.outputs.rerun_render import prism_mesh, render_rrd

    zone = Obstacle("Z", "prism", ((5.0, 5.0), (8.0, 5.0), (6.0, 8.0)), 0.0, 10.0, active_steps=(3, 6),
                    source="zone PROHIBITED")
    path = render_rrd([AirspaceRecord.of(with_obstacles(BUILDING, zone).airspace)], tmp_path / "o.rrd",
                      recording_id="obstacles")

    def batches(entity, static):
        return [c.to_record_batch() for c in
                RrdReader(path).stream().filter(content=entity, is_static=static).to_chunks()]

    assert any("Mesh3D:vertex_positions" in b.schema.names for b in batches("/world/obstacles/b1", True))
    timed = batches("/world/obstacles/Z", False)
    shown = [b.column("step").to_pylist() for b in timed if "Mesh3D:vertex_positions" in b.schema.names]
    cleared = [b.column("step").to_pylist() for b in timed if "Clear:is_recursive" in b.schema.names]
    assert shown == [[3]] and cleared == [[7]]
    assert not batches("/world/obstacles/Z", True)
    verts, tris = prism_mesh(zone)
    assert verts.shape == (6, 3) and tris.shape == (3 * 2 + 2 * 1, 3)


def test_show_png_draws_the_footprints(tmp_path):
    from atm4d.common.outputs.plan_plot import ZONE_COLOR, run_figure

    zone = Obstacle("Z", "prism", ((5.0, 5.0), (8.0, 5.0), (6.0, 8.0)), 0.0, 10.0, source="zone PROHIBITED")
    params = with_obstacles(BUILDING, zone)
    run = run_scenario([REQ], params)
    ax = run_figure(run).axes[0]
    zone_lines = [ln for ln in ax.get_lines() if ln.get_color() == ZONE_COLOR]
    assert len(zone_lines) == 2 + 3  # the footprint at the bottom and the top, and three vertical edges
    xs = np.concatenate([ln.get_data_3d()[0] for ln in zone_lines])
    assert set(np.round(xs, 6)) == {5.0, 6.0, 8.0}


def test_the_live_monitor_keeps_the_smallest_flown_gap_to_an_obstacle_and_its_collisions():
    from atm4d.nm.conformance import FlownSeparation

    zone = Obstacle("Z", "prism", WALL["polygon_m"], -20.0, 20.0, active_steps=(0, 5), exempt=("c",))
    fs = FlownSeparation(lambda a, b: 2.0, (BUILDING, zone), lambda uav: 0.5)
    fs.add(4, "a", (6.0, 0.0, 0.0))  # 3 m from the building, 4 m from the zone: gap 2.5 m
    fs.add(4, "c", (0.0, 10.0, 0.0))  # inside the zone, which exempts it; 6 m from the building
    fs.add(6, "b", (0.0, 10.0, 0.0))  # the zone is over: 6 m from the building
    fs.add(7, "a", (3.2, 0.0, 0.0))  # 0.2 m from the building: its chassis is inside
    fs.fold(8)
    assert fs.obstacle_collisions == [("b1", "a", 7, pytest.approx(-0.3))]
    assert fs.min_obstacle == ("b1", "a", 7) and fs.min_obstacle_gap_m == pytest.approx(-0.3)
    assert fs.as_dict()["obstacle_collisions"] == 1
    assert "obstacle_collisions" not in FlownSeparation(lambda a, b: 2.0).as_dict()


def test_validate_and_montecarlo_fail_on_a_plan_file_through_a_building(tmp_path, capsys):
    from atm4d.cli import main

    free = run_scenario([REQ], BASE)
    path = tmp_path / "through.json"
    write_plan_file(dataclasses.replace(free, params=with_obstacles(BUILDING)), path)
    assert main(["validate", str(path)]) == 1
    assert "VIOLATION: obstacle: a" in capsys.readouterr().out
    assert main(["montecarlo", str(path), "--runs", "200"]) == 1
    assert "collisions with obstacles (a chassis inside one): 200 UAV runs in 200 runs (entered: b1)" in \
        capsys.readouterr().out


def test_the_exact_sphere_optimum_keeps_out_of_the_building_without_its_local_nlp():
    params = with_obstacles(BUILDING)
    other = plan_distributed(UavRequest("b", (-15.0, 10.0, 0.0, 0.0, 0.0, 0.0), (15.0, 10.0, 0.0)), [], params).plans
    res = plan_distributed(REQ, other, params, choice=PlanChoice(variant="optimum"))
    assert res.has_plan and check_plans(res.plans, params, against=other) == []


@pytest.mark.parametrize("tie_break", ["energy", "free"])
def test_the_tie_break_keeps_out_of_the_building(tie_break):
    other = UavRequest("b", (-15.0, 10.0, 0.0, 0.0, 0.0, 0.0), (15.0, 10.0, 0.0))
    params = with_obstacles(BUILDING).replace(planning={"tie_break": tie_break})
    committed = plan_distributed(other, [], params).plans
    res = plan_distributed(REQ, committed, params)
    assert res.status is SolveStatus.OPTIMAL and f"tie-break {tie_break}: optimal" in res.message
    assert check_plans(res.plans, params, against=committed) == []
    assert "not polished" not in res.message  # the polish knows the building's faces too


def test_the_lone_uavs_optimum_models_only_the_obstacle_steps_its_rounds_entered():
    # constraint generation over the static obstacles (bounds.free_arrival): the first round's
    # straight plan enters the building, the rows added for those steps route it clear, and
    # its arrival is that of the model with every (obstacle, step) pair
    params = with_obstacles(BUILDING)
    straight = free_arrival(REQ, params.vehicle, BASE)[1]
    entered = obstacle_violations(straight, params)
    assert set(entered) == {"b1"}
    step, plan = free_arrival(REQ, params.vehicle, params)
    assert obstacle_violations(plan, params) == {}
    assert check_plans([plan], params) == []
    model = new_model("eager")
    uv, objective = add_request(model, REQ, params, FAST, joint=False)
    model.setObjective(fm.quicksum(objective), "minimize")
    eager = solve(model, [uv.flat_controls()], Budget.of(params.planning), cuts=FAST.cuts,
                  settings=FAST.solver_settings())
    assert eager.status is SolveStatus.OPTIMAL
    assert step == plan_from_controls(uv, eager.values[0].reshape(-1, 3), params).arrival_step
    # fewer face binaries than the eager model's: only steps near the ones the plan entered
    lazy = new_model("lazy")
    add_request(lazy, REQ, params, FAST, joint=False, obstacle_steps={"b1": set(entered["b1"])})
    assert lazy.getNBinVars() < model.getNBinVars()
