"""The planner benchmark (benchmarks/planner.py): what it prints and writes is what it measured.

One seed of the Table-2 workload, the fast path against the real-time one side by side: every
decided solve agrees, the rows count the solves and the plans, and the JSON keeps each solve.
"""

from __future__ import annotations

import contextlib
import io
import json

import pytest

from benchmarks import plot
from benchmarks.planner import main

TABLE2 = ["--workload", "table2", "--seeds", "1", "--compare", "fast,realtime", "--reading", "baseline",
          "--time-limit", "30"]
LIVE = ["--workload", "live", "--live-seeds", "1", "--live-duration", "8", "--compare", "fast,realtime",
        "--time-limit", "30"]


def _run(folder, name: str, argv: list[str]) -> tuple[int, str, dict, object]:
    """``main(argv)`` with its JSON (and an SVG figure) in ``folder``: (exit code, what it
    printed, the JSON, the figure's path)."""
    out, png = folder / f"{name}.json", folder / f"{name}.svg"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        rc = main(argv + ["--json", str(out), "--png", str(png)])
    return rc, printed.getvalue(), json.loads(out.read_text()), png


@pytest.fixture(scope="module")
def table2_run(tmp_path_factory):
    """One seed of the Table-2 workload, run once for the tests that read it (a solve each of
    8 requests by two formulations)."""
    return _run(tmp_path_factory.mktemp("table2"), "b", TABLE2)


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """Eight simulated seconds of live_6_1, run once for the tests that read it."""
    return _run(tmp_path_factory.mktemp("live"), "live", LIVE)


@pytest.mark.slow
def test_one_seed_side_by_side_agrees_and_keeps_every_solve(table2_run):
    rc, printed, data, png = table2_run
    assert rc == 0
    assert "objective agreement: 8/8 decided solves equal" in printed and "admitted" in printed
    assert f"wrote {png}" in printed and "realtime: p95" in png.read_text()
    t2 = data["table2"]
    assert t2["compared"] == t2["equal"] == 8 and t2["differ"] == []
    for form in ("fast", "realtime"):
        row, solves = t2["rows"][form], t2["solves"][form]
        assert row["solves"] == len(solves) == 8
        plans = sum(s["status"] in ("optimal", "feasible") for s in solves)
        assert row["mean_admitted"] == plans  # one seed: plans of its one sequence
        assert row["infeasible"] == sum(s["status"] == "infeasible" for s in solves)
        assert row["optimal"] == sum(s["status"] == "optimal" for s in solves)
        assert row["optimal"] + row["infeasible"] + row["time_limit"] + row["work_limit"] + row["feasible_gap"] \
            + row["error"] == 8
        assert abs(row["total_s"] - sum(s["wall_s"] for s in solves)) < 1e-2
    # the two formulations faced the same instances and gave the same answers
    assert [s["objective"] for s in t2["solves"]["fast"]] == [s["objective"] for s in t2["solves"]["realtime"]]


@pytest.mark.slow
def test_live_workload_replays_one_session_with_slot_searches(live_run):
    """A few seconds of live_6_1's traffic on the simulated clock: each request is one slot
    search per formulation against the same committed plans, so their answers agree; every
    request that got a plan has a delay within its window and its probes in order."""
    rc, printed, data, _ = live_run
    assert rc == 0
    assert "decided within one 1 s step" in printed
    live = data["live"]
    assert live["differ"] == [] and live["compared"] == live["equal"] >= 1
    for form in ("fast", "realtime"):
        row, solves = live["rows"][form], live["solves"][form]
        assert row["solves"] == len(solves) >= 3
        assert 0.0 <= row["within_step"] <= 1.0 and row["probes_mean"] >= 1.0
        assert 0 <= row["delay_mean_steps"] <= row["delay_max_steps"] <= 60
        # objectives are absolute arrival steps: after the request's arrival step, within the horizon
        for s in solves:
            if s["objective"] is not None:
                arrived = int(s["label"].split(" at step ")[1].split(" ")[0])
                assert arrived < s["objective"] <= arrived + 2 + 60 + 20


