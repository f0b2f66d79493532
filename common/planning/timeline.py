"""One clock for the airspace: where a committed plan is at the local steps of another plan.

Every plan starts at its own absolute ``start_step``; its rows (means, radii) are indexed by the
time elapsed since then. A plan that starts ``k = start - obstacle.start_step`` steps after an
obstacle meets the obstacle's row ``t + k`` at its own row ``t``. The obstacle constrains only
while it is in the air: from its start_step (before it the UAV waits on the ground) to the last
step of its scope (:func:`last_present_step`). With every start at 0 this is the identity, so
every existing model, row name and number stays as it was.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from atm4d.common.params import Safety
from atm4d.common.types import UavPlan


def presence_lag(safety: Safety) -> int | None:
    """Steps a UAV keeps constraining others after its arrival, None if it does so to the end
    of its horizon (scope ``"horizon"``); ``"until_arrival"`` is a lag of 0."""
    if safety.scope == "horizon":
        return None
    return safety.dwell_steps if safety.scope == "dwell" else 0


def last_present_step(plan: UavPlan, safety: Safety) -> int:
    """Last local step (inclusive) at which ``plan`` constrains other plans under the scope."""
    lag = presence_lag(safety)
    if lag is None:
        return plan.horizon_steps
    return min(plan.horizon_steps, plan.arrival_step + lag)


def constraining(committed: Sequence[UavPlan], from_step: int, safety: Safety) -> list[UavPlan]:
    """The committed plans still in the air at or after the absolute step ``from_step`` (the
    others have landed and left: they constrain no plan that starts then or later)."""
    return [p for p in committed if p.start_step + last_present_step(p, safety) >= from_step]


@dataclass(frozen=True)
class Aligned:
    """A committed plan seen from the local steps 0..n of a plan starting at ``start_step``.

    ``present[t]`` says whether the obstacle is in the air at the other plan's row t; where it
    is, ``positions_m[t]`` and ``radii_m[t]`` are its mean position and radius there (each in
    the obstacle's own elapsed time); elsewhere they are NaN.
    """

    present: np.ndarray  # (n+1,) bool
    positions_m: np.ndarray  # (n+1, 3)
    radii_m: np.ndarray  # (n+1,)
    shift: int  # the obstacle's row at local row t is t + shift

    @property
    def steps(self) -> list[int]:
        """Local steps t >= 1 at which the obstacle is present (t = 0 is the fixed start)."""
        return [int(t) for t in np.flatnonzero(self.present) if t >= 1]


def align(obstacle: UavPlan, start_step: int, n: int, safety: Safety) -> Aligned:
    """``obstacle`` on the local rows 0..n of a plan whose row 0 is the absolute ``start_step``."""
    shift = int(start_step) - obstacle.start_step
    tau = np.arange(n + 1) + shift
    present = (tau >= 0) & (tau <= last_present_step(obstacle, safety))
    pos = np.full((n + 1, 3), np.nan)
    radii = np.full(n + 1, np.nan)
    pos[present] = obstacle.positions_m[tau[present]]
    radii[present] = obstacle.radii_m[tau[present]]
    return Aligned(present=present, positions_m=pos, radii_m=radii, shift=shift)
