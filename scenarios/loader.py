"""Scenario files (TOML) and their loader.

The user's reference, with an example, is docs/scenario-format.md (its test checks it names
every key below). A scenario is a TOML file with

* top-level keys ``name`` (default: the file's stem), ``description`` (default ``""``) and
  ``seed`` (int >= 0, default 0);
* optional tables ``[airspace]``, ``[vehicle]``, ``[safety]``, ``[planning]`` and ``[tracking]``
  whose keys override the fields of :class:`atm4d.common.params.Params` (defaults = Section 6.1);
* exactly one of

  - explicit ``[[uav]]`` entries with ``id`` (str), ``start`` (3 numbers, m) or ``from`` (a
    ``[[vertiport]]`` id: the start is its pad), ``target`` (3 numbers, m) or ``to`` (a vertiport
    id), and *at most one* of ``velocity`` (3 numbers, m/s) or ``speed_m_s``
    (number >= 0, direction towards the centre of the flying zone: velocity
    ``-s * p / |p|`` for a start ``p``); with neither the UAV starts at rest. Optional
    ``prev_control_n`` (3 numbers, N) and a ``[uav.vehicle]`` table whose keys override the
    scenario's ``[vehicle]`` for that UAV only. Optional departure window on the airspace
    clock: ``earliest_step`` (int >= 0, default 0) and ``latest_step`` (int >= earliest_step;
    with it, the UAV departs at the earliest feasible step of the window, see
    :mod:`atm4d.common.planning.slots`; a window needs the distributed mode);
  - a ``[generator]`` table (see below).

Optional ``[[obstacle]]`` tables (keys :data:`OBSTACLE_KEYS` by kind: a ``"box"`` with ``min_m``
and ``max_m``, a ``"prism"`` over a convex ``polygon_m`` from ``z_min_m`` to ``z_max_m``) and
``[[zone]]`` tables (keys :data:`ZONE_KEYS`: an ED-269 geofence in local metres over a convex
polygon or a circle, with its restriction, its authorised UAVs and its windows of steps) become
``Params.airspace.obstacles`` (:class:`atm4d.common.obstacles.Obstacle`): each obstacle, and each
window of a zone whose restriction constrains (:data:`atm4d.common.choices.CONSTRAINING_RESTRICTIONS`;
ids ``Z``, ``Z#2``, ...). A start or a target inside an obstacle that always binds its UAV is
refused.

Optional ``[[fault]]`` tables configure the transport fault injector for ``atm4d swarm``
(keys ``key``, ``delay``, ``drop``, ``dup``, ``reorder``, ``hold_s``; see :mod:`atm4d.common.wire.faults`);
``atm4d plan`` ignores them. Optional ``[[vertiport]]`` tables (keys ``id``, ``position_m``,
``capacity``, ``turnaround_steps``; :mod:`atm4d.common.vertiports`) are pads whose occupancy the
plans respect. An optional ``[traffic]`` table (keys :data:`TRAFFIC_KEYS`) says what
``atm4d traffic`` runs when its flags do not.

Every unknown key, at the top level, in any table, in a ``[[uav]]`` entry or in its
``[uav.vehicle]`` table, raises :class:`~atm4d.common.errors.ConfigError` naming the key and where it is.
Starts and targets must lie in the flying zone (``|coordinate| <= l/2``).

Generator ``kind = "pool"``
---------------------------
Keys: ``kind`` (``"pool"``), ``count`` (number of UAVs, >= 1), ``pool``, ``speed_min_m_s``
(default 0), ``speed_max_m_s`` (default 5), ``distinct_starts`` (default true),
``distinct_targets`` (default true), ``target_not_start`` (default true).

Pools (``h = l/2``, ``l = airspace.edge_m``), in this fixed order:

* ``"corners_edges_faces"`` (default): the 26 points of ``{-h, 0, h}^3`` without the centre,
  i.e. 8 corners, 12 edge midpoints and 6 face centres -- Section 6.1 lists the 9 points
  ``[h, {h,0,-h}, {h,0,-h}]`` of the face at +x and "similarly" on all six faces. Order:
  ``itertools.product((-h, 0, h), repeat=3)`` with ``(0, 0, 0)`` removed.
* ``"corners_faces"``: the 14 points of the paper's short wording ("the corners and the centre
  of each face"), i.e. the 8 corners then the 6 face centres, in the same product order.

Sampling rule, with ``rng = numpy.random.default_rng(seed)`` and ``n = len(pool)``; the three
draws are made in this order, from the one generator:

1. starts: ``rng.choice(n, size=count, replace=False)`` if ``distinct_starts`` (then
   ``count <= n``), else ``rng.integers(0, n, size=count)``; UAV ``k`` (ids ``uav1`` ..
   ``uavN``) starts at ``pool[starts[k]]``;
2. targets, for ``k = 0 .. count-1`` in turn: the candidates are the pool indices in increasing
   order, minus the targets already drawn (if ``distinct_targets``, i.e. without replacement),
   minus UAV ``k``'s own start (if ``target_not_start``); the target is
   ``candidates[rng.integers(0, len(candidates))]``. Only when the last UAVs are left with no
   candidate (possible only for ``count == n`` with both rules) are all targets drawn again,
   continuing the same generator stream;
3. speeds: ``rng.uniform(speed_min_m_s, speed_max_m_s, size=count)``; a UAV at ``p`` with
   speed ``s`` gets velocity ``-s * p / |p|`` (towards the centre).

The ``seed`` argument of :func:`load_scenario` overrides the file's ``seed``; so both the
generated UAVs and ``Scenario.seed`` (which the planner uses for ``order="random"``) follow it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from atm4d.common.errors import ConfigError
from atm4d.common.obstacles import ZONE_KEYS, Obstacle, zone_obstacles
from atm4d.common.params import SECTIONS, Params, Vehicle, section_from_dict
from atm4d.common.types import MAX_STEP, UavRequest, check_uav_id
from atm4d.common.vertiports import Vertiport, check_vertiports, vertiport_at, vertiport_from_dict
from atm4d.common.planning.motion import min_distance_m
from atm4d.scenarios.overrides import apply_overrides

__all__ = ["Scenario", "load_scenario", "load_zone", "list_scenarios", "pool_points", "POOLS", "scenario_path"]

TOP_KEYS = frozenset({"name", "description", "seed", "uav", "generator", "fault", "traffic", "obstacle", "zone",
                      "vertiport", *SECTIONS})
#: an ``[[obstacle]]`` table's keys, by kind
OBSTACLE_KEYS = {"box": frozenset({"id", "kind", "min_m", "max_m"}),
                 "prism": frozenset({"id", "kind", "polygon_m", "z_min_m", "z_max_m"})}
#: the optional ``[traffic]`` table: what ``atm4d traffic`` runs when its flags do not say
TRAFFIC_KEYS = frozenset({"rate_per_min", "duration_s", "times_s", "max_delay_s", "pads", "plant", "plant_share"})
UAV_KEYS = frozenset({"id", "start", "target", "from", "to", "velocity", "speed_m_s", "prev_control_n", "vehicle",
                      "earliest_step", "latest_step"})
GENERATOR_KEYS = frozenset(
    {"kind", "count", "pool", "speed_min_m_s", "speed_max_m_s", "distinct_starts", "distinct_targets", "target_not_start"}
)
GENERATOR_KINDS = ("pool",)
POOLS = ("corners_edges_faces", "corners_faces")
MAX_UAVS = 1000
_EDGE_TOL_M = 1e-9


@dataclass(frozen=True)
class Scenario:
    """A loaded scenario: parameters and the UAVs' requests, ready for the planner.

    Attributes
    ----------
    name, description : str
    params : Params
        The file's tables applied over the defaults (and any ``overrides``).
    requests : tuple of UavRequest
        In file order (generated UAVs: ``uav1`` .. ``uavN``).
    seed : int
        The effective seed (argument of :func:`load_scenario` if given, else the file's).
    source : Path or None
        The file the scenario was read from (None for :func:`scenario_from_dict`).
    faults : tuple of atm4d.common.wire.faults.FaultSpec
        The ``[[fault]]`` tables, in file order (used by ``atm4d swarm``).
    """

    name: str
    description: str
    params: Params
    requests: tuple[UavRequest, ...]
    seed: int
    source: Path | None = None
    faults: tuple[Any, ...] = ()
    traffic: Mapping[str, Any] = dataclasses.field(default_factory=dict)  # the [traffic] table, validated
    vertiports: tuple[Vertiport, ...] = ()  # the [[vertiport]] tables, in file order


# --------------------------------------------------------------------------- helpers


def _unknown(data: Mapping[str, Any], allowed: frozenset[str], where: str) -> None:
    unknown = set(data) - set(allowed)
    if unknown:
        raise ConfigError(f"unknown key(s) in {where}: {sorted(unknown)} (allowed: {sorted(allowed)})")


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _number(x: Any, what: str, minimum: float | None = None) -> float:
    if not _is_number(x):
        raise ConfigError(f"{what} must be a finite number, got {x!r}")
    if minimum is not None and x < minimum:
        raise ConfigError(f"{what} must be >= {minimum}, got {x!r}")
    return float(x)


def _vec3(x: Any, what: str) -> tuple[float, float, float]:
    if not isinstance(x, list) or len(x) != 3 or not all(_is_number(v) for v in x):
        raise ConfigError(f"{what} must be a list of 3 finite numbers, got {x!r}")
    return (float(x[0]), float(x[1]), float(x[2]))


def _bool(x: Any, what: str) -> bool:
    if not isinstance(x, bool):
        raise ConfigError(f"{what} must be true or false, got {x!r}")
    return x


def _seed(x: Any, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int) or x < 0:
        raise ConfigError(f"{what} must be an integer >= 0, got {x!r}")
    return x


def _step(x: Any, what: str) -> int:
    """A step of the airspace clock: an int in [0, MAX_STEP)."""
    if isinstance(x, bool) or not isinstance(x, int) or not 0 <= x < MAX_STEP:
        raise ConfigError(f"{what} must be an integer in [0, {MAX_STEP}), got {x!r}")
    return x


def _towards_centre(p: tuple[float, float, float], speed_m_s: float, what: str) -> tuple[float, float, float]:
    norm = math.sqrt(sum(c * c for c in p))
    if speed_m_s == 0.0:
        return (0.0, 0.0, 0.0)
    if norm == 0.0:
        raise ConfigError(f"{what}: speed_m_s needs a start away from the centre (direction undefined)")
    return tuple(-speed_m_s * c / norm + 0.0 for c in p)  # type: ignore[return-value]  # +0.0: no -0.0


def _check_in_zone(p: tuple[float, float, float], params: Params, what: str) -> None:
    h = params.airspace.half_edge_m
    if any(abs(c) > h + _EDGE_TOL_M for c in p):
        raise ConfigError(f"{what} {list(p)} lies outside the flying zone |coordinate| <= {h:g} m")


def pool_points(pool: str, edge_m: float) -> np.ndarray:
    """The candidate start/target points of a pool, in the documented fixed order, shape (n, 3)."""
    h = 0.5 * edge_m
    pts = [p for p in itertools.product((-h, 0.0, h), repeat=3) if any(c != 0.0 for c in p)]
    if pool == "corners_edges_faces":
        chosen = pts
    elif pool == "corners_faces":
        corners = [p for p in pts if all(c != 0.0 for c in p)]
        faces = [p for p in pts if sum(c != 0.0 for c in p) == 1]
        chosen = corners + faces
    else:
        raise ConfigError(f"[generator] pool must be one of {POOLS}, got {pool!r}")
    return np.array(chosen, dtype=float)


# --------------------------------------------------------------------------- UAV tables


def _end(entry: dict, point: str, pad: str, vertiports: Sequence[Vertiport], params: Params,
         where: str) -> tuple[float, float, float]:
    """A UAV's ``start`` (``target``), or the position of the vertiport its ``from`` (``to``) names."""
    if (point in entry) == (pad in entry):
        raise ConfigError(f"{where}: give exactly one of {point!r} or {pad!r} (a vertiport id)")
    if point in entry:
        p = _vec3(entry[point], f"{where} {point}")
        _check_in_zone(p, params, f"{where} {point}")
        return p
    found = next((v for v in vertiports if v.vertiport_id == entry[pad]), None)
    if found is None:
        raise ConfigError(f"{where}: {pad} = {entry[pad]!r} is not a [[vertiport]] id "
                          f"{[v.vertiport_id for v in vertiports]}")
    return found.position_m


def _vertiports(entries: Any, params: Params) -> tuple[Vertiport, ...]:
    """The ``[[vertiport]]`` tables: ids and positions distinct, pads in the flying zone."""
    if not isinstance(entries, list):
        raise ConfigError("[[vertiport]] must be an array of tables")
    out = check_vertiports(vertiport_from_dict(e, f"[[vertiport]] #{k}") for k, e in enumerate(entries, start=1))
    for v in out:
        _check_in_zone(v.position_m, params, f"[[vertiport]] {v.vertiport_id!r} position_m")
    return out


def _explicit_uavs(entries: Any, params: Params, vertiports: Sequence[Vertiport] = ()) -> tuple[UavRequest, ...]:
    if not isinstance(entries, list) or not entries:
        raise ConfigError("[[uav]] must be a non-empty array of tables")
    if len(entries) > MAX_UAVS:
        raise ConfigError(f"at most {MAX_UAVS} [[uav]] entries, got {len(entries)}")
    base_vehicle = dataclasses.asdict(params.vehicle)
    seen: set[str] = set()
    out = []
    for k, entry in enumerate(entries, start=1):
        where = f"[[uav]] #{k}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{where} must be a table")
        if "id" in entry and isinstance(entry["id"], str):
            where = f"[[uav]] #{k} (id {entry['id']!r})"
        _unknown(entry, UAV_KEYS, where)
        if "id" not in entry:
            raise ConfigError(f"{where}: missing required key 'id'")
        try:
            uav_id = check_uav_id(entry["id"])
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        if uav_id in seen:
            raise ConfigError(f"{where}: duplicate uav id {uav_id!r}")
        seen.add(uav_id)
        start = _end(entry, "start", "from", vertiports, params, where)
        target = _end(entry, "target", "to", vertiports, params, where)
        if "velocity" in entry and "speed_m_s" in entry:
            raise ConfigError(f"{where}: give either 'velocity' or 'speed_m_s', not both")
        if "velocity" in entry:
            velocity = _vec3(entry["velocity"], f"{where} velocity")
        elif "speed_m_s" in entry:
            speed = _number(entry["speed_m_s"], f"{where} speed_m_s", minimum=0.0)
            velocity = _towards_centre(start, speed, where)
        else:
            velocity = (0.0, 0.0, 0.0)
        prev = _vec3(entry["prev_control_n"], f"{where} prev_control_n") if "prev_control_n" in entry else None
        earliest = _step(entry["earliest_step"], f"{where} earliest_step") if "earliest_step" in entry else 0
        latest = _step(entry["latest_step"], f"{where} latest_step") if "latest_step" in entry else None
        if latest is not None and latest < earliest:
            raise ConfigError(f"{where}: latest_step {latest} is before earliest_step {earliest}")
        vehicle = None
        if "vehicle" in entry:
            overrides = entry["vehicle"]
            vwhere = f"[uav.vehicle] of {where}"
            if not isinstance(overrides, dict):
                raise ConfigError(f"{vwhere} must be a table")
            names = frozenset(f.name for f in dataclasses.fields(Vehicle))
            _unknown(overrides, names, vwhere)
            vehicle = section_from_dict(Vehicle, {**base_vehicle, **overrides}, vwhere)
        out.append(
            UavRequest(uav_id=uav_id, start_state=start + velocity, target_m=target, vehicle=vehicle, prev_control_n=prev,
                       start_step=earliest, latest_step=latest)
        )
    return tuple(out)


