"""Conformance monitoring of the live service: is each flying UAV where its committed plan says?

The NM compares every telemetry sample with the committed mean at that step of the plan. The
1-eps region of the chance constraint (Eq. 5) is the ellipsoid of the deviation's covariance;
the plan carries its circumscribed sphere, radius ``r_t = sqrt(K_eps lambda_max(M_t))`` (the
tube under closed loop), which equals the ellipsoid when Sigma_alpha is isotropic (the paper's
case) and contains it otherwise, so a sample outside the sphere is outside the ellipsoid too.
``conformance_steps`` consecutive samples outside make the UAV *non-conforming* (ASTM F3548's
term); the NM then announces it once, with the measured state.

Independently the monitor keeps what the airspace actually flew (:class:`FlownSeparation`): the
smallest distance between any two UAVs' *telemetry* positions at the same step of the clock,
and every pair closer than its d_min (a collision); with static obstacles also the smallest gap
between a flown chassis and an obstacle that binds the UAV and is active at that step, and every
sample whose chassis is inside one (a collision with an obstacle).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from atm4d.common.obstacles import Obstacle
from atm4d.common.types import UavPlan

#: a sample at a step whose radius is 0 (the fixed start) may differ from the mean by rounding only
START_TOLERANCE_M = 1e-3


def deviation(plan: UavPlan, step: int, position_m: Sequence[float]) -> tuple[float, float]:
    """(distance from the plan's mean position at local ``step``, the plan's radius there)."""
    row = min(int(step), plan.horizon_steps)
    dev = float(np.linalg.norm(np.asarray(position_m, dtype=float)[:3] - plan.mean_states[row][:3]))
    return dev, float(plan.radii_m[row])


def outside(dev_m: float, radius_m: float) -> bool:
    """Whether a sample ``dev_m`` from the mean lies outside the sphere of ``radius_m``."""
    return dev_m > (radius_m if radius_m > 0 else START_TOLERANCE_M)


@dataclass
class Track:
    """One UAV's conformance: consecutive samples outside, whether it has been flagged."""

    outside_run: int = 0
    samples: int = 0
    flagged_at: int | None = None  # absolute step of the detection
    first_outside: int | None = None  # absolute step of the first sample of the run that was flagged
    max_ratio: float = 0.0


@dataclass(frozen=True)
class Verdict:
    """A UAV has just become non-conforming at absolute ``step``."""

    uav_id: str
    step: int
    deviation_m: float
    radius_m: float
    samples: int  # consecutive samples outside
    first_outside: int  # absolute step of the first of them


class ConformanceMonitor:
    """Per UAV, counts consecutive samples outside the plan's sphere; reports once per UAV."""

    def __init__(self, steps_needed: int) -> None:
        self.steps_needed = int(steps_needed)
        self.tracks: dict[str, Track] = {}

    def observe(self, uav_id: str, plan: UavPlan, local_step: int, position_m: Sequence[float]) -> Verdict | None:
        """One telemetry sample of ``uav_id`` at its plan's ``local_step``; a Verdict when it
        makes the UAV non-conforming (once), else None."""
        tr = self.tracks.setdefault(uav_id, Track())
        tr.samples += 1
        dev, r = deviation(plan, local_step, position_m)
        if r > 0:
            tr.max_ratio = max(tr.max_ratio, dev / r)
        if not outside(dev, r):
            tr.outside_run = 0
            return None
        tr.outside_run += 1
        absolute = plan.start_step + int(local_step)
        if tr.outside_run == 1:
            tr.first_outside = absolute
        if tr.flagged_at is not None or tr.outside_run < self.steps_needed:
            return None
        tr.flagged_at = absolute
        return Verdict(uav_id, absolute, dev, r, tr.outside_run, int(tr.first_outside))

    @property
    def non_conforming(self) -> list[str]:
        return [u for u, t in self.tracks.items() if t.flagged_at is not None]


