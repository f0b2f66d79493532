"""Faults in simulated time on the live NM's simulated clock (``--clock sim --fault SPEC``).

The NM owns the clock, so it is where a delay counted in steps can be applied without stalling
it: each request, submission and telemetry sample it receives meets the decision of
:class:`atm4d.common.wire.faults.SimFaults` for its identity (the same in every run), and is
lost, taken at once, or held until a later step begins. The lockstep rule
(:func:`atm4d.nm.live.sim_waits_for`) counts a held message as in: a step never waits for a
message that is due at a later one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from atm4d.common.wire import protocol as P
from atm4d.common.wire.faults import SimFaults


def identity(msg: P.Message) -> str | None:
    """What makes a message the same in every run (its copies share it), None for the messages
    the simulated clock does not fault."""
    if isinstance(msg, P.Request):
        return f"request|{msg.uav_id}"
    if isinstance(msg, P.Submission):
        return f"submission|{msg.uav_id}|{msg.turn}"
    if isinstance(msg, P.Telemetry):
        return f"telemetry|{msg.uav_id}|{msg.step}|{','.join(repr(float(x)) for x in msg.state)}"
    return None


@dataclass
class FaultHold:
    """The messages held for a later step, and the copies seen of each identity."""

    faults: SimFaults
    copies: dict[str, int] = field(default_factory=dict)  # identity -> copies decided so far
    held: dict[str, tuple[int, str, P.Message]] = field(default_factory=dict)  # identity -> (step, key, msg)
    taken: set[str] = field(default_factory=set)  # identities taken (their later copies pass as duplicates)

    def take_now(self, key: str, msg: P.Message, step: int) -> bool:
        """Whether the NM takes ``msg`` now (else it was lost, or is held for a later step)."""
        ident = identity(msg)
        if ident is None or ident in self.taken:
            return True
        if ident in self.held:
            return False  # a copy of a held message: it arrives with the first
        n = self.copies.get(ident, 0)
        self.copies[ident] = n + 1
        d = self.faults.decide(key, ident, n)
        if d.drop:
            return False
        if d.delay_steps > 0:
            self.held[ident] = (step + d.delay_steps, key, msg)
            return False
        self.taken.add(ident)
        return True

    def due(self, step: int) -> list[tuple[str, P.Message]]:
        """The held messages whose step has come (removed), in the order of their identities."""
        ready = sorted(i for i, (s, _, _) in self.held.items() if s <= step)
        out = []
        for ident in ready:
            _, key, msg = self.held.pop(ident)
            self.taken.add(ident)
            out.append((key, msg))
        return out

    def holds(self, msg: P.Message) -> bool:
        """Whether ``msg`` (a copy of it) is held for a later step."""
        return identity(msg) in self.held

    def holds_request(self, uav_id: str) -> bool:
        return f"request|{uav_id}" in self.held

    def holds_submission(self, uav_id: str, turn: int) -> bool:
        return f"submission|{uav_id}|{turn}" in self.held

    def holds_telemetry_of(self, uav_id: str) -> bool:
        """Whether a telemetry sample of ``uav_id`` is held for a later step."""
        return any(i.startswith(f"telemetry|{uav_id}|") for i in self.held)

    def held_sample_step(self, uav_id: str, plan_start: int) -> int:
        """The latest absolute step of a held sample of ``uav_id`` (-1 if none)."""
        steps = [plan_start + m.step for i, (_, _, m) in self.held.items()
                 if i.startswith(f"telemetry|{uav_id}|")]
        return max(steps, default=-1)

    def as_dict(self) -> dict[str, int]:
        return {**self.faults.stats.as_dict(), "held_now": len(self.held)}