def _draw_targets(
    rng: np.random.Generator, starts: np.ndarray, n: int, distinct: bool, not_start: bool
) -> np.ndarray | None:
    taken: set[int] = set()
    targets = []
    for s in starts:
        cands = [i for i in range(n) if not (distinct and i in taken) and not (not_start and i == int(s))]
        if not cands:
            return None
        t = cands[int(rng.integers(0, len(cands)))]
        taken.add(t)
        targets.append(t)
    return np.array(targets, dtype=int)


def _generated_uavs(gen: Any, params: Params, seed: int) -> tuple[UavRequest, ...]:
    if not isinstance(gen, dict):
        raise ConfigError("[generator] must be a table")
    _unknown(gen, GENERATOR_KEYS, "[generator]")
    kind = gen.get("kind", "pool")
    if kind not in GENERATOR_KINDS:
        raise ConfigError(f"[generator] kind must be one of {GENERATOR_KINDS}, got {kind!r}")
    if "count" not in gen:
        raise ConfigError("[generator]: missing required key 'count'")
    count = gen["count"]
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_UAVS:
        raise ConfigError(f"[generator] count must be an integer in [1, {MAX_UAVS}], got {count!r}")
    pool_name = gen.get("pool", "corners_edges_faces")
    if not isinstance(pool_name, str):
        raise ConfigError(f"[generator] pool must be a string, got {pool_name!r}")
    pool = pool_points(pool_name, params.airspace.edge_m)
    n = len(pool)
    vmin = _number(gen.get("speed_min_m_s", 0.0), "[generator] speed_min_m_s", minimum=0.0)
    vmax = _number(gen.get("speed_max_m_s", 5.0), "[generator] speed_max_m_s", minimum=0.0)
    if vmax < vmin:
        raise ConfigError(f"[generator] speed_max_m_s ({vmax:g}) must be >= speed_min_m_s ({vmin:g})")
    distinct_starts = _bool(gen.get("distinct_starts", True), "[generator] distinct_starts")
    distinct_targets = _bool(gen.get("distinct_targets", True), "[generator] distinct_targets")
    not_start = _bool(gen.get("target_not_start", True), "[generator] target_not_start")
    for flag, name in ((distinct_starts, "distinct_starts"), (distinct_targets, "distinct_targets")):
        if flag and count > n:
            raise ConfigError(f"[generator] count {count} exceeds the {n} points of pool {pool_name!r} with {name}")
    if not_start and n < 2:
        raise ConfigError("[generator] target_not_start needs a pool of at least 2 points")

    rng = np.random.default_rng(seed)
    if distinct_starts:
        starts = rng.choice(n, size=count, replace=False)
    else:
        starts = rng.integers(0, n, size=count)
    targets = None
    for _ in range(10_000):  # a dead end needs count == n; each retry succeeds with prob. > 1/3
        targets = _draw_targets(rng, starts, n, distinct_targets, not_start)
        if targets is not None:
            break
    if targets is None:  # pragma: no cover - astronomically unlikely
        raise ConfigError("[generator] could not draw targets satisfying the rules")
    speeds = rng.uniform(vmin, vmax, size=count)

    out = []
    for k in range(count):
        p = tuple(float(c) for c in pool[int(starts[k])])
        v = _towards_centre(p, float(speeds[k]), f"[generator] uav{k + 1}")  # type: ignore[arg-type]
        out.append(UavRequest(uav_id=f"uav{k + 1}", start_state=p + v, target_m=tuple(pool[int(targets[k])])))
    return tuple(out)


