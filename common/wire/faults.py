"""Seeded fault injection in the transport layer: delay, loss, duplication and reordering.

Linux ``tc netem`` is not available, so faults are injected where every message of the NM and
the agents goes through: :class:`FaultInjector` wraps any :class:`~atm4d.common.wire.transport.Transport`
(the Zenoh binding in the processes, the in-memory bus in tests) and applies the first matching
:class:`FaultSpec` to each *published* message. Every process (NM and agents) wraps its own
transport with the same specs, so every message between them meets its faults exactly once, on
the sending side. Liveliness tokens are not faulted (they are Zenoh's own session state).

Spec syntax (``--fault``, repeatable; the first spec whose key expression matches applies)::

    [KEYEXPR:]OPTION=VALUE[,OPTION=VALUE...]

    atm4d/**:delay=0.5..2.0,drop=0.2,dup=0.1,reorder=0.1
    atm4d/commit:drop=1            # every commit broadcast lost
    delay=exp:0.5                  # KEYEXPR defaults to atm4d/**
    atm4d/grant/*:delay=1.0

Options:

``delay``
    ``X`` fixed seconds, ``A..B`` uniform in [A, B], ``exp:M`` exponential with mean M (capped at
    10 M, so no wait is unbounded). Each copy of a message gets its own draw, so a spread of
    delays also reorders messages. A trailing ``steps`` (``delay=1..3steps``) counts the delay in
    steps of the simulated clock: only for the live airspace on ``--clock sim`` (below).
``drop``
    probability that a message is lost.
``dup``
    probability that a message is sent twice (the copy gets its own delay).
``reorder``
    probability that a message is held back and sent right *after* the next message on the same
    key (or after ``hold`` seconds if none comes).
``hold``
    the longest a reordered message is held (default 0.5 s).

Determinism: each (spec, key) pair has its own ``random.Random`` stream seeded from
``(seed, name, spec index, key)`` (``name`` is the process: ``nm`` or the UAV id), and every
message draws the same five numbers from it, so the decisions for the n-th message on a key
depend only on the seed, the process and n -- not on timing or on traffic on other keys.

On the simulated clock (``atm4d traffic --clock sim``, ``atm4d nm --live --clock sim``) faults
are in simulated time and reproducible: the NM applies them (:class:`SimFaults`) to what it
receives from the agents (requests, submissions, telemetry), and no process applies the wall
clock's. A delay holds a message for whole steps of the airspace clock: ``steps`` as given,
seconds read as simulated seconds and rounded up to steps (``delay=0.5..2.0`` on 1 s steps: 1 or
2 steps). Every decision is drawn from a hash of (seed, spec, key, the message's identity, its
copy number) -- a request's identity is its UAV, a submission's its UAV and turn, a sample's its
UAV, step and state -- never from a stream consumed in the order messages happen to arrive. A
dropped copy is lost; its sender sends it again (the protocol's retransmissions), and since the
step waits for it that costs wall time, not a decision. ``dup`` and ``reorder`` change nothing a
step decides (the NM takes one copy; the steps order the rest) and are not drawn.

In a scenario file::

    [[fault]]
    key = "atm4d/**"        # default
    delay = "0.5..2.0"      # or a number, or "exp:0.5"
    drop = 0.2
    dup = 0.1
    reorder = 0.1
    hold_s = 0.5
"""

from __future__ import annotations

import heapq
import logging
import math
import random
import re
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

from atm4d.common.errors import ConfigError
from atm4d.common.wire.transport import Transport, TransportWrapper, keyexpr_matches

log = logging.getLogger("atm4d.faults")

DEFAULT_KEYEXPR = "atm4d/**"
DEFAULT_HOLD_S = 0.5
MAX_DELAY_S = 3600.0
EXP_CAP = 10.0  # exponential delays are capped at EXP_CAP x the mean
_CHUNK = re.compile(r"^(\*\*|\*|[A-Za-z0-9_.\-$]+)$")
_NUM = r"[0-9]+(?:\.[0-9]*)?(?:[eE][+-]?[0-9]+)?"


