"""Counting and logging refused input: the class of a refusal (its error code), per-process
message counters, and a refusal log that a flood of bad input cannot flood."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from atm4d.common.choices import PROTOCOL_CODES


#: how much of one string from the network a log line or a reason shows
MAX_LOGGED_CHARS = 200


def clean_text(text: object, max_len: int = MAX_LOGGED_CHARS) -> str:
    """A string from the network made safe to log: every control character (newline, carriage
    return, escape, ...) and every non-printable one written as its escape (``\\n``, ``\\x1b``), so
    a line can never be forged, then cut to ``max_len`` characters (with ``...``)."""
    s = str(text)
    if not s.isprintable():
        s = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in s)
    return s if len(s) <= max_len else s[:max_len - 3] + "..."


def classify_rejection(exc: BaseException | str) -> str:
    """The class of a refusal, for counters: the ``code`` of a
    :class:`~atm4d.common.errors.ProtocolError` (one of :data:`~atm4d.common.choices.PROTOCOL_CODES`); ``"bad_field"``
    for anything else. The full reason goes to the log."""
    code = getattr(exc, "code", None)
    return code if isinstance(code, str) and code in PROTOCOL_CODES else "bad_field"


class RejectionLog:
    """Logs refused input without letting a flood of it flood the log.

    Every rejection is counted by class (``Counters.rejected``) and logged at DEBUG with its key,
    size and full reason; at WARNING the first ``burst`` of each class are logged in full, then
    one line every ``every`` rejections of that class with the running total and the last reason.
    """

    def __init__(self, logger: logging.Logger, counters: "Counters", who: str = "", *, burst: int = 20,
                 every: int = 1000) -> None:
        self.log = logger
        self.counters = counters
        self.who = f"{who}: " if who else ""
        self.burst = burst
        self.every = every

    def reject(self, key: str, payload_len: int, reason: BaseException | str, *, dropped_as: str = "malformed",
               cls: str | None = None) -> str:
        cls = cls or classify_rejection(reason)
        self.counters.count_dropped(dropped_as)
        n = self.counters.count_rejected(cls)
        text = clean_text(reason, 300)
        args = (self.who, cls, clean_text(key, 100), payload_len, text)
        if n <= self.burst:
            self.log.warning("%srefused a message (%s) on %s (%d bytes): %s", *args)
            if n == self.burst:
                self.log.warning("%sfurther %r rejections are logged every %d (all at DEBUG)", self.who, cls,
                                 self.every)
        elif n % self.every == 0:
            self.log.warning("%s%d %r rejections so far; the last on %s (%d bytes): %s", self.who, n, cls,
                             *args[2:])
        else:
            self.log.debug("%srefused a message (%s) on %s (%d bytes): %s", *args)
        return cls


@dataclass
class Counters:
    """Message counters of one process: sent / received per type, dropped per reason, refused
    input per class (:func:`classify_rejection`)."""

    sent: dict[str, int] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    bytes_sent: int = 0
    bytes_received: int = 0
    rejected: dict[str, int] = field(default_factory=dict)

    def count_rejected(self, cls: str) -> int:
        n = self.rejected.get(cls, 0) + 1
        self.rejected[cls] = n
        return n

    def count_sent(self, mtype: str, nbytes: int) -> None:
        self.sent[mtype] = self.sent.get(mtype, 0) + 1
        self.bytes_sent += nbytes

    def count_received(self, mtype: str, nbytes: int) -> None:
        self.received[mtype] = self.received.get(mtype, 0) + 1
        self.bytes_received += nbytes

    def count_dropped(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def as_dict(self) -> dict[str, Any]:
        return {"sent": dict(self.sent), "received": dict(self.received), "dropped": dict(self.dropped),
                "bytes_sent": self.bytes_sent, "bytes_received": self.bytes_received,
                "rejected": dict(self.rejected)}