# --------------------------------------------------------------------------- public API


def scenario_from_dict(
    data: Mapping[str, Any],
    *,
    seed: int | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    default_name: str = "scenario",
    source: Path | None = None,
) -> Scenario:
    """Build a :class:`Scenario` from the parsed TOML mapping (see the module docstring).

    ``overrides`` (``{"planning": {"time_limit_s": 5}}``) are applied with :meth:`Params.replace`
    after the file's tables and *before* the UAVs are built, so a generator follows an
    overridden ``airspace.edge_m`` and per-UAV ``[uav.vehicle]`` tables extend the overridden
    vehicle.
    """
    if not isinstance(data, Mapping):
        raise ConfigError("a scenario must be a TOML table")
    _unknown(data, TOP_KEYS, "the scenario's top level")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"name must be a non-empty string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"description must be a string, got {description!r}")
    file_seed = _seed(data.get("seed", 0), "seed")
    eff_seed = file_seed if seed is None else _seed(seed, "seed argument")

    if isinstance(data.get("airspace"), Mapping) and "obstacles" in data["airspace"]:
        raise ConfigError("[airspace] obstacles is not a scenario key: give [[obstacle]] and [[zone]] tables")
    sections = {sec: section_from_dict(cls, data.get(sec, {}), f"[{sec}]") for sec, cls in SECTIONS.items()}
    params = Params(**sections)
    if overrides:
        params = apply_overrides(params, overrides)
    statics = _obstacles(data.get("obstacle", [])) + _zones(data.get("zone", []))
    if statics:
        params = params.replace(airspace={"obstacles": statics})

    has_uav, has_gen = "uav" in data, "generator" in data
    if has_uav == has_gen:
        raise ConfigError("a scenario needs exactly one of [[uav]] entries or a [generator] table")
    vertiports = _vertiports(data.get("vertiport", []), params)
    if has_uav:
        requests = _explicit_uavs(data["uav"], params, vertiports)
    else:
        requests = _generated_uavs(data["generator"], params, eff_seed)
    _check_starts_apart(requests, params, vertiports)
    _check_outside_obstacles(requests, params)
    faults = _faults(data.get("fault", []))
    _check_tracking(params, requests)
    return Scenario(name=name, description=description, params=params, requests=requests, seed=eff_seed,
                    source=source, faults=faults, traffic=_traffic(data.get("traffic", {})), vertiports=vertiports)


