"""``atm4d study`` (app/study/): the study file, its grid, resuming, the table and the figures.

The fast tests run their cells in this process: a recording cell function where only the
runner's machinery is under test, or real ``plan`` runs of two_uav_demo. The process pool and
the Dask cluster are ``slow``. Their equality tests compare tables without the measured times
(``solve_time_s``), and plan two_uav_demo, whose two solves end far below
their time limit, so a loaded machine changes how long they take, not what they find.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from atm4d.cli import main
from atm4d.common.errors import ConfigError
from atm4d.study.figures import wilson_interval
from atm4d.study.runner import Where, run_study
from atm4d.study.spec import Metric, load_study
from atm4d.study.store import CELLS_FILE, CellStore

DEMO = """
[study]
run = "plan"
metrics = ["status=admitted", "flying_time_s"]

[grid]
scenarios = ["two_uav_demo"]
seeds = [0, 1]
readings = ["baseline", "closed_loop"]
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


class Recorder:
    """A cell function that records the cells it ran and returns one row per cell, made of its
    parameters (so the table can be checked against the grid)."""

    def __init__(self) -> None:
        self.ran: list[dict] = []

    def __call__(self, params, scenario_ref):
        self.ran.append(dict(params))
        ok = params["reading"] == "baseline" or params["seed"] % 2 == 0
        return {"rows": [{"uav": "a", "status": "admitted" if ok else "rejected", "flying_time_s": 10.0 + params["seed"]}],
                "summary": {"admitted": int(ok)}, "elapsed_s": 0.0}


#: the columns of a plan row that are measured, not planned
MEASURED = ("solve_time_s",)


def table(out: Path, drop_times: bool = True) -> list[dict]:
    with open(out / "table.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [{k: v for k, v in r.items() if not (drop_times and k in MEASURED)} for r in rows]


# --------------------------------------------------------------------------- the grid


def test_grid_is_the_product_of_the_axes_with_stable_distinct_keys(tmp_path):
    p = write(tmp_path, """
[study]
run = "plan"
[grid]
scenarios = ["two_uav_demo", "toy_6_2"]
seeds = { first = 3, count = 3 }
readings = ["baseline", "std"]
modes = ["distributed", "centralized"]
[grid.set]
"planning.time_limit_s" = [5.0, 9.0]
""")
    st = load_study(p)
    cells = st.cells()
    assert len(cells) == 2 * 3 * 2 * 2 * 2
    assert len({c.key for c in cells}) == len(cells)
    assert [c.seed for c in cells[:6:2]] == [3, 3, 3] and cells[0].scenario == "two_uav_demo"
    assert {c.seed for c in cells} == {3, 4, 5}
    assert {dict(c.sets)["planning.time_limit_s"] for c in cells} == {5.0, 9.0}
    assert st.varied() == ["scenario", "reading", "mode", "set.planning.time_limit_s"]
    # the key is the hash of the parameters: a second reading of the file gives the same keys,
    # and a changed value another one
    assert [c.key for c in load_study(p).cells()] == [c.key for c in cells]
    p2 = write(tmp_path, p.read_text().replace("9.0", "9.5"), "s2.toml")
    assert len({c.key for c in load_study(p2).cells()} & {c.key for c in cells}) == len(cells) // 2


def test_an_option_axis_crosses_the_runs_keyword_arguments(tmp_path):
    st = load_study(write(tmp_path, DEMO + '[grid.options]\norder = ["arrival", "random"]\n'
                          '[options]\ntime_limit_s = 30.0\n'), out=tmp_path / "out")
    cells = st.cells()
    assert len(cells) == 8 and {c.options for c in cells} == {
        (("order", "arrival"), ("time_limit_s", 30.0)), (("order", "random"), ("time_limit_s", 30.0))}
    assert st.varied() == ["reading", "option.order"]
    run_study(st, cell_fn=Recorder())
    rows = table(st.out)
    assert {(r["option.order"], r["option.time_limit_s"]) for r in rows} == {("arrival", "30.0"), ("random", "30.0")}


def test_defaults_one_seed_the_baseline_and_the_scenarios_mode(tmp_path):
    st = load_study(write(tmp_path, '[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n'))
    (cell,) = st.cells()
    assert (cell.seed, cell.reading, cell.mode, cell.fault) == (0, "baseline", None, None)
    assert st.out == Path("study-s") and [m.name for m in st.metrics][0] == "status=admitted"


def test_a_relative_scenario_path_is_the_study_files_neighbour(tmp_path):
    from atm4d.scenarios.loader import scenario_path

    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "mine.toml").write_text(scenario_path("two_uav_demo").read_text())
    st = load_study(write(tmp_path, '[study]\nrun = "plan"\n[grid]\nscenarios = ["sub/mine.toml"]\n'))
    assert Path(st.cells()[0].scenario_ref) == tmp_path / "sub" / "mine.toml"
    assert st.cells()[0].scenario == "sub/mine.toml"  # the key does not depend on where the study is


