"""A start state that is a prediction (a re-plan in flight): ``start_age_steps``.

A UAV re-planned in flight starts its new plan from the NM's prediction of where it will be,
whose error is that of the steps it has flown since its last exact state. Its plan's radii,
margins, validator check, wire form, plan file and Monte Carlo all take that error: radii
r_{age + t} instead of r_t.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from atm4d.common import validator
from atm4d.common.choices import PlanChoice
from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.outputs.planfile import run_from_dict, run_to_dict
from atm4d.common.params import Params
from atm4d.common.planning import montecarlo, tracking
from atm4d.common.planning.plans import plan_of
from atm4d.common.types import MAX_AGE_STEPS, RunResult, UavOutcome, UavRequest
from atm4d.common.wire import protocol as P
from atm4d.common.wire.codec import plan_from_wire, plan_to_wire

OPEN = Params().replace(planning={"horizon_steps": 12})
CLOSED = OPEN.replace(safety={"uncertainty": "closed_loop"})
CLOSED_RATE = CLOSED.replace(tracking={"rate_limit": "applied"})


def _plan(params: Params, age: int, uav_id: str = "a"):
    req = UavRequest(uav_id, (-20.0, 0.0, 0.0, 1.0, 0.0, 0.0), (20.0, 0.0, 0.0), start_step=5, start_age_steps=age)
    u = np.zeros((params.planning.horizon_steps, 3))
    return req, plan_of(req, params.vehicle, u, params)


@pytest.mark.parametrize("params", [OPEN, CLOSED, CLOSED_RATE], ids=["open", "closed", "closed-rate"])
@pytest.mark.parametrize("age", [1, 5, 40])
def test_an_aged_start_has_the_radii_and_margins_of_the_later_steps(params, age):
    n = params.planning.horizon_steps
    mine = tracking.tracking_model(params.vehicle, params, age)
    longer = params.replace(planning={"horizon_steps": n + age})
    ref = tracking.tracking_model(params.vehicle, longer)  # from an exact start, age + T steps
    np.testing.assert_allclose(mine.radii_m, ref.radii_m[age:], rtol=1e-12, atol=1e-12)
    assert mine.radii_m[0] > 0
    exact = tracking.tracking_model(params.vehicle, params)
    # the error only grows from an exact start, so the margins of the later window are no smaller
    assert mine.control_margin_n >= exact.control_margin_n and mine.rate_margin_n >= exact.rate_margin_n
    # the validator's own derivation agrees
    if params.safety.uncertainty == "closed_loop":
        theirs = validator.closed_loop_model(params.vehicle, params, age_steps=age)
        np.testing.assert_allclose(theirs.radii_m, mine.radii_m, rtol=1e-8, atol=1e-10)
        assert theirs.control_margin_n == pytest.approx(mine.control_margin_n, rel=1e-8)
        assert theirs.rate_margin_n == pytest.approx(mine.rate_margin_n, rel=1e-8, abs=1e-12)
    else:
        np.testing.assert_allclose(validator.safety_radii_m(params.vehicle, params, n, age), mine.radii_m,
                                   rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("params", [OPEN, CLOSED], ids=["open", "closed"])
def test_the_validator_checks_an_aged_plan_against_its_own_age(params):
    _, plan = _plan(params, 6)
    assert plan.start_age_steps == 6
    kinds = {v.kind for v in validator.check_plans([plan], params)}
    assert "radii" not in kinds and "tracking" not in kinds
    claimed_exact = dataclasses.replace(plan, start_age_steps=0)  # the same radii said to start exact
    assert "radii" in {v.kind for v in validator.check_plans([claimed_exact], params)}
    _, exact = _plan(params, 0)
    younger = dataclasses.replace(exact, start_age_steps=6)  # radii from 0 said to carry 6 steps of error
    assert "radii" in {v.kind for v in validator.check_plans([younger], params)}


def test_the_age_is_refused_out_of_range():
    for bad in (-1, MAX_AGE_STEPS + 1, 2.0, True):
        with pytest.raises(ConfigError, match="start_age_steps"):
            UavRequest("a", (0,) * 6, (1, 0, 0), start_age_steps=bad)


def test_the_wire_carries_the_age_of_a_committed_plan_and_of_a_replan_grant():
    _, plan = _plan(CLOSED, 7)
    back = plan_from_wire(plan_to_wire(plan))
    assert back.start_age_steps == 7
    np.testing.assert_array_equal(back.radii_m, plan.radii_m)
    assert "age" not in plan_to_wire(_plan(CLOSED, 0)[1])  # an exact start is sent as before
    g = P.Grant("a", 3, 2, 1, (plan,), 5.0, CLOSED, PlanChoice(), window=(9, 9), clock_step=4, step_wall_s=1.0,
                replan_state=(1.0, 2.0, 3.0, 0.0, 0.0, 0.0), replan_prev_n=(0.0, 0.0, 0.0), replan_age_steps=7)
    out = P.decode(P.encode(g))
    assert out.replan_age_steps == 7 and out.committed[0].start_age_steps == 7
    import msgpack

    raw = msgpack.unpackb(P.encode(g), raw=False)
    for bad in ({"replan_age": MAX_AGE_STEPS + 1}, {"replan_age": -1}, {"replan_age": "7"}):
        with pytest.raises(ProtocolError):
            P.decode(msgpack.packb({**raw, **bad}, use_bin_type=True))
    alone = {k: v for k, v in raw.items() if k not in ("replan_state", "replan_prev")}
    with pytest.raises(ProtocolError, match="replan_age"):
        P.decode(msgpack.packb(alone, use_bin_type=True))


def test_the_plan_file_keeps_the_age():
    req, plan = _plan(CLOSED, 4)
    plan = dataclasses.replace(plan, arrival_step=3)  # (the file takes arrivals within the horizon)
    run = RunResult(CLOSED, "distributed", ("a",), (UavOutcome(req, True, plan, "", 0.5),), PlanChoice())
    d = run_to_dict(run)
    assert d["uavs"][0]["start_age_steps"] == 4
    back = run_from_dict(d)
    assert back.outcomes[0].request.start_age_steps == 4 and back.outcomes[0].plan.start_age_steps == 4
    np.testing.assert_array_equal(back.outcomes[0].plan.radii_m, plan.radii_m)
    req0, plan0 = _plan(CLOSED, 0)
    plan0 = dataclasses.replace(plan0, arrival_step=3)
    d0 = run_to_dict(RunResult(CLOSED, "distributed", ("a",), (UavOutcome(req0, True, plan0, "", 0.5),), PlanChoice()))
    assert "start_age_steps" not in d0["uavs"][0]


def test_monte_carlo_draws_an_aged_start_from_its_error():
    """An aged plan's samples leave the sphere at about the rate eps allows from its first step
    on (the start is drawn with the prediction's error); an undrawn start would almost never
    leave the larger aged sphere at step 1."""
    params = CLOSED.replace(safety={"confidence": 0.9})  # eps = 0.1: a rate a small run resolves
    _, aged = _plan(params, 20)
    res = montecarlo.monte_carlo([aged], params, runs=4000, seed=3)
    first = res.outside_per_step[0, 1] / res.runs  # the step line starts at the plan's departure
    assert 0.05 < first <= 0.13
    assert not res.bound_exceeded
    _, exact = _plan(params, 0)
    same = montecarlo.monte_carlo([exact], params, runs=4000, seed=3)
    assert np.array_equal(same.outside_per_step, montecarlo.monte_carlo([exact], params, runs=4000, seed=3).outside_per_step)


@pytest.mark.parametrize("params", [OPEN, CLOSED], ids=["open", "closed"])
@pytest.mark.parametrize("age", [1, 3])
def test_monte_carlo_draws_a_start_of_one_steps_error_whose_covariance_is_singular(params, age):
    """One step's noise moves a state in 3 of its 6 directions: the start's covariance is then
    singular, and the drawn starts still have it."""
    _, aged = _plan(params, age)
    cov = montecarlo._start_covariance(aged, params)
    root = montecarlo._square_root(cov)
    np.testing.assert_allclose(root @ root.T, cov, rtol=1e-9, atol=1e-15)
    res = montecarlo.monte_carlo([aged], params, runs=2000, seed=1)
    assert res.runs == 2000 and not res.bound_exceeded
