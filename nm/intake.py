"""The NM's intake: what a transport callback does with a message before the NM's loop sees it.

A flood must cost little per message and never grow the NM's memory, so the callbacks (any
thread) decide in O(1), before any decoding, whether a message is queued at all:

* with a registry, a request or submission under an unregistered id is dropped (``unregistered``):
  fake ids never reach the decoder, the journal or the log, and never count for ``--expect``;
* a payload longer than its type's cap (``caps``: per channel, from
  :class:`atm4d.common.wire.bounds.InboundBounds` of the run's horizon) is dropped (``too_large``)
  before it is queued, so a queue of raw payloads stays small;
* every id has a token bucket in messages (``per_id_hz``, burst ``per_id_burst``) and one in bytes
  (``per_id_bytes_hz``, burst ``per_id_bytes_burst``), and all ids share one of each (``global_*``):
  beyond them a message is dropped (``rate_limit``);
* the queue to the decoder is bounded (``max_queue``): beyond it a message is dropped (``overload``).

Every drop is counted by reason and by id class. The NM tells the sender why -- a non-final
reject with code ``unregistered`` or ``rate_limit`` -- at most once per id per ``notice_s`` and
at most ``notices_hz`` times a second in all (:meth:`Intake.notices`), so the replies cannot be
turned into a flood of their own. Honest agents re-send what was dropped (requests with back-off,
submissions every few seconds), so a drop delays them but loses nothing.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from atm4d.common.errors import ConfigError
from atm4d.common.registry import Registry


@dataclass(frozen=True)
class IntakeLimits:
    """The bounds of the NM's intake (defaults: far above what a swarm of a few hundred UAVs sends)."""

    max_queue: int = 10_000
    per_id_hz: float = 50.0
    per_id_burst: float = 200.0
    global_hz: float = 5_000.0
    global_burst: float = 10_000.0
    per_id_bytes_hz: float = 256 * 1024.0  # a burst must hold the largest capped message (bounds.py)
    per_id_bytes_burst: float = 1024 * 1024.0
    global_bytes_hz: float = 16 * 1024 * 1024.0
    global_bytes_burst: float = 64 * 1024 * 1024.0
    notice_s: float = 1.0  # at most one refusal notice per id this often
    notices_hz: float = 50.0  # and at most this many notices a second in all
    max_ids: int = 100_000  # ids with a bucket (without a registry): beyond it, new ids share one

    def __post_init__(self) -> None:
        for name in ("max_queue", "per_id_hz", "per_id_burst", "global_hz", "global_burst", "per_id_bytes_hz",
                     "per_id_bytes_burst", "global_bytes_hz", "global_bytes_burst", "notice_s", "notices_hz",
                     "max_ids"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(f"IntakeLimits.{name} must be > 0, got {v!r}")


class TokenBucket:
    """``rate_hz`` tokens a second up to ``burst``; :meth:`take` spends ``n`` if there are that many."""

    __slots__ = ("rate", "burst", "tokens", "t")

    def __init__(self, rate_hz: float, burst: float, now: float) -> None:
        self.rate, self.burst, self.tokens, self.t = float(rate_hz), float(burst), float(burst), now

    def take(self, now: float, n: float = 1.0) -> bool:
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens >= n:
            self.tokens -= n
            return True
        return False


_OVERFLOW = "\x00overflow"  # the one bucket shared by ids beyond max_ids (never a valid uav id)


class Intake:
    """Admission of raw messages into the NM's loop queue (thread-safe; see the module docstring)."""

    def __init__(self, limits: IntakeLimits, registry: Registry | None, clock: Callable[[], float],
                 caps: Mapping[str, int]) -> None:
        self.limits = limits
        self.registry = registry
        self.clock = clock
        self.caps = dict(caps)  # channel -> the largest payload of the type it carries, in bytes
        largest = max(self.caps.values(), default=0)
        if largest > min(limits.per_id_bytes_burst, limits.global_bytes_burst):
            raise ConfigError(f"IntakeLimits: byte bursts must hold the largest message ({largest} bytes), got "
                              f"{limits.per_id_bytes_burst:g} per id and {limits.global_bytes_burst:g} in all")
        self.dropped: dict[str, int] = {}
        self._lock = threading.Lock()
        self._buckets: dict[str, tuple[TokenBucket, TokenBucket]] = {}  # id -> (messages, bytes)
        now = clock()
        self._global = TokenBucket(limits.global_hz, limits.global_burst, now)
        self._global_bytes = TokenBucket(limits.global_bytes_hz, limits.global_bytes_burst, now)
        self._notice_budget = TokenBucket(limits.notices_hz, limits.notices_hz, now)
        self._noticed: dict[str, float] = {}
        self._notices: deque[tuple[str, str, str]] = deque(maxlen=int(max(1, limits.notices_hz * 2)))

    def check(self, key: str, size: int) -> str | None:
        """None if the message of ``size`` bytes on ``key`` may be queued, else why it is dropped (counted)."""
        parts = key.split("/")
        channel, uid = (parts[1], parts[2]) if len(parts) == 3 else ("", "")
        now = self.clock()
        lim = self.limits
        with self._lock:
            if self.registry is not None and channel in ("req", "plan") and uid not in self.registry:
                return self._drop("unregistered", uid, now, f"unregistered: {uid[:64]} is not a registered uav id")
            if size > self.caps.get(channel, 0):  # before any queue holds it; no notice (no reject code says it)
                return self._drop("too_large", "", now, "")
            buckets = self._buckets.get(uid)
            if buckets is None:
                if len(self._buckets) >= lim.max_ids:
                    uid = _OVERFLOW
                buckets = self._buckets.setdefault(uid, (TokenBucket(lim.per_id_hz, lim.per_id_burst, now),
                                                         TokenBucket(lim.per_id_bytes_hz, lim.per_id_bytes_burst, now)))
            if not buckets[0].take(now):
                return self._drop("rate_limit", uid, now, f"rate_limit: more than {lim.per_id_hz:g} "
                                  f"messages/s from {uid[:64]}")
            if not buckets[1].take(now, size):
                return self._drop("rate_limit", uid, now, f"rate_limit: more than {lim.per_id_bytes_hz:g} "
                                  f"bytes/s from {uid[:64]}")
            if not self._global.take(now):
                return self._drop("rate_limit", uid, now, f"rate_limit: the NM takes at most "
                                  f"{lim.global_hz:g} messages/s in all")
            if not self._global_bytes.take(now, size):
                return self._drop("rate_limit", uid, now, f"rate_limit: the NM takes at most "
                                  f"{lim.global_bytes_hz:g} bytes/s in all")
        return None

    def overloaded(self) -> None:
        """The decoder's queue was full (counted)."""
        with self._lock:
            self.dropped["overload"] = self.dropped.get("overload", 0) + 1

    def _drop(self, reason: str, uid: str, now: float, text: str) -> str:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1
        if uid and uid != _OVERFLOW and now - self._noticed.get(uid, -1e18) >= self.limits.notice_s \
                and self._notice_budget.take(now):
            if len(self._noticed) > self.limits.max_ids:
                self._noticed.clear()
            self._noticed[uid] = now
            self._notices.append((uid, reason, text))
        return reason

    def notices(self) -> list[tuple[str, str, str]]:
        """The refusals to tell their senders now: ``(uav id, code, reason)`` (bounded; see above)."""
        with self._lock:
            out = list(self._notices)
            self._notices.clear()
        return out

    def as_dict(self) -> dict[str, Any]:
        with self._lock:
            return dict(self.dropped)
