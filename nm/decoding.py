"""The NM's decoder: network payloads are decoded on a worker thread of their own, never on the
loop thread that makes the NM's decisions.

The transport callbacks put what the intake let through (``nm/intake.py``) into one bounded
queue, in arrival order: ``("data", key, payload)`` and the liveliness events ``("live", key,
alive)``, which pass through undecoded so that a token's change is never handled before a
message that arrived ahead of it. When the queue is full the event is dropped and counted
(``overload``). The worker decodes each payload with the bounds of the one type its key carries
(:func:`atm4d.common.wire.codec.decode_inbound`, :mod:`atm4d.common.wire.bounds`) and hands the
loop ``("decoded", key, payload, message or ProtocolError)``; the loop then does only the
checks that need its state.
"""

from __future__ import annotations

import queue
import threading
from typing import Callable

from atm4d.common.errors import ProtocolError
from atm4d.common.wire import protocol as P

#: events waiting to be decoded (each payload is capped by its type's bounds before it is queued)
MAX_PENDING = 1024
_STOP = ("stop",)


def decode_event(key: str, payload: bytes, bounds: P.InboundBounds) -> tuple:
    """The loop's event for one payload: the decoded message or the codec's refusal."""
    try:
        result: P.Message | ProtocolError = P.decode_inbound(key, payload, bounds)
    except ProtocolError as exc:
        result = exc
    return ("decoded", key, payload, result)


class DecodeWorker:
    """One thread decoding the NM's input in order (module docstring)."""

    def __init__(self, bounds: P.InboundBounds, out: queue.Queue, overloaded: Callable[[], None],
                 max_pending: int = MAX_PENDING) -> None:
        self.bounds = bounds
        self._out = out  # the loop's queue: the worker waits while it is full (then its own queue fills)
        self._overloaded = overloaded
        self._q: queue.Queue = queue.Queue(maxsize=max_pending)
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="nm-decode", daemon=True)
        self._thread.start()

    def submit(self, ev: tuple) -> None:
        """Queue ``("data", key, payload)`` or ``("live", key, alive)`` (any thread; never blocks)."""
        try:
            self._q.put_nowait(ev)
        except queue.Full:
            self._overloaded()

    def stop(self, timeout: float = 2.0) -> None:
        if self._thread is None:
            return
        self._stopping.set()
        while True:  # make room for the stop marker: what is still queued is not needed any more
            try:
                self._q.put_nowait(_STOP)
                break
            except queue.Full:
                try:
                    self._q.get_nowait()
                except queue.Empty:
                    pass
        self._thread.join(timeout)
        self._thread = None

    def _run(self) -> None:
        while True:
            ev = self._q.get()
            if ev is _STOP:
                return
            if ev[0] == "data":
                ev = decode_event(ev[1], ev[2], self.bounds)
            while not self._stopping.is_set():
                try:
                    self._out.put(ev, timeout=0.1)
                    break
                except queue.Full:
                    continue
