"""Vertiports: named pads with a capacity, and the one rule of their occupancy (pure).

A UAV *uses* a vertiport when its start (it departs from it) or its target (it lands on it) is
the pad's ``position_m`` (within :data:`PAD_TOL_M`). The pad counts it

* departing: from the first step of its departure window (it waits on the ground, on the pad)
  to ``turnaround_steps`` after its departure step: steps ``[earliest, departure + turnaround]``;
* landing: from its landing step (its plan's ``start_step + arrival_step``) to
  ``turnaround_steps`` after it: ``[landing, landing + turnaround]``;

and at no step may a pad count more than its ``capacity`` UAVs. Uses are booked in the NM's
order: a new use that would make a pad over-full at one of its steps is refused, with the
pad's name, the step and who holds it (:meth:`PadBook.refusal`). The planner's slot search
(:func:`atm4d.common.planning.slots.plan_at_pads`), the NM and the traffic source book through
:class:`PadBook`; the validator checks a whole plan file with :func:`overfull`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from atm4d.common.errors import ConfigError
from atm4d.common.types import MAX_STEP, UavPlan, UavRequest, check_uav_id

#: a start or target this close to a pad's position is on the pad
PAD_TOL_M = 1e-6
MAX_CAPACITY = 1000


@dataclass(frozen=True)
class Vertiport:
    """One vertiport: its id, the pad's centre (m, local frame), how many UAVs it holds at once,
    and the steps a pad stays occupied after a departure or a landing."""

    vertiport_id: str
    position_m: tuple[float, float, float]
    capacity: int = 1
    turnaround_steps: int = 0

    def __post_init__(self) -> None:
        try:
            check_uav_id(self.vertiport_id)  # the same short printable ids as UAVs
        except ConfigError:
            raise ConfigError(f"vertiport id must be 1..64 letters, digits, '-', '_' or '.', "
                              f"got {self.vertiport_id!r}") from None
        pos = tuple(self.position_m) if isinstance(self.position_m, (list, tuple)) else ()
        if len(pos) != 3 or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)
                                    for c in pos):
            raise ConfigError(f"vertiport {self.vertiport_id}: position_m must be 3 finite numbers, "
                              f"got {self.position_m!r}")
        object.__setattr__(self, "position_m", tuple(float(c) for c in pos))
        for name, low, high in (("capacity", 1, MAX_CAPACITY), ("turnaround_steps", 0, MAX_STEP - 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise ConfigError(f"vertiport {self.vertiport_id}: {name} must be an integer in [{low}, {high}], "
                                  f"got {v!r}")

    def holds(self, point: Sequence[float]) -> bool:
        """Whether ``point`` (3 numbers, m) is this pad's position."""
        return math.dist(self.position_m, tuple(float(c) for c in point[:3])) <= PAD_TOL_M

    def to_dict(self) -> dict[str, Any]:
        """As the plan file records it (``airspace.vertiports``)."""
        return {"id": self.vertiport_id, "position_m": list(self.position_m), "capacity": self.capacity,
                "turnaround_steps": self.turnaround_steps}


def vertiport_from_dict(d: Any, where: str) -> Vertiport:
    """A :class:`Vertiport` from ``{"id", "position_m", "capacity", "turnaround_steps"}``."""
    if not isinstance(d, dict):
        raise ConfigError(f"{where} must be a table")
    unknown = set(d) - {"id", "position_m", "capacity", "turnaround_steps"}
    if unknown:
        raise ConfigError(f"unknown key(s) in {where}: {sorted(unknown)} "
                          "(allowed: ['capacity', 'id', 'position_m', 'turnaround_steps'])")
    for key in ("id", "position_m"):
        if key not in d:
            raise ConfigError(f"{where}: missing required key {key!r}")
    try:
        return Vertiport(d["id"], d["position_m"], d.get("capacity", 1), d.get("turnaround_steps", 0))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def check_vertiports(vertiports: Iterable[Vertiport]) -> tuple[Vertiport, ...]:
    """The vertiports as a tuple; ConfigError if two share an id or a position."""
    out = tuple(vertiports)
    for i, a in enumerate(out):
        for b in out[:i]:
            if a.vertiport_id == b.vertiport_id:
                raise ConfigError(f"duplicate vertiport id {a.vertiport_id!r}")
            if a.holds(b.position_m):
                raise ConfigError(f"vertiports {b.vertiport_id!r} and {a.vertiport_id!r} share one position")
    return out


def vertiport_at(point: Sequence[float], vertiports: Sequence[Vertiport]) -> Vertiport | None:
    """The vertiport whose pad is at ``point``, if any."""
    return next((v for v in vertiports if v.holds(point)), None)


@dataclass(frozen=True)
class PadUse:
    """A UAV on a pad over the steps ``first_step .. last_step`` (inclusive), departing or landing."""

    vertiport_id: str
    uav_id: str
    first_step: int
    last_step: int
    landing: bool

    def overlaps(self, step: int) -> bool:
        return self.first_step <= step <= self.last_step


def departure_use(request: UavRequest, departure_step: int, vertiports: Sequence[Vertiport]) -> PadUse | None:
    """The request's use of its departure pad when it departs at ``departure_step`` (None: it
    does not depart from a vertiport)."""
    v = vertiport_at(request.start_state, vertiports)
    if v is None:
        return None
    return PadUse(v.vertiport_id, request.uav_id, request.start_step, departure_step + v.turnaround_steps, False)


