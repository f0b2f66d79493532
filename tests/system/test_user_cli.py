"""What a new user hits, checked on the real command line: bad output paths refused
before any work, Ctrl-C, bad scenarios, help texts, pictures and the live viewer."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from proclib import default_signals

pytestmark = pytest.mark.slow

ATM4D = [sys.executable, "-m", "atm4d"]
SAME_START = """name = "same_start"
seed = 0
[airspace]
edge_m = 40.0
[planning]
horizon_steps = 20
[[uav]]
id = "alpha"
start = [20.0, 0.0, 0.0]
target = [-20.0, 0.0, 0.0]
[[uav]]
id = "bravo"
start = [20.0, 0.5, 0.0]
target = [20.0, 0.0, 0.0]
"""


def atm4d(*argv: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*ATM4D, *argv], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def assert_refused(proc: subprocess.CompletedProcess, fragment: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and fragment in lines[0], proc.stderr


@pytest.fixture(scope="module")
def plans_json(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("plans")
    proc = atm4d("plan", "two_uav_demo", "--out", "plans.json", cwd=d)
    assert proc.returncode == 0, proc.stderr
    return d / "plans.json"


# ------------------------------------------------------------------ item 2: output paths


@pytest.mark.parametrize("argv", [
    ["plan", "two_uav_demo", "--out", "{missing}/p.json"],
    ["plan", "two_uav_demo", "--png", "{missing}/p.png"],
    ["swarm", "two_uav_demo", "--out", "{missing}/p.json"],
    ["swarm", "two_uav_demo", "--record", "{missing}/r.rrd"],
    ["swarm", "two_uav_demo", "--summary-json", "{missing}/s.json"],
    ["swarm", "two_uav_demo", "--workdir", "{missing}/wd"],
    ["swarm", "two_uav_demo", "--png", "{missing}/p.png"],
    ["montecarlo", "{plans}", "--runs", "10", "--out-png", "{missing}/x.png"],
    ["show", "{plans}", "--png", "{missing}/x.png"],
    ["faults", "--rows", "none", "--json", "{missing}/f.json"],
    ["reproduce", "report", "--docs", "{missing}/docs"],
    ["reproduce", "toy", "--out", "{missing}/runs"],
    ["nm", "--scenario", "two_uav_demo", "--expect", "2", "--out", "{missing}/p.json"],
    ["agent", "--scenario", "two_uav_demo", "--uav", "alpha", "--records", "{missing}/r.jsonl"],
])
def test_bad_output_path_refused_before_any_work(tmp_path, plans_json, argv):
    missing = tmp_path / "no" / "such"
    argv = [a.format(missing=missing, plans=plans_json) for a in argv]
    t0 = time.monotonic()
    proc = atm4d(*argv, cwd=tmp_path, timeout=60)
    assert_refused(proc, "does not exist")
    assert time.monotonic() - t0 < 15  # refused before planning or starting any process
    assert not (tmp_path / "no").exists()  # no folder created
    assert "wrote" not in proc.stdout


@pytest.mark.parametrize("argv,fragment", [
    (["--linger", "-1"], "--linger must be a finite number >= 0 s"),
    (["--lease-ms", "0"], "--lease-ms must be an int in [1, 3600000], got 0"),
    (["--crash-after-journal", "0"], "--crash-after-journal takes a commit version >= 1"),
])
def test_nm_refuses_bad_flags_before_serving(tmp_path, argv, fragment):
    """Before, each of these started the NM and served (until the test's own timeout)."""
    proc = atm4d("nm", "--scenario", "two_uav_demo", "--expect", "2", *argv, cwd=tmp_path, timeout=60)
    assert_refused(proc, fragment)


def test_output_path_that_is_a_folder_refused(tmp_path):
    assert_refused(atm4d("plan", "two_uav_demo", "--out", str(tmp_path), cwd=tmp_path), "is a folder")


# ------------------------------------------------------------------ item 3: Ctrl-C


def _interrupt(argv: list[str], cwd: Path, after_s: float) -> tuple[int, float, str]:
    """Start ``atm4d argv`` in its own process group, send SIGINT to the group (as a terminal's
    Ctrl-C does) after ``after_s``, and return (exit code, seconds until it exited, stderr)."""
    p = subprocess.Popen([*ATM4D, *argv], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True, preexec_fn=default_signals)
    time.sleep(after_s)
    assert p.poll() is None, "finished before the interrupt: " + p.communicate()[1]
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)
    try:
        _, err = p.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        _, err = p.communicate()
        pytest.fail("did not stop within 20 s of SIGINT")
    return p.returncode, time.monotonic() - t0, err