class FlownSeparation:
    """The smallest distance between flown positions at the same step, and the collisions.

    Samples are kept per absolute step until :meth:`fold` closes the steps before a given one
    (the NM does so a few steps behind its clock, so late samples of a step still count).
    """

    def __init__(self, d_min: Callable[[str, str], float], obstacles: Sequence[Obstacle] = (),
                 chassis_m: Callable[[str], float] | None = None) -> None:
        self._d_min = d_min
        self._obstacles = tuple(obstacles)
        self._chassis_m = chassis_m or (lambda uav_id: 0.0)
        self.min_obstacle_gap_m = math.inf  # smallest chassis-to-obstacle gap flown
        self.min_obstacle: tuple[str, str, int] | None = None  # (obstacle, uav, step) of it
        self.obstacle_collisions: list[tuple[str, str, int, float]] = []
        self._open: dict[int, dict[str, np.ndarray]] = {}
        self.min_distance_m = math.inf
        self.min_pair: tuple[str, str, int] | None = None
        self.min_margin_m = math.inf  # smallest distance - d_min of the pair
        self.collisions: list[tuple[str, str, int, float]] = []
        self.pair_steps = 0
        self.uav_steps = 0  # flown (UAV, step) samples: their mean per step is the traffic airborne
        self.last_flown_step = -1  # the last step with a sample (-1: none yet)
        self.peak_airborne = 0
        self.landed: dict[str, int] = {}

    def add_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """Obstacles added to the airspace during the session (a published zone) count from now on."""
        self._obstacles += tuple(obstacles)

    def airborne(self, through_step: int | None = None) -> tuple[int, int]:
        """``(UAV samples, steps)`` of the mean airborne count: the folded steps, and with
        ``through_step`` the open steps up to it too (those whose samples are all in), without
        folding them; the steps run from 0 to the last with a sample."""
        samples, last = self.uav_steps, self.last_flown_step
        if through_step is not None:
            for step, pos in self._open.items():
                if step <= through_step:
                    samples += len(pos)
                    last = max(last, step)
        return samples, last + 1

    def add(self, step: int, uav_id: str, position_m: Sequence[float]) -> None:
        self._open.setdefault(int(step), {})[uav_id] = np.asarray(position_m, dtype=float)[:3]

    def fold(self, before_step: int) -> None:
        """Close every step before ``before_step``: its pairs count, its samples are dropped."""
        for step in sorted(s for s in self._open if s < before_step):
            pos = self._open.pop(step)
            ids = sorted(pos)
            if self._obstacles:
                self._fold_obstacles(step, pos)
            self.uav_steps += len(ids)
            self.last_flown_step = max(self.last_flown_step, step)
            self.peak_airborne = max(self.peak_airborne, len(ids))
            for i, a in enumerate(ids):
                for b in ids[i + 1:]:
                    d = float(np.linalg.norm(pos[a] - pos[b]))
                    self.pair_steps += 1
                    dm = self._d_min(a, b)
                    if d < self.min_distance_m:
                        self.min_distance_m, self.min_pair = d, (a, b, step)
                    self.min_margin_m = min(self.min_margin_m, d - dm)
                    if d < dm:
                        self.collisions.append((a, b, step, d))

    def _fold_obstacles(self, step: int, pos: dict[str, np.ndarray]) -> None:
        for ob in self._obstacles:
            if not ob.active_at(step):
                continue
            for uid, p in pos.items():
                if not ob.binds(uid):
                    continue
                gap = float(ob.signed_distance_m(p[None, :])[0]) - self._chassis_m(uid)
                if gap < self.min_obstacle_gap_m:
                    self.min_obstacle_gap_m, self.min_obstacle = gap, (ob.id, uid, step)
                if gap < 0.0:
                    self.obstacle_collisions.append((ob.id, uid, step, gap))

    def as_dict(self) -> dict:
        out = {"min_flown_distance_m": None if math.isinf(self.min_distance_m) else self.min_distance_m,
               "min_pair": None if self.min_pair is None else list(self.min_pair),
               "min_margin_to_d_min_m": None if math.isinf(self.min_margin_m) else self.min_margin_m,
               "collisions": len(self.collisions), "pair_steps": self.pair_steps, "landed": len(self.landed),
               "uav_steps": self.uav_steps, "peak_airborne": self.peak_airborne}
        if self._obstacles:  # (a summary of an empty airspace stays what it was)
            out.update(min_obstacle_gap_m=None if math.isinf(self.min_obstacle_gap_m) else self.min_obstacle_gap_m,
                       min_obstacle=None if self.min_obstacle is None else list(self.min_obstacle),
                       obstacle_collisions=len(self.obstacle_collisions))
        return out
