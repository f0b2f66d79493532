"""``atm4d reproduce`` (app/reproduce/): reduced versions of every experiment.

The experiments run once per module into a shared directory (2 simulations, 2-3 UAVs, short time
limits, ``--jobs 1``); the tests then check real properties of what they wrote. Seeds 2 and 3 of
``paper_6_1`` are used for Table 2 because their solves are short on a busy machine.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from atm4d import reproduce as R
from atm4d.cli import main
from atm4d.common.errors import ConfigError
from atm4d.common.params import Vehicle

T2_ARGS = ["--sims", "2", "--seed", "2", "--uavs", "3", "--jobs", "1"]
TOY_ARGS = ["--uavs", "2", "--jobs", "1", "--mc-runs", "3000"]


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("repro")


def _summary(out: Path, exp: str) -> dict:
    return json.loads((out / exp / "summary.json").read_text())


def _records(out: Path, exp: str) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((out / exp).glob("[0-9a-f]" * 16 + ".json"))]


@pytest.fixture(scope="module")
def table2(out) -> dict:
    assert main(["reproduce", "table2", "--out", str(out), *T2_ARGS]) == 0
    return _summary(out, "table2")


@pytest.fixture(scope="module")
def toy(out) -> dict:
    assert main(["reproduce", "toy", "--out", str(out), *TOY_ARGS]) == 0
    return _summary(out, "toy")


@pytest.fixture(scope="module")
def fig6(out) -> dict:
    assert main(["reproduce", "fig6", "--out", str(out), "--sims", "1", "--uavs", "3", "--jobs", "1"]) == 0
    return _summary(out, "fig6")


@pytest.fixture(scope="module")
def sensitivity(out, toy) -> dict:
    assert main(["reproduce", "sensitivity", "--out", str(out), "--sims", "1", "--seed", "3",
                 "--readings", "baseline@2,std+until_arrival", "--fig6-readings", "eta_0.2+std@1",
                 *TOY_ARGS[:-2]]) == 0
    return _summary(out, "sensitivity")


class CountSolves:
    """Counts the planner calls the experiments make (plan_distributed / plan_centralized; calls
    nested inside another planner call are not counted)."""

    def __init__(self, monkeypatch) -> None:
        from atm4d.common.planning import planner

        self.n = 0
        self.depth = 0

        def counted(real):
            def wrapper(*a, **k):
                self.n += self.depth == 0
                self.depth += 1
                try:
                    return real(*a, **k)
                finally:
                    self.depth -= 1
            return wrapper

        monkeypatch.setattr(planner, "plan_centralized", counted(planner.plan_centralized))
        monkeypatch.setattr(planner, "plan_distributed", counted(planner.plan_distributed))


# --------------------------------------------------------------------------- pure helpers


def test_spec_key_is_stable_and_sensitive():
    spec = {"kind": "admission", "seed": 3, "params": {"planning": {"time_limit_s": 5.0}}}
    k = R.spec_key(spec)
    assert len(k) == 16 and int(k, 16) >= 0
    assert R.spec_key(json.loads(json.dumps(spec))) == k  # order/formatting independent
    assert R.spec_key({**spec, "seed": 4}) != k
    assert R.spec_key({**spec, "params": {"planning": {"time_limit_s": 6.0}}}) != k


def test_effective_params_canonicalises_numbers():
    a = R.effective_params("paper_6_1", {"planning": {"time_limit_s": 5}, "vehicle": {"du_max_n": 20}})
    b = R.effective_params("paper_6_1", {"planning": {"time_limit_s": 5.0}, "vehicle": {"du_max_n": 20.0}})
    assert a == b and R.spec_key(a) == R.spec_key(b)
    assert a["planning"]["time_limit_s"] == 5.0 and a["airspace"]["edge_m"] == 30.0


def test_bootstrap_and_cdf():
    rng = np.random.default_rng(1)
    v = rng.integers(0, 9, size=100)
    lo, hi = R.bootstrap_ci(v)
    assert lo < v.mean() < hi and hi - lo < 2.0
    assert R.bootstrap_ci(v) == (lo, hi)  # seeded
    assert R.bootstrap_ci([3, 3, 3]) == (3.0, 3.0)
    cdf = R.empirical_cdf([1, 2, 2, 5], range(0, 6))
    assert cdf == [0.0, 0.25, 0.75, 0.75, 0.75, 1.0]
    lo, hi = R.cluster_bootstrap_ci([[10.0, 12.0], [14.0], [11.0, 11.0, 13.0]])
    assert lo <= 71.0 / 6.0 <= hi


def test_pdf_peaks_finds_two_modes():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(14, 0.5, 20000), rng.normal(18, 0.5, 10000)])
    peaks = R.pdf_peaks(x)
    assert len(peaks) == 2 and abs(peaks[0] - 14) < 0.5 and abs(peaks[1] - 18) < 0.5


def test_parse_reading():
    v = Vehicle()
    assert R.parse_reading("baseline", v) == {}
    r = R.parse_reading("du_large+std+until_arrival", v)
    assert r == {"vehicle": {"du_max_n": 20.0, "noise_reading": "std"}, "safety": {"scope": "until_arrival"}}
    assert R.parse_reading("sigma_x2", v)["vehicle"]["sigma_alpha_m_s2"] == [0.2, 0.2, 0.2]
    assert R.parse_reading("du_5", v)["vehicle"]["du_max_n"] == 5.0
    for bad in ("", "teleport", "sigma_x-1", "du_abc", "rate_both", "track_r0"):
        with pytest.raises(ConfigError):
            R.parse_reading(bad, v)


def test_closed_loop_readings_combine_with_the_others():
    v = Vehicle()
    r = R.parse_reading("closed_loop+std+rate_applied+track_r3", v)
    assert r == {"safety": {"uncertainty": "closed_loop"}, "vehicle": {"noise_reading": "std"},
                 "tracking": {"rate_limit": "applied", "r_force": 3.0}}
    closed = R.effective_params("paper_6_1", r)
    assert closed["safety"]["uncertainty"] == "closed_loop" and closed["tracking"]["r_force"] == 3.0
    # the open-loop key of the paper's set-up is what it was before closed loop existed
    base = R.effective_params("paper_6_1", {})
    assert "tracking" not in base and "uncertainty" not in base["safety"]
    assert R.effective_params("paper_6_1", R.parse_reading("open_loop", v)) == base


@pytest.mark.parametrize("argv,fragment", [
    (["--sims", "0"], "--sims"),
    (["--readings", "baseline,teleport"], "teleport"),
    (["--readings", "baseline@0"], "baseline@0"),
    (["--readings", "std,std@3"], "twice"),
    (["--approaches", "DD,XX"], "XX"),
    (["--time-limit", "-1"], "--time-limit"),
    (["--set", "planning.bogus=1"], "bogus"),
    (["--formulation", "nosuch"], "nosuch"),
])
def test_bad_input_exits_2(tmp_path, capsys, argv, fragment):
    assert main(["reproduce", "table2", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert fragment in err and "Traceback" not in err


def test_a_time_limit_selects_the_time_budget_and_its_absence_the_work_budget(tmp_path):
    import argparse

    from atm4d.cli import _args_reproduce

    p = argparse.ArgumentParser()
    _args_reproduce(p)
    work = R.config_from_args(p.parse_args(["table2", "--out", str(tmp_path)]))
    timed = R.config_from_args(p.parse_args(["table2", "--out", str(tmp_path), "--time-limit", "7"]))
    chosen = R.config_from_args(p.parse_args(["table2", "--out", str(tmp_path), "--time-limit", "7",
                                              "--set", "planning.budget=work"]))
    assert R.effective_params("paper_6_1", work.overrides())["planning"]["budget"] == "work"
    assert R.effective_params("paper_6_1", timed.overrides())["planning"] == {
        **R.effective_params("paper_6_1", work.overrides())["planning"], "budget": "time", "time_limit_s": 7.0}
    assert R.effective_params("paper_6_1", chosen.overrides())["planning"]["budget"] == "work"  # --set wins


def test_store_ignores_a_corrupt_record(tmp_path):
    task = R.Task("x", {"kind": "lone", "n": 1})
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / f"{task.key}.json").write_text("{truncated")
    assert R.Store(tmp_path).load(task.key) is None
    R._write_json(tmp_path / "x" / f"{task.key}.json",
                  {"schema": R.SCHEMA, "key": task.key, "spec": {"kind": "other"}, "result": {}})
    assert R.Store(tmp_path).load(task.key) is None  # spec does not hash to the key


# --------------------------------------------------------------------------- table2 / fig5


@pytest.mark.slow
def test_table2_cdf_and_properties(out, table2):
    apps = table2["approaches"]
    assert set(apps) == {"DD", "CD", "DB", "CB"}
    for a in apps.values():
        assert a["n_sims"] == 2 and all(0 <= n <= 3 for n in a["admitted"])
        cdf = a["cdf"]
        assert all(x <= y + 1e-12 for x, y in zip(cdf, cdf[1:])), cdf
        assert cdf[-1] == pytest.approx(1.0)
        assert a["ci95"][0] <= a["mean"] <= a["ci95"][1]
        assert a["violations"] == 0
        assert sum(a["stops"].values()) == a["n_sims"]
    # a joint re-solve admits k+1 UAVs whenever any joint plan of them exists, in particular the
    # distributed one; so on the same instances CD >= DD and CB >= CD, except after time limits
    for name in ("CD-DD", "CB-CD"):
        p = table2["paired"][name]
        assert p["n_comparable"] >= 1
        assert p["n_ge_comparable"] == p["n_comparable"], (name, p)
    cd = {r["spec"]["seed"]: r for r in _records(out, "table2") if r["spec"]["mode"] == "centralized"
          and r["spec"]["variant"] == "dodecahedron"}
    dd = {r["spec"]["seed"]: r for r in _records(out, "table2") if r["spec"]["mode"] == "distributed"
          and r["spec"]["variant"] == "dodecahedron"}
    comparable = [s for s in cd if (cd[s]["result"]["stop"] or {}).get("kind") != "time_limit"]
    assert np.mean([cd[s]["result"]["admitted"] for s in comparable]) >= \
        np.mean([dd[s]["result"]["admitted"] for s in comparable])
    assert (out / "table2" / "table2_cdf.csv").is_file()
    assert (out / "table2" / "figures" / "table2_cdf.png").stat().st_size > 1000


@pytest.mark.slow
def test_every_admitted_dodecahedron_plan_passes_the_validator(out, table2):
    from atm4d.common.outputs.planfile import run_from_dict
    from atm4d.common.validator import validate_run

    n_plans = 0
    for rec in _records(out, "table2"):
        res = rec["result"]
        run = run_from_dict(res["plans"])
        assert len(run.admitted) == res["admitted_total"]
        assert [len(s["ids"]) for s in res["stages"]] == list(range(1, res["admitted_total"] + 1))
        violations = validate_run(run)  # separation skipped for the Bound variant only
        assert violations == [], violations
        assert res["validation"]["violations"] == []
        if rec["spec"]["variant"] == "dodecahedron":
            n_plans += len(run.admitted)
        for k, stage in enumerate(res["stages"], start=1):
            assert stage["flying_times_s"] == [a * res["dt_s"] for a in stage["arrival_steps"]]
    assert n_plans >= 4


@pytest.mark.slow
def test_resume_skips_finished_work(out, table2, monkeypatch, capsys):
    counter = CountSolves(monkeypatch)
    before = {p: p.stat().st_mtime_ns for p in (out / "table2").glob("*.json") if p.name != "summary.json"}
    assert main(["reproduce", "table2", "--out", str(out), *T2_ARGS]) == 0
    assert counter.n == 0
    s = _summary(out, "table2")
    assert s["run"]["ran"] == 0 and s["run"]["resumed"] == s["run"]["total"] == 8
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert "0 simulations run, 8 resumed, 0 solves" in capsys.readouterr().out


@pytest.mark.slow
def test_resume_reruns_a_deleted_record(out, table2, monkeypatch):
    rec = next(r for r in _records(out, "table2") if r["spec"]["mode"] == "distributed"
               and r["spec"]["variant"] == "bound")
    (out / "table2" / f"{rec['key']}.json").unlink()
    counter = CountSolves(monkeypatch)
    assert main(["reproduce", "table2", "--out", str(out), *T2_ARGS]) == 0
    assert counter.n == rec["n_solves"] > 0
    assert _summary(out, "table2")["run"]["ran"] == 1


@pytest.mark.slow
def test_fig5_reuses_table2_and_bands_are_ordered(out, table2, monkeypatch):
    counter = CountSolves(monkeypatch)
    assert main(["reproduce", "fig5", "--out", str(out), *T2_ARGS]) == 0
    assert counter.n == 0
    s = _summary(out, "fig5")
    for a in s["approaches"].values():
        ks = [r["k"] for r in a["rows"]]
        assert ks == list(range(1, len(ks) + 1))
        for r in a["rows"]:
            assert r["p20_s"] <= r["mean_s"] + 1e-9 and r["mean_s"] <= r["p80_s"] + 1e-9
            assert 1.0 <= r["mean_s"] <= 21.0
    assert (out / "fig5" / "figures" / "fig5_flying_time.png").is_file()


# --------------------------------------------------------------------------- toy


@pytest.mark.slow
def test_toy_reduced(out, toy):
    cases = {c["k"]: c for c in toy["cases"]}
    assert set(cases) == {1, 2}
    lone = toy["lone"]["arrival_steps"]
    assert set(lone) == {"uav1", "uav2"}
    # a lone UAV is the first of the distributed sequence
    assert cases[1]["dist"]["arrival_steps"]["uav1"] == lone["uav1"]
    assert toy["lone_du_large"]["arrival_steps"]["uav1"] <= lone["uav1"]  # a looser rate limit cannot be slower
    d2, c2 = cases[2]["dist"], cases[2]["cent"]
    assert d2["violations"] == 0 and c2["violations"] == 0
    assert sorted(cases[2]["rand"]["order"]) == ["uav1", "uav2"]
    if c2["aggregate_s"] is not None and d2["aggregate_s"] is not None and not c2.get("gap"):
        assert c2["aggregate_s"] <= d2["aggregate_s"]  # the distributed plans are a joint plan
        assert cases[2]["saving_dist_s"] >= 0
    if c2["aggregate_s"] is not None:
        assert c2["aggregate_paper_convention_s"] == c2["aggregate_s"] - 2
        t1 = toy["table1"]
        assert t1["k"] == 2 and len(t1["pairs"]) == 1 and t1["pairs"][0]["min_m"] > 2.0
        mc = toy["montecarlo"]
        assert toy["montecarlo_k"] == 2  # the largest case with a centralized plan
        assert mc["runs"] == 3000 and mc["total_collisions"] == 0
        assert mc["overall_min_distance_m"] >= mc["pairs"][0]["d_min_m"]
        assert (out / "toy" / f"{toy['montecarlo_key']}.npz").is_file()
        assert "toy_mc_pdf.png" in toy["figures"]
    else:  # a time limit is recorded honestly, and the rest still produced
        assert c2["status"] == "time_limit" and "table1" not in toy
    for name in toy["figures"]:
        assert (out / "toy" / "figures" / name).stat().st_size > 1000
    assert any(n.startswith("toy_dist_k2") for n in toy["figures"])


# --------------------------------------------------------------------------- fig6, sensitivity


@pytest.mark.slow
def test_fig6_reduced(fig6):
    scs = fig6["scenarios"]
    assert set(scs) == {"large_6_3_l70", "large_6_3_l100"}
    assert {s["edge_m"] for s in scs.values()} == {70.0, 100.0}
    for s in scs.values():
        assert s["n_requests"] == 3 and 0 <= s["admitted_total"][0] <= 3
        assert s["admitted_before_first_failure"][0] <= s["admitted_total"][0]
        assert s["violations"] == 0
        assert len(s["rows"]) == s["admitted_total"][0]
        reach = s["reach"]
        assert reach["n_requests"] == 3 and reach["top_speed_m_s"] == pytest.approx(4.1667, abs=1e-4)
        # beyond reach means no plan exists: every such request must fail, alone too
        assert reach["failed_alone_beyond_reach"] == reach["beyond_reach"] <= reach["failed_alone"]
        assert s["failures_alone_infeasible"] == reach["failed_alone"]
        if s["edge_m"] == 100.0:  # seed 0: uav1 and uav3 have 110.5 m to fly, the bound is ~104 m
            assert reach["beyond_reach"] == 2 and s["admitted_total"][0] == 1
            assert reach["sims_with_beyond_reach"] == 1 == reach["n_sims"]


@pytest.mark.slow
def test_sensitivity_reduced(out, sensitivity):
    rows = {r["reading"]: r for r in sensitivity["readings"]}
    assert set(rows) == {"baseline", "std+until_arrival"}
    # "baseline@2": that reading ran 2 simulations, the other one --sims 1
    assert {a["n_sims"] for a in rows["baseline"]["table2"]["approaches"].values()} == {2}
    assert {a["n_sims"] for a in rows["std+until_arrival"]["table2"]["approaches"].values()} == {1}
    assert rows["std+until_arrival"]["toy"]["params"]["vehicle"]["noise_reading"] == "std"
    assert rows["std+until_arrival"]["table2"]["params"]["safety"]["scope"] == "until_arrival"
    assert rows["baseline"]["table2"]["params"]["vehicle"]["noise_reading"] == "variance"
    for r in rows.values():
        assert set(r["table2"]["approaches"]) == {"DD", "CD"}
        sc = r["score"]
        if sc["score"] is not None:
            assert sc["score"] == pytest.approx(sum(sc["errors"].values()) / len(sc["errors"]))
    assert sorted(sensitivity["ranking"]) == sorted(r for r in rows if rows[r]["score"]["score"] is not None)
    # the baseline toy cases are the toy experiment's own records (same spec, so the same key)
    toy_keys = {p.stem for p in (out / "toy").glob("*.json")}
    base_roles = R.toy_tasks("x", R.Config(out=out, uavs=2), random_order=False)
    assert {t.key for t in R._toy_task_list(base_roles)} <= toy_keys
    assert (out / "sensitivity" / "sensitivity.csv").is_file()
    # fig6 under a reading: both airspaces, one simulation, the reading's parameters, validated plans
    (f6,) = sensitivity["fig6_readings"]
    assert f6["reading"] == "eta_0.2+std" and set(f6["scenarios"]) == {"large_6_3_l70", "large_6_3_l100"}
    for x in f6["scenarios"].values():
        assert x["n_sims"] == 1 and x["n_requests"] == 2 and x["violations"] == 0
        assert x["params"]["vehicle"]["air_resistance"] == 0.2 and x["params"]["vehicle"]["noise_reading"] == "std"
        # phi = 0.8: full thrust would settle at 16.7 m/s, so v_max = 14 m/s caps the speed
        assert x["reach"]["top_speed_m_s"] == pytest.approx(14.0)
        assert x["reach"]["beyond_reach"] == 0


# --------------------------------------------------------------------------- report


@pytest.mark.slow
def test_report_has_every_section_and_figure(out, table2, toy, fig6, sensitivity, tmp_path):
    assert main(["reproduce", "fig5", "--out", str(out), *T2_ARGS]) == 0
    docs = tmp_path / "docs"
    assert main(["reproduce", "report", "--out", str(out), "--docs", str(docs)]) == 0
    text = (docs / "reproduction.md").read_text()
    for section in ("# Reproduction of Section 6", "## Summary: measured beside the paper", "## Toy example",
                    "## Table 2", "## Fig. 5", "## Fig. 6", "## Sensitivity", "## Deviations and their explanations",
                    "## Wall time", "## How to reproduce"):
        assert section in text, section
    assert "Generated by `atm4d reproduce report" in text
    for paper in ("7.79", "5.91", "62 s"):
        assert paper in text
    links = [line.split("](")[1].rstrip(")") for line in text.splitlines() if line.startswith("![")]
    assert any("table2_cdf" in x for x in links) and any("fig5" in x for x in links)
    for link in links:
        assert not Path(link).is_absolute() and (docs / link).is_file(), link
    assert not re.search(r"\bnan\b", text)
    assert "### Fig. 6 under the readings" in text
    # the explanation of lone failures (written for 25-UAV runs; here called on the reduced ones)
    why = R._reach_text(fig6["scenarios"]["large_6_3_l100"], "large_6_3_l100", sensitivity)
    assert "2 of the 3 requests (67%) have a target farther than that bound" in why
    assert "they account for 2 of the 2 alone-infeasible failures" in why
    assert "In the sensitivity runs: `eta_0.2+std` admitted all 2 in " in why


@pytest.mark.slow
def test_report_without_data_says_what_is_missing(tmp_path):
    docs = tmp_path / "docs"
    assert main(["reproduce", "report", "--out", str(tmp_path / "empty"), "--docs", str(docs)]) == 0
    text = (docs / "reproduction.md").read_text()
    assert text.count("Not run yet") == 5


@pytest.mark.slow
def test_report_appends_the_hand_measured_sections_verbatim(tmp_path):
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "reproduction-beyond.md").write_text("## Beyond the paper: measured elsewhere\n\n| a | 1 |\n")
    assert main(["reproduce", "report", "--out", str(tmp_path / "empty"), "--docs", str(docs)]) == 0
    text = (docs / "reproduction.md").read_text()
    assert text.count("Not run yet") == 5 and text.endswith("## Beyond the paper: measured elsewhere\n\n| a | 1 |\n")


def test_the_shipped_report_ends_with_the_hand_measured_file_verbatim():
    # `atm4d reproduce report` rebuilds docs/reproduction.md and appends docs/reproduction-beyond.md:
    # a section edited only in reproduction.md would be lost at the next regeneration
    docs = Path(__file__).resolve().parents[1] / "docs"
    report = (docs / "reproduction.md").read_text(encoding="utf-8")
    beyond = (docs / R.experiments.BEYOND_FILE).read_text(encoding="utf-8")
    assert report.endswith("\n\n" + beyond), "edit docs/reproduction-beyond.md and append it to reproduction.md"


# --------------------------------------------------------------------------- failures are loud


def test_validator_failure_is_loud_and_fails_the_command(tmp_path, monkeypatch, capsys):
    from atm4d.common.validator import Violation

    def fake(plans, params, **kwargs):
        return [Violation("separation", (plans[0].uav_id, "x"), 3, "seeded", 1.0)]

    monkeypatch.setattr(R.SimContext, "checker", staticmethod(fake))
    assert main(["reproduce", "toy", "--out", str(tmp_path), "--uavs", "1", "--jobs", "1"]) == 1
    err = capsys.readouterr().err
    assert "VALIDATION FAILURE" in err and "FAILED" in err
    recs = [json.loads(p.read_text()) for p in tmp_path.glob("toy/" + "[0-9a-f]" * 16 + ".json")]
    assert recs and all(r["result"]["validation"]["violations"] for r in recs)


def test_a_crashing_simulation_is_reported_and_retried(tmp_path, monkeypatch, capsys):
    def boom(spec, ctx):
        raise RuntimeError("seeded crash")

    monkeypatch.setitem(R.SIMULATIONS, "lone", boom)
    args = ["reproduce", "toy", "--out", str(tmp_path), "--uavs", "1", "--jobs", "1"]
    assert main(args) == 1
    assert "seeded crash" in capsys.readouterr().err
    assert _summary(tmp_path, "toy")["run"]["errors"]
    monkeypatch.undo()
    counter = CountSolves(monkeypatch)
    assert main(args) == 0
    s = _summary(tmp_path, "toy")
    assert s["run"]["ran"] == 2 and s["run"]["resumed"] == 1  # the two lone tasks were retried
    assert counter.n == 2  # one solve per lone UAV (uav1 under both Delta-u readings)
    assert not math.isnan(s["cases"][0]["dist"]["aggregate_s"])


@pytest.mark.slow
def test_sensitivity_approaches_subset(tmp_path):
    with pytest.raises(ConfigError, match="selects none"):
        R.exp_sensitivity(R.Config(out=tmp_path, approaches=("DB", "CB")))
    cfg = R.Config(out=tmp_path, sims=1, uavs=2, readings=("baseline",), approaches=("DD",))
    summary, _ = R.exp_sensitivity(cfg)
    (row,) = summary["readings"]
    assert set(row["table2"]["approaches"]) == {"DD"}
    assert "--approaches DD" in R._command_line("sensitivity", {"config": cfg.describe()}, tmp_path)


@pytest.mark.slow
def test_report_header_names_the_code_version_and_the_out_as_given(tmp_path, monkeypatch):
    from importlib.metadata import version

    from atm4d.reproduce.report import build_report

    monkeypatch.chdir(tmp_path)
    for out in (Path("runs/reproduce"), tmp_path / "runs" / "reproduce"):  # relative as given, and absolute
        text = build_report(out, tmp_path / "docs")
        header = text.splitlines()[2]
        assert header.startswith("*Generated by `atm4d reproduce report --out runs/reproduce` "
                                 f"(atm4d {version('atm4d')}")
        assert str(tmp_path) not in text and not re.search(r"\d{4}-\d{2}-\d{2}", header)
        assert "atm4d reproduce toy --out runs/reproduce" in text  # the commands name it so too


def test_report_command_line_round_trips_the_configuration(tmp_path):
    """The report's "How to reproduce" line, parsed back by the CLI, gives the same config."""
    import argparse
    import shlex

    from atm4d.cli import _args_reproduce

    cfg = R.Config(out=tmp_path, sims=12, time_limit_s=20.0, jobs=2,
                   readings=("baseline", "std+until_arrival"), reading_sims={"baseline": 100},
                   fig6_readings={"eta_0.2+std": 5, "baseline": 3}, sets={"vehicle": {"du_max_n": 5.0}})
    line = R._command_line("sensitivity", {"config": cfg.describe()}, tmp_path)
    p = argparse.ArgumentParser()
    _args_reproduce(p)
    back = R.config_from_args(p.parse_args(shlex.split(line)[2:]))
    for name in ("sims", "time_limit_s", "readings", "reading_sims", "fig6_readings", "sets", "jobs"):
        assert getattr(back, name) == getattr(cfg, name), name


@pytest.mark.slow
def test_the_distributed_optimum_is_an_opt_in_approach(tmp_path):
    from atm4d.reproduce.paper import APPROACHES

    assert APPROACHES["DO"][:2] == ("distributed", "optimum")
    assert main(["reproduce", "sensitivity", "--readings", "closed_loop", "--approaches", "DD,DO", "--sims", "2",
                 "--uavs", "3", "--jobs", "1", "--out", str(tmp_path)]) == 0
    (row,) = json.loads((tmp_path / "sensitivity" / "summary.json").read_text())["readings"]
    apps = row["table2"]["approaches"]
    assert set(apps) == {"DD", "DO"} and apps["DO"]["n_sims"] == 2 and "DO-DD" in row["table2"]["paired"]