def _prob(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or not 0.0 <= x <= 1.0:
        raise ConfigError(f"{what} must be a probability in [0, 1], got {x!r}")
    return float(x)


def _secs(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or not 0.0 <= x <= MAX_DELAY_S:
        raise ConfigError(f"{what} must be a number of seconds in [0, {MAX_DELAY_S:g}], got {x!r}")
    return float(x)


def check_keyexpr(keyexpr: str) -> str:
    """A key expression with non-empty chunks (``*`` and ``**`` allowed)."""
    if not isinstance(keyexpr, str) or not keyexpr or not all(_CHUNK.match(c) for c in keyexpr.split("/")):
        raise ConfigError(f"not a key expression: {keyexpr!r} (chunks of [A-Za-z0-9_.-], '*' or '**')")
    return keyexpr


@dataclass(frozen=True)
class Delay:
    """``none``, ``fixed`` (a), ``uniform`` (a..b) or ``exp`` (mean a, capped at 10 a), in
    seconds, or (``steps``) in steps of the simulated clock."""

    kind: str = "none"
    a: float = 0.0
    b: float = 0.0
    steps: bool = False

    def __post_init__(self) -> None:
        if self.kind not in ("none", "fixed", "uniform", "exp"):
            raise ConfigError(f"delay kind must be none, fixed, uniform or exp, got {self.kind!r}")
        _secs(self.a, "delay")
        _secs(self.b, "delay")
        if self.kind == "uniform" and self.b < self.a:
            raise ConfigError(f"delay range {self.a:g}..{self.b:g} is empty")

    @property
    def active(self) -> bool:
        return self.kind != "none" and (self.a > 0 or self.b > 0)

    def sample(self, u: float) -> float:
        """The delay for a uniform draw ``u`` in [0, 1)."""
        if self.kind == "fixed":
            return self.a
        if self.kind == "uniform":
            return self.a + (self.b - self.a) * u
        if self.kind == "exp":
            return min(-self.a * math.log1p(-u), EXP_CAP * self.a)
        return 0.0

    def text(self) -> str:
        unit = "steps" if self.steps else ""
        if self.kind == "fixed":
            return f"{self.a:g}{unit}"
        if self.kind == "uniform":
            return f"{self.a:g}..{self.b:g}{unit}"
        if self.kind == "exp":
            return f"exp:{self.a:g}{unit}"
        return "0"

    def sample_steps(self, u: float, dt_s: float) -> int:
        """The delay in whole steps of the simulated clock for a draw ``u`` (seconds are simulated
        seconds, rounded up to steps)."""
        d = self.sample(u)
        return int(math.ceil(d - 1e-9)) if self.steps else int(math.ceil(d / dt_s - 1e-9))

    @classmethod
    def parse(cls, value: Any, what: str = "delay") -> "Delay":
        """``1.0`` / ``"1.0"`` fixed, ``"0.5..2.0"`` uniform, ``"exp:0.5"`` exponential."""
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            v = _secs(value, what)
            return cls("fixed", v) if v > 0 else cls()
        if not isinstance(value, str):
            raise ConfigError(f"{what} must be a number or a string like 0.5..2.0 or exp:0.5, got {value!r}")
        s = value.strip()
        if s.endswith("steps"):
            d = cls.parse(s[:-len("steps")].strip(), what)
            return cls(d.kind, d.a, d.b, steps=True) if d.kind != "none" else d
        m = re.fullmatch(rf"({_NUM})\s*\.\.\s*({_NUM})", s)
        if m:
            return cls("uniform", _secs(float(m.group(1)), what), _secs(float(m.group(2)), what))
        m = re.fullmatch(rf"exp:\s*({_NUM})", s)
        if m:
            return cls("exp", _secs(float(m.group(1)), what))
        m = re.fullmatch(_NUM, s)
        if m:
            v = _secs(float(s), what)
            return cls("fixed", v) if v > 0 else cls()
        raise ConfigError(f"{what} {value!r}: expected SECONDS, MIN..MAX or exp:MEAN (a trailing 'steps': in steps "
                          "of the simulated clock)")


@dataclass(frozen=True)
class FaultSpec:
    """Faults for the messages published on keys matching ``keyexpr``."""

    keyexpr: str = DEFAULT_KEYEXPR
    delay: Delay = field(default_factory=Delay)
    drop: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    hold_s: float = DEFAULT_HOLD_S

    def __post_init__(self) -> None:
        check_keyexpr(self.keyexpr)
        if not isinstance(self.delay, Delay):
            raise ConfigError("FaultSpec.delay must be a Delay")
        for name in ("drop", "dup", "reorder"):
            _prob(getattr(self, name), name)
        _secs(self.hold_s, "hold")

    def matches(self, key: str) -> bool:
        return keyexpr_matches(self.keyexpr, key)

    def text(self) -> str:
        """The canonical spec string (``parse_fault_spec(spec.text()) == spec``)."""
        opts = []
        if self.delay.kind != "none":
            opts.append(f"delay={self.delay.text()}")
        for name in ("drop", "dup", "reorder"):
            v = getattr(self, name)
            if v:
                opts.append(f"{name}={v:g}")
        if self.hold_s != DEFAULT_HOLD_S:
            opts.append(f"hold={self.hold_s:g}")
        return f"{self.keyexpr}:{','.join(opts) or 'drop=0'}"

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.keyexpr, "delay": self.delay.text(), "drop": self.drop, "dup": self.dup,
                "reorder": self.reorder, "hold_s": self.hold_s}


def parse_fault_spec(text: str) -> FaultSpec:
    """Parse ``[KEYEXPR:]OPTION=VALUE,...`` (see the module docstring); ConfigError if invalid."""
    if not isinstance(text, str) or not text.strip():
        raise ConfigError("empty fault spec")
    s = text.strip()
    keyexpr = DEFAULT_KEYEXPR
    head, sep, rest = s.partition(":")
    if sep and "=" not in head:
        keyexpr, s = head.strip(), rest
    opts: dict[str, Any] = {}
    for part in s.split(","):
        part = part.strip()
        if not part:
            continue
        name, eq, value = part.partition("=")
        name = name.strip().lower()
        if not eq or not value.strip():
            raise ConfigError(f"fault spec {text!r}: {part!r} is not OPTION=VALUE")
        if name in opts:
            raise ConfigError(f"fault spec {text!r}: {name!r} given twice")
        opts[name] = value.strip()
    if not opts:
        raise ConfigError(f"fault spec {text!r} has no options (delay, drop, dup, reorder, hold)")
    unknown = set(opts) - {"delay", "drop", "dup", "reorder", "hold"}
    if unknown:
        raise ConfigError(f"fault spec {text!r}: unknown option(s) {sorted(unknown)} "
                          "(allowed: delay, drop, dup, reorder, hold)")

    def num(name: str) -> float:
        try:
            return float(opts[name])
        except ValueError:
            raise ConfigError(f"fault spec {text!r}: {name}={opts[name]!r} is not a number") from None

    try:
        return FaultSpec(
            keyexpr=check_keyexpr(keyexpr),
            delay=Delay.parse(opts["delay"]) if "delay" in opts else Delay(),
            drop=_prob(num("drop"), "drop") if "drop" in opts else 0.0,
            dup=_prob(num("dup"), "dup") if "dup" in opts else 0.0,
            reorder=_prob(num("reorder"), "reorder") if "reorder" in opts else 0.0,
            hold_s=_secs(num("hold"), "hold") if "hold" in opts else DEFAULT_HOLD_S,
        )
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if text in msg else f"fault spec {text!r}: {msg}") from None