def _check_starts_apart(requests: Sequence[UavRequest], params: Params, vertiports: Sequence[Vertiport] = ()) -> None:
    """Two UAVs that depart together from starts within d_min of each other collide at their
    departure whatever is planned: a bad scenario, refused when it loads (as the planner would
    refuse the second of them). UAVs departing at other steps (or with a departure window) may
    share a pad: the planner sees where the earlier one is when the later one leaves. Two that
    depart from one vertiport are the pad's to order (its capacity refuses the later one, by name)."""
    starts = [np.array(r.start_state[:3]) for r in requests]
    vehicles = [r.vehicle or params.vehicle for r in requests]
    fixed = [r.latest_step is None or r.latest_step == r.start_step for r in requests]
    for a in range(len(requests)):
        for b in range(a + 1, len(requests)):
            if not (fixed[a] and fixed[b] and requests[a].start_step == requests[b].start_step):
                continue
            pad = vertiport_at(starts[a], vertiports)
            if pad is not None and pad.holds(starts[b]):
                continue
            gap = float(np.linalg.norm(starts[a] - starts[b]))
            d_min = min_distance_m(vehicles[a], vehicles[b], params.safety)
            if gap < d_min:
                raise ConfigError(f"UAVs {requests[a].uav_id!r} and {requests[b].uav_id!r} start {gap:.2f} m apart, "
                                  f"within d_min = {d_min:g} m of each other (they would collide at t = 0)")


