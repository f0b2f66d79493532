"""Vertiports: the occupancy rule (common/vertiports.py), the slot search under it, the NM's
check of a submission, the plan file's record and the validator's check from the file alone."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.outputs.planfile import read_plan_file, write_plan_file
from atm4d.common.params import Params
from atm4d.common.planning.run import run_scenario
from atm4d.common.types import UavPlan, UavRequest
from atm4d.common.validator import validate_run
from atm4d.common.vertiports import PadBook, PadUse, Vertiport, overfull, plan_uses, vertiport_at
from atm4d.scenarios.loader import scenario_from_dict
from conftest import run_nm_with_agents

PARAMS = Params().replace(airspace={"edge_m": 40.0},
                          safety={"scope": "dwell", "dwell_steps": 2, "uncertainty": "closed_loop"})
V1 = Vertiport("V1", (-15.0, 0.0, 0.0), capacity=1, turnaround_steps=2)
V2 = Vertiport("V2", (15.0, 0.0, 0.0), capacity=1, turnaround_steps=8)
V3 = Vertiport("V3", (0.0, -15.0, 0.0), capacity=1, turnaround_steps=3)
PADS = (V1, V2, V3)


def _plan(uav_id: str, start, target, start_step: int, arrival_step: int) -> UavPlan:
    """A plan shape for the occupancy rule: only its start step and arrival step count."""
    t = 20
    means = np.zeros((t + 1, 6))
    means[:, :3] = start
    return UavPlan(uav_id, PARAMS.vehicle, (*start, 0, 0, 0), target, np.zeros((t, 3)), means, np.zeros(t + 1),
                   arrival_step, start_step=start_step)


def _occupancy(run) -> list:
    uses = [u for o in run.admitted for u in plan_uses(o.request, o.plan, PADS)]
    return overfull(uses, PADS)


# --------------------------------------------------------------------------- the rule


def test_a_pad_counts_a_uav_from_its_window_start_to_its_turnaround():
    a = UavRequest("a", (*V1.position_m, 0, 0, 0), V2.position_m, start_step=3, latest_step=9)
    plan = _plan("a", V1.position_m, V2.position_m, start_step=5, arrival_step=11)
    assert plan_uses(a, plan, PADS) == (PadUse("V1", "a", 3, 7, False), PadUse("V2", "a", 16, 24, True))
    in_flight = _plan("a", (0.0, 5.0, 10.0), V2.position_m, start_step=9, arrival_step=8)  # a re-plan in the air
    assert plan_uses(a, in_flight, PADS) == (PadUse("V2", "a", 17, 25, True),)
    book = PadBook(PADS).booked(a, plan)
    # a second UAV waiting on V1 from step 7 overlaps a's turnaround; from step 8 it is free
    b = UavRequest("b", (*V1.position_m, 0, 0, 0), (0.0, 10.0, 0.0), start_step=7)
    assert "vertiport V1 is full at step 7 for the departure of b (capacity 1: a on it)" == \
        book.refusal(PadUse("V1", "b", 7, 9, False))
    assert book.last_departure(b)[0] is None and "V1" in book.last_departure(b)[1]
    b_later = dataclasses.replace(b, start_step=8, latest_step=30)
    assert book.last_departure(b_later) == (30, "")
    # waiting on V2 from step 4: it must leave before a lands at 16, turnaround 8 included: by step 7
    c = UavRequest("c", (*V2.position_m, 0, 0, 0), (0.0, 10.0, 0.0), start_step=4, latest_step=20)
    assert book.last_departure(c) == (7, "")
    # a landing on V2 at step 20 meets a's turnaround; at step 25 it does not
    d = UavRequest("d", (0.0, 10.0, 0.0, 0, 0, 0), V2.position_m)
    assert "V2 is full at step 20" in book.plan_refusal(d, _plan("d", (0.0, 10.0, 0.0), V2.position_m, 0, 20))
    assert book.plan_refusal(d, _plan("d", (0.0, 10.0, 0.0), V2.position_m, 0, 25)) == ""
    two = [PadUse("V1", "a", 0, 4, False), PadUse("V1", "b", 4, 6, True), PadUse("V1", "c", 9, 9, True)]
    assert [(e.vertiport_id, e.step, e.holders) for e in overfull(two, PADS)] == [("V1", 4, ("a", "b"))]


def test_vertiports_are_checked_when_they_are_made():
    with pytest.raises(ConfigError, match="capacity"):
        Vertiport("V", (0.0, 0.0, 0.0), capacity=0)
    with pytest.raises(ConfigError, match="position_m"):
        Vertiport("V", (0.0, 0.0), capacity=1)
    base = {"name": "v", "airspace": {"edge_m": 40.0}, "vertiport": [{"id": "V1", "position_m": [0.0, 0.0, 0.0]}]}
    with pytest.raises(ConfigError, match="not a \\[\\[vertiport\\]\\] id"):
        scenario_from_dict({**base, "uav": [{"id": "a", "from": "V9", "target": [10.0, 0.0, 0.0]}]})
    with pytest.raises(ConfigError, match="exactly one of 'start' or 'from'"):
        scenario_from_dict({**base, "uav": [{"id": "a", "from": "V1", "start": [0.0, 0.0, 0.0],
                                             "target": [10.0, 0.0, 0.0]}]})
    with pytest.raises(ConfigError, match="outside the flying zone"):
        scenario_from_dict({**base, "vertiport": [{"id": "V1", "position_m": [0.0, 0.0, 30.0]}],
                            "uav": [{"id": "a", "start": [0.0, 0.0, 0.0], "target": [10.0, 0.0, 0.0]}]})
    sc = scenario_from_dict({**base, "uav": [{"id": "a", "from": "V1", "target": [10.0, 0.0, 0.0]},
                                             {"id": "b", "from": "V1", "target": [0.0, 10.0, 0.0]}]})
    assert sc.vertiports[0].vertiport_id == "V1" and sc.requests[1].start_state[:3] == (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- the batch plan


def test_a_capacity_1_pad_never_holds_two_uavs_in_a_batch_plan(tmp_path):
    reqs = [UavRequest("a", (*V1.position_m, 0, 0, 0), V2.position_m),
            # waits on V1 while a's turnaround is on: refused, naming the pad
            UavRequest("b", (*V1.position_m, 0, 0, 0), (0.0, 15.0, 0.0), start_step=1, latest_step=12),
            # would land on V2 while a's turnaround holds it: its departure is moved later in its window
            UavRequest("c", (*V3.position_m, 0, 0, 0), V2.position_m, start_step=6, latest_step=19)]
    run = run_scenario(reqs, PARAMS, vertiports=PADS)
    a, b, c = run.outcomes
    assert a.admitted and not b.admitted and c.admitted
    assert b.reason_code == "pad_full" and "vertiport V1 is full at step 1" in b.reason
    landing_a = a.plan.start_step + a.plan.arrival_step
    assert c.plan.start_step + c.plan.arrival_step > landing_a + V2.turnaround_steps
    assert c.plan.start_step > c.request.start_step  # its earliest departure would have landed too soon
    assert _occupancy(run) == []
    # the plan file records the pads, and the validator checks them from the file alone
    path = tmp_path / "p.json"
    write_plan_file(run, path)
    back = read_plan_file(path)
    assert back.vertiports == PADS and validate_run(back) == []
    # the same plans against a V2 whose turnaround lasts until c lands: the file fails on its own
    longer = (V1, dataclasses.replace(V2, turnaround_steps=40), V3)
    write_plan_file(dataclasses.replace(run, vertiports=longer), path)
    found = [v for v in validate_run(read_plan_file(path)) if v.kind == "vertiport"]
    assert [(v.uav_ids, v.step) for v in found] == [(("a", "c"), c.plan.start_step + c.plan.arrival_step)]


def test_a_scenario_with_vertiports_plans_from_and_to_them():
    sc = scenario_from_dict({
        "name": "pads", "airspace": {"edge_m": 40.0}, "safety": {"scope": "dwell", "dwell_steps": 2},
        "vertiport": [V1.to_dict(), V2.to_dict()],
        "uav": [{"id": "a", "from": "V1", "to": "V2"}, {"id": "b", "from": "V1", "to": "V2", "latest_step": 4}]})
    run = run_scenario(sc.requests, sc.params, vertiports=sc.vertiports)
    assert run.outcomes[0].admitted and run.outcomes[1].reason_code == "pad_full"
    with pytest.raises(ConfigError, match="mode distributed"):
        run_scenario(sc.requests, sc.params, mode="centralized", vertiports=sc.vertiports)


# --------------------------------------------------------------------------- the NM


def test_a_capacity_1_pad_never_holds_two_uavs_through_the_nm():
    """Agents plan on their own (they do not know the pads): the NM refuses the submission
    that would over-fill V2 -- b waits on it from step 5 while a lands at step ~11."""
    reqs = [UavRequest("a", (*V1.position_m, 0, 0, 0), V2.position_m),
            UavRequest("b", (*V2.position_m, 0, 0, 0), (15.0, 15.0, 10.0), start_step=5)]
    run, results = run_nm_with_agents(reqs, PARAMS, vertiports=PADS)
    a, b = (next(o for o in run.outcomes if o.request.uav_id == u) for u in ("a", "b"))
    assert a.admitted and not b.admitted
    assert b.reason_code == "pad_full" and "vertiport V2 is full" in b.reason
    assert run.vertiports == PADS and validate_run(run) == []
    assert _occupancy(run) == []


# --------------------------------------------------------------------------- traffic and the NM process


def test_traffic_pairs_vertiports_and_takes_a_pad_while_it_has_room(tmp_path):
    from atm4d.nm.main import load_vertiports
    from atm4d.traffic.arrivals import choose_pair, session_pool, vertiport_pool

    pool = session_pool([], PARAMS, None, 0, PADS)
    assert len(pool) == 6 and all(vertiport_at(s, PADS) and vertiport_at(t, PADS) for s, t in pool)
    rng = np.random.default_rng(0)
    in_use = [V1.position_m, V2.position_m]  # one UAV from V1 to V2 still about
    assert choose_pair(pool, in_use, 2.0, rng, PADS) is None  # only V3 has room: no pair of two
    roomy = (dataclasses.replace(V1, capacity=2), V2, V3)
    for _ in range(10):
        start, target = choose_pair(vertiport_pool(roomy), in_use, 2.0, rng, roomy)
        assert {start[:3], target} == {V1.position_m, V3.position_m}
    path = tmp_path / "v.json"
    path.write_text(json.dumps([v.to_dict() for v in PADS]))
    assert load_vertiports(str(path)) == PADS
    path.write_text(json.dumps([{"id": "V1", "position_m": [0, 0, 0], "capacity": 0}]))
    with pytest.raises(ConfigError, match="capacity"):
        load_vertiports(str(path))