FAULT_KEYS = frozenset({"key", "delay", "drop", "dup", "reorder", "hold_s"})


def fault_from_dict(d: Mapping[str, Any], where: str = "[[fault]]") -> FaultSpec:
    """A ``[[fault]]`` table of a scenario file; unknown keys raise ConfigError naming them."""
    if not isinstance(d, Mapping):
        raise ConfigError(f"{where} must be a table")
    unknown = set(d) - FAULT_KEYS
    if unknown:
        raise ConfigError(f"unknown key(s) in {where}: {sorted(unknown)} (allowed: {sorted(FAULT_KEYS)})")
    try:
        return FaultSpec(
            keyexpr=check_keyexpr(d.get("key", DEFAULT_KEYEXPR)),
            delay=Delay.parse(d["delay"]) if "delay" in d else Delay(),
            drop=_prob(d.get("drop", 0.0), "drop"),
            dup=_prob(d.get("dup", 0.0), "dup"),
            reorder=_prob(d.get("reorder", 0.0), "reorder"),
            hold_s=_secs(d.get("hold_s", DEFAULT_HOLD_S), "hold_s"),
        )
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def in_steps(specs: Sequence[FaultSpec]) -> bool:
    """Whether any spec counts its delay in steps (the simulated clock's only)."""
    return any(s.delay.steps for s in specs)


def parse_fault_specs(texts: Iterable[str]) -> tuple[FaultSpec, ...]:
    return tuple(parse_fault_spec(t) for t in texts)


# --------------------------------------------------------------------------- the injector