def _array_of_tables(entries: Any, what: str) -> list:
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ConfigError(f"[[{what}]] must be an array of tables")
    return entries


def _entry_where(what: str, k: int, entry: Mapping[str, Any]) -> str:
    ident = entry.get("id")
    return f"[[{what}]] #{k}" + (f" (id {ident!r})" if isinstance(ident, str) else "")


def _obstacles(entries: Any) -> tuple[Obstacle, ...]:
    """The ``[[obstacle]]`` tables: boxes (``min_m``, ``max_m``) and prisms over a convex polygon."""
    out = []
    for k, entry in enumerate(_array_of_tables(entries, "obstacle"), start=1):
        where = _entry_where("obstacle", k, entry)
        kind = entry.get("kind")
        if kind not in OBSTACLE_KEYS:
            raise ConfigError(f"{where}: kind must be one of {sorted(OBSTACLE_KEYS)}, got {kind!r}")
        _unknown(entry, OBSTACLE_KEYS[kind], where)
        missing = sorted(OBSTACLE_KEYS[kind] - set(entry))
        if missing:
            raise ConfigError(f"{where}: missing required key(s) {missing}")
        try:
            if kind == "box":
                out.append(Obstacle.box(entry["id"], entry["min_m"], entry["max_m"]))
            else:
                out.append(Obstacle(entry["id"], "prism", entry["polygon_m"], entry["z_min_m"], entry["z_max_m"]))
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    return tuple(out)