def test_live_workload_refuses_bad_options_before_solving(capsys):

    for argv in (["--live-duration", "0"], ["--live-budget", "-1"], ["--lead-steps", "0"], ["--improve-share", "1.5"],
                 ["--fallback-after", "soon"], ["--live-seeds", "0"]):
        with pytest.raises(SystemExit) as exc:
            main(["--workload", "live", *argv])
        assert exc.value.code == 2
    assert "--live-duration must be > 0" in capsys.readouterr().err


@pytest.mark.slow
def test_live_workload_with_a_turn_budget_grants_undecided_requests_again(tmp_path):
    """--live-budget: as the service's --turn-budget, a request whose turn ends undecided gets
    another turn (at 50 ms some do), so there are more turns than requests, and every request is answered
    with a plan, a refusal or a time limit after its last turn."""
    out = tmp_path / "live.json"
    rc = main(["--workload", "live", "--live-seeds", "1", "--live-duration", "8", "--live-budget", "0.05",
               "--fallback-after", "never", "--compare", "fast,realtime", "--time-limit", "30", "--json", str(out)])
    assert rc == 0
    live = json.loads(out.read_text())["live"]
    for form in ("fast", "realtime"):
        row, solves = live["rows"][form], live["solves"][form]
        assert row["turns"] > row["solves"] == len(solves) >= 3  # 50 ms: some turns end undecided
        assert 0.0 <= row["turns_within_step"] <= 1.0
        assert {s["status"] for s in solves} <= {"optimal", "feasible", "infeasible", "time_limit", "work_limit"}


@pytest.mark.slow
def test_live_workload_falls_back_to_the_obstacle_free_slot_by_default(tmp_path):
    """The service's default (--fallback-after 0): a turn that decides no slot within its budget
    answers with the first slot where the lone UAV's optimum keeps clear, so every request that
    has such a slot is answered with a plan in one turn."""
    out = tmp_path / "live.json"
    rc = main(["--workload", "live", "--live-seeds", "1", "--live-duration", "8", "--live-budget", "0.05",
               "--compare", "fast,realtime", "--time-limit", "30", "--json", str(out)])
    assert rc == 0
    live = json.loads(out.read_text())["live"]
    for form in ("fast", "realtime"):
        row, solves = live["rows"][form], live["solves"][form]
        assert row["fallbacks"] >= 1  # 50 ms: some slot searches decide nothing
        assert row["time_limit"] == row["work_limit"] == 0 and row["mean_admitted"] == row["solves"] == len(solves)
        assert row["turns"] == row["solves"]  # nobody needed a second turn


