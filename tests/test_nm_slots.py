"""The NM serves departure windows in distributed mode: the agent plans at the
earliest feasible slot, the NM checks the slot against the request's window, commits the plan
with its start_step, and the run re-validates on the airspace clock."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.outputs.planfile import run_from_dict, run_to_dict
from atm4d.common.params import Params
from atm4d.common.planning import planner
from atm4d.common.planning.run import run_scenario
from atm4d.common.planning.slots import plan_first_slot
from atm4d.common.types import UavRequest
from atm4d.common.validator import validate_run
from atm4d.common.wire import protocol as P
from atm4d.common.wire.transport import InMemoryBus
from atm4d.nm.core import NmConfig, NmCore
from atm4d.uav_agent.result import EXIT_OK
from conftest import SIGNER, Spy, run_nm_with_agents, same_run

DWELL = Params().replace(airspace={"edge_m": 40.0}, safety={"scope": "dwell", "dwell_steps": 2})
A = UavRequest("a", (-20, 0, 0, 0, 0, 0), (16, 0, 0))
B = UavRequest("b", (0, 6, 0, 0, 0, 0), (0, -18, 0), latest_step=19)  # blocked until A has left


def _driver(mode="distributed", expect=2):
    bus = InMemoryBus()
    spy = Spy(bus)
    nm = NmCore(bus.transport("nm"), NmConfig(DWELL, expect=expect, mode=mode), signer=SIGNER)
    return bus, spy, nm


def _send(bus, nm, kind, uid, msg):
    nm.handle_data(P.key(kind, uid), P.encode(msg))
    nm._tick()
    bus.wait_idle()


def test_request_wire_carries_the_window_and_the_plan_its_departure():
    msg = P.Request.from_uav_request(dataclasses.replace(B, start_step=3), 1, index=0)
    back = P.decode(P.encode(msg))
    assert (back.earliest_step, back.latest_step) == (3, 19)
    assert back.to_uav_request() == dataclasses.replace(B, start_step=3)
    # additive: a request without a window encodes as before (no latest_step key)
    assert "latest_step" not in P.unpack(P.encode(P.Request.from_uav_request(A, 1)))
    plan = dataclasses.replace(planner.plan_distributed(A, [], DWELL).plans[0], start_step=7)
    commit = P.decode(P.encode(P.Commit(1, 1, "delta", (plan,), 1)))
    assert commit.plans[0].start_step == 7
    sub = P.decode(P.encode(P.submission_from_result("a", 1, 1, 0, planner.plan_distributed(
        dataclasses.replace(A, start_step=5), [], DWELL))))
    assert sub.start_step == 5


@pytest.mark.slow
def test_nm_commits_the_slot_the_agent_found_and_checks_the_window():
    bus, spy, nm = _driver()
    try:
        _send(bus, nm, "req", "a", P.Request.from_uav_request(A, 1, index=0))
        _send(bus, nm, "req", "b", P.Request.from_uav_request(B, 2, index=1))
        assert nm.holder is not None and nm.holder.uav_id == "a"
        res_a = planner.plan_distributed(A, [], DWELL)
        _send(bus, nm, "plan", "a", P.submission_from_result("a", 3, nm.holder.turn, nm.version, res_a))
        assert nm.holder.uav_id == "b"
        committed = list(spy.of(P.Grant, "b")[-1].committed)
        # a submission departing outside the window is refused as an invalid plan
        slot = plan_first_slot(B, committed, DWELL, 0, 19)
        assert slot.start_step is not None and slot.start_step > 0
        bad = dataclasses.replace(slot.result, plans=(dataclasses.replace(slot.result.plans[0], start_step=25),))
        turn = nm.holder.turn
        _send(bus, nm, "plan", "b", P.submission_from_result("b", 4, turn, nm.version, bad))
        assert spy.of(P.Reject, "b")[-1].code == "invalid_plan" and "outside the requested window" in \
            spy.of(P.Reject, "b")[-1].reason
    finally:
        nm.t.close()
        spy.close()


@pytest.mark.slow
def test_agents_depart_at_their_slots_like_the_in_process_run():
    """Real agents (in-memory bus): b waits for the earliest slot, c's window has none; the NM's
    run equals atm4d plan's in-process run and passes the validator on the airspace clock."""
    c = UavRequest("c", (10, 0, 5, 0, 0, 0), (-10, 0, 18), start_step=5, latest_step=14)
    reqs = [A, B, c]
    ref = run_scenario(reqs, DWELL, mode="distributed")
    run, results = run_nm_with_agents(reqs, DWELL, expect=3)
    same_run(run, ref)
    by_id = {o.request.uav_id: o for o in run.outcomes}
    assert by_id["a"].plan.start_step == 0
    assert by_id["b"].admitted and by_id["b"].plan.start_step == ref.outcomes[1].plan.start_step > 0
    assert not by_id["c"].admitted and "no feasible slot in [5, 14]" in by_id["c"].reason
    assert results["b"].exit_code == EXIT_OK and results["b"].plan.start_step == by_id["b"].plan.start_step
    assert validate_run(run) == []
    back = run_from_dict(run_to_dict(run))
    assert [o.plan.start_step for o in back.outcomes if o.admitted] == [0, by_id["b"].plan.start_step]
    assert back.outcomes[2].request.latest_step == 14 and validate_run(back) == []
    np.testing.assert_array_equal(back.outcomes[1].plan.controls_n, by_id["b"].plan.controls_n)


