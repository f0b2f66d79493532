"""Group commit for the NM: journal records share one transaction per drain of the loop's queue,
and what the NM publishes meanwhile waits until that transaction is on disk.

The NM's rule "nothing is announced before it is journaled" then costs one fsync per drain, not
one per message: a burst of requests is journaled in one transaction and all their acks follow
it. Outside a group (tests that drive the NM directly) every publication goes out at once.
"""

from __future__ import annotations

import logging
from typing import Any

log = logging.getLogger("atm4d.nm")


class Outbox:
    """The NM's publications and its journal's group transaction (loop thread only)."""

    def __init__(self, transport: Any, journal: Any, counters: Any) -> None:
        self.t = transport
        self.journal = journal  # atm4d.nm.journal.Journal or None
        self.counters = counters
        self._held: list[tuple[str, bytes]] | None = None  # None: not in a group

    @property
    def grouping(self) -> bool:
        return self._held is not None

    def begin(self) -> None:
        """From now on journal records share one transaction and publications are held."""
        self._held = []
        if self.journal is not None:
            self.journal.begin_group()

    def flush(self, reopen: bool = True) -> None:
        """Commit the group's journal transaction, then publish what was held (in order); with
        ``reopen`` a new group starts."""
        held, self._held = self._held, None
        if self.journal is not None:
            try:
                self.journal.end_group()
            except Exception as exc:  # nothing of it is on disk: announce none of it (agents re-send)
                log.error("journal: group commit failed, %d publication(s) withheld: %s", len(held or ()), exc)
                self.counters.count_dropped("journal_failed")
                held = []
        for key, data in held or ():
            self.publish_now(key, data)
        if reopen:
            self.begin()

    def publish(self, key: str, data: bytes) -> None:
        if self._held is not None:
            self._held.append((key, data))
        else:
            self.publish_now(key, data)

    def publish_now(self, key: str, data: bytes) -> None:
        try:
            self.t.publish(key, data)
        except Exception as exc:
            log.warning("publish on %s failed: %s", key, exc)
            self.counters.count_dropped("publish_failed")
