"""Shared test helpers (imported by the test modules as ``from conftest import ...``) and markers.

Unit tests live in ``tests/``; tests that start processes, open Zenoh sessions or run whole
swarms live in ``tests/system/`` and are all marked ``slow``, as is a unit test that starts a
process or solves SCIP for over a second (:class:`FastTier` checks the first part).
"""

from __future__ import annotations

import signal
import sys
import threading
import time

import numpy as np
import psutil
import pytest

from atm4d.common.choices import PlanChoice
from atm4d.common.params import Params
from atm4d.common.types import SolveResult, SolveStats, SolveStatus, UavRequest
from atm4d.common.wire import protocol as P
from atm4d.common.wire.signing import NmSigner
from atm4d.common.wire.transport import InMemoryBus
from atm4d.nm.core import NmConfig, NmCore
from atm4d.uav_agent.core import AgentCore

# ------------------------------------------------------------------ an in-memory airspace

# The NM's signing key of the in-memory tests (NmCore(signer=SIGNER)) and its public half, which
# every AgentCore needs: agents take signed NM messages only.
SIGNER = NmSigner.generate()
NM_KEY = SIGNER.verifier()

PARAMS = Params().replace(airspace={"edge_m": 40.0})
# Three lanes far enough apart for the late-horizon safety radii (~12 m): fast solves.
REQS = [
    UavRequest("a", (20, -14, -14, 0, 0, 0), (-20, -14, -14)),
    UavRequest("b", (-20, 14, -14, 0, 0, 0), (20, 14, -14)),
    UavRequest("c", (20, 0, 14, 0, 0, 0), (-20, 0, 14)),
]