def test_ctrl_c_stops_plan_mid_solve(tmp_path):
    # toy_6_2 with the icosahedron solves its later UAVs for far longer than the 3 s before the
    # interrupt: it lands in a solve
    rc, took, err = _interrupt(["plan", "toy_6_2", "--polyhedron", "icosahedron", "--out", "p.json"], tmp_path, 3.0)
    assert rc == 130 and took < 2.0, (rc, took, err)
    assert not (tmp_path / "p.json").exists() and not list(tmp_path.iterdir())
    assert "Traceback" not in err


def test_ctrl_c_stops_centralized_plan(tmp_path):
    rc, took, err = _interrupt(["plan", "toy_6_2", "--mode", "centralized", "--out", "p.json"], tmp_path, 4.0)
    assert rc == 130 and took < 2.0, (rc, took, err)
    assert not (tmp_path / "p.json").exists()


def test_ctrl_c_stops_reproduce(tmp_path):
    rc, took, err = _interrupt(["reproduce", "table2", "--sims", "4", "--jobs", "2", "--out", "runs"], tmp_path, 6.0)
    assert rc == 130 and took < 2.0, (rc, took, err)
    assert not (tmp_path / "runs" / "table2" / "summary.json").exists()
    assert "Traceback" not in err


def test_ctrl_c_stops_swarm_without_a_result_file(tmp_path):
    rc, took, err = _interrupt(["swarm", "toy_6_2", "--out", "p.json", "--summary-json", "s.json"], tmp_path, 5.0)
    assert rc == 130 and took < 10.0, (rc, took, err)  # every process is stopped (SIGTERM, then SIGKILL) first
    assert not (tmp_path / "p.json").exists() and not (tmp_path / "s.json").exists()


def test_serve_web_on_a_busy_port_is_refused(tmp_path, plans_json):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        proc = atm4d("show", str(plans_json), "--serve-web", str(s.getsockname()[1]), cwd=tmp_path)
    assert_refused(proc, "is not free")


def test_ctrl_c_stops_montecarlo_and_faults(tmp_path, plans_json):
    rc, took, err = _interrupt(["montecarlo", str(plans_json), "--runs", "20000000", "--out-png", "h.png"],
                               tmp_path, 3.0)
    assert rc == 130 and took < 2.0 and not (tmp_path / "h.png").exists(), (rc, took, err)
    rc, took, err = _interrupt(["faults", "--rows", "none,delay", "--json", "f.json"], tmp_path, 5.0)
    assert rc == 130 and took < 2.0 and not (tmp_path / "f.json").exists(), (rc, took, err)
    assert "Traceback" not in err


# ------------------------------------------------------------------ item 10: same start


def test_same_start_refused_when_the_scenario_loads(tmp_path):
    (tmp_path / "same.toml").write_text(SAME_START)
    proc = atm4d("plan", "same.toml", "--out", "p.json", cwd=tmp_path)
    assert_refused(proc, "within d_min")
    assert "'alpha' and 'bravo'" in proc.stderr
    assert not (tmp_path / "p.json").exists()
    assert_refused(atm4d("swarm", "same.toml", cwd=tmp_path), "within d_min")


# ------------------------------------------------------------------ items 1, 5, 6: what the summaries say


def _row(stdout: str, uav: str) -> list[str]:
    return next(line.split() for line in stdout.splitlines() if line.startswith(uav + " "))