def test_centralized_nm_refuses_windows():
    bus, spy, nm = _driver(mode="centralized", expect=1)
    try:
        _send(bus, nm, "req", "b", P.Request.from_uav_request(B, 1, index=0))
        assert spy.of(P.Reject, "b")[-1].code == "unsupported"
    finally:
        nm.t.close()
        spy.close()


def test_bad_windows_are_bad_requests():
    bus, spy, nm = _driver(expect=1)
    try:
        _send(bus, nm, "req", "x", P.Request("x", 1, (0, 0, 0, 0, 0, 0), (5, 5, 5), earliest_step=4, latest_step=2))
        assert spy.of(P.Reject, "x")[-1].code == "bad_request"
    finally:
        nm.t.close()
        spy.close()


def test_agent_request_json_carries_the_window():
    """The launcher hands each agent process its request as JSON: the window must survive it."""
    from atm4d.uav_agent.request_json import request_from_json, request_to_json

    windowed = dataclasses.replace(B, start_step=2)
    assert request_from_json(request_to_json(windowed)) == windowed
    assert "start_step" not in request_to_json(A) and request_from_json(request_to_json(A)) == A
    with pytest.raises(ConfigError):
        request_from_json(request_to_json(A)[:-1] + ', "latest_step": -3}')


def test_a_restarted_nm_recovers_the_departures_and_windows(tmp_path):
    from atm4d.nm.journal import Journal

    a = UavRequest("a", (-20, 0, 0, 0, 0, 0), (16, 0, 0))
    b = UavRequest("b", (14, 4, 0, 0, 0, 0), (14, 18, 0), start_step=6, latest_step=19)
    path = tmp_path / "j.sqlite"
    bus = InMemoryBus()
    cfg = NmConfig(DWELL, expect=2)
    nm = NmCore(bus.transport("nm"), cfg, journal=Journal(path), signer=SIGNER)
    _send(bus, nm, "req", "a", P.Request.from_uav_request(a, 1, index=0))
    _send(bus, nm, "req", "b", P.Request.from_uav_request(b, 2, index=1))
    res_a = planner.plan_distributed(a, [], DWELL)
    _send(bus, nm, "plan", "a", P.submission_from_result("a", 3, nm.holder.turn, nm.version, res_a))
    slot = plan_first_slot(b, list(nm.committed), DWELL, 6, 19)
    assert slot.start_step is not None and slot.start_step > 6
    _send(bus, nm, "plan", "b", P.submission_from_result("b", 4, nm.holder.turn, nm.version, slot.result))
    assert [p.start_step for p in nm.committed] == [0, slot.start_step]
    nm.t.close()
    nm.journal.close()

    nm2 = NmCore(bus.transport("nm2"), cfg, journal=Journal(path), signer=SIGNER)
    try:
        nm2.recover(nm2.journal.load())
        assert [p.start_step for p in nm2.committed] == [0, slot.start_step]
        assert nm2.requests["b"].request == b and validate_run(nm2.result()) == []
    finally:
        nm2.t.close()
        nm2.journal.close()
