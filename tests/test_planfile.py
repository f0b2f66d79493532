"""Tests of the JSON plan file atm4d.plans/1 (common/outputs/planfile.py)."""

from __future__ import annotations

import copy
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from atm4d.common.choices import PlanChoice
from atm4d.common.planning import motion
from atm4d.common.errors import PlanFormatError
from atm4d.common.params import Params, Vehicle
from atm4d.common.outputs.planfile import FORMAT, read_plan_file, run_from_dict, run_to_dict, write_plan_file
from atm4d.common.types import RunResult, UavOutcome, UavPlan, UavRequest
from atm4d.common.validator import validate_run

T = 6


def make_params() -> Params:
    return Params().replace(airspace={"edge_m": 100.0}, planning={"horizon_steps": T, "dt_s": 0.7})


def make_plan(req: UavRequest, params: Params, seed: int) -> UavPlan:
    vehicle = req.vehicle if req.vehicle is not None else params.vehicle
    rng = np.random.default_rng(seed)
    u = rng.uniform(-0.4, 0.4, size=(T, 3))  # awkward floats: the round trip must keep every bit
    means = motion.propagate_means(np.array(req.start_state), u, vehicle, params.planning.dt_s)
    radii = motion.safety_radii(vehicle, params.planning, params.safety)
    return UavPlan(req.uav_id, vehicle, req.start_state, req.target_m, u, means, radii, arrival_step=3)


def make_run() -> RunResult:
    params = make_params()
    own = Vehicle(mass_kg=2.5, sigma_alpha_m_s2=(0.1, 0.2, 0.3), chassis_radius_m=0.25, u_max_n=8.0)
    ra = UavRequest("uav-a", (-10.0, 1.0 / 3.0, 0.1, 0.5, 0.0, -0.25), (10.0, 0.0, 1e-17))
    rb = UavRequest("uav_b.2", (5.0, 5.0, 5.0, 0.0, 0.0, 0.0), (-5.0, 0.0, 2.0), vehicle=own,
                    prev_control_n=(0.1, -0.2, 0.30000000000000004))
    rc = UavRequest("c", (0.0, -7.0, 0.0, -0.0, 0.0, 0.0), (1.0, 2.0, 3.0))
    outcomes = (
        UavOutcome(ra, True, make_plan(ra, params, 1), "", 0.123456789),
        UavOutcome(rc, False, None, "infeasible", 2.5),
        UavOutcome(rb, True, make_plan(rb, params, 2), "", 1e-3),
    )
    return RunResult(params, "distributed", ("uav-a", "c", "uav_b.2"), outcomes, PlanChoice(), wall_time_s=3.75)


def assert_runs_equal(a: RunResult, b: RunResult) -> None:
    assert a.params == b.params
    assert (a.mode, a.choice, a.order, a.wall_time_s) == (b.mode, b.choice, b.order, b.wall_time_s)
    assert len(a.outcomes) == len(b.outcomes)
    for oa, ob in zip(a.outcomes, b.outcomes):
        assert oa.request == ob.request
        assert (oa.admitted, oa.reason, oa.solve_time_s) == (ob.admitted, ob.reason, ob.solve_time_s)
        assert (oa.plan is None) == (ob.plan is None)
        if oa.plan is not None:
            pa, pb = oa.plan, ob.plan
            assert (pa.uav_id, pa.vehicle, pa.start_state, pa.target_m, pa.arrival_step) == (
                pb.uav_id, pb.vehicle, pb.start_state, pb.target_m, pb.arrival_step)
            for name in ("controls_n", "mean_states", "radii_m"):
                x, y = getattr(pa, name), getattr(pb, name)
                assert x.dtype == y.dtype and x.shape == y.shape
                assert np.array_equal(x, y), name
                assert x.tobytes() == y.tobytes(), name  # bit for bit, including -0.0
    assert a.aggregate_flying_time_s == b.aggregate_flying_time_s


