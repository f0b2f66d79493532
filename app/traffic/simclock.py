"""The launcher's side of the simulated clock (``atm4d traffic --clock sim``).

The live NM on the simulated clock ends a step only when every decision due in it is in
(:func:`atm4d.nm.live.sim_waits_for`), and the arrivals of a step are among them: the NM waits at
every step for the launcher's :class:`~atm4d.common.wire.messages.Arrivals` message, which names
the UAVs whose agents it started for that step (none, most steps), and then for each of their
requests. The launcher, in turn, waits for the NM's :class:`~atm4d.common.wire.messages.Clock`
message of a step before it hands out that step's pads: the message names the UAVs that left
the airspace during the step before, so a pad is free again at the same step in every run, and
an arrival turned away (no free pad, the agent cap) is turned away in every run.

The launcher signs its announcements with the NM's own key, which it made for the run: the NM
takes them only so signed, and no agent holds that key. A session with zones (``--zone-at``)
makes an airspace authority's key pair too (the NM is given its public half): at a zone's step
the launcher publishes the zone signed with it, for the run of the Clock messages it takes, and
names it in that step's announcement, which the NM does not end the step without.
"""

from __future__ import annotations

import logging
import queue
import time
from typing import Any, Mapping, Sequence

from atm4d.common.errors import ProtocolError
from atm4d.common.wire import protocol as P
from atm4d.common.wire.signing import AuthoritySigner, NmSigner
from atm4d.common.wire.transport import Transport

log = logging.getLogger("atm4d.traffic")


class ClockFollower:
    """Takes the NM's signed Clock messages (in order, each new step once) and announces each
    step's arrivals and zones. ``signer``: the NM's key (the launcher's copy); ``authority``: the
    key the zones are signed with (None: the session publishes none)."""

    def __init__(self, transport: Transport, signer: NmSigner, authority: AuthoritySigner | None = None) -> None:
        self.t = transport
        self.signer = signer
        self.verifier = signer.verifier()
        self.authority = authority  # bound to the NM's run once a Clock message names it
        self.step = -1  # the last step taken
        self.announced: tuple[str, ...] = ()  # what was announced for it
        self.zones: tuple[Mapping[str, Any], ...] = ()  # the zones published at it
        self.refused = 0  # Clock messages that were not the NM's (counted, dropped)
        self._q: queue.Queue = queue.Queue()
        self._seq = 0
        self._handle = transport.subscribe(P.KEY_NM_CLOCK, self._on_data)

    def _on_data(self, key: str, payload: bytes) -> None:
        try:
            signed = self.verifier.open(key, payload)
            msg = P.decode(signed.body, expect="clock")
        except ProtocolError as exc:
            self.refused += 1
            log.debug("clock message refused: %s", exc)
            return
        self._q.put((signed.run_id, msg))

    def next_step(self, timeout_s: float) -> P.Clock | None:
        """The Clock message of the next step, or None if none came within ``timeout_s`` (a copy
        of the step taken last is answered with its announcement again: the NM may not have had it)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                run_id, msg = self._q.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return None
            if self.authority is not None and self.authority.run_id != run_id:
                self.authority = self.authority.for_run(run_id)  # zones are signed for the NM's run
            if msg.step > self.step:
                self.step = msg.step
                return msg
            if msg.step == self.step:
                self._publish(self.step, self.announced)

    def announce(self, step: int, uav_ids: tuple[str, ...], zones: Sequence[Mapping[str, Any]] = ()) -> None:
        """The UAVs whose requests arrive at ``step`` (their agents started), and the zones
        published at it (``[[zone]]`` tables; the NM takes each one once)."""
        self.announced, self.zones = tuple(uav_ids), tuple(zones)
        self._publish(step, self.announced)

    def _publish(self, step: int, uav_ids: tuple[str, ...]) -> None:
        for zone in self.zones:  # first: the NM holds the step until they are in
            self._seq += 1
            body = P.encode(P.Zone(self._seq, zone, step))
            self.t.publish(P.KEY_AUTHORITY_ZONE, self.authority.sign(P.KEY_AUTHORITY_ZONE, body))
        self._seq += 1
        body = P.encode(P.Arrivals(self._seq, step, uav_ids, tuple(str(z["id"]) for z in self.zones)))
        self.t.publish(P.KEY_NM_ARRIVALS, self.signer.sign(P.KEY_NM_ARRIVALS, body))

    def close(self) -> None:
        self._handle.undeclare()