def arrival_use(request: UavRequest, plan: UavPlan, vertiports: Sequence[Vertiport]) -> PadUse | None:
    """The use of the pad ``plan`` lands on (None: its target is not a vertiport)."""
    v = vertiport_at(request.target_m, vertiports)
    if v is None:
        return None
    landing = plan.start_step + plan.arrival_step
    return PadUse(v.vertiport_id, request.uav_id, landing, landing + v.turnaround_steps, True)


def plan_uses(request: UavRequest, plan: UavPlan, vertiports: Sequence[Vertiport]) -> tuple[PadUse, ...]:
    """Every pad use of an admitted request: its departure (at the plan's start step; none for a
    plan that starts in the air, as a re-plan in flight does), its landing."""
    on_pad = vertiport_at(plan.start_state, vertiports) is not None
    uses = (departure_use(request, plan.start_step, vertiports) if on_pad else None,
            arrival_use(request, plan, vertiports))
    return tuple(u for u in uses if u is not None)


def _count_at(uses: Sequence[PadUse], step: int) -> list[PadUse]:
    return [u for u in uses if u.overlaps(step)]


def _full_step(use: PadUse, booked: Sequence[PadUse], capacity: int) -> tuple[int, list[PadUse]] | None:
    """The first step of ``use`` at which ``booked`` (same pad) already fill ``capacity``."""
    same = [u for u in booked if u.vertiport_id == use.vertiport_id and u.uav_id != use.uav_id
            and u.last_step >= use.first_step and u.first_step <= use.last_step]
    # the count over use's steps changes only where a booked use begins
    for step in sorted({use.first_step} | {u.first_step for u in same if u.first_step > use.first_step}):
        holders = _count_at(same, step)
        if len(holders) >= capacity:
            return step, holders
    return None


@dataclass(frozen=True)
class PadBook:
    """The vertiports and the pad uses booked so far (in the NM's order)."""

    vertiports: tuple[Vertiport, ...] = ()
    uses: tuple[PadUse, ...] = ()

    def _pad(self, vertiport_id: str) -> Vertiport:
        return next(v for v in self.vertiports if v.vertiport_id == vertiport_id)

    def involves(self, request: UavRequest) -> bool:
        """Whether the request departs from or lands on one of the vertiports."""
        return (vertiport_at(request.start_state, self.vertiports) is not None
                or vertiport_at(request.target_m, self.vertiports) is not None)

    def refusal(self, use: PadUse | None) -> str:
        """Why ``use`` cannot be booked ("" if it can, or if there is no use)."""
        if use is None:
            return ""
        pad = self._pad(use.vertiport_id)
        full = _full_step(use, self.uses, pad.capacity)
        if full is None:
            return ""
        step, holders = full
        what = "landing" if use.landing else "departure"
        return (f"vertiport {pad.vertiport_id} is full at step {step} for the {what} of {use.uav_id} "
                f"(capacity {pad.capacity}: {', '.join(sorted(u.uav_id for u in holders))} on it)")

    def last_departure(self, request: UavRequest) -> tuple[int | None, str]:
        """The latest departure of the request's window at which its departure pad has room from
        the window's start on, or None with why (the pad is full before its earliest departure
        ends). A request that does not depart from a vertiport keeps its window."""
        last = request.last_departure_step
        use = departure_use(request, request.start_step, self.vertiports)
        if use is None:
            return last, ""
        why = self.refusal(use)
        if why:
            return None, why
        pad = self._pad(use.vertiport_id)
        full = _full_step(departure_use(request, last, self.vertiports), self.uses, pad.capacity)
        if full is None:
            return last, ""
        return full[0] - pad.turnaround_steps - 1, ""  # > start_step: the earliest departure had room

    def plan_refusal(self, request: UavRequest, plan: UavPlan) -> str:
        """Why the pads cannot take this plan of the request ("" if they can)."""
        for use in plan_uses(request, plan, self.vertiports):
            why = self.refusal(use)
            if why:
                return why
        return ""

    def booked(self, request: UavRequest, plan: UavPlan) -> "PadBook":
        """This book with the plan's pad uses added."""
        return PadBook(self.vertiports, self.uses + plan_uses(request, plan, self.vertiports))


@dataclass(frozen=True)
class PadExcess:
    """A vertiport holding more UAVs than its capacity, from ``step`` on."""

    vertiport_id: str
    step: int
    capacity: int
    holders: tuple[str, ...]

    def __str__(self) -> str:
        return (f"vertiport {self.vertiport_id} holds {len(self.holders)} UAVs at step {self.step} "
                f"(capacity {self.capacity}: {', '.join(self.holders)})")


def overfull(uses: Sequence[PadUse], vertiports: Sequence[Vertiport]) -> list[PadExcess]:
    """Every vertiport and step at which more UAVs than its capacity are on it (the steps where
    a use begins: the count rises nowhere else)."""
    out = []
    for v in vertiports:
        mine = [u for u in uses if u.vertiport_id == v.vertiport_id]
        for step in sorted({u.first_step for u in mine}):
            holders = _count_at(mine, step)
            if len(holders) > v.capacity:
                out.append(PadExcess(v.vertiport_id, step, v.capacity, tuple(sorted(u.uav_id for u in holders))))
    return out
