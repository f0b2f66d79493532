"""A flood of well-formed fake requests, for the fault matrix's ``flood`` row and the flood
figure: a Zenoh client (thread) publishing ``request`` messages under ids the NM never registered
at a fixed rate for a fixed time, next to a live swarm. Loopback only, bounded in count and time.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

from atm4d.common.errors import ConfigError

#: the bounds of a flood: it is a test load, bounded in rate, time and fake ids
MAX_RATE_HZ, MAX_DURATION_S, MAX_IDS = 100_000.0, 600.0, 1_000_000


def check_flood(rate_hz: float, duration_s: float, ids: int = 10_000) -> None:
    """ConfigError (a ValueError) unless the flood is within its bounds (NaN is not)."""
    if not (0 < rate_hz <= MAX_RATE_HZ and 0 < duration_s <= MAX_DURATION_S and 1 <= ids <= MAX_IDS):
        raise ConfigError(f"flood: rate in (0, {MAX_RATE_HZ:g}] /s, duration in (0, {MAX_DURATION_S:g}] s, "
                          f"ids in [1, {MAX_IDS}]; got {rate_hz:g} /s, {duration_s:g} s, {ids} ids")


@dataclass
class FloodStats:
    """What a flood sent: messages, seconds, the achieved rate."""

    sent: int = 0
    seconds: float = 0.0
    errors: int = 0
    started_wall: float = 0.0
    ids: set[str] = field(default_factory=set)

    @property
    def rate_hz(self) -> float:
        return self.sent / self.seconds if self.seconds > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"sent": self.sent, "seconds": self.seconds, "rate_hz": self.rate_hz, "errors": self.errors,
                "started_wall": self.started_wall, "distinct_ids": len(self.ids)}


class Flooder:
    """Publishes ``rate_hz`` fake requests a second for ``duration_s`` seconds once :meth:`start` ed
    (``ids`` distinct fake ids, cycled; ``auth_file``: the credentials to connect with, if the router
    wants some). ``join`` waits for the end; :attr:`stats` says what was sent."""

    def __init__(self, endpoint: str, *, rate_hz: float = 10_000.0, duration_s: float = 20.0, ids: int = 10_000,
                 start_delay_s: float = 0.0, auth_file: str | None = None) -> None:
        check_flood(rate_hz, duration_s, ids)
        self.endpoint, self.rate_hz, self.duration_s, self.n_ids = endpoint, float(rate_hz), float(duration_s), ids
        self.start_delay_s = float(start_delay_s)
        self.auth_file = auth_file
        self.stats = FloodStats()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flooder", daemon=True)

    def start(self) -> "Flooder":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def _run(self) -> None:
        from atm4d.common.wire import protocol as P
        from atm4d.common.wire.zenoh_transport import open_session, make_config

        extra = None
        if self.auth_file:
            from atm4d.common.wire.security import read_auth_file

            extra = read_auth_file(self.auth_file)
        try:
            session = open_session(make_config("client", connect=[self.endpoint], extra=extra), retry_s=30.0)
        except ConnectionError:
            self.stats.errors += 1
            return
        try:
            if self._stop.wait(self.start_delay_s):
                return
            payloads = [(f"atm4d/req/flood{i}", P.encode(P.Request(f"flood{i}", 1, (20.0, 0, 0, 0, 0, 0),
                                                                   (-20.0, 0, 0), index=0)))
                        for i in range(min(self.n_ids, 10_000))]
            self.stats.started_wall = time.time()
            t0 = time.monotonic()
            end = t0 + self.duration_s
            n = 0
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= end:
                    break
                due = int((now - t0) * self.rate_hz) + 1
                while n < due:  # catch up in bursts, never more than the rate over time
                    key, data = payloads[n % len(payloads)]
                    try:
                        session.put(key, data)
                    except Exception:
                        self.stats.errors += 1
                    n += 1
                time.sleep(0.001)
            self.stats.sent = n
            self.stats.seconds = time.monotonic() - t0
            self.stats.ids = {payloads[i][0] for i in range(min(n, len(payloads)))}
        finally:
            session.close()
