"""Transport interface of the NM and the agents, and an in-memory implementation for tests.

A :class:`Transport` moves opaque ``bytes`` between key expressions (Zenoh semantics):

* ``publish(key, payload)`` -- fire and forget;
* ``subscribe(keyexpr, callback)`` -- ``callback(key, payload)`` runs on a delivery thread of
  that subscription: in order within one subscription, concurrently across subscriptions;
* ``declare_token(key)`` / ``subscribe_liveliness(keyexpr, callback, history=True)`` --
  liveliness: ``callback(key, alive)`` with ``alive=True`` when a token appears and ``False``
  when it goes (undeclared, its session closed, or its process died);
* ``close()`` -- undeclares everything; idempotent.

Key expressions use Zenoh's chunk syntax: ``*`` matches one chunk, ``**`` any number of chunks.

The process code (``atm4d.nm.core``, ``atm4d.uav_agent.core``) sees only this interface, so the same state
machines run over :class:`InMemoryTransport` (tests), :class:`atm4d.common.wire.zenoh_transport.ZenohTransport`
and wrappers such as a fault injector (:class:`TransportWrapper` is the base for those).
"""

from __future__ import annotations

import logging
import queue
import threading
from abc import ABC, abstractmethod
from typing import Callable

from atm4d.common.errors import ConfigError

log = logging.getLogger(__name__)

DataCallback = Callable[[str, bytes], None]
LivelinessCallback = Callable[[str, bool], None]


def keyexpr_matches(keyexpr: str, key: str) -> bool:
    """Whether the concrete ``key`` matches ``keyexpr`` (``*`` one chunk, ``**`` zero or more)."""
    pat = keyexpr.split("/")
    parts = key.split("/")

    def match(i: int, j: int) -> bool:
        while i < len(pat):
            if pat[i] == "**":
                if i == len(pat) - 1:
                    return True
                return any(match(i + 1, k) for k in range(j, len(parts) + 1))
            if j >= len(parts) or (pat[i] != "*" and pat[i] != parts[j]):
                return False
            i += 1
            j += 1
        return j == len(parts)

    return match(0, 0)


def check_key(key: str) -> str:
    """A concrete key: non-empty chunks, no wildcards."""
    if not isinstance(key, str) or not key or any(c in ("", "*", "**") for c in key.split("/")) or "$" in key:
        raise ConfigError(f"not a concrete key: {key!r}")
    return key


class Handle(ABC):
    """A declared subscription or token; ``undeclare()`` is idempotent."""

    @abstractmethod
    def undeclare(self) -> None: ...


class Transport(ABC):
    """Publish/subscribe plus liveliness; see the module docstring."""

    @abstractmethod
    def publish(self, key: str, payload: bytes) -> None: ...

    @abstractmethod
    def subscribe(self, keyexpr: str, callback: DataCallback) -> Handle: ...

    @abstractmethod
    def declare_token(self, key: str) -> Handle: ...

    @abstractmethod
    def subscribe_liveliness(self, keyexpr: str, callback: LivelinessCallback, history: bool = True) -> Handle: ...

    @abstractmethod
    def close(self) -> None: ...

    def __enter__(self) -> "Transport":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class TransportWrapper(Transport):
    """Delegates everything to ``inner``; subclass it to intercept traffic (fault injection,
    counting, recording). Override ``publish`` and/or wrap callbacks in ``subscribe``."""

    def __init__(self, inner: Transport) -> None:
        self.inner = inner

    def publish(self, key: str, payload: bytes) -> None:
        self.inner.publish(key, payload)

    def subscribe(self, keyexpr: str, callback: DataCallback) -> Handle:
        return self.inner.subscribe(keyexpr, callback)

    def declare_token(self, key: str) -> Handle:
        return self.inner.declare_token(key)

    def subscribe_liveliness(self, keyexpr: str, callback: LivelinessCallback, history: bool = True) -> Handle:
        return self.inner.subscribe_liveliness(keyexpr, callback, history)

    def close(self) -> None:
        self.inner.close()


# --------------------------------------------------------------------------- in-memory


_STOP = object()


class _Delivery:
    """One subscription's queue and delivery thread (like one Zenoh callback thread)."""

    def __init__(self, name: str, fn: Callable[..., None]) -> None:
        self.fn = fn
        self.q: queue.Queue = queue.Queue()
        self.pending = 0
        self.lock = threading.Lock()
        self.idle = threading.Condition(self.lock)
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.thread.start()

    def put(self, *args: object) -> None:
        with self.lock:
            self.pending += 1
        self.q.put(args)

    def _run(self) -> None:
        while True:
            item = self.q.get()
            if item is _STOP:
                return
            try:
                self.fn(*item)
            except Exception:  # like Zenoh: a failing callback never kills delivery
                log.exception("callback error")
            finally:
                with self.lock:
                    self.pending -= 1
                    if self.pending == 0:
                        self.idle.notify_all()

    def stop(self) -> None:
        self.q.put(_STOP)
        if threading.current_thread() is not self.thread:
            self.thread.join(timeout=5.0)

    def wait_idle(self, timeout: float) -> bool:
        with self.lock:
            return self.idle.wait_for(lambda: self.pending == 0, timeout)


