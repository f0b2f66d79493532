"""The public Python API (atm4d.api, re-exported from atm4d): what the commands do, in process;
tidy rows, CSV and DataFrames; bad input refused before any work; Fault's text is the --fault
spec, read by the commands' parser; importing atm4d stays light."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import atm4d
from atm4d.api import Fault
from atm4d.common.errors import ConfigError
from atm4d.common.wire.faults import parse_fault_spec

HEAVY = ("pyscipopt", "zenoh", "rerun", "matplotlib", "casadi")


def _python(code: str, cwd) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=cwd).stdout


@pytest.mark.slow
def test_import_atm4d_and_every_exported_name_is_light(tmp_path):
    out = _python("import sys, atm4d\n"
                  "names = [getattr(atm4d, n) for n in atm4d.__all__]\n"
                  f"print([m for m in sys.modules if m.split('.')[0] in {HEAVY!r}])", tmp_path)
    assert out.strip().splitlines()[-1] == "[]"


@pytest.mark.slow
def test_the_functions_keep_their_names_beside_the_subpackages(tmp_path):
    # importing atm4d.swarm's modules (the launcher, the CLI's flags) does not bind the
    # subpackage over the function atm4d.swarm, before or after the function is first used
    out = _python("import atm4d.swarm.launcher, atm4d.traffic.launcher, atm4d.cli\n"
                  "from atm4d import swarm, traffic\n"
                  "import atm4d.traffic.arrivals\n"
                  "print(callable(swarm), callable(traffic), atm4d.swarm is swarm, atm4d.traffic is traffic)\n"
                  "from atm4d.swarm import run_swarm\n"
                  "print(run_swarm.__module__)", tmp_path)
    assert out.split() == ["True", "True", "True", "True", "atm4d.swarm.launcher"]
    assert set(atm4d.__all__) >= {"load_scenario", "plan", "swarm", "traffic", "Fault", "PlanChoice", "ConfigError"}
    from atm4d.common.choices import PlanChoice

    assert atm4d.PlanChoice is PlanChoice and atm4d.ConfigError is ConfigError
    with pytest.raises(AttributeError):
        atm4d.no_such_name  # noqa: B018


# --------------------------------------------------------------------------- plan


@pytest.fixture(scope="module")
def demo():
    return atm4d.plan("two_uav_demo")


def test_plan_rows_summary_and_csv(demo, tmp_path):
    rows = demo.rows()
    assert [r["uav"] for r in rows] == list(demo.run.order) == ["alpha", "bravo"]
    for r, o in zip(rows, demo.run.outcomes):
        assert r["status"] == "admitted" and r["reason"] == ""
        assert r["arrival_step"] == o.plan.arrival_step
        assert r["flying_time_s"] == o.plan.arrival_step * demo.scenario.params.planning.dt_s
        assert r["solve_time_s"] == o.solve_time_s and r["solve_status"] == o.solve_status == "optimal"
    json.dumps(rows, allow_nan=False)  # flat and JSON-able
    s = demo.summary()
    assert (s["uavs"], s["admitted"], s["rejected"]) == (2, 2, 0)
    assert s["aggregate_flying_time_s"] == pytest.approx(sum(r["flying_time_s"] for r in rows))
    assert len(demo.plans) == 2
    path = tmp_path / "rows.csv"
    demo.to_csv(path)
    with open(path, newline="") as fh:
        back = list(csv.DictReader(fh))
    assert list(back[0]) == list(rows[0])
    assert [(b["uav"], int(b["arrival_step"])) for b in back] == [(r["uav"], r["arrival_step"]) for r in rows]
    assert back[0]["reason"] == ""


def test_plan_is_what_atm4d_plan_writes(demo, tmp_path):
    from atm4d.cli import main
    from atm4d.common.outputs.planfile import read_plan_file

    cli_file, api_file = tmp_path / "cli.json", tmp_path / "api.json"
    assert main(["plan", "two_uav_demo", "--out", str(cli_file)]) == 0
    demo.to_plan_file(api_file)
    a, b = read_plan_file(cli_file), read_plan_file(api_file)
    assert (a.mode, a.choice, a.order) == (b.mode, b.choice, b.order)
    for x, y in zip(a.outcomes, b.outcomes):
        assert (x.admitted, x.plan.arrival_step) == (y.admitted, y.plan.arrival_step)
        np.testing.assert_allclose(x.plan.mean_states, y.plan.mean_states, atol=1e-6)


def test_to_dataframe(demo):
    pd = pytest.importorskip("pandas")
    df = demo.to_dataframe()
    assert isinstance(df, pd.DataFrame) and list(df["uav"]) == ["alpha", "bravo"]
    assert df.to_dict("records") == demo.rows()


def test_to_dataframe_without_pandas_says_how_to_get_it(demo, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # as if not installed
    with pytest.raises(ImportError, match=r"atm4d\[pandas\]"):
        demo.to_dataframe()


def test_overrides_as_mapping_or_set_syntax_and_the_seed_as_the_commands():
    from atm4d.scenarios.loader import load_scenario

    a = atm4d.load_scenario("two_uav_demo", {"planning.horizon_steps": 15, "safety.uncertainty": "closed_loop"})
    b = atm4d.load_scenario("two_uav_demo", ["planning.horizon_steps=15", "safety.uncertainty=closed_loop"])
    assert a.params == b.params and a.params.planning.horizon_steps == 15
    assert a.params.safety.uncertainty == "closed_loop"
    drawn = atm4d.load_scenario("paper_6_1", seed=3)
    assert drawn.requests == load_scenario("paper_6_1", seed=3).requests != load_scenario("paper_6_1").requests


@pytest.mark.parametrize("kwargs,fragment", [
    ({"scenario": "no_such_scenario"}, "no_such_scenario"),
    ({"scenario": 42}, "a packaged name, a TOML path or a Scenario"),
    ({"mode": "sideways"}, "mode must be one of"),
    ({"order": "alphabetical"}, "order must be one of"),
    ({"choice": type("C", (), {"variant": "sphere", "polyhedron": "dodecahedron", "formulation": "fast"})()},
     "variant must be one of"),
    ({"seed": -1}, "seed must be an integer >= 0"),
    ({"time_limit_s": -1}, "time_limit_s"),
    ({"time_limit_s": "5"}, "time_limit_s must be a number"),
    ({"overrides": "planning.horizon_steps=5"}, "a mapping or a list"),
    ({"overrides": {"planning": {"horizon_steps": 5}}}, "section.field"),
    ({"overrides": {"planning.bogus": 1}}, "bogus"),
    ({"overrides": [3]}, "'section.field=value' string"),
])
def test_plan_refuses_bad_input_before_any_solve(kwargs, fragment, monkeypatch):
    import atm4d.common.planning.run as run

    def no_work(*a, **k):
        raise AssertionError("planned despite bad input")

    monkeypatch.setattr(run, "run_scenario", no_work)
    scenario = kwargs.pop("scenario", "two_uav_demo")
    with pytest.raises(ConfigError, match=fragment):
        atm4d.plan(scenario, **kwargs)


def test_plan_passes_the_plan_choice_whole(monkeypatch):
    import atm4d.common.planning.run as run

    seen = {}

    def capture(requests, params, **kw):
        seen.update(kw)
        raise KeyboardInterrupt  # stop here: what was passed is the test

    monkeypatch.setattr(run, "run_scenario", capture)
    with pytest.raises(KeyboardInterrupt):
        atm4d.plan("two_uav_demo", choice=atm4d.PlanChoice(polyhedron="cube", formulation="baseline"))
    assert seen["choice"] == atm4d.PlanChoice(polyhedron="cube", formulation="baseline")
    with pytest.raises(KeyboardInterrupt):
        atm4d.plan("two_uav_demo")
    assert seen["choice"] == atm4d.PlanChoice()
    with pytest.raises(ConfigError, match="variant must be one of"):
        atm4d.PlanChoice(variant="sphere")


def test_swarm_and_traffic_refuse_bad_input_before_any_process(monkeypatch):
    from atm4d.swarm import launcher as sl
    from atm4d.traffic import launcher as tl

    def no_work(*a, **k):
        raise AssertionError("started despite bad input")

    monkeypatch.setattr(sl, "run_swarm", no_work)
    monkeypatch.setattr(tl, "run_traffic", no_work)
    for call, fragment in [
        (lambda: atm4d.swarm("two_uav_demo", faults=["drop=2"]), "drop must be a probability"),
        (lambda: atm4d.swarm("two_uav_demo", faults=[0.5]), "a Fault or a --fault spec"),
        (lambda: atm4d.swarm("two_uav_demo", mode="both"), "mode must be one of"),
        (lambda: atm4d.swarm("two_uav_demo", fault_seed=-2), "seed must be an integer"),
        (lambda: atm4d.traffic("live_6_1", rate_per_min=-3), "rate_per_min must be a number > 0"),
        (lambda: atm4d.traffic("live_6_1", clock="wall", time_scale=0), "time_scale must be a finite number"),
        (lambda: atm4d.traffic("live_6_1", time_scale=0.25), "time_scale sets the pace of the wall clock"),
        (lambda: atm4d.traffic("live_6_1", lead_s=2.0), "lead_s is wall time"),
        (lambda: atm4d.traffic("live_6_1", parallel_turns=2), "parallel_turns above 1"),
        (lambda: atm4d.traffic("live_6_1", clock="fast"), "clock must be one of sim, wall"),
        (lambda: atm4d.traffic("live_6_1", choice=type("C", (), {"variant": "bound"})()), "dodecahedron"),
    ]:
        with pytest.raises(ConfigError, match=fragment):
            call()


# --------------------------------------------------------------------------- Fault


SPECS = ["atm4d/**:delay=0.5..2.0,drop=0.2,dup=0.1,reorder=0.1", "atm4d/commit:drop=1", "delay=exp:0.5",
         "atm4d/grant/*:delay=1.0", "hold=2,reorder=0.5", "drop=0", "atm4d/x:delay=0.25..0.25", "delay=0"]


@pytest.mark.parametrize("text", SPECS)
def test_fault_text_is_the_fault_spec_and_round_trips(text):
    f = Fault.parse(text)
    assert str(f) == parse_fault_spec(text).text()
    assert f.spec == parse_fault_spec(text)
    assert Fault.parse(str(f)) == f and Fault.from_spec(f.spec) == f


def test_fault_fields():
    f = Fault(delay_s=(0.5, 2.0), drop=0.2, duplicate=0.1)
    assert str(f) == "atm4d/**:delay=0.5..2,drop=0.2,dup=0.1"
    assert str(Fault(key="atm4d/commit", delay_s=1)) == "atm4d/commit:delay=1"
    assert str(Fault(delay_exp_mean_s=0.5, reorder=0.1, hold_s=2)) == "atm4d/**:delay=exp:0.5,reorder=0.1,hold=2"
    assert Fault(delay_s=0) == Fault() and str(Fault()) == "atm4d/**:drop=0"
    # kept as the text states them: what every process is given
    assert Fault(drop=0.123456789).drop == 0.123457


@pytest.mark.parametrize("kwargs,fragment", [
    ({"drop": 1.5}, "drop must be a probability"), ({"duplicate": -0.1}, "dup must be a probability"),
    ({"delay_s": (2.0, 1.0)}, "empty"), ({"delay_s": (1.0, 2.0, 3.0)}, "(min, max) pair"),
    ({"delay_s": "0.5..1"}, "(min, max) pair"), ({"delay_s": -1}, "delay"), ({"key": ""}, "key expression"),
    ({"key": "a//b"}, "key expression"), ({"delay_s": 1, "delay_exp_mean_s": 1}, "one delay"),
    ({"hold_s": float("nan")}, "hold"), ({"reorder": True}, "reorder"),
])
def test_fault_refuses_bad_values(kwargs, fragment):
    with pytest.raises(ConfigError, match=re.escape(fragment)):
        Fault(**kwargs)


@pytest.mark.parametrize("text", ["", "drop", "drop=x", "nope=1", "drop=0.1,drop=0.2", "delay=fast"])
def test_fault_parse_refuses_what_the_command_refuses(text):
    with pytest.raises(ConfigError):
        parse_fault_spec(text)
    with pytest.raises(ConfigError):
        Fault.parse(text)


probability = st.floats(0.0, 1.0)
seconds = st.floats(0.0, 100.0)


@settings(max_examples=200, deadline=None)
@given(key=st.sampled_from(["atm4d/**", "atm4d/commit", "atm4d/grant/*", "a.b/c-d"]),
       delay=st.one_of(st.none(), seconds, st.tuples(seconds, seconds).map(lambda t: (min(t), max(t)))),
       drop=probability, duplicate=probability, reorder=probability, hold_s=seconds)
def test_fault_round_trips_through_the_spec_parser(key, delay, drop, duplicate, reorder, hold_s):
    f = Fault(key=key, delay_s=delay, drop=drop, duplicate=duplicate, reorder=reorder, hold_s=hold_s)
    assert Fault.parse(str(f)) == f
    assert parse_fault_spec(str(f)) == f.spec and f.spec.text() == str(f)


# --------------------------------------------------------------------------- processes (slow)


@pytest.mark.slow
def test_swarm_with_a_fault(tmp_path):
    res = atm4d.swarm("two_uav_demo", faults=[Fault(delay_s=0.2)], timeout_s=240, record=tmp_path / "run.rrd",
                      out=tmp_path / "plans.json")
    assert res.ok, res.summary_lines()
    rows = res.rows()
    assert [r["uav"] for r in rows] == ["alpha", "bravo"] and all(r["status"] == "admitted" for r in rows)
    assert all(r["agent_status"] == "flown" and r["decision_latency_s"] > 0 for r in rows)
    s = res.summary()
    assert (s["admitted"], s["rejected"], s["undecided"]) == (2, 0, 0) and s["faults"]["delayed"] > 0
    assert (tmp_path / "run.rrd").is_file() and (tmp_path / "plans.json").is_file()
    json.dumps(rows, allow_nan=False)


@pytest.mark.slow
def test_traffic_rows_one_per_request(tmp_path):
    res = atm4d.traffic("paper_6_1", times_s=[0, 1, 3], duration_s=6,
                        overrides=["safety.uncertainty=closed_loop", "safety.scope=dwell", "safety.dwell_steps=2"])
    assert res.ok, res.summary_lines()
    assert res.summary()["clock"] == "sim" and res.summary()["deterministic"]  # the default, as atm4d traffic
    rows = res.rows()
    assert [r["request_time_s"] for r in rows] == [0, 1, 3] and len({r["uav"] for r in rows}) == 3
    assert all(r["status"] in ("flown", "rejected", "turned_away") for r in rows)
    s = res.summary()
    assert s["arrivals"] == 3 and s["admitted"] == sum(r["status"] == "flown" for r in rows)
    json.dumps(rows, allow_nan=False)