def test_the_example_of_the_docs_is_the_example_file_and_loads(tmp_path):
    root = Path(__file__).resolve().parents[1]
    example = (root / "examples" / "study_demo.toml").read_text()
    page = (root / "docs" / "study.md").read_text()
    assert f"```toml\n{example}```" in page
    st = load_study(root / "examples" / "study_demo.toml")
    assert len(st.cells()) == 8 and st.options == (("order", "random"),) and st.varied() == ["reading"]
    # every other study file the page shows is one too
    blocks = [b.split("```", 1)[0] for b in page.split("```toml\n")[1:]]
    studies = [b for b in blocks if b.lstrip().startswith(("[study]", "#"))]
    assert len(studies) == 2
    for i, text in enumerate(studies):
        assert load_study(write(tmp_path, text, f"page{i}.toml")).cells()


BAD = [
    ('[grid]\nscenarios = ["two_uav_demo"]\n', "[study]"),
    ('[study]\nrun = "fly"\n[grid]\nscenarios = ["two_uav_demo"]\n', "run"),
    ('[study]\nrun = "plan"\ncolour = 1\n[grid]\nscenarios = ["two_uav_demo"]\n', "'colour'"),
    ('[study]\nrun = "plan"\n[grid]\n', "scenarios"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["no_such_scenario"]\n', "no_such_scenario"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\nseeds = [0, -1]\n', "seeds"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\nseeds = [1, 1]\n', "seeds"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\nreadings = ["du_wat"]\n', "du_wat"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\nmodes = ["solo"]\n', "modes"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\nfaults = ["drop=0.1"]\n', "faults"),
    ('[study]\nrun = "swarm"\n[grid]\nscenarios = ["two_uav_demo"]\nfaults = ["drop=2"]\n', "faults"),
    ('[study]\nrun = "traffic"\n[grid]\nscenarios = ["two_uav_demo"]\nmodes = ["distributed"]\n', "modes"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[grid.set]\n"planning.nope" = [1]\n', "nope"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[grid.set]\n"planning" = [1]\n', "planning"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[grid.set]\n"planning.horizon_steps" = []\n',
     "horizon_steps"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[grid.set]\n"planning.horizon_steps" = [-3]\n',
     "horizon_steps"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\nreadings = ["closed_loop"]\n'
     '[grid.set]\n"safety.uncertainty" = ["open_loop"]\n', "safety.uncertainty"),
    ('[study]\nrun = "plan"\nmetrics = []\n[grid]\nscenarios = ["two_uav_demo"]\n', "metrics"),
    ('[study]\nrun = "plan"\nmetrics = ["status="]\n[grid]\nscenarios = ["two_uav_demo"]\n', "metrics"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[options]\nwings = 2\n', "wings"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[options]\nseed = 2\n', "seed"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[options]\nchoice = "fast"\n', "choice"),
    ('[study]\nrun = "swarm"\n[grid]\nscenarios = ["two_uav_demo"]\n[options]\nout = "p.json"\n', "out"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[grid.options]\nwings = [1]\n', "wings"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[grid.options]\norder = "random"\n', "order"),
    ('[study]\nrun = "plan"\n[grid]\nscenarios = ["two_uav_demo"]\n[grid.options]\norder = ["random"]\n'
     '[options]\norder = "arrival"\n', "order"),
    ('[study\n', "TOML"),
]


@pytest.mark.parametrize("text,field", BAD)
def test_bad_study_files_are_refused_naming_the_field(tmp_path, text, field):
    with pytest.raises(ConfigError) as err:
        load_study(write(tmp_path, text))
    assert field in str(err.value) and "\n" not in str(err.value)


def test_cli_refuses_a_bad_study_before_any_work(tmp_path, capsys):
    p = write(tmp_path, BAD[5][0])
    out = tmp_path / "out"
    assert main(["study", str(p), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "seeds" in err[0] and "Traceback" not in err[0]
    assert not out.exists()
    good = write(tmp_path, DEMO, "good.toml")
    for extra, field in ((["--jobs", "0"], "--jobs"), (["--dask", "127.0.0.1:8786"], "--dask")):
        assert main(["study", str(good), "--out", str(out), *extra]) == 2
        assert field in capsys.readouterr().err
    assert main(["study", str(good), "--out", str(tmp_path / "no" / "such")]) == 2
    assert "--out" in capsys.readouterr().err
    assert not out.exists()


def test_dask_missing_is_refused_naming_the_extra(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    out = tmp_path / "out"
    assert main(["study", str(write(tmp_path, DEMO)), "--out", str(out), "--dask", "tcp://127.0.0.1:8786"]) == 2
    assert "atm4d[dask]" in capsys.readouterr().err and not out.exists()


# --------------------------------------------------------------------------- resuming


def test_resume_skips_finished_cells_and_drops_a_cut_line(tmp_path):
    st = load_study(write(tmp_path, DEMO), out=tmp_path / "out")
    first = Recorder()
    outcome = run_study(st, cell_fn=first)
    assert (outcome.total, outcome.resumed, outcome.ran) == (4, 0, 4) and len(first.ran) == 4
    whole = table(st.out)
    again = Recorder()
    outcome = run_study(st, cell_fn=again)
    assert (outcome.resumed, outcome.ran, again.ran) == (4, 0, [])
    assert table(st.out) == whole
    # a stop in the middle of writing a line: that cell is not finished, the others are
    cells = st.out / CELLS_FILE
    lines = cells.read_bytes().splitlines(keepends=True)
    cells.write_bytes(b"".join(lines[:3]) + lines[3][: len(lines[3]) // 2])
    assert len(CellStore(st.out).records) == 3 and cells.read_bytes().endswith(b"\n")
    cut = json.loads(lines[3])["key"]
    third = Recorder()
    outcome = run_study(st, cell_fn=third)
    assert (outcome.resumed, outcome.ran) == (3, 1)
    assert third.ran == [c.params() for c in st.cells() if c.key == cut]
    assert table(st.out) == whole


def test_an_interrupted_study_keeps_the_cells_before_and_none_of_the_one_running(tmp_path):
    st = load_study(write(tmp_path, DEMO), out=tmp_path / "out")
    rec = Recorder()

    def stopped(params, ref):
        if len(rec.ran) == 2:
            raise KeyboardInterrupt
        return rec(params, ref)

    with pytest.raises(KeyboardInterrupt):
        run_study(st, cell_fn=stopped)
    assert len((st.out / CELLS_FILE).read_text().splitlines()) == 2 and not (st.out / "table.csv").exists()
    rest = Recorder()
    assert run_study(st, cell_fn=rest).ran == 2
    assert {json.dumps(c, sort_keys=True) for c in rec.ran + rest.ran} == \
        {json.dumps(c.params(), sort_keys=True) for c in st.cells()}


def test_a_line_whose_key_is_not_its_cells_hash_is_not_a_finished_cell(tmp_path):
    st = load_study(write(tmp_path, DEMO), out=tmp_path / "out")
    run_study(st, cell_fn=Recorder())
    cells = st.out / CELLS_FILE
    lines = cells.read_text().splitlines()
    rec = json.loads(lines[0])
    rec["cell"]["seed"] = 99
    cells.write_text("\n".join([json.dumps(rec)] + lines[1:] + ["not json"]) + "\n")
    rerun = Recorder()
    assert run_study(st, cell_fn=rerun).ran == 1 and len(rerun.ran) == 1


def test_a_failing_cell_is_reported_and_retried_by_the_next_run(tmp_path):
    st = load_study(write(tmp_path, DEMO), out=tmp_path / "out")
    rec = Recorder()

    def flaky(params, ref):
        if params["seed"] == 1 and params["reading"] == "closed_loop":
            raise RuntimeError("boom")
        return rec(params, ref)

    outcome = run_study(st, cell_fn=flaky)
    assert outcome.ran == 3 and len(outcome.errors) == 1 and "boom" in outcome.errors[0]
    outcome = run_study(st, cell_fn=Recorder())
    assert (outcome.resumed, outcome.ran, outcome.errors) == (3, 1, [])


# --------------------------------------------------------------------------- table and figures


def test_table_is_sorted_by_cell_key_with_the_cells_columns_and_figures_per_metric(tmp_path):
    st = load_study(write(tmp_path, DEMO), out=tmp_path / "out")
    outcome = run_study(st, cell_fn=Recorder())
    rows = table(st.out, drop_times=False)
    assert [r["cell"] for r in rows] == sorted(c.key for c in st.cells())
    assert {(r["seed"], r["reading"]) for r in rows} == {("0", "baseline"), ("1", "baseline"),
                                                         ("0", "closed_loop"), ("1", "closed_loop")}
    assert {r["flying_time_s"] for r in rows} == {"10.0", "11.0"}
    names = {p.name for p in outcome.written}
    assert {"table.csv", "fig_status_admitted.png", "fig_flying_time_s.png"} <= names
    for p in outcome.written:
        if p.suffix == ".png":
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_metric_no_row_has_is_noted_not_plotted(tmp_path):
    st = load_study(write(tmp_path, DEMO.replace('"flying_time_s"', '"wingspan_m"')), out=tmp_path / "out")
    outcome = run_study(st, cell_fn=Recorder())
    assert any("wingspan_m" in n for n in outcome.notes)
    assert not (st.out / "fig_wingspan_m.png").exists()


def test_parquet_table_when_pyarrow_is_installed(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    st = load_study(write(tmp_path, DEMO), out=tmp_path / "out")
    run_study(st, cell_fn=Recorder())
    t = pq.read_table(st.out / "table.parquet").to_pylist()
    assert [r["cell"] for r in t] == [r["cell"] for r in table(st.out)]
    assert [r["flying_time_s"] for r in t] == [float(r["flying_time_s"]) for r in table(st.out, drop_times=False)]


def test_wilson_interval():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(10, 10)[1] == 1.0 and all(math.isnan(x) for x in wilson_interval(0, 0))


def test_figure_estimates_group_by_what_varies_and_pool_the_seeds():
    from atm4d.study.figures import estimates

    rows = [{"cell": f"c{s}{r}", "reading": r, "status": "admitted" if (r == "a" or s) else "rejected", "x": float(s)}
            for s in range(4) for r in ("a", "b")]
    prop = {g.label: g for g in estimates(Metric.parse("status=admitted"), rows, ["reading"])}
    assert prop["a"].estimate == 1.0 and prop["b"].estimate == 0.75
    assert prop["b"].n_rows == 4 and prop["b"].low < 0.75 < prop["b"].high
    mean = {g.label: g for g in estimates(Metric.parse("x"), rows, ["reading"])}
    assert mean["a"].estimate == 1.5 and mean["a"].low < 1.5 < mean["a"].high
    (both,) = estimates(Metric.parse("x"), rows, [])
    assert both.label == "all cells" and both.n_rows == 8


# --------------------------------------------------------------------------- real plan cells


def test_plan_cells_through_the_cli(tmp_path, capsys):
    p = write(tmp_path, DEMO)
    out = tmp_path / "out"
    assert main(["study", str(p), "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert "4 cells, 0 resumed, 4 ran" in printed.out and "ETA" in printed.err
    rows = table(out)
    assert len(rows) == 2 * 4 and {r["uav"] for r in rows} == {"alpha", "bravo"}
    assert {r["status"] for r in rows} == {"admitted"}
    assert main(["study", str(p), "--out", str(out)]) == 0
    assert "4 cells, 4 resumed, 0 ran" in capsys.readouterr().out
    assert table(out) == rows


@pytest.mark.slow
def test_jobs_1_and_jobs_2_give_the_same_table(tmp_path):
    p = write(tmp_path, DEMO)
    run_study(load_study(p, out=tmp_path / "one"), Where(jobs=1))
    run_study(load_study(p, out=tmp_path / "two"), Where(jobs=2))
    one = table(tmp_path / "one")
    assert one == table(tmp_path / "two") and len(one) == 8 and all(r["flying_time_s"] for r in one)


@pytest.mark.slow
def test_a_dask_cluster_gives_the_same_table(tmp_path):
    distributed = pytest.importorskip("distributed")
    p = write(tmp_path, DEMO)
    run_study(load_study(p, out=tmp_path / "here"), Where(jobs=1))
    with distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        outcome = run_study(load_study(p, out=tmp_path / "dask"), Where(dask=cluster.scheduler_address))
    assert outcome.ran == 4 and not outcome.errors
    assert table(tmp_path / "here") == table(tmp_path / "dask")


@pytest.mark.slow
def test_swarm_cells_over_a_fault_axis(tmp_path):
    p = write(tmp_path, """
[study]
run = "swarm"
metrics = ["status=admitted"]
[grid]
scenarios = ["two_uav_demo"]
faults = ["", "drop=0.2"]
[options]
fly = false
""")
    st = load_study(p, out=tmp_path / "out")
    assert [c.fault for c in st.cells()] == ["", "atm4d/**:drop=0.2"]
    outcome = run_study(st)
    assert outcome.ran == 2 and not outcome.errors
    rows = table(st.out)
    assert sorted((r["fault"], r["uav"]) for r in rows) == [("", "alpha"), ("", "bravo"),
                                                             ("atm4d/**:drop=0.2", "alpha"), ("atm4d/**:drop=0.2", "bravo")]
    assert {r["agent_status"] for r in rows} == {"admitted"}