def test_round_trip_through_a_file_is_exact(tmp_path):
    run = make_run()
    path = tmp_path / "plans.json"
    write_plan_file(run, path)
    back = read_plan_file(path)
    assert_runs_equal(run, back)
    write_plan_file(back, tmp_path / "again.json")
    assert (tmp_path / "again.json").read_text() == path.read_text()
    # the validator sees the same plans (these random-control plans do not reach their targets)
    assert [str(v) for v in validate_run(back)] == [str(v) for v in validate_run(run)]


def test_schema_content():
    run = make_run()
    d = run_to_dict(run)
    assert d["format"] == FORMAT == "atm4d.plans/1"
    assert d["params"] == run.params.to_dict()
    assert d["order"] == ["uav-a", "c", "uav_b.2"]
    assert [u["id"] for u in d["uavs"]] == d["order"]
    a, c, b = d["uavs"]
    assert a["status"] == "admitted" and "reason" not in a and "vehicle" not in a and "prev_control_n" not in a
    assert c == {"id": "c", "status": "rejected", "reason": "infeasible",
                 "start_state": [0.0, -7.0, 0.0, -0.0, 0.0, 0.0], "target": [1.0, 2.0, 3.0], "solve_time_s": 2.5}
    assert b["vehicle"]["mass_kg"] == 2.5 and b["prev_control_n"] == [0.1, -0.2, 0.30000000000000004]
    assert len(a["controls"]) == T and len(a["mean_states"]) == T + 1 and len(a["radii_m"]) == T + 1
    assert a["mean_states"][0] == a["start_state"]
    assert a["arrival_step"] == 3 and a["flying_time_s"] == 3 * 0.7
    assert d["aggregate_flying_time_s"] == run.aggregate_flying_time_s
    json.dumps(d, allow_nan=False)  # plain JSON


def test_default_vehicle_is_omitted_and_read_back_as_default():
    run = make_run()
    params = run.params
    o = run.outcomes[0]
    explicit = dataclasses.replace(o, request=dataclasses.replace(o.request, vehicle=params.vehicle))
    run2 = dataclasses.replace(run, outcomes=(explicit,) + run.outcomes[1:])
    d = run_to_dict(run2)
    assert "vehicle" not in d["uavs"][0]
    back = run_from_dict(d)
    assert back.outcomes[0].request.vehicle is None and back.outcomes[0].plan.vehicle == params.vehicle


