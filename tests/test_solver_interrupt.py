"""Ctrl-C and the SCIP adapter: a SIGINT during or between solves always reaches the program.

Python runs signal handlers only in the main thread and only between lines of Python, and SCIP
counts a Ctrl-C it catches itself only until its next solve; these tests send real signals.
"""

from __future__ import annotations

import os
import random
import signal
import threading
import time

import pytest

from atm4d.common.planning import solver
from atm4d.common.budget import Budget
from conftest import market_split, tiny_model


def _sigint_after(delay_s: float) -> threading.Timer:
    timer = threading.Timer(delay_s, os.kill, args=(os.getpid(), signal.SIGINT))  # as a terminal does
    timer.daemon = True
    timer.start()
    return timer


def test_ctrl_c_stops_a_long_solve_in_the_main_thread_at_once(sigint_raises):
    m, xs = market_split("long", seed=1)
    _sigint_after(0.5)
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        solver.solve(m, [xs], Budget.seconds(60))
    took = time.monotonic() - t0
    assert 0.4 < took < 1.5, took  # the interrupt, not the 60 s limit, ended it


def test_ctrl_c_between_or_inside_short_solves_is_never_lost(sigint_raises):
    """The failure this guards against: SCIP's own handler took a Ctrl-C just before a short
    solve ended, the solve returned ``optimal``, and the next solve reset SCIP's count, so the
    program planned on (a flaky ``plan --mode centralized`` Ctrl-C test, 2 runs in 4)."""
    rng = random.Random(7)
    for trial in range(25):
        _sigint_after(rng.uniform(0.02, 0.15))
        t0 = time.monotonic()
        with pytest.raises(KeyboardInterrupt):
            while time.monotonic() - t0 < 3.0:
                m, xs = tiny_model(f"t{trial}")
                assert solver.solve(m, [xs], Budget.seconds(5)).objective == pytest.approx(3.0)
        assert time.monotonic() - t0 < 1.0, trial


def test_scip_never_catches_ctrl_c_itself():
    m, xs = tiny_model("main")
    solver.solve(m, [xs], Budget.seconds(5))
    assert m.getParam("misc/catchctrlc") is False  # the main thread waits interruptibly instead
    seen = {}

    def in_thread():
        m2, xs2 = tiny_model("thread")
        solver.solve(m2, [xs2], Budget.seconds(5))
        seen["thread"] = m2.getParam("misc/catchctrlc")

    th = threading.Thread(target=in_thread)
    th.start()
    th.join()
    assert seen == {"thread": False}


MANY_THREADS = """
import sys, threading
from pyscipopt import quicksum
from atm4d.common.planning import solver
from atm4d.common.budget import Budget

def one():  # a quadratic constraint: SCIP's NLP heuristics evaluate it with CppAD
    m = solver.new_model("q")
    xs = [m.addVar(f"x{i}", vtype="I" if i % 2 else "C", lb=-5, ub=5) for i in range(6)]
    m.addCons(quicksum(x * x for x in xs) <= 20)
    m.addCons(xs[0] * xs[1] + xs[2] * xs[3] >= 3)
    m.setObjective(quicksum((i + 1) * x for i, x in enumerate(xs)), "minimize")
    assert solver.solve(m, [xs], Budget.seconds(5)).has_plan

for _ in range(int(sys.argv[1])):
    th = threading.Thread(target=one)
    th.start()
    th.join()
print("ok")
"""


@pytest.mark.slow
def test_solves_asked_for_from_many_threads_do_not_crash_scip(tmp_path):
    """More than about 64 threads that have run a SCIP solve with a quadratic constraint crash
    the process in CppAD (one new thread per agent turn or NM batch would crash a long run);
    every solve runs on the one solve thread, whoever asks for it."""
    import subprocess
    import sys

    script = tmp_path / "many.py"
    script.write_text(MANY_THREADS)
    proc = subprocess.run([sys.executable, str(script), "100"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", (proc.returncode, proc.stderr[-2000:])


def test_a_solve_error_on_the_solve_thread_is_reported_not_lost():
    m, xs = tiny_model("err")

    def broken_start(model):
        raise RuntimeError("no")

    raw = solver.solve(m, [xs], Budget.seconds(5), warm_start=broken_start)
    assert raw.status.name == "ERROR" and "no" in raw.message


def test_a_stage_that_refuses_the_interrupt_does_not_replace_the_ctrl_c(sigint_raises):
    """SCIP refuses ``interruptSolve`` in its INITSOLVE stage; raised in the wait's handler, that
    error replaced the KeyboardInterrupt and the solve came back as a solver error (1 run in 10
    of the test above). The interrupt is asked again until the solve ends."""
    from atm4d.common.planning import solve_thread

    class Starting:  # a model whose solve refuses the first two interrupts
        def __init__(self):
            self.asked, self.stop = 0, threading.Event()

        def optimizeNogil(self):
            self.stop.wait(10.0)

        def interruptSolve(self):
            self.asked += 1
            if self.asked <= 2:
                raise Exception("SCIP: method cannot be called at this time in solution process!")
            self.stop.set()

    m = Starting()
    _sigint_after(0.1)
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        solve_thread.run_solve(m)
    assert m.asked == 3 and time.monotonic() - t0 < 1.0


@pytest.mark.slow
def test_the_ctrl_c_tests_pass_in_a_run_that_inherits_sigint_ignored():
    """A job started in the background without job control (``cmd &`` from a script, nohup)
    inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler; the Ctrl-C
    tests set the disposition they rely on, so they pass in such a run too."""
    import subprocess
    import sys
    from pathlib import Path

    def sigint_ignored() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    root = Path(__file__).resolve().parents[1]
    probe = subprocess.run([sys.executable, "-c", "import signal; print(signal.getsignal(signal.SIGINT))"],
                           capture_output=True, text=True, timeout=60, preexec_fn=sigint_ignored)
    assert probe.stdout.strip() == str(signal.SIG_IGN)  # the child really starts with SIGINT ignored
    tests = [f"tests/{Path(__file__).name}::{t.__name__}" for t in (
        test_ctrl_c_between_or_inside_short_solves_is_never_lost,
        test_a_stage_that_refuses_the_interrupt_does_not_replace_the_ctrl_c)]
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "0", *tests],
                          capture_output=True, text=True, timeout=300, cwd=root, preexec_fn=sigint_ignored)
    assert proc.returncode == 0 and "2 passed" in proc.stdout, proc.stdout[-3000:]