def _zones(entries: Any) -> tuple[Obstacle, ...]:
    """The ``[[zone]]`` tables (geofences in local metres), each by
    :func:`atm4d.common.obstacles.zone_obstacles` (the one recipe a published zone follows too)."""
    out: list[Obstacle] = []
    for k, entry in enumerate(_array_of_tables(entries, "zone"), start=1):
        out += zone_obstacles(entry, _entry_where("zone", k, entry))
    return tuple(out)


def load_zone(path: str | Path) -> dict[str, Any]:
    """A zone file: one ``[[zone]]`` table in local metres as a JSON object (what ``atm4d zones
    publish`` and ``atm4d traffic --zone-at`` publish); ConfigError if it cannot be read or is
    not a zone :func:`~atm4d.common.obstacles.zone_obstacles` takes."""
    import json

    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not JSON: {exc}") from None
    zone_obstacles(data, f"zone file {str(path)!r}")
    return data


def _check_outside_obstacles(requests: Sequence[UavRequest], params: Params) -> None:
    """A start or a target inside an obstacle that binds its UAV at every step cannot be flown:
    refused when the scenario loads."""
    for req in requests:
        for ob in params.airspace.binding(req.uav_id):
            if ob.active_steps is not None:
                continue
            for what, point in (("start", req.start_state[:3]), ("target", req.target_m)):
                if ob.signed_distance_m(np.array([point]))[0] < 0:
                    raise ConfigError(f"uav {req.uav_id!r}: its {what} {list(point)} lies inside obstacle {ob.id!r}")


