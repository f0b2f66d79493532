"""The transport fault injector: spec parsing, seeded determinism, rates, delay ranges, reordering."""

from __future__ import annotations

import math
import statistics
import threading
import time

import pytest

from atm4d.common.errors import ConfigError
from atm4d.common.wire.faults import (
    Delay,
    FaultInjector,
    FaultSpec,
    fault_from_dict,
    parse_fault_spec,
)
from atm4d.common.wire.transport import InMemoryBus


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class Recorder:
    """An inner transport stand-in that records (time, key, payload) of each publish."""

    def __init__(self, clock) -> None:
        self.clock = clock
        self.got: list[tuple[float, str, bytes]] = []
        self.closed = False

    def publish(self, key: str, payload: bytes) -> None:
        self.got.append((self.clock(), key, payload))

    def subscribe(self, *a, **k):  # pragma: no cover - not used here
        raise NotImplementedError

    declare_token = subscribe_liveliness = subscribe

    def close(self) -> None:
        self.closed = True


def run_sequence(spec: str, n: int, seed: int, *, step: float = 0.01, key: str = "atm4d/req/u1",
                 name: str = "u1") -> tuple[list[tuple[float, str, bytes]], FaultInjector, list[float]]:
    """Publish n numbered messages, one every ``step`` s of fake time, then drain everything."""
    clock = FakeClock()
    rec = Recorder(clock)
    inj = FaultInjector(rec, [parse_fault_spec(spec)], seed=seed, name=name, clock=clock, threaded=False)
    sent_at = []
    for i in range(n):
        sent_at.append(clock.t)
        inj.publish(key, i.to_bytes(4, "big"))
        clock.t += step
        inj.pump()
    for _ in range(100_000):
        if not inj.pending():
            break
        clock.t += step
        inj.pump()
    assert inj.pending() == 0
    return rec.got, inj, sent_at


# --------------------------------------------------------------------------- parsing


def test_parse_the_issue_examples() -> None:
    s = parse_fault_spec("atm4d/**:delay=0.5..2.0,drop=0.2,dup=0.1,reorder=0.1")
    assert s == FaultSpec("atm4d/**", Delay("uniform", 0.5, 2.0), 0.2, 0.1, 0.1)
    assert parse_fault_spec("delay=exp:0.5") == FaultSpec(delay=Delay("exp", 0.5))
    assert parse_fault_spec("delay=1.0").delay == Delay("fixed", 1.0)
    assert parse_fault_spec("atm4d/grant/*:drop=1").keyexpr == "atm4d/grant/*"
    assert parse_fault_spec("atm4d/commit:delay=exp:0.25,hold=2").hold_s == 2.0
    for text in ("atm4d/**:delay=0.5..2.0,drop=0.2,dup=0.1,reorder=0.1", "delay=exp:0.5", "x/*:drop=0.3,hold=1"):
        s = parse_fault_spec(text)
        assert parse_fault_spec(s.text()) == s


@pytest.mark.parametrize("bad", [
    "", "atm4d/**:", "atm4d/**:drop", "drop=1.5", "drop=-0.1", "dup=x", "delay=2..1", "delay=exp:", "delay=fast",
    "loss=0.2", "drop=0.1,drop=0.2", "atm4d//x:drop=0.1", "a b:drop=0.1", "delay=1e9", "delay=nan",
])
def test_parse_rejects_bad_specs(bad: str) -> None:
    with pytest.raises(ConfigError):
        parse_fault_spec(bad)


def test_fault_table_from_scenario_dict() -> None:
    assert fault_from_dict({"delay": "0.5..2.0", "drop": 0.2}) == FaultSpec(delay=Delay("uniform", 0.5, 2.0), drop=0.2)
    assert fault_from_dict({"key": "atm4d/plan/*", "delay": 1}).delay == Delay("fixed", 1.0)
    with pytest.raises(ConfigError, match="unknown key"):
        fault_from_dict({"loss": 0.2})
    with pytest.raises(ConfigError, match="probability"):
        fault_from_dict({"drop": True})


def test_scenario_file_fault_table(tmp_path) -> None:
    from atm4d.scenarios.loader import load_scenario

    base = ('[[uav]]\nid = "a"\nstart = [10, 0, 0]\ntarget = [-10, 0, 0]\n')
    p = tmp_path / "f.toml"
    p.write_text(base + '[[fault]]\nkey = "atm4d/**"\ndelay = "exp:0.5"\ndrop = 0.1\n'
                 '[[fault]]\nkey = "atm4d/commit"\ndup = 0.5\n')
    sc = load_scenario(p)
    assert sc.faults == (FaultSpec(delay=Delay("exp", 0.5), drop=0.1), FaultSpec("atm4d/commit", dup=0.5))
    p.write_text(base + '[[fault]]\nkey = "atm4d/**"\nlatency = 1\n')
    with pytest.raises(ConfigError, match="latency"):
        load_scenario(p)
    p.write_text(base)
    assert load_scenario(p).faults == ()


# --------------------------------------------------------------------------- behaviour


def test_same_seed_same_faults_other_seed_other_faults() -> None:
    spec = "atm4d/**:delay=0.05..0.5,drop=0.2,dup=0.2,reorder=0.2"
    a, ia, _ = run_sequence(spec, 400, seed=3)
    b, ib, _ = run_sequence(spec, 400, seed=3)
    c, _, _ = run_sequence(spec, 400, seed=4)
    d, _, _ = run_sequence(spec, 400, seed=3, name="u2")  # another process: another stream
    assert a == b and ia.stats == ib.stats
    assert [p for _, _, p in a] != [p for _, _, p in c]
    assert [p for _, _, p in a] != [p for _, _, p in d]


