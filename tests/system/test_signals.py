"""Stopping the commands that run process trees the way a user, ``timeout``, ``kill`` or a CI
cancel does: SIGTERM and SIGHUP as Ctrl-C (exit 143 / 129, every descendant gone within 3 s, no
result, recording or secret folder left); a launcher killed with SIGKILL (its children gone within
5 s); a command started with SIGINT ignored keeps ignoring it."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from proclib import default_signals, descendants, gone_within, kill_tree, start, still_running, wait_for_descendants

pytestmark = pytest.mark.slow

LIVE = ["--set", "safety.uncertainty=closed_loop", "--set", "safety.scope=dwell", "--set", "safety.dwell_steps=2"]


def _env(tmp: Path) -> dict[str, str]:
    """The command's temporary folders go to ``tmp`` (so the test sees every one it leaves)."""
    tmp.mkdir()
    return dict(os.environ, TMPDIR=str(tmp))


def _stop(tmp_path: Path, argv: list[str], sig: signal.Signals, at_least: int) -> tuple[int, str, list[str]]:
    """Start ``atm4d argv`` in ``tmp_path/run``, signal its launcher once ``at_least`` descendants
    run, and return (exit code, stderr, the descendants still running 3 s after the signal)."""
    run = tmp_path / "run"
    run.mkdir()
    p = start(argv, run, env=_env(tmp_path / "tmp"))
    tree = []
    try:
        tree = wait_for_descendants(p, at_least, 120)
        t0 = time.monotonic()
        p.send_signal(sig)  # the launcher only, as kill, timeout and subprocess.terminate() do
        _, err = p.communicate(timeout=10)
        left = gone_within(tree, 3.0 - (time.monotonic() - t0))
    finally:
        kill_tree(p, tree)
    return p.returncode, err, left


def _nothing_left(tmp_path: Path) -> None:
    assert sorted(os.listdir(tmp_path / "run")) == [], "a result, recording or temporary file was left"
    assert sorted(os.listdir(tmp_path / "tmp")) == [], "the run's temporary folder (its secrets) was left"


@pytest.mark.parametrize("sig, rc", [(signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGINT, 130)])
def test_swarm_stopped_by_a_signal_leaves_nothing(tmp_path, sig, rc):
    # secure mode (the default): the temporary folder holds the run's signing key and passwords
    rc_, err, left = _stop(tmp_path, ["swarm", "toy_6_2", "--out", "p.json", "--record", "r.rrd",
                                      "--summary-json", "s.json"], sig, at_least=5)  # the NM and 4 agents
    assert rc_ == rc, err[-3000:]
    assert not left, left
    said = "interrupted" if sig == signal.SIGINT else f"interrupted ({sig.name})"
    assert "Traceback" not in err and err.strip().splitlines()[-1] == f"atm4d: error: {said}"
    _nothing_left(tmp_path)


@pytest.mark.parametrize("sig, rc, clock", [(signal.SIGTERM, 143, ["--clock", "wall", "--time-scale", "0.25"]),
                                           (signal.SIGHUP, 129, ["--clock", "wall", "--time-scale", "0.25"]),
                                           # and the agents started ahead of their arrival, waiting for it
                                           (signal.SIGTERM, 143, ["--clock", "sim"])], ids=["term", "hup", "sim"])
def test_traffic_stopped_by_a_signal_leaves_nothing(tmp_path, sig, rc, clock):
    # the live NM serves until stopped: before, it and every agent served on after the launcher had gone
    rc_, err, left = _stop(tmp_path, ["traffic", "paper_6_1", *LIVE, "--times", "0,0.5,1,1.5,2,2.5", "--duration",
                                      "60s", *clock, "--out", "p.json",
                                      "--record", "r.rrd", "--summary-json", "s.json"],
                           sig, at_least=3)  # the live NM and 2 agents
    assert rc_ == rc, err[-3000:]
    assert not left, left
    assert "Traceback" not in err
    _nothing_left(tmp_path)


def test_children_of_a_killed_launcher_end_within_5_s(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    p = start(["swarm", "toy_6_2", "--out", "p.json"], run, env=_env(tmp_path / "tmp"))
    tree = []
    try:
        tree = wait_for_descendants(p, 5, 120)
        p.kill()  # no cleanup can run: the children must notice by themselves
        p.communicate(timeout=10)
        left = gone_within(tree, 5.0)
        assert not left, left
    finally:
        kill_tree(p, tree)
    assert not (run / "p.json").exists()
    # no cleanup of the launcher's ran, so its children removed the run's secrets themselves
    folders = list((tmp_path / "tmp").glob("atm4d-swarm-*"))
    assert folders, "the run's temporary folder (its logs) stays"
    secrets = [f for d in folders for f in (d / "secrets", d / "nm_signing.key") if f.exists()]
    assert not secrets, secrets


def test_sigint_ignored_at_the_start_stays_ignored(tmp_path):
    """Unix convention (a background job, nohup): what a command was started ignoring it keeps
    ignoring; SIGTERM still stops it as Ctrl-C would."""
    def ignore_sigint() -> None:
        for s in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(s, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    p = start(["swarm", "toy_6_2", "--out", "p.json"], tmp_path, preexec=ignore_sigint)
    tree = []
    try:
        tree = wait_for_descendants(p, 5, 120)
        os.killpg(p.pid, signal.SIGINT)
        time.sleep(1.5)
        assert p.poll() is None, p.communicate()[1][-3000:]
        assert still_running(descendants(p.pid))  # the run goes on
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=10)
    finally:
        kill_tree(p, tree)
    assert p.returncode == 143, err[-3000:]
    assert not (tmp_path / "p.json").exists()


def test_a_child_whose_launcher_is_gone_exits_even_if_it_ignores_its_stop(tmp_path):
    """The lease: a launcher gone before the child looked (its pid is not the child's parent);
    the child does not end on SIGTERM (an agent in a long solve reads its stop only after it)."""
    import subprocess
    import sys

    code = ("import signal, time\n"
            "from atm4d.common.process.contract import follow_launcher\n"
            "signal.signal(signal.SIGTERM, lambda s, f: print('stop asked', flush=True))\n"
            "follow_launcher()\n"
            "time.sleep(60)\n")
    env = dict(os.environ, ATM4D_LAUNCHER_PID=str(os.getpid() + 10**6))  # not its parent: gone
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=30,
                          preexec_fn=default_signals)
    took = time.monotonic() - t0
    assert proc.returncode == 1 and "stop asked" in proc.stdout, (proc.returncode, proc.stdout, proc.stderr)
    assert took < 5.0, took