class Spy:
    """Collects every message on the bus, decoded."""

    def __init__(self, bus: InMemoryBus) -> None:
        self.t = bus.transport("spy")
        self.msgs: list[tuple[str, object]] = []
        self.lock = threading.Lock()
        self.t.subscribe("atm4d/**", self._on)

    def _on(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.msgs.append((key, P.decode(payload)))

    def of(self, cls, uav_id: str | None = None) -> list:
        with self.lock:
            return [m for _, m in self.msgs if isinstance(m, cls) and (uav_id is None or getattr(m, "uav_id", None) == uav_id)]

    def close(self) -> None:
        self.t.close()


def start_agents(bus, reqs, params=PARAMS, **kw) -> tuple[dict, list[threading.Thread]]:
    results: dict = {}
    threads = []
    for i, r in enumerate(reqs):
        t = bus.transport(r.uav_id)
        core = AgentCore(t, r, index=i, seed=7, params=params, **{"nm_key": NM_KEY, **kw})

        def body(core=core, t=t) -> None:
            try:
                results[core.uav_id] = core.run(timeout_s=90)
            finally:
                t.close()

        th = threading.Thread(target=body, daemon=True)
        th.start()
        threads.append(th)
    return results, threads


def run_nm_with_agents(reqs, params, *, bus=None, expect=None, agent_kw=None, **nm_kw):
    """An NM and one agent thread per request on an in-memory bus, run to the end.

    ``agent_kw`` goes to every AgentCore (``params`` in it: the agents' local parameters, else
    the NM's). Returns ``(run, results)``: the NM's RunResult and each agent's AgentResult by id.
    """
    bus = bus or InMemoryBus()
    nm_t = bus.transport("nm")
    nm = NmCore(nm_t, NmConfig(params, expect=len(reqs) if expect is None else expect, **nm_kw), signer=SIGNER)
    try:
        nm.start()
        results, threads = start_agents(bus, reqs, **{"params": params, **(agent_kw or {})})
        for th in threads:
            th.join(120)
        assert nm.wait(10)
        run = nm.result()
    finally:
        nm.stop()
        nm_t.close()
    return run, results


def wait_for(pred, timeout: float = 10.0) -> bool:
    """Poll ``pred`` every 10 ms until it holds or ``timeout`` s pass; its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def same_run(a, b) -> None:
    assert a.order == b.order
    for oa, ob in zip(a.outcomes, b.outcomes):
        assert oa.request.uav_id == ob.request.uav_id and oa.admitted == ob.admitted
        if oa.admitted:
            assert oa.plan.arrival_step == ob.plan.arrival_step
            np.testing.assert_allclose(oa.plan.mean_states, ob.plan.mean_states, atol=1e-6)


class Driver:
    """Drives an NM without its loop thread: deterministic, one message at a time."""

    def __init__(self, expect: int, params: Params = PARAMS, **cfg) -> None:
        self.bus = InMemoryBus()
        self.spy = Spy(self.bus)
        self.nm = NmCore(self.bus.transport("nm"), NmConfig(params, expect=expect, **cfg), signer=SIGNER)
        self.seq = 0

    def send(self, kind: str, uav_id: str, msg) -> None:
        self.nm.handle_data(P.key(kind, uav_id), P.encode(msg))
        self.nm._tick()
        self.bus.wait_idle()

    def raw(self, key: str, payload: bytes) -> None:
        self.nm.handle_data(key, payload)
        self.bus.wait_idle()

    def request(self, req: UavRequest, index: int) -> None:
        self.seq += 1
        self.send("req", req.uav_id, P.Request.from_uav_request(req, self.seq, index=index))

    def submit(self, uav_id: str, turn: int, result: SolveResult, version: int | None = None,
               key_id: str | None = None) -> None:
        self.seq += 1
        v = self.nm.version if version is None else version
        self.send("plan", key_id or uav_id, P.submission_from_result(uav_id, self.seq, turn, v, result))

    def last_grant(self) -> P.Grant:
        return self.spy.of(P.Grant)[-1]

    def rejects(self, uav_id: str) -> list[P.Reject]:
        return self.spy.of(P.Reject, uav_id)


def shifted(result: SolveResult, req: UavRequest, dy: float) -> SolveResult:
    """The same controls flown from a start shifted by dy: a plan right next to the original."""
    from atm4d.common.planning.motion import propagate_means
    from atm4d.common.types import UavPlan

    p = result.plans[0]
    start = np.array(req.start_state)
    means = propagate_means(start, p.controls_n, p.vehicle, PARAMS.planning.dt_s)
    plan = UavPlan(req.uav_id, p.vehicle, req.start_state, req.target_m, p.controls_n, means, p.radii_m,
                   p.arrival_step)
    return SolveResult(SolveStatus.OPTIMAL, plans=(plan,), stats=SolveStats(0.01))


def reading_chain(seed: int, upto: str, reading: str = "sigma_x0.2"):
    """``paper_6_1`` at one of the reproduction's readings: the request ``upto`` and the plans
    committed before it (``fast``, in order), with the reading's parameters."""
    from atm4d.common.planning.planner import plan_distributed
    from atm4d.reproduce.readings import parse_reading
    from atm4d.scenarios.loader import load_scenario
    from atm4d.scenarios.overrides import apply_overrides

    sc = load_scenario("paper_6_1", seed=seed)
    params = apply_overrides(sc.params, parse_reading(reading, sc.params.vehicle))
    committed = []
    for req in sc.requests:
        if req.uav_id == upto:
            return req, committed, params
        res = plan_distributed(req, committed, params, choice=PlanChoice(formulation="fast"))
        if res.plans:
            committed.append(res.plans[0])
    raise AssertionError(upto)


def tiny_model(name: str = "tiny"):
    """A SCIP model (``solver.new_model``) and its two integers: min x + y, 3x + 2y >= 7
    (optimum 3), solved in milliseconds."""
    from atm4d.common.planning import solver

    m = solver.new_model(name)
    x = m.addVar("x", vtype="I", lb=0, ub=10)
    y = m.addVar("y", vtype="I", lb=0, ub=10)
    m.addCons(3 * x + 2 * y >= 7)
    m.setObjective(x + y, "minimize")
    return m, [x, y]


def market_split(name: str = "split", seed: int = 5, n: int = 40, rows: int = 4):
    """A SCIP model (``solver.new_model``) and its binaries: a market-split instance, a few
    equalities over binaries, far beyond a minute of branch and bound."""
    import random

    from pyscipopt import quicksum

    from atm4d.common.planning import solver

    rng = random.Random(seed)
    m = solver.new_model(name)
    xs = [m.addVar(f"x{i}", vtype="B") for i in range(n)]
    for r in range(rows):
        a = [rng.randrange(100) for _ in range(n)]
        m.addCons(quicksum(c * x for c, x in zip(a, xs)) == sum(a) // 2, name=f"split[{r}]")
    m.setObjective(quicksum(xs), "minimize")
    return m, xs


def rounds_time_out(monkeypatch) -> None:
    """Every constraint-generation round of the planner stops on its time limit without a plan
    (the other SCIP solves -- bounds, face probes -- run as built); undone with monkeypatch."""
    from atm4d.common.planning import planner, single, solver

    def limited(real):
        def run(model, groups, *a, **kw):
            if "-lazy-" in model.getProbName():
                return SolveResult.no_plan()
            return real(model, groups, *a, **kw)
        return run

    monkeypatch.setattr(planner, "solve", limited(planner.solve))  # joint rounds
    monkeypatch.setattr(single, "solve", limited(single.solve))  # one UAV's rounds
    monkeypatch.setattr(single, "resume", limited(single.resume))  # a round that goes on, too


# ------------------------------------------------------------------ signals

# A test run started in the background without job control (`cmd &` from a script, some
# service managers) inherits SIGINT ignored: Python then installs no KeyboardInterrupt handler,
# and an ignored signal stays ignored across exec into every child. A test that sends a signal
# sets the disposition it relies on rather than inheriting one: in this process with
# :func:`sigint_raises`, in a child with ``tests/system/proclib.default_signals``.


@pytest.fixture
def sigint_raises():
    """SIGINT raises KeyboardInterrupt in this process during the test (Python's own handler, as
    in a foreground shell), whatever the run inherited; the previous disposition comes back after."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


# ------------------------------------------------------------------ processes

def same_committed(run, ref) -> None:
    assert run.order == ref.order
    assert [o.request.uav_id for o in run.admitted] == [o.request.uav_id for o in ref.admitted]
    for a, b in zip(run.outcomes, ref.outcomes):
        assert a.admitted == b.admitted, a.request.uav_id
        if a.admitted:
            assert a.plan.arrival_step == b.plan.arrival_step
            np.testing.assert_allclose(a.plan.mean_states, b.plan.mean_states, atol=1e-6)
            np.testing.assert_allclose(a.plan.radii_m, b.plan.radii_m, atol=1e-12)
        else:
            assert a.reason.split(":")[0] == b.reason.split(":")[0]


def no_leftovers(pids, marker: str) -> None:
    for pid in pids:
        if psutil.pid_exists(pid):
            try:
                assert psutil.Process(pid).status() == psutil.STATUS_ZOMBIE, f"pid {pid} still running"
            except psutil.NoSuchProcess:
                pass
    for p in psutil.process_iter(["cmdline"]):
        cmd = " ".join(p.info["cmdline"] or [])
        assert marker not in cmd or "pytest" in cmd, f"left running: {p.pid} {cmd[:200]}"




def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Every test under tests/system/ is ``slow`` (it starts processes or Zenoh sessions). The
    xdist groups (``--dist loadgroup``): all of tests/system/ is one, so its timed stops never
    share the cores with another swarm; any other module is one, so its module fixtures run once."""
    for item in items:
        if "system" in item.path.parts:
            item.add_marker(pytest.mark.slow)
            item.add_marker(pytest.mark.xdist_group("system"))
        else:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))


# ------------------------------------------------------------------ the fast tier

class FastTier:
    """``python -m pytest -m "not slow"`` is the fast loop: a test not marked ``slow`` that starts
    a process or opens a Zenoh session fails with the reason, in whichever run it runs."""

    PROCESS_EVENTS = frozenset({"subprocess.Popen", "os.system", "os.fork", "os.posix_spawn"})

    def __init__(self) -> None:
        self.test: str | None = None  # the node id of the running test not marked slow

    def audit(self, event: str, args: tuple) -> None:
        if self.test is not None and event in self.PROCESS_EVENTS:
            raise RuntimeError(f"{self.test} starts a process ({event}): mark it slow")

    def refuse_zenoh(self, *args, **kwargs):
        raise RuntimeError(f"{self.test} opens a Zenoh session: mark it slow")


FAST_TIER = FastTier()
sys.addaudithook(FAST_TIER.audit)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    if item.get_closest_marker("slow") is not None:
        return (yield)
    import zenoh

    FAST_TIER.test = item.nodeid
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(zenoh, "open", FAST_TIER.refuse_zenoh)
        try:
            return (yield)
        finally:
            FAST_TIER.test = None
