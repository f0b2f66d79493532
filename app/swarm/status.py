"""The launcher's own view of the NM: a Zenoh client session on the NM's router that receives
every :class:`~atm4d.common.wire.protocol.Status` the NM publishes on ``atm4d/nm/status`` (at
every grant, commit, rejection and batch).

Loopback only and scouting off (:func:`atm4d.common.wire.zenoh_transport.make_config`); in
secure mode (the default) the session logs in as the launcher's own user, which the router's ACL lets
subscribe to ``atm4d/nm/status`` only (:mod:`atm4d.common.wire.security`). The client
reconnects by itself after an NM restart. Zenoh and the codec are imported when it opens.
"""

from __future__ import annotations

import logging
import queue
from typing import Any, Sequence

from atm4d.common.errors import ProtocolError

log = logging.getLogger("atm4d.swarm")


class StatusWatcher:
    """Decoded NM statuses, in arrival order, for :meth:`drain` (undecodable payloads are counted)."""

    def __init__(self, connect: Sequence[str], *, allow_remote: bool = False, auth_file: str | None = None,
                 retry_s: float = 5.0, nm_key: Any = None) -> None:
        from atm4d.common.wire import protocol as P
        from atm4d.common.wire.zenoh_transport import ZenohTransport, make_config

        extra = None
        if auth_file is not None:
            from atm4d.common.wire.security import read_auth_file

            extra = read_auth_file(auth_file)
        self._decode = P.decode_status
        self._nm_key = nm_key  # a common.wire.signing.NmVerifier: take only statuses this run's NM signed
        self._queue: "queue.Queue[Any]" = queue.Queue()
        self.received = 0
        self.errors = 0
        config = make_config("client", connect=list(connect), allow_remote=allow_remote, extra=extra)
        self._t = ZenohTransport.open(config, retry_s=retry_s, declared_publishers=False)
        try:
            self._t.subscribe(P.KEY_NM_STATUS, self._on)
        except Exception:
            self._t.close()
            raise

    def _on(self, key: str, payload: bytes) -> None:
        try:
            st = self._decode(payload if self._nm_key is None else self._nm_key.open(key, payload).body)
        except ProtocolError as exc:  # never from the NM: counted and ignored
            self.errors += 1
            log.debug("undecodable status on %s: %s", key, exc)
            return
        self.received += 1
        self._queue.put(st)

    def drain(self) -> list[Any]:
        """Every status received since the last call."""
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        """Close the session (a process with an open callback subscriber hangs at exit)."""
        self._t.close()

    def __enter__(self) -> "StatusWatcher":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