def test_swarm_rejections_say_why_and_are_counted(tmp_path):
    proc = atm4d("swarm", "paper_6_1", "--seed", "3", "--no-fly", "--out", "p.json", cwd=tmp_path, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "rejected (target_blocked)" in proc.stdout
    assert "lies inside uav" in proc.stdout and "committed safety dodecahedron from step" in proc.stdout
    assert "5 rejected: target_blocked 4, no_gap 1" in proc.stdout
    assert "--set vehicle.noise_reading=std" in proc.stdout  # what to do about it
    import json

    uavs = json.loads((tmp_path / "p.json").read_text())["uavs"]
    assert sorted(u.get("reason_code", "") for u in uavs if u["status"] == "rejected") == \
        ["no_gap"] + ["target_blocked"] * 4


def test_long_solve_shows_a_live_line_and_its_final_status(tmp_path):
    proc = atm4d("plan", "toy_6_2", "--mode", "centralized", "--time-limit", "4", "--out", "p.json", cwd=tmp_path,
                 timeout=300)
    assert proc.returncode == 0, proc.stderr
    live = [line for line in proc.stderr.splitlines() if "joint solve of 4 UAVs: " in line and "SCIP model" in line]
    assert live, proc.stderr  # a line while the 4 s joint solve runs
    assert "solver: " in proc.stdout and "solver" in proc.stdout.splitlines()[0]
    import json

    uavs = json.loads((tmp_path / "p.json").read_text())["uavs"]
    assert all(u["solve_status"] in ("optimal", "time_limit") for u in uavs if u["status"] == "admitted")
    unproven = [u for u in uavs if u["status"] == "admitted" and u.get("solve_status") != "optimal"]
    if unproven:  # stopped at the limit with a plan: the summary must say it is not proven optimal
        assert "NOT proven optimal" in proc.stdout and all(u["solve_gap"] > 0 for u in unproven)


def test_swarm_centralized_shows_the_nms_solve_share(tmp_path):
    proc = atm4d("swarm", "two_uav_demo", "--mode", "centralized", "--no-fly", cwd=tmp_path, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for uav in ("alpha", "bravo"):
        assert float(_row(proc.stdout, uav)[-2]) > 0.0  # solve_s: the share of the NM's joint solve
    assert "NM: joint solves" in proc.stdout


def test_swarm_timeout_still_reports_what_the_nm_committed(tmp_path):
    # toy_6_2 with the icosahedron commits its first UAVs quickly and solves uav4 for far longer
    # than 8 s: the timeout falls after some commits
    proc = atm4d("swarm", "toy_6_2", "--polyhedron", "icosahedron", "--timeout", "8", "--out", "p.json",
                 cwd=tmp_path, timeout=120)
    assert proc.returncode == 1
    assert "the NM wrote no plan file" not in proc.stdout
    assert _row(proc.stdout, "uav1")[4] == "admitted"
    assert _row(proc.stdout, "uav4")[4] == "undecided"
    assert "undecided: " in proc.stdout and "PROBLEM: timeout" in proc.stdout
    from atm4d.common.outputs.planfile import read_plan_file

    run = read_plan_file(tmp_path / "p.json")
    assert "uav1" in {o.request.uav_id for o in run.admitted}


# ------------------------------------------------------------------ item 4: pictures and the live viewer

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_plan_and_show_draw_a_png(tmp_path, plans_json):
    proc = atm4d("plan", "two_uav_demo", "--png", "p.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "p.png").read_bytes()[:8] == PNG_MAGIC
    proc = atm4d("show", str(plans_json), "--png", "s.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "admitted 2/2" in proc.stdout and (tmp_path / "s.png").read_bytes()[:8] == PNG_MAGIC


def test_swarm_draws_a_png(tmp_path):
    proc = atm4d("swarm", "two_uav_demo", "--no-fly", "-q", "--png", "w.png", cwd=tmp_path, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (tmp_path / "w.png").read_bytes()[:8] == PNG_MAGIC


def _get(url: str) -> tuple[int, dict, bytes]:
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), b""


@pytest.mark.parametrize("argv", [["show", "{plans}"], ["plan", "two_uav_demo"]])
def test_serve_web_answers_on_loopback(tmp_path, plans_json, argv):
    import re
    import socket

    argv = [a.format(plans=plans_json) for a in argv]
    p = subprocess.Popen([*ATM4D, *argv, "--serve-web"], cwd=tmp_path, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=default_signals)
    try:
        url = None
        t0 = time.monotonic()
        while url is None and time.monotonic() - t0 < 90:
            line = p.stderr.readline()
            assert line, "exited before serving: " + p.communicate()[1]
            m = re.search(r"serving the recording at (\S+); Ctrl-C to stop", line)
            url = m.group(1) if m else None
        assert url is not None
        m = re.fullmatch(r"http://127\.0\.0\.1:(\d+)/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A(\d+)%2Fproxy", url)
        assert m, url  # loopback only
        web, grpc = int(m.group(1)), int(m.group(2))
        status, _, body = _get(f"http://127.0.0.1:{web}/")
        assert status == 200 and b"Rerun" in body  # the web viewer's page
        status, headers, _ = _get(f"http://127.0.0.1:{grpc}/proxy")
        # the recording's gRPC(-web) server answers (a plain GET is not a gRPC call: 4xx, CORS headers)
        assert 400 <= status < 500 and "access-control-allow-credentials" in {k.lower() for k in headers}
        for port in (web, grpc):  # not on any other interface
            with socket.socket() as s:
                s.settimeout(1)
                other = socket.gethostbyname(socket.gethostname())
                if other.startswith("127."):
                    continue
                assert s.connect_ex((other, port)) != 0
        t1 = time.monotonic()
        os.killpg(p.pid, signal.SIGINT)
        p.wait(10)
        took = time.monotonic() - t1
        assert p.returncode == 0 and took < 2.0, (p.returncode, took, p.stderr.read())  # complete: no error
        time.sleep(0.5)
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", web)) != 0  # the viewer went with it
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


# ------------------------------------------------------------------ item 7: where commands write


def _tree(root: Path) -> dict[str, float]:
    return {str(p): p.stat().st_mtime for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts}


def test_commands_write_only_where_told_or_into_the_current_directory(tmp_path):
    import importlib

    pkgs = [Path(importlib.import_module(m).__file__).resolve().parent
            for m in ("atm4d", "atm4d.common", "atm4d.nm", "atm4d.uav_agent", "atm4d.scenarios")]
    # and the folder beside the packages, where `reproduce report` once wrote docs/ (site-packages)
    roots = pkgs + [d / "docs" for d in {p.parent for p in pkgs} if (d / "docs").is_dir()]
    before = {str(r): _tree(r) for r in roots}
    (tmp_path / "runs").mkdir()
    assert atm4d("plan", "two_uav_demo", "--out", "p.json", "--png", "p.png", cwd=tmp_path).returncode == 0
    assert atm4d("reproduce", "report", "--out", "runs", cwd=tmp_path).returncode == 0
    assert atm4d("show", "p.json", "--png", "s.png", cwd=tmp_path).returncode == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["docs", "p.json", "p.png", "runs", "s.png"]
    assert (tmp_path / "docs" / "reproduction.md").is_file()
    assert {str(r): _tree(r) for r in roots} == before  # nothing written into the installed package


def test_a_script_run_from_the_repository_root_imports_the_installed_package(tmp_path: Path):
    """The root is first on a script's import path there; the package it imports must be the
    installed one, with its mapped folders (``atm4d.common``), not a root folder of the same name."""
    root = Path(__file__).resolve().parents[2]
    script = root / f".script_{os.getpid()}.py"
    script.write_text("import atm4d.common.choices, atm4d.cli\nprint(atm4d.common.choices.PlanChoice())\n")
    try:
        proc = subprocess.run([sys.executable, str(script)], cwd=root, capture_output=True, text=True,
                              timeout=120, preexec_fn=default_signals)
    finally:
        script.unlink()
    assert proc.returncode == 0, proc.stderr
    assert "PlanChoice(" in proc.stdout


PADS_SCENARIO = """name = "pads"
seed = 0
[airspace]
edge_m = 40.0
[safety]
uncertainty = "closed_loop"
scope = "dwell"
dwell_steps = 2
[[vertiport]]
id = "V1"
position_m = [-15.0, 0.0, 0.0]
[[vertiport]]
id = "V2"
position_m = [15.0, 0.0, 0.0]
turnaround_steps = 8
[[uav]]
id = "a"
from = "V1"
to = "V2"
[[uav]]
id = "b"
from = "V2"
target = [15.0, 15.0, 10.0]
earliest_step = 5
"""


def test_swarm_nm_books_the_scenarios_vertiports(tmp_path):
    """b waits on V2 from step 5 while a lands on it: the NM process (given the scenario's
    vertiports by the launcher) refuses b's plan naming the pad, and the plan file records them."""
    (tmp_path / "pads.toml").write_text(PADS_SCENARIO)
    proc = atm4d("swarm", "pads.toml", "--no-fly", "--out", "p.json", cwd=tmp_path, timeout=180)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    import json

    data = json.loads((tmp_path / "p.json").read_text())
    assert [v["id"] for v in data["airspace"]["vertiports"]] == ["V1", "V2"]
    by_id = {u["id"]: u for u in data["uavs"]}
    assert by_id["a"]["status"] == "admitted" and by_id["b"]["status"] == "rejected"
    assert by_id["b"]["reason_code"] == "pad_full" and "vertiport V2 is full" in by_id["b"]["reason"]
    check = atm4d("validate", "p.json", cwd=tmp_path)
    assert check.returncode == 0 and "0 violations" in check.stdout, check.stdout
