"""The ``atm4d`` command line (app/cli.py).

Tests of ``plan`` / ``validate`` / ``montecarlo`` need the planner, the plan file and the Monte
Carlo modules; they are skipped while those modules do not exist yet.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from atm4d.cli import COMMANDS, main
from atm4d.scenarios.overrides import parse_overrides, parse_value
from atm4d.common.errors import ConfigError

# b's target is 10 m from a's: inside a's safety region at the horizon end, so b is rejected
TWO_CLOSE = """
name = "two_close"
[airspace]
edge_m = 40.0
[planning]
horizon_steps = 20
[[uav]]
id = "a"
start = [20.0, 0.0, 0.0]
target = [-20.0, 0.0, 0.0]
[[uav]]
id = "b"
start = [20.0, 10.0, 0.0]
target = [-20.0, 10.0, 0.0]
"""


# --------------------------------------------------------------------------- no planner needed


def test_help_and_usage_errors(capsys):
    assert main(["--help"]) == 0
    assert "plan" in capsys.readouterr().out
    assert main([]) == 2
    assert main(["nosuchcommand"]) == 2
    assert main(["plan", "two_uav_demo", "--mode", "telepathic"]) == 2


def test_every_command_is_importable():
    import importlib

    for name, (module, func) in COMMANDS.items():
        assert callable(getattr(importlib.import_module(module), func)), name


def test_scenarios_lists_packaged(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("paper_6_1", "toy_6_2", "large_6_3_l70", "large_6_3_l100", "two_uav_demo"):
        assert name in out


def test_scenarios_shows_each_file_under_its_name_and_description(capsys):
    from pathlib import Path

    from atm4d.scenarios.loader import list_scenarios, load_scenario

    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name in list_scenarios():
        k = next(i for i, line in enumerate(lines) if line.split()[0] == name)
        scenario = load_scenario(name)
        assert lines[k].split(None, 1)[1] == scenario.description
        assert Path(lines[k + 1].strip()) == scenario.source and scenario.source.is_file()


def test_version_is_the_installed_package_version(capsys):
    from importlib.metadata import version

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"atm4d {version('atm4d')}"


@pytest.mark.slow
def test_light_commands_import_no_heavy_modules():
    code = (
        "import sys; from atm4d.cli import main; main(['scenarios']); main(['--help'])\n"
        "heavy = [m for m in sys.modules if m.split('.')[0] in ('pyscipopt', 'zenoh', 'rerun', 'matplotlib', 'casadi')]\n"
        "print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_parse_value_and_overrides():
    assert parse_value("5") == 5 and parse_value("0.5") == 0.5 and parse_value("true") is True
    assert parse_value("[0.1, 0.2, 0.3]") == [0.1, 0.2, 0.3]
    assert parse_value("until_arrival") == "until_arrival" and parse_value('"x y"') == "x y"
    assert parse_overrides(["planning.time_limit_s=5", "safety.scope=until_arrival", "planning.horizon_steps = 3"]) == {
        "planning": {"time_limit_s": 5, "horizon_steps": 3},
        "safety": {"scope": "until_arrival"},
    }
    for bad in ["planning", "time_limit_s=5", "planning.=5", "a.b.c=1", ".x=1"]:
        with pytest.raises(ConfigError):
            parse_overrides([bad])


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["plan", "no_such_scenario"], "no_such_scenario"),
        (["plan", "two_uav_demo", "--set", "planning.bogus=1"], "bogus"),
        (["plan", "two_uav_demo", "--set", "nosection.x=1"], "nosection"),
        (["plan", "two_uav_demo", "--set", "planning.horizon_steps=0"], "horizon_steps"),
        (["plan", "two_uav_demo", "--set", "oops"], "section.field=value"),
        (["plan", "two_uav_demo", "--time-limit", "-1"], "time_limit_s"),
        # a figure's suffix is checked before the plan, not by matplotlib after it
        (["plan", "two_uav_demo", "--png", "plan.txt"], "--png 'plan.txt': a figure's file name ends in .png"),
        (["show", "nosuch.json", "--png", "plan"], "--png 'plan'"),
        # refused before any process starts (0 killed the NM at its start, NaN never timed out)
        (["swarm", "two_uav_demo", "--timeout", "0"], "--timeout must be > 0 s, got 0.0"),
        (["swarm", "two_uav_demo", "--timeout", "nan"], "--timeout must be > 0 s, got nan"),
        # --secure names the default mode; with --insecure the command line contradicts itself
        (["swarm", "two_uav_demo", "--insecure", "--secure"], "--secure: not allowed with argument --insecure"),
        (["faults", "--rows", "none", "--timeout", "0"], "--timeout must be > 0 s"),
        (["montecarlo", "nosuch.json", "--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        (["traffic", "live_6_1", "--plant-share", "2"], "--plant-share must be in [0, 1], got 2.0"),
        (["traffic", "live_6_1", "--fault", "atm4d/**:drop=2"], "drop must be a probability in [0, 1], got 2.0"),
        # the wall clock's pace: a step of the simulated clock takes what its decisions take
        (["traffic", "live_6_1", "--time-scale", "0.5"], "(use --clock wall to run on a scaled wall clock)"),
        (["nm", "--live", "--clock", "sim", "--journal", "j.sqlite"], "with --clock sim there is no wall-clock epoch"),
        (["plan", "two_uav_demo", "--set", "planning.latency_steps=0"], "latency_steps must be an int in [1, 1000]"),
    ],
)
def test_plan_bad_input_exits_2_without_traceback(capsys, argv, fragment):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err


def test_plan_bad_scenario_file_names_the_key(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(TWO_CLOSE.replace('id = "b"', 'id = "b"\ncolour = "red"'))
    assert main(["plan", str(p)]) == 2
    err = capsys.readouterr().err
    assert "colour" in err and "[[uav]] #2" in err


def test_validate_missing_file_exits_2(tmp_path, capsys):
    pytest.importorskip("atm4d.common.outputs.planfile")
    assert main(["validate", str(tmp_path / "nope.json")]) == 2
    assert "nope.json" in capsys.readouterr().err


def test_validate_garbage_file_exits_2(tmp_path, capsys):
    pytest.importorskip("atm4d.common.outputs.planfile")
    p = tmp_path / "garbage.json"
    p.write_text('{"schema": "something else"}')
    assert main(["validate", str(p)]) == 2
    p.write_text("not json at all")
    assert main(["validate", str(p)]) == 2


# --------------------------------------------------------------------------- with the planner


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """`atm4d plan two_uav_demo` once for the module: (exit code, stdout, stderr, plan file)."""
    pytest.importorskip("atm4d.common.planning.planner")
    pytest.importorskip("atm4d.common.outputs.planfile")
    out = tmp_path_factory.mktemp("plan") / "plans.json"
    proc = subprocess.run(
        [sys.executable, "-m", "atm4d.cli", "plan", "two_uav_demo", "--time-limit", "10", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    return proc.returncode, proc.stdout, proc.stderr, out


@pytest.mark.slow
def test_plan_two_uav_demo(planned):
    rc, out, err, path = planned
    assert rc == 0, err
    assert "alpha" in out and "bravo" in out
    assert "admitted 2/2" in out and "aggregate flying time" in out and "total solve time" in out
    assert "[2/2]" in err  # progress went to stderr
    assert path.is_file()


@pytest.mark.slow
def test_validate_ok(planned, capsys):
    _, _, _, path = planned
    assert main(["validate", str(path)]) == 0
    assert capsys.readouterr().out.strip() == "OK: 2 plans, 0 violations"


def _tamper(obj, done: list) -> None:
    """Scale the first control row found in the JSON by 10 (beyond u_max / Delta u)."""
    if done:
        return
    if isinstance(obj, dict):
        for key, value in obj.items():
            if key in ("controls_n", "controls") and isinstance(value, list) and value and isinstance(value[0], list):
                value[0] = [10.0 * float(c) + 50.0 for c in value[0]]
                done.append(key)
                return
            _tamper(value, done)
    elif isinstance(obj, list):
        for value in obj:
            _tamper(value, done)


@pytest.mark.slow
def test_validate_tampered_file_exits_1(planned, tmp_path, capsys):
    _, _, _, path = planned
    data = json.loads(path.read_text())
    done: list = []
    _tamper(data, done)
    assert done, "no controls array found in the plan file"
    bad = tmp_path / "tampered.json"
    bad.write_text(json.dumps(data))
    assert main(["validate", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "VIOLATION" in out and "alpha" in out


@pytest.mark.slow
def test_plan_with_rejection_exits_0(tmp_path):
    pytest.importorskip("atm4d.common.planning.planner")
    p = tmp_path / "two_close.toml"
    p.write_text(TWO_CLOSE)
    proc = subprocess.run(
        [sys.executable, "-m", "atm4d.cli", "plan", str(p), "--set", "planning.time_limit_s=5"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "rejected (target_blocked)" in proc.stdout and "admitted 1/2" in proc.stdout
    assert "b: infeasible: its target cube lies inside a's committed safety dodecahedron" in proc.stdout
    assert "1 rejected: target_blocked 1" in proc.stdout


@pytest.mark.slow
def test_montecarlo(planned, tmp_path, capsys):
    pytest.importorskip("atm4d.common.planning.montecarlo")
    _, _, _, path = planned
    png = tmp_path / "hist.png"
    assert main(["montecarlo", str(path), "--runs", "2000", "--seed", "1", "--out-png", str(png)]) == 0
    assert capsys.readouterr().out.strip()
    assert png.is_file() and png.stat().st_size > 0


@pytest.mark.slow
def test_montecarlo_by_default_runs_enough_for_a_verdict(planned, capsys):
    from atm4d.common.planning.montecarlo import runs_for_verdict

    _, _, _, path = planned
    assert main(["montecarlo", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"Monte Carlo: {runs_for_verdict(1e-5)} runs" in out
    assert "too few runs for any verdict" not in out
    assert "alpha - bravo" in out and "consistent with the bound (steps:" in out


def _help(command: str) -> str:
    from atm4d.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, __import__("argparse")._SubParsersAction))
    return " ".join(sub.choices[command].format_help().split())


def test_help_texts_say_defaults_and_tell_the_truth():
    plan = _help("plan")
    for opt, default in (("--mode", "distributed"), ("--variant", "dodecahedron"), ("--polyhedron", "dodecahedron"),
                         ("--formulation", "realtime"), ("--order", "arrival")):
        assert f"(default: {default})" in plan.split(opt + " {")[-1].split(" --")[0], opt
    assert "default: the scenario's" in plan  # --seed, --time-limit
    faults = _help("faults")
    assert "infeasible" not in faults and "the 4th toy UAV is admitted" in faults
    assert "default 1: real time" in _help("agent") and "`atm4d swarm`" in _help("agent")
    assert "default 0: as fast as possible" in _help("swarm") and "real time" in _help("swarm")
    from atm4d.common.params import Safety
    from atm4d.common.planning.montecarlo import runs_for_verdict

    assert f"{runs_for_verdict(Safety().epsilon)} at the default confidence" in _help("montecarlo")


def test_optimum_summary_names_no_polyhedron():
    from atm4d.common.choices import PlanChoice
    from atm4d.common.params import Params
    from atm4d.common.types import RunResult

    from atm4d.cli import summary_lines

    run = RunResult(params=Params(), mode="distributed", order=(), outcomes=(), choice=PlanChoice("optimum"))
    text = "\n".join(summary_lines(run))
    assert "distributed / optimum / realtime" in text and "dodecahedron" not in text
    run = RunResult(params=Params(), mode="distributed", order=(), outcomes=(),
                    choice=PlanChoice("dodecahedron", "icosahedron"))
    assert "distributed / dodecahedron / icosahedron / realtime" in "\n".join(summary_lines(run))


def test_a_relative_workdir_is_resolved_before_the_children_run_inside_it(tmp_path, monkeypatch):
    """swarm and traffic start the NM and the agents with the work directory as their cwd, so a
    relative --workdir must be made absolute first (it named a folder inside itself)."""
    from atm4d.swarm.children import Workdir

    monkeypatch.chdir(tmp_path)
    wd = Workdir.at("runs/wd", "atm4d-test-")
    assert wd.path == tmp_path / "runs" / "wd" and wd.nm_plans.is_absolute()
    own = Workdir.at(None, "atm4d-test-")
    try:
        assert own.path.is_absolute() and own.path.is_dir() and own.path.name.startswith("atm4d-test-")
    finally:
        own.path.rmdir()


@pytest.mark.slow
def test_validate_against_a_scenario_planned_with_other_params_exits_2(planned, capsys):
    """A plan file of a 40 m airspace checked against the 30 m cube of paper_6_1 printed OK."""
    _, _, _, path = planned
    assert main(["validate", str(path), "--scenario", "paper_6_1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not planned with the parameters of scenario paper_6_1" in err[0], err
    assert "airspace.edge_m is 40.0 in the plan file, 30.0 in the scenario" in err[0]
    assert main(["validate", str(path), "--scenario", "two_uav_demo"]) == 0  # its own scenario


def test_validator_names_what_its_check_reads():
    from atm4d.common.params import Params
    from atm4d.common.validator import params_differences

    p = Params()
    assert params_differences(p, p.replace(planning={"time_limit_s": 5.0})) == []  # the solver's budget: not checked
    assert params_differences(p, p.replace(tracking={"r_force": 2.0})) == []  # open loop: no feedback to check
    closed = p.replace(safety={"uncertainty": "closed_loop"})
    assert [d[0] for d in params_differences(closed, closed.replace(tracking={"r_force": 2.0}))] == ["tracking.r_force"]
    assert params_differences(p, closed)[0][:1] == ("safety.uncertainty",)


# --------------------------------------------------------------------------- bad input, before any work


def _one_line(capsys) -> str:
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def test_output_folder_that_cannot_be_written_is_refused(capsys):
    """/proc exists and os.access says root may write there; planning then ended in a traceback."""
    assert main(["plan", "two_uav_demo", "--out", "/proc/p.json"]) == 2
    assert _one_line(capsys) == "atm4d: error: --out '/proc/p.json': the folder '/proc' is not writable"


def test_faults_negative_uavs_is_refused(capsys):
    assert main(["faults", "--uavs", "-1", "--rows", "none"]) == 2  # it ran all but the last UAV
    assert _one_line(capsys) == "atm4d: error: --uavs must be >= 0 (0 = all), got -1"


@pytest.mark.parametrize("argv, message", [
    (["--rate", "-3/min"], "argument --rate: not a rate > 0 (e.g. 20/min, 0.5/s): '-3/min'"),
    (["--duration", "-3s"], "argument --duration: not a duration > 0 (e.g. 600s, 10min, 1h): '-3s'"),
])
def test_a_negative_looking_quantity_gets_its_options_own_message(capsys, argv, message):
    """argparse took ``-3/min`` for an option ("expected one argument")."""
    assert main(["traffic", "live_6_1", *argv]) == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == f"atm4d traffic: error: {message}"


def test_a_dash_value_is_joined_only_to_an_option_that_takes_one(capsys):
    from atm4d.common.process.contract import Parser

    p = Parser(prog="x")
    p.add_argument("--rate")
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.add_argument("rest", nargs="*")
    args = p.parse_args(["--rate", "-3/min", "-v", "--", "-4x"])
    assert (args.rate, args.verbose, args.rest) == ("-3/min", 1, ["-4x"])
    with pytest.raises(SystemExit):
        p.parse_args(["-v", "-3x"])  # not a value of -v (a flag): still an unknown option