def _check_tracking(params: Params, requests: Any) -> None:
    """Under closed loop, every vehicle's gain must stabilise it and leave force for the plan:
    refused here, before any work starts, rather than at the first solve."""
    if params.safety.uncertainty != "closed_loop":
        return
    from atm4d.common.planning.tracking import tracking_model

    for vehicle in {r.vehicle or params.vehicle for r in requests} | {params.vehicle}:
        tracking_model(vehicle, params)


def _traffic(table: Any) -> dict[str, Any]:
    """The ``[traffic]`` table: rates and durations > 0, request times >= 0, a pad grid >= 2, a
    plant spec that parses, a share in [0, 1]."""
    if not isinstance(table, Mapping):
        raise ConfigError("[traffic] must be a table")
    _unknown(table, TRAFFIC_KEYS, "[traffic]")
    out: dict[str, Any] = {}
    for key in ("rate_per_min", "duration_s"):
        if key in table:
            out[key] = _number(table[key], f"[traffic].{key}")
            if out[key] <= 0:
                raise ConfigError(f"[traffic].{key} must be > 0, got {table[key]!r}")
    if "max_delay_s" in table:
        out["max_delay_s"] = _number(table["max_delay_s"], "[traffic].max_delay_s", minimum=0.0)
    if "times_s" in table:
        times = table["times_s"]
        if not isinstance(times, list) or not times:
            raise ConfigError("[traffic].times_s must be a non-empty list of seconds")
        out["times_s"] = [_number(t, "[traffic].times_s[]", minimum=0.0) for t in times]
    if "pads" in table:
        n = table["pads"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            raise ConfigError(f"[traffic].pads must be an int >= 2, got {n!r}")
        out["pads"] = n
    if "plant" in table:
        from atm4d.common.planning.plants import parse_plant_spec

        if not isinstance(table["plant"], str):
            raise ConfigError("[traffic].plant must be a spec string, e.g. \"drag=0.3,gust=3m/s\"")
        parse_plant_spec(f"x:{table['plant']}")
        out["plant"] = table["plant"]
    if "plant_share" in table:
        share = _number(table["plant_share"], "[traffic].plant_share", minimum=0.0)
        if share > 1:
            raise ConfigError(f"[traffic].plant_share must be in [0, 1], got {share!r}")
        out["plant_share"] = share
    return out


def _faults(entries: Any) -> tuple[Any, ...]:
    from atm4d.common.wire.faults import fault_from_dict

    if not isinstance(entries, list):
        raise ConfigError("[[fault]] must be an array of tables")
    return tuple(fault_from_dict(e, f"[[fault]] #{k}") for k, e in enumerate(entries, start=1))


def _packaged() -> dict[str, Any]:
    root = resources.files(__package__)
    return {p.name[: -len(".toml")]: p for p in root.iterdir() if p.name.endswith(".toml") and p.is_file()}


def list_scenarios() -> list[str]:
    """Names of the packaged scenarios (files ``scenarios/*.toml``), sorted."""
    return sorted(_packaged())


def scenario_path(path_or_name: str | Path) -> Path:
    """Resolve a file path, or a bare name (``toy_6_2``) of a packaged scenario, to a file."""
    p = Path(path_or_name)
    if p.is_file():
        return p
    name = str(path_or_name)
    packaged = _packaged()
    if name in packaged and "/" not in name:
        return Path(str(packaged[name]))
    if name.endswith(".toml") or "/" in name or p.exists():
        raise ConfigError(f"scenario file {name!r} not found")
    raise ConfigError(f"unknown scenario {name!r}: not a file and not a packaged scenario {sorted(packaged)}")


def load_scenario(
    path_or_name: str | Path,
    seed: int | None = None,
    *,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
) -> Scenario:
    """Load a scenario file, or a packaged scenario by bare name.

    Parameters
    ----------
    path_or_name : str or Path
        A TOML file, or the name of a packaged scenario (see :func:`list_scenarios`).
    seed : int, optional
        Overrides the file's ``seed`` (generator draws and ``Scenario.seed``).
    overrides : mapping, optional
        ``{section: {field: value}}`` applied to the parameters before the UAVs are built.

    Returns
    -------
    Scenario

    Raises
    ------
    ConfigError
        Unknown scenario, unreadable or invalid TOML, an unknown key anywhere (the message names
        the key and its table), or an invalid value.

    Notes
    -----
    Generated UAVs follow the sampling rule of the module docstring exactly: with
    ``rng = numpy.random.default_rng(seed)``, starts are drawn without replacement from the pool,
    then each UAV's target without replacement from the pool minus its own start, then the
    speeds uniform in ``[speed_min_m_s, speed_max_m_s]``, directed towards the centre.
    """
    path = scenario_path(path_or_name)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    try:
        return scenario_from_dict(data, seed=seed, overrides=overrides, default_name=path.stem, source=path)
    except ConfigError as exc:
        raise ConfigError(f"{path.name}: {exc}") from None
