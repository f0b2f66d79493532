"""Traffic for the live service: when UAVs ask, and where they fly from and to.

Arrivals are a Poisson process (exponential gaps at ``rate_per_min``, seeded) over a session of
``duration_s`` seconds of the airspace clock, or an explicit list of request times. Each UAV
takes a start and a target from a *pool*: the scenario's own start/target pairs and, so that a
busy airspace does not run out of pads, their images under the 24 rotations of the cube (the
airspace is a cube centred at the origin, so a rotated pair is as valid as the original), or a
grid of pads on the cube's faces (:func:`grid_pool`), or -- when the scenario has vertiports --
every pair of two of its vertiports (:func:`vertiport_pool`; a vertiport is free while fewer
UAVs than its capacity use it, and the NM books its steps). A pad
and its target are in use from the request until the UAV's agent has exited (landed, or rejected),
and a UAV never takes a pair with a point near one in use: a UAV waiting on its pad is on the
ground, where no plan sees it, so nobody may land on it or share it. An arrival that finds no
free pair is skipped and counted. (Pads therefore depend on when earlier UAVs landed: the
request times are reproducible from the seed, the pads only as far as the timing is.) An arrival that finds every pad in use is skipped and counted.
"""

from __future__ import annotations

import itertools
import math
from typing import Sequence

import numpy as np

from atm4d.common.errors import ConfigError
from atm4d.common.types import UavRequest
from atm4d.common.vertiports import Vertiport, vertiport_at


def poisson_times(rate_per_min: float, duration_s: float, seed: int) -> list[float]:
    """Request times of a Poisson process of ``rate_per_min`` over ``[0, duration_s)``."""
    if not (rate_per_min > 0 and math.isfinite(rate_per_min)):
        raise ConfigError(f"the rate must be a number > 0 per minute, got {rate_per_min!r}")
    if not (duration_s > 0 and math.isfinite(duration_s)):
        raise ConfigError(f"the duration must be > 0 s, got {duration_s!r}")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x7AFF1C])
    times, t = [], 0.0
    while True:
        t += float(rng.exponential(60.0 / rate_per_min))
        if t >= duration_s:
            return times
        times.append(t)


def cube_rotations() -> list[np.ndarray]:
    """The 24 proper rotations of the cube (signed permutation matrices with determinant 1)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = np.zeros((3, 3))
            for row, (col, s) in enumerate(zip(perm, signs)):
                m[row, col] = s
            if round(np.linalg.det(m)) == 1:
                out.append(m)
    return out


def pad_pool(requests: Sequence[UavRequest], rotations: bool = True) -> list[tuple[tuple, tuple]]:
    """(start state, target) pairs: the requests' own and, with ``rotations``, their 24 images."""
    mats = cube_rotations() if rotations else [np.eye(3)]
    pool, seen = [], set()
    for m in mats:
        for r in requests:
            x = np.asarray(r.start_state, dtype=float)
            start = tuple(float(v) for v in np.concatenate([m @ x[:3], m @ x[3:]]))
            target = tuple(float(v) for v in m @ np.asarray(r.target_m, dtype=float))
            key = tuple(round(v, 6) for v in start[:3])
            if key not in seen:
                seen.add(key)
                pool.append((start, target))
    return pool