def test_decisions_per_key_do_not_depend_on_other_traffic() -> None:
    spec = [parse_fault_spec("atm4d/**:drop=0.5,dup=0.3")]
    quiet = FaultInjector(Recorder(FakeClock()), spec, seed=1, threaded=False)
    busy = FaultInjector(Recorder(FakeClock()), spec, seed=1, threaded=False)
    first = [quiet.decide("atm4d/plan/a") for _ in range(50)]
    second = []
    for _ in range(50):
        busy.decide("atm4d/telemetry/b")
        second.append(busy.decide("atm4d/plan/a"))
    assert first == second


def test_drop_and_dup_rates_within_tolerance() -> None:
    n = 20_000
    got, inj, _ = run_sequence("atm4d/**:drop=0.2", n, seed=11, step=0.0)
    assert abs(inj.stats.dropped / n - 0.2) < 0.01 and len(got) == n - inj.stats.dropped
    got, inj, _ = run_sequence("atm4d/**:dup=0.1", n, seed=12, step=0.0)
    assert abs(inj.stats.duplicated / n - 0.1) < 0.01 and len(got) == n + inj.stats.duplicated
    got, inj, _ = run_sequence("atm4d/**:reorder=0.1", n, seed=13, step=0.001)
    assert abs(inj.stats.reordered / n - 0.1) < 0.01 and len(got) == n
    assert sorted(p for _, _, p in got) == [i.to_bytes(4, "big") for i in range(n)]  # nothing lost


def test_delays_within_range_and_distribution() -> None:
    n = 4000
    for spec, lo, hi, mean in (("delay=1.0", 1.0, 1.0, 1.0), ("delay=0.5..2.0", 0.5, 2.0, 1.25),
                               ("delay=exp:0.5", 0.0, 5.0, 0.5)):
        got, inj, sent = run_sequence(spec, n, seed=5, step=0.001)
        assert len(got) == n
        delays = [t - sent[int.from_bytes(p, "big")] for t, _, p in got]
        # delivery happens at the first pump at or after the due time: up to one step late
        assert min(delays) >= lo - 1e-9 and max(delays) <= hi + 0.001 + 1e-9, (spec, min(delays), max(delays))
        assert abs(statistics.fmean(delays) - mean) < 0.05 * max(mean, 0.2), (spec, statistics.fmean(delays))
    got, _, sent = run_sequence("delay=0.5..2.0", n, seed=5, step=0.001)
    delays = [t - sent[int.from_bytes(p, "big")] for t, _, p in got]
    assert sum(d < 0.875 for d in delays) / n == pytest.approx(0.25, abs=0.03)  # uniform, not clustered


def test_reorder_holds_a_message_behind_the_next_one() -> None:
    got, inj, _ = run_sequence("atm4d/**:reorder=0.3,hold=10", 2000, seed=2, step=0.01)
    order = [int.from_bytes(p, "big") for _, _, p in got]
    assert sorted(order) == list(range(2000))
    swaps = sum(1 for a, b in zip(order, order[1:]) if a > b)
    assert swaps > 300 and inj.stats.reordered > 500
    # a held message never waits longer than hold when nothing follows it
    got, inj, sent = run_sequence("atm4d/**:reorder=1,hold=0.25", 1, seed=0, step=0.01)
    assert len(got) == 1 and got[0][0] - sent[0] == pytest.approx(0.25, abs=0.011)


def test_only_matching_keys_are_faulted_and_liveliness_passes() -> None:
    bus = InMemoryBus()
    sink = bus.transport("sink")
    got: list[str] = []
    live: list[tuple[str, bool]] = []
    sink.subscribe("atm4d/**", lambda k, p: got.append(k))
    sink.subscribe_liveliness("atm4d/alive/*", lambda k, a: live.append((k, a)))
    inj = FaultInjector(bus.transport("src"), [parse_fault_spec("atm4d/telemetry/*:drop=1")], seed=0, name="src")
    try:
        for _ in range(20):
            inj.publish("atm4d/telemetry/a", b"t")
            inj.publish("atm4d/req/a", b"r")
        inj.declare_token("atm4d/alive/a")
        assert bus.wait_idle(5)
        assert got == ["atm4d/req/a"] * 20 and live == [("atm4d/alive/a", True)]
        assert inj.stats.dropped == 20 and inj.stats.faulted == 20
    finally:
        inj.close()
        sink.close()


def test_threaded_scheduler_delivers_in_real_time_and_close_discards() -> None:
    bus = InMemoryBus()
    sink = bus.transport("sink")
    stamps: list[float] = []
    ev = threading.Event()
    sink.subscribe("atm4d/**", lambda k, p: (stamps.append(time.monotonic()), ev.set()))
    inj = FaultInjector(bus.transport("src"), [parse_fault_spec("atm4d/**:delay=0.2")], seed=0)
    t0 = time.monotonic()
    inj.publish("atm4d/req/a", b"x")
    assert ev.wait(5)
    assert 0.19 <= stamps[0] - t0 < 1.0
    inj.publish("atm4d/req/a", b"y")  # still pending at close: discarded, counted, never delivered later
    inj.close()
    time.sleep(0.3)
    assert len(stamps) == 1 and inj.stats.discarded == 1
    with pytest.raises(ConnectionError):
        inj.publish("atm4d/req/a", b"z")
    sink.close()


def test_no_specs_is_a_pass_through() -> None:
    clock = FakeClock()
    rec = Recorder(clock)
    inj = FaultInjector(rec, [], threaded=False, clock=clock)
    for i in range(10):
        inj.publish("atm4d/req/a", bytes([i]))
    assert [p for _, _, p in rec.got] == [bytes([i]) for i in range(10)]
    inj.close()
    assert rec.closed
    assert math.isclose(Delay("exp", 0.5).sample(0.999999999), 5.0)  # capped at 10 x the mean
