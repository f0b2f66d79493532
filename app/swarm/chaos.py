"""Process faults the launcher injects during a run (:class:`Chaos`), and when they fire
(:class:`ChaosSchedule`): triggered by the NM's :class:`~atm4d.common.wire.protocol.Status`
messages (the turn and its holder for grants, the committed-set version for commits), never by
its log text.

A status that arrives late (or not at all) does not lose a trigger: the next status that shows
the condition fires it -- a grant trigger on any status of turn ``N`` held by the victim or of
a later turn, a commit trigger on any status with version ``>= V``.
"""

from __future__ import annotations

import signal
from dataclasses import dataclass
from typing import Any, Sequence

from atm4d.common.errors import ConfigError

KINDS = ("kill_agent", "stop_agent", "kill_nm")


@dataclass(frozen=True)
class Chaos:
    """A process fault the launcher injects during a run (:func:`run_swarm` ``chaos=``).

    ``kind``:

    * ``"kill_agent"`` / ``"stop_agent"``: SIGKILL / SIGSTOP the agent process ``uav_id``
      ``delay_s`` after the NM grants it turn ``turn`` (its status message), i.e. mid-solve;
      a stopped agent gets SIGCONT ``resume_after_s`` later (None: never; it is killed at the end);
    * ``"kill_nm"``: SIGKILL the NM ``delay_s`` after its status shows the commit of version
      ``after_commit`` (``in_commit=True``: the NM kills itself right after *journaling* that
      version, before broadcasting it -- ``atm4d nm --crash-after-journal``); with ``restart`` a
      new NM process is started on the same journal and port and the agents carry on.
    """

    kind: str
    uav_id: str = ""
    turn: int = 1
    after_commit: int = 1
    delay_s: float = 0.3
    resume_after_s: float | None = 3.0
    restart: bool = True
    in_commit: bool = False

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"chaos kind must be kill_agent, stop_agent or kill_nm, got {self.kind!r}")
        if self.kind != "kill_nm" and not self.uav_id:
            raise ConfigError(f"chaos {self.kind} needs a uav_id")

    @property
    def on_status(self) -> bool:
        """Fired by the launcher on an NM status (all but the NM's self-inflicted ``in_commit`` crash)."""
        return not (self.kind == "kill_nm" and self.in_commit)

    def triggered_by(self, status: Any) -> bool:
        """Whether an NM status shows this fault's condition (or that it was passed already)."""
        if self.kind == "kill_nm":
            return not self.in_commit and int(status.version) >= self.after_commit
        turn = int(status.turn)
        return turn > self.turn or (turn == self.turn and status.holder == self.uav_id)

    @property
    def sends(self) -> signal.Signals:
        """What the launcher sends when it fires."""
        return signal.SIGSTOP if self.kind == "stop_agent" else signal.SIGKILL


class ChaosSchedule:
    """The faults of one run still waiting for their status, and the signals due at a time.

    :meth:`on_status` moves every fault whose condition a status shows to the timers (due
    ``delay_s`` later); :meth:`due` hands out the ``(signal, chaos)`` pairs whose time has come
    (a SIGSTOP schedules its SIGCONT ``resume_after_s`` later).
    """

    def __init__(self, chaos: Sequence[Chaos]) -> None:
        self.pending: list[Chaos] = [c for c in chaos if c.on_status]
        self._timers: list[tuple[float, int, signal.Signals, Chaos]] = []
        self._n = 0

    @property
    def needs_status(self) -> bool:
        return bool(self.pending)

    def _at(self, due: float, sig: signal.Signals, c: Chaos) -> None:
        self._n += 1
        self._timers.append((due, self._n, sig, c))

    def on_status(self, status: Any, now: float) -> None:
        for c in list(self.pending):
            if c.triggered_by(status):
                self.pending.remove(c)
                self._at(now + c.delay_s, c.sends, c)

    def due(self, now: float) -> list[tuple[signal.Signals, Chaos]]:
        ready = sorted(t for t in self._timers if t[0] <= now)
        out = []
        for item in ready:
            self._timers.remove(item)
            _, _, sig, c = item
            if sig == signal.SIGSTOP and c.resume_after_s is not None:
                self._at(now + c.resume_after_s, signal.SIGCONT, c)
            out.append((sig, c))
        return out

    def never_triggered(self) -> list[Chaos]:
        return list(self.pending)