def _bad(mutate):
    d = run_to_dict(make_run())
    mutate(d)
    return d


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["uavs"][0].pop("mean_states"), "uavs[0].mean_states"),
        (lambda d: d["uavs"][2].pop("arrival_step"), "uavs[2].arrival_step"),
        (lambda d: d["uavs"][1].pop("reason"), "uavs[1].reason"),
        (lambda d: d["uavs"][1].pop("start_state"), "uavs[1].start_state"),
        (lambda d: d.pop("mode"), "mode"),
        (lambda d: d.pop("uavs"), "uavs"),
        (lambda d: d.pop("params"), "params"),
    ],
)
def test_missing_field_names_it(mutate, field):
    with pytest.raises(PlanFormatError, match=rf"^{re.escape(field)}: missing"):
        run_from_dict(_bad(mutate))


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["uavs"][0]["controls"][2].pop(), "uavs[0].controls"),
        (lambda d: d["uavs"][0]["controls"].pop(), "uavs[0].controls"),
        (lambda d: d["uavs"][2]["mean_states"].append([0.0] * 6), "uavs[2].mean_states"),
        (lambda d: d["uavs"][2].update(radii_m=[[0.0]] * (T + 1)), "uavs[2].radii_m"),
        (lambda d: d["uavs"][0].update(target=[1.0, 2.0]), "uavs[0].target"),
        (lambda d: d["uavs"][1].update(start_state=7.0), "uavs[1].start_state"),
        (lambda d: d["uavs"][2].update(prev_control_n=[0.0, 0.0, 0.0, 0.0]), "uavs[2].prev_control_n"),
    ],
)
def test_wrong_shape_names_the_field(mutate, field):
    with pytest.raises(PlanFormatError, match=re.escape(field)) as err:
        run_from_dict(_bad(mutate))
    assert "shape" in str(err.value)


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.update(format="atm4d.plans/2"), "format"),
        (lambda d: d.update(mode="swarm"), "mode"),
        (lambda d: d.update(variant=3), "variant"),
        (lambda d: d.update(order=["uav-a", "uav_b.2", "c"]), "order"),
        (lambda d: d.update(aggregate_flying_time_s=1.0), "aggregate_flying_time_s"),
        (lambda d: d.update(extra=1), "unknown field"),
        (lambda d: d["params"]["planning"].update(horizon_steps=0), "params"),
        (lambda d: d["params"]["planning"].update(horizon_steps=T + 1), "uavs[0].controls"),
        (lambda d: d["uavs"][0].update(arrival_step=True), "uavs[0].arrival_step"),
        (lambda d: d["uavs"][0].update(arrival_step=T + 1), "uavs[0].arrival_step"),
        (lambda d: d["uavs"][0].update(flying_time_s=0.0), "uavs[0].flying_time_s"),
        (lambda d: d["uavs"][0].update(status="maybe"), "uavs[0].status"),
        (lambda d: d["uavs"][0].update(id="bad id!"), "uavs[0]"),
        (lambda d: d["uavs"][0]["controls"][1].__setitem__(0, "x"), "uavs[0].controls[1][0]"),
        (lambda d: d["uavs"][0]["radii_m"].__setitem__(0, float("nan")), "uavs[0].radii_m[0]"),
        (lambda d: d["uavs"][2]["vehicle"].update(wings=2), "uavs[2].vehicle"),
        (lambda d: d["uavs"][2]["vehicle"].update(mass_kg=-1.0), "uavs[2].vehicle"),
        (lambda d: d["uavs"][1].update(controls=[]), "uavs[1]: unknown field"),
        (lambda d: d["uavs"].append(copy.deepcopy(d["uavs"][0])), "uavs"),
        (lambda d: d["uavs"].__setitem__(1, "c"), "uavs[1]"),
    ],
)
def test_wrong_values_name_the_field(mutate, field):
    with pytest.raises(PlanFormatError, match=re.escape(field)):
        run_from_dict(_bad(mutate))


def test_not_a_mapping_and_bad_files(tmp_path):
    with pytest.raises(PlanFormatError):
        run_from_dict([1, 2])
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(PlanFormatError, match="JSON"):
        read_plan_file(p)
    p.write_text(json.dumps(run_to_dict(make_run())).replace("0.123456789", "NaN"))
    with pytest.raises(PlanFormatError, match="NaN"):
        read_plan_file(p)


def test_writer_rejects_inconsistent_runs(tmp_path):
    run = make_run()
    o = run.outcomes[0]
    other = dataclasses.replace(o.plan, vehicle=Vehicle(mass_kg=9.0))
    bad = dataclasses.replace(run, outcomes=(dataclasses.replace(o, plan=other),) + run.outcomes[1:])
    with pytest.raises(PlanFormatError, match=r"uavs\[0\]\.vehicle"):
        write_plan_file(bad, tmp_path / "x.json")
    with pytest.raises(PlanFormatError, match="order"):
        run_to_dict(dataclasses.replace(run, order=("c", "uav-a", "uav_b.2")))
    assert not (tmp_path / "x.json").exists()


def test_the_documented_example_is_a_valid_plan_file():
    doc = (Path(__file__).resolve().parent.parent / "docs" / "plan-format.md").read_text()
    example = re.search(r"```json\n(.*?)```", doc, re.S).group(1)
    run = run_from_dict(json.loads(example))
    assert run.order == ("uav1", "uav2") and run.admitted[0].plan.arrival_step == 1
    assert validate_run(run) == []