@dataclass
class FaultStats:
    """What the injector did (for summaries and tests)."""

    published: int = 0  # publish() calls
    faulted: int = 0  # of which matched a spec
    dropped: int = 0
    duplicated: int = 0
    delayed: int = 0  # copies sent later than at once
    reordered: int = 0  # messages held back behind the next one
    sent: int = 0  # copies handed to the inner transport
    discarded: int = 0  # copies still pending at close()
    failed: int = 0  # inner publish raised

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Decision:
    """What happens to one published message: dropped, or copies with their delays (and held)."""

    spec: int  # index of the matching spec, -1 if none
    drop: bool = False
    delays: tuple[float, ...] = (0.0,)
    held: bool = False


class _Entry:
    __slots__ = ("due", "order", "key", "payload", "cancelled", "held")

    def __init__(self, due: float, order: int, key: str, payload: bytes, held: bool = False) -> None:
        self.due, self.order, self.key, self.payload, self.held = due, order, key, payload, held
        self.cancelled = False

    def __lt__(self, other: "_Entry") -> bool:
        return (self.due, self.order) < (other.due, other.order)


class FaultInjector(TransportWrapper):
    """Applies :class:`FaultSpec` faults to everything published through it.

    ``clock`` and ``threaded=False`` are for tests: without the scheduler thread, :meth:`pump`
    delivers the messages that are due at the clock's current time.
    """

    def __init__(self, inner: Transport, specs: Sequence[FaultSpec], *, seed: int = 0, name: str = "",
                 clock: Callable[[], float] = time.monotonic, threaded: bool = True) -> None:
        super().__init__(inner)
        self.specs = tuple(specs)
        for s in self.specs:
            if not isinstance(s, FaultSpec):
                raise ConfigError(f"not a FaultSpec: {s!r}")
        if in_steps(self.specs):
            raise ConfigError("a fault delay in steps is the simulated clock's (--clock sim), not the wall clock's")
        self.seed = int(seed)
        self.name = str(name)
        self.clock = clock
        self.stats = FaultStats()
        self._rngs: dict[tuple[int, str], random.Random] = {}
        self._heap: list[_Entry] = []
        self._held: dict[str, list[_Entry]] = {}
        self._order = 0
        self._cond = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None
        if threaded and self.specs:
            self._thread = threading.Thread(target=self._run, name=f"faults[{self.name}]", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ decisions (pure, seeded)

    def _rng(self, idx: int, key: str) -> random.Random:
        r = self._rngs.get((idx, key))
        if r is None:
            r = self._rngs[(idx, key)] = random.Random(f"atm4d-faults|{self.seed}|{self.name}|{idx}|{key}")
        return r

    def decide(self, key: str) -> Decision:
        """Draw the decision for the next message on ``key`` (advances that key's stream)."""
        for idx, spec in enumerate(self.specs):
            if spec.matches(key):
                break
        else:
            return Decision(-1)
        r = self._rng(idx, key)
        u_drop, u_dup, u_reorder, u_d1, u_d2 = (r.random() for _ in range(5))
        if u_drop < spec.drop:
            return Decision(idx, drop=True, delays=())
        delays = (spec.delay.sample(u_d1),)
        if u_dup < spec.dup:
            delays += (spec.delay.sample(u_d2),)
        return Decision(idx, delays=delays, held=u_reorder < spec.reorder)

    # ------------------------------------------------------------------ publishing

    def publish(self, key: str, payload: bytes) -> None:
        payload = bytes(payload)
        inline: list[bytes] = []
        with self._cond:
            if self._closed:
                raise ConnectionError("fault injector closed")
            self.stats.published += 1
            d = self.decide(key) if self.specs else Decision(-1)
            if d.spec < 0:
                inline.append(payload)  # no spec for this key: straight through
            else:
                self.stats.faulted += 1
                spec = self.specs[d.spec]
                now = self.clock()
                if d.drop:
                    self.stats.dropped += 1
                    log.debug("%s: dropped a message on %s", self.name, key)
                    return
                if len(d.delays) > 1:
                    self.stats.duplicated += 1
                if d.held:  # sent right after the next message on this key, or after hold_s
                    self.stats.reordered += 1
                    for delay in d.delays:
                        self._order += 1
                        e = _Entry(now + delay + spec.hold_s, self._order, key, payload, held=True)
                        self._held.setdefault(key, []).append(e)
                        heapq.heappush(self._heap, e)
                        self.stats.delayed += 1
                else:
                    released = [h for h in self._held.pop(key, []) if not h.cancelled]
                    for h in released:
                        h.cancelled = True
                    if all(x == 0.0 for x in d.delays):
                        inline.extend([payload] * len(d.delays) + [h.payload for h in released])
                    else:
                        last = now
                        for delay in d.delays:
                            self._order += 1
                            heapq.heappush(self._heap, _Entry(now + delay, self._order, key, payload))
                            last = max(last, now + delay)
                            self.stats.delayed += delay > 0
                        for h in released:
                            self._order += 1
                            heapq.heappush(self._heap, _Entry(last, self._order, key, h.payload))
                    self._cond.notify()
        for p in inline:
            self._deliver(key, p)

    def _deliver(self, key: str, payload: bytes) -> None:
        try:
            self.inner.publish(key, payload)
            with self._cond:
                self.stats.sent += 1
        except Exception as exc:
            with self._cond:
                self.stats.failed += 1
            log.debug("%s: delayed publish on %s failed: %s", self.name, key, exc)

    def _pop_due(self, now: float) -> list[_Entry]:
        out = []
        while self._heap and self._heap[0].due <= now:
            e = heapq.heappop(self._heap)
            if e.cancelled:
                continue
            if e.held:
                lst = self._held.get(e.key)
                if lst and e in lst:
                    lst.remove(e)
                    if not lst:
                        del self._held[e.key]
            out.append(e)
        return out

    def pump(self) -> int:
        """Deliver every message due at ``clock()`` (tests with ``threaded=False``); returns the count."""
        with self._cond:
            due = self._pop_due(self.clock())
        for e in due:
            self._deliver(e.key, e.payload)
        return len(due)

    def pending(self) -> int:
        with self._cond:
            return sum(1 for e in self._heap if not e.cancelled)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._closed:
                    while self._heap and self._heap[0].cancelled:
                        heapq.heappop(self._heap)
                    if self._heap and self._heap[0].due <= self.clock():
                        break
                    wait = (self._heap[0].due - self.clock()) if self._heap else 1.0
                    self._cond.wait(max(0.0005, min(wait, 1.0)))
                if self._closed:
                    return
                due = self._pop_due(self.clock())
            for e in due:
                self._deliver(e.key, e.payload)

    def close(self) -> None:
        with self._cond:
            already = self._closed
            self._closed = True
            if not already:
                self.stats.discarded += sum(1 for e in self._heap if not e.cancelled)
            self._heap.clear()
            self._held.clear()
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        if not already:
            if self.stats.faulted:
                log.info("%s: faults %s", self.name, self.stats.as_dict())
            self.inner.close()


# --------------------------------------------------------------------------- the simulated clock's


@dataclass(frozen=True)
class SimDecision:
    """What happens to one copy of a message on the simulated clock: lost, or taken
    ``delay_steps`` steps after the step it arrived in."""

    spec: int  # index of the matching spec, -1 if none
    drop: bool = False
    delay_steps: int = 0


class SimFaults:
    """The faults of ``specs`` in simulated time (see the module docstring): pure, seeded by
    ``seed``; ``dt_s`` turns seconds into steps."""

    def __init__(self, specs: Sequence[FaultSpec], *, seed: int, dt_s: float) -> None:
        self.specs = tuple(specs)
        self.seed = int(seed)
        self.dt_s = float(dt_s)
        self.stats = FaultStats()

    def decide(self, key: str, identity: str, copy: int) -> SimDecision:
        """The decision for copy number ``copy`` (0 first) of the message ``identity`` on ``key``:
        the same in every run. Every copy of a message that is not lost gets the first's delay."""
        for idx, spec in enumerate(self.specs):
            if spec.matches(key):
                break
        else:
            return SimDecision(-1)
        import hashlib

        def u(what: str, n: int) -> float:
            h = hashlib.sha256(f"atm4d-simfaults|{self.seed}|{idx}|{key}|{identity}|{what}|{n}".encode()).digest()
            return int.from_bytes(h[:8], "big") / 2.0 ** 64

        if u("drop", copy) < spec.drop:
            self.stats.dropped += 1
            return SimDecision(idx, drop=True)
        steps = spec.delay.sample_steps(u("delay", 0), self.dt_s) if spec.delay.active else 0
        if steps:
            self.stats.delayed += 1
        return SimDecision(idx, delay_steps=steps)