@pytest.mark.slow
def test_central_workload_counts_the_proven_joint_solves_per_size(tmp_path, capsys):
    out = tmp_path / "c.json"
    rc = main(["--workload", "central", "--central-seeds", "1", "--central-sizes", "2,3", "--compare",
               "fast,realtime", "--reading", "std", "--time-limit", "30", "--json", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    central = json.loads(out.read_text())["central"]
    for form in ("fast", "realtime"):
        solves = central["solves"][form]
        assert [s["label"] for s in solves] == ["seed 0 k=2", "seed 0 k=3"]
        by_size = central["rows"][form]["proven_by_size"]
        assert by_size == {str(k): [int(s["status"] == "optimal"), 1] for k, s in zip((2, 3), solves)}
        line = f"{form:10s} proven optimal per size: 2 UAVs {by_size['2'][0]}/1, 3 UAVs {by_size['3'][0]}/1"
        assert line in printed


@pytest.mark.slow
def test_bound_before_turn_reports_the_obstacle_free_solves_apart_and_changes_no_answer(tmp_path, table2_run):
    """``--bound-before-turn`` solves each request's lone optimum before the timed solve (as an
    agent does while it waits for its turn): the time goes to its own line and field, the
    answers are those of the run without it."""
    rc, printed, with_, _ = _run(tmp_path, "b1", TABLE2 + ["--bound-before-turn"])
    assert rc == 0
    assert printed.count("of obstacle-free solves before the turns") == 2  # one line per formulation
    assert "of obstacle-free solves before the turns" not in table2_run[1]
    without = table2_run[2]
    assert with_["bound_before_turn"] and not without["bound_before_turn"]
    for form in ("fast", "realtime"):
        assert with_["table2"]["rows"][form]["pre_turn_s"] > 0 and "pre_turn_s" not in without["table2"]["rows"][form]
        assert ([s["objective"] for s in with_["table2"]["solves"][form]]
                == [s["objective"] for s in without["table2"]["solves"][form]])


@pytest.mark.slow
def test_live_workload_with_the_bound_before_the_turn_gives_the_same_answers(tmp_path, live_run):
    """The live workload with ``--bound-before-turn``: each request's obstacle-free solve is
    tallied apart, and without a turn budget (so the answers do not depend on the wall clock)
    every request gets the answer of the run without it."""
    rc, printed, with_, _ = _run(tmp_path, "live1", LIVE + ["--bound-before-turn"])
    assert rc == 0 and "of obstacle-free solves before the turns" in printed
    runs = {True: with_["live"], False: live_run[2]["live"]}
    for form in ("fast", "realtime"):
        assert runs[True]["rows"][form]["pre_turn_s"] > 0
        assert ([s["objective"] for s in runs[True]["solves"][form]]
                == [s["objective"] for s in runs[False]["solves"][form]])


def _result(workloads: dict[str, dict[str, list[float]]], undecided: dict[int, str] | None = None) -> dict:
    """A result as benchmarks.planner writes it, with only what the figure reads (``undecided``:
    the status of some solves by index, the others optimal)."""
    out = {"reading": "sigma_x0.2", "variant": "dodecahedron", "time_limit_s": 20.0, "bound_before_turn": True}
    for w, times in workloads.items():
        out[w] = {"solves": {form: [{"label": f"s{i}", "status": (undecided or {}).get(i, "optimal"), "wall_s": t,
                                     "objective": 1.0} for i, t in enumerate(ts)] for form, ts in times.items()}}
    return out


def test_plot_draws_one_figure_per_workload_with_each_formulations_tail(tmp_path, capsys):
    """python -m benchmarks.plot on a saved result: one figure per workload it holds, each
    formulation's p95 and max in the legend as computed from its solves."""
    src = tmp_path / "r.json"
    src.write_text(json.dumps(_result({"table2": {"fast": [0.01 * i for i in range(1, 101)], "realtime": [0.5, 3.0]},
                                       "central": {"fast": [1.0], "realtime": [2.0]}},
                                      undecided={0: "time_limit", 1: "feasible", 2: "feasible"})))
    assert plot.main([str(src), "--png", str(tmp_path / "f.svg")]) == 0
    assert capsys.readouterr().out.split() == ["wrote", str(tmp_path / "f_table2.svg"),
                                               "wrote", str(tmp_path / "f_central.svg")]
    svg = (tmp_path / "f_table2.svg").read_text()
    assert "fast: p95 0.95 s, max 1.00 s, total 50.5 s, 1 time limit, 2 with a gap" in svg
    assert "realtime: p95 2.88 s, max 3.00 s, total 3.5 s, 1 time limit, 1 with a gap (n=2)" in svg
    assert "time limit (20 s)" in svg and "obstacle-free bound before the turn" in svg
    # one workload: the name given (default: the result's own, as .png)
    src.write_text(json.dumps(_result({"live": {"fast": [0.2], "realtime": [0.1]}})))
    assert plot.main([str(src)]) == 0 and (tmp_path / "r.png").stat().st_size > 10_000


@pytest.mark.parametrize("content,fragment", [
    (None, "cannot be read"), ("{not json", "not JSON"), ("[1, 2]", "not a benchmarks.planner result"),
    ('{"reading": "x"}', "no workload of table2"), ('{"table2": {"rows": {}}}', "no solve times"),
])
def test_plot_refuses_what_is_not_a_result_in_one_line(tmp_path, capsys, content, fragment):
    src = tmp_path / "r.json"
    if content is not None:
        src.write_text(content)
    assert plot.main([str(src)]) == 2
    err = capsys.readouterr().err
    assert fragment in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "r.png").exists()


@pytest.mark.parametrize("argv,fragment", [
    (["--workload", "table2", "--seeds", "0"], "--seeds takes an integer >= 1, got 0"),
    (["--workload", "central", "--central-seeds", "-1"], "--central-seeds takes an integer >= 1"),
    (["--workload", "table2", "--time-limit", "0"], "--time-limit must be > 0 s, got 0"),
    (["--workload", "table2", "--time-limit", "nan"], "--time-limit must be > 0 s, got nan"),
    (["--workload", "central", "--central-sizes", "a,b"], "--central-sizes takes integers"),
    (["--workload", "central", "--central-sizes", "2,9"], "each size must be in [1, 8]"),
    (["--workload", "central", "--central-sizes", "0"], "each size must be in [1, 8]"),
])
def test_planner_refuses_bad_counts_and_limits_before_solving(capsys, argv, fragment):
    """Before: --seeds 0 ran nothing and exited 0; --time-limit 0 and --central-sizes a,b or 0
    ended in a traceback."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and fragment in err and "Traceback" not in err


@pytest.mark.parametrize("argv,fragment", [
    (["--rate", "0"], "got 0 /s"), (["--rate", "nan"], "got nan /s"), (["--duration", "601"], "601 s"),
    (["--scenario", "nosuch"], "unknown scenario 'nosuch'"), (["--json", "/nonexistent-folder/f.json"], "does not exist"),
])
def test_flood_figure_refuses_bad_options_before_any_swarm(capsys, argv, fragment):
    """Before: --rate 0 or nan ran two flood-free swarms, a bad --duration died in the flooder
    with a traceback after the first swarm, an unknown scenario with a traceback, and a bad --json
    folder only after both swarms."""
    from benchmarks import flood

    with pytest.raises(SystemExit) as exc:
        flood.main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and fragment in err and "Traceback" not in err


def test_planner_refuses_a_figure_name_before_solving(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--workload", "table2", "--seeds", "1", "--png", "out.txt"])
    assert exc.value.code == 2 and "--png 'out.txt': a figure's file name ends in .png" in capsys.readouterr().err


def test_obstacles_workload_solves_each_request_with_and_without_them(tmp_path, capsys):
    scenario = tmp_path / "one_building.toml"
    scenario.write_text('[airspace]\nedge_m = 40.0\n[vehicle]\nnoise_reading = "std"\n[planning]\nhorizon_steps = 20\n'
                        '[[obstacle]]\nid = "b1"\nkind = "box"\nmin_m = [-3.0, -4.0, -20.0]\nmax_m = [3.0, 4.0, 5.0]\n'
                        '[[uav]]\nid = "a"\nstart = [15.0, 0.0, 0.0]\ntarget = [-15.0, 0.0, 0.0]\n')
    out = tmp_path / "o.json"
    assert main(["--workload", "obstacles", "--scenario", str(scenario), "--time-limit", "30",
                 "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["obstacles"]["rows"]
    assert rows["with"]["solves"] == rows["without"]["solves"] == 1
    assert rows["with"]["optimal"] == rows["without"]["optimal"] == 1
    assert rows["with"]["binaries_max"] > rows["without"]["binaries_max"]
    printed = capsys.readouterr().out
    assert "with its static obstacles and without them" in printed and "objective agreement" not in printed


def test_obstacles_workload_refuses_a_scenario_without_obstacles(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--workload", "obstacles", "--scenario", "toy_6_2"])
    assert exc.value.code == 2 and "has no obstacle" in capsys.readouterr().err