def grid_pool(half_edge_m: float, n: int, seed: int, targets_per_pad: int = 3,
              max_target_m: float = math.inf) -> list[tuple[tuple, tuple]]:
    """Pads on an ``n`` x ``n`` grid on each face of the cube (edges and corners once), each with
    ``targets_per_pad`` targets drawn (seeded) among the pads at least half an edge and at most
    ``max_target_m`` away (the caller's reach: a target beyond it has no plan); UAVs start at rest.
    A busy airspace needs more pads than a scenario's handful."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ConfigError(f"a pad grid needs n >= 2 points per face edge, got {n!r}")
    ticks = np.linspace(-half_edge_m, half_edge_m, n)
    pads = sorted({tuple(float(v) for v in p) for p in itertools.product(ticks, repeat=3)
                   if max(abs(v) for v in p) >= half_edge_m - 1e-9})
    pts = np.array(pads)
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x9A1D])
    pool = []
    for i, p in enumerate(pts):
        dist = np.linalg.norm(pts - p, axis=1)
        far = np.flatnonzero((dist >= half_edge_m) & (dist <= max_target_m))
        if len(far) == 0:
            continue
        for j in rng.choice(far, size=min(targets_per_pad, len(far)), replace=False):
            pool.append(((*pads[i], 0.0, 0.0, 0.0), pads[int(j)]))
    return pool


def vertiport_pool(vertiports: Sequence[Vertiport]) -> list[tuple[tuple, tuple]]:
    """(start, target) pairs between the scenario's vertiports: every ordered pair of two of them,
    starting at rest on the first pad."""
    return [((*a.position_m, 0.0, 0.0, 0.0), b.position_m) for a in vertiports for b in vertiports if a is not b]


def session_pool(requests: Sequence[UavRequest], params, pads: int | None, seed: int,
                 vertiports: Sequence[Vertiport] = ()) -> list[tuple[tuple, tuple]]:
    """The (start, target) pairs of a traffic session: with ``pads``, a seeded grid of pads whose
    targets are within the reach from rest with the force a plan may use (no plan could get
    further; ConfigError if no two pads are in reach); else the scenario's vertiports (every
    pair of two, :func:`vertiport_pool`) when it has at least two; else the scenario's pairs and
    their rotations."""
    if pads is None and len(vertiports) >= 2:
        return vertiport_pool(vertiports)
    if pads is None:
        return pad_pool(requests)
    from atm4d.common.planning.motion import travel_bound_m
    from atm4d.common.planning.tracking import planning_vehicle

    reach = float(travel_bound_m(planning_vehicle(params.vehicle, params), params.planning.dt_s,
                                 params.planning.horizon_steps, 0.0)[-1])
    pool = grid_pool(params.airspace.half_edge_m, pads, seed, max_target_m=reach)
    if not pool:
        raise ConfigError(f"--pads {pads}: no two pads within the reach ({reach:.0f} m) of each other")
    return pool


def choose_pair(pool: Sequence[tuple[tuple, tuple]], in_use: Sequence[Sequence[float]], d_min_m: float,
                rng: np.random.Generator, vertiports: Sequence[Vertiport] = ()) -> tuple[tuple, tuple] | None:
    """A (start, target) pair of ``pool`` whose start and target are both free, chosen at random;
    None if there is none. A point is free when it is at least ``d_min_m`` from every point
    ``in_use`` (the pads and targets of UAVs not yet gone) -- or, on one of ``vertiports``, when
    fewer than its ``capacity`` points in use are on it (the NM then books the pad's steps)."""
    used = np.asarray(in_use, dtype=float).reshape(-1, 3)

    def free_at(point: Sequence[float]) -> bool:
        if used.size == 0:
            return True
        pad = vertiport_at(point, vertiports)
        if pad is not None:
            return sum(pad.holds(u) for u in used) < pad.capacity
        return bool(np.linalg.norm(used - np.asarray(point[:3]), axis=1).min() >= d_min_m)

    free = [i for i, (start, target) in enumerate(pool) if free_at(start[:3]) and free_at(target)]
    if not free:
        return None
    return pool[free[int(rng.integers(len(free)))]]


def traffic_request(uav_id: str, pair: tuple[tuple, tuple], max_delay_steps: int) -> UavRequest:
    """The request of a UAV of the traffic: as soon as possible, at most ``max_delay_steps`` later
    (the live NM serves the window from the step the request arrives at)."""
    start, target = pair
    return UavRequest(uav_id, start, target, start_step=0, latest_step=int(max_delay_steps))