class InMemoryBus:
    """A process-local message bus shared by :class:`InMemoryTransport` instances."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._subs: list[tuple[str, _Delivery, "InMemoryTransport"]] = []
        self._live_subs: list[tuple[str, _Delivery, "InMemoryTransport"]] = []
        self._tokens: dict[str, int] = {}  # key -> count of declared tokens
        self.published: list[tuple[str, bytes]] = []  # every publication, for tests

    def transport(self, name: str = "") -> "InMemoryTransport":
        return InMemoryTransport(self, name)

    # -- used by InMemoryTransport
    def _publish(self, key: str, payload: bytes) -> None:
        with self._lock:
            self.published.append((key, payload))
            targets = [d for kx, d, _ in self._subs if keyexpr_matches(kx, key)]
        for d in targets:
            d.put(key, payload)

    def _token(self, key: str, alive: bool) -> None:
        with self._lock:
            n = self._tokens.get(key, 0)
            if alive:
                self._tokens[key] = n + 1
                changed = n == 0
            else:
                if n <= 0:
                    return
                if n == 1:
                    del self._tokens[key]
                else:
                    self._tokens[key] = n - 1
                changed = n == 1
            targets = [d for kx, d, _ in self._live_subs if keyexpr_matches(kx, key)] if changed else []
        for d in targets:
            d.put(key, alive)

    def _add_sub(self, keyexpr: str, d: _Delivery, owner: "InMemoryTransport", live: bool, history: bool) -> None:
        with self._lock:
            (self._live_subs if live else self._subs).append((keyexpr, d, owner))
            if live and history:
                for k in sorted(self._tokens):
                    if keyexpr_matches(keyexpr, k):
                        d.put(k, True)

    def _remove_sub(self, d: _Delivery) -> None:
        with self._lock:
            self._subs = [s for s in self._subs if s[1] is not d]
            self._live_subs = [s for s in self._live_subs if s[1] is not d]

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Wait until every delivery queue is empty (messages published so far were handled)."""
        with self._lock:
            ds = [d for _, d, _ in self._subs + self._live_subs]
        return all(d.wait_idle(timeout) for d in ds)


class _MemHandle(Handle):
    def __init__(self, undeclare: Callable[[], None]) -> None:
        self._undeclare: Callable[[], None] | None = undeclare

    def undeclare(self) -> None:
        fn, self._undeclare = self._undeclare, None
        if fn is not None:
            fn()


class InMemoryTransport(Transport):
    """One participant on an :class:`InMemoryBus` (think: one Zenoh session)."""

    def __init__(self, bus: InMemoryBus, name: str = "") -> None:
        self.bus = bus
        self.name = name
        self._handles: list[Handle] = []
        self._closed = False
        self._lock = threading.Lock()

    def _check_open(self) -> None:
        if self._closed:
            raise ConfigError(f"transport {self.name!r} is closed")

    def publish(self, key: str, payload: bytes) -> None:
        self._check_open()
        check_key(key)
        if not isinstance(payload, (bytes, bytearray)):
            raise ConfigError("payload must be bytes")
        self.bus._publish(key, bytes(payload))

    def _register(self, h: Handle) -> Handle:
        with self._lock:
            self._handles.append(h)
        return h

    def subscribe(self, keyexpr: str, callback: DataCallback) -> Handle:
        self._check_open()
        d = _Delivery(f"mem-sub[{self.name}]{keyexpr}", callback)
        self.bus._add_sub(keyexpr, d, self, live=False, history=False)

        def undeclare() -> None:
            self.bus._remove_sub(d)
            d.stop()

        return self._register(_MemHandle(undeclare))

    def declare_token(self, key: str) -> Handle:
        self._check_open()
        check_key(key)
        self.bus._token(key, True)
        return self._register(_MemHandle(lambda: self.bus._token(key, False)))

    def subscribe_liveliness(self, keyexpr: str, callback: LivelinessCallback, history: bool = True) -> Handle:
        self._check_open()
        d = _Delivery(f"mem-live[{self.name}]{keyexpr}", callback)
        self.bus._add_sub(keyexpr, d, self, live=True, history=history)

        def undeclare() -> None:
            self.bus._remove_sub(d)
            d.stop()

        return self._register(_MemHandle(undeclare))

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            handles, self._handles = self._handles, []
        for h in reversed(handles):
            h.undeclare()

    @property
    def closed(self) -> bool:
        return self._closed
