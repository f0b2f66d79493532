"""Static obstacles of the airspace: buildings and the geofences that constrain a UAV.

An :class:`Obstacle` is a vertical prism over a convex polygon (an axis-aligned box is the prism
over its rectangle), active at every step of the airspace clock or only in one window of steps,
and binding every UAV except the ``exempt`` ones (the vehicles a ``REQ_AUTHORISATION`` zone
authorises). It gives the two geometric views the rest of atm4d needs:

* :meth:`Obstacle.half_spaces` -- outward unit normals ``n_k`` and offsets ``h_k`` with the solid
  ``{x : n_k . x <= h_k for all k}`` (the polygon's edges, the top and the bottom). A point with
  ``n_k . x >= h_k + rho`` for some face k lies at least ``rho`` from the solid, so the planner's
  disjunction over the faces keeps a mean that far away (conservatively: the region it excludes,
  the faces pushed out by ``rho``, contains the solid inflated by a ball of radius ``rho``).
* :meth:`Obstacle.signed_distance_m` -- the exact Euclidean distance from points to the solid,
  negative inside (minus the depth), which the validator and the Monte Carlo use.

The plan file and the network carry obstacles as :meth:`Obstacle.to_dict` (boxes with
``min_m``/``max_m``, prisms with ``polygon_m``/``z_min_m``/``z_max_m``) and read them back with
:func:`obstacle_from_dict`, which refuses malformed input with a ConfigError naming the entry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from atm4d.common.choices import CONSTRAINING_RESTRICTIONS, ZONE_RESTRICTIONS
from atm4d.common.errors import ConfigError

OBSTACLE_KINDS = ("box", "prism")
#: the keys of an obstacle's dict (plan file, messages), by kind, the optional ones last
BOX_KEYS = ("id", "kind", "min_m", "max_m", "active_steps", "exempt", "source")
PRISM_KEYS = ("id", "kind", "polygon_m", "z_min_m", "z_max_m", "active_steps", "exempt", "source")
#: what a building is; a geofence's source is ``"zone <RESTRICTION>"``
BUILDING = "building"
MAX_POLYGON_VERTICES = 256
#: a geofence's keys (a scenario's ``[[zone]]`` table, a published zone): ED-269 in local metres
ZONE_KEYS = frozenset({"id", "name", "restriction", "authorised", "polygon_m", "circle_centre_m", "circle_radius_m",
                       "z_min_m", "z_max_m", "active_steps"})
#: a circular zone is planned as the regular polygon of this many sides circumscribed about it
CIRCLE_SIDES = 16
_CONVEX_TOL = 1e-9


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _polygon(points: Any, where: str) -> tuple[tuple[float, float], ...]:
    """A strictly convex polygon, counter-clockwise (a clockwise one is reversed)."""
    if isinstance(points, (str, bytes)) or not isinstance(points, Sequence) or not \
            3 <= len(points) <= MAX_POLYGON_VERTICES:
        raise ConfigError(f"{where}: polygon_m must be a list of 3 to {MAX_POLYGON_VERTICES} [x, y] points")
    pts = []
    for p in points:
        if isinstance(p, (str, bytes)) or not isinstance(p, Sequence) or len(p) != 2 or not all(map(_finite, p)):
            raise ConfigError(f"{where}: polygon_m points must be [x, y] pairs of finite numbers, got {p!r}")
        pts.append((float(p[0]), float(p[1])))
    xy = np.array(pts)
    nxt = np.roll(xy, -1, axis=0)
    area2 = float(np.sum(xy[:, 0] * nxt[:, 1] - nxt[:, 0] * xy[:, 1]))
    if area2 < 0:
        pts.reverse()
        xy = xy[::-1]
    edges = np.roll(xy, -1, axis=0) - xy
    scale = max(1.0, float(np.abs(xy).max()))
    cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    if abs(area2) <= _CONVEX_TOL * scale * scale or np.any(cross <= _CONVEX_TOL * scale * scale):
        raise ConfigError(f"{where}: polygon_m is not a strictly convex polygon (a repeated, collinear or "
                          f"reflex vertex)")
    # every vertex turns left and the exterior angles add up to one turn: convex, not self-crossing
    nxt_e = np.roll(edges, -1, axis=0)
    turning = float(np.sum(np.arctan2(cross, np.einsum("ij,ij->i", edges, nxt_e))))
    if abs(turning - 2 * math.pi) > 1e-6:
        raise ConfigError(f"{where}: polygon_m is not convex (its edges wind round more than once)")
    return tuple(pts)


def _window(value: Any, where: str) -> tuple[int, int] | None:
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2 or \
            not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value):
        raise ConfigError(f"{where}: active_steps must be [a, b], two integer steps >= 0, got {value!r}")
    a, b = int(value[0]), int(value[1])
    if a > b:
        raise ConfigError(f"{where}: active_steps window [{a}, {b}] ends before it starts")
    return (a, b)


@dataclass(frozen=True)
class Obstacle:
    """A convex prism (``kind`` ``"box"``: axis-aligned) the UAVs' safety regions must keep out of.

    ``polygon_m`` is the footprint, counter-clockwise; ``z_min_m`` < ``z_max_m`` its vertical
    extent; ``active_steps`` the inclusive window of airspace-clock steps in which it binds (None:
    always); ``exempt`` the UAV ids it does not bind; ``source`` what it stands for
    (``"building"``, or ``"zone PROHIBITED"`` ...).
    """

    id: str
    kind: str
    polygon_m: tuple[tuple[float, float], ...]
    z_min_m: float
    z_max_m: float
    active_steps: tuple[int, int] | None = None
    exempt: tuple[str, ...] = ()
    source: str = BUILDING

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id or len(self.id) > 128:
            raise ConfigError(f"obstacle id must be a non-empty string of at most 128 characters, got {self.id!r}")
        where = f"obstacle {self.id!r}"
        if self.kind not in OBSTACLE_KINDS:
            raise ConfigError(f"{where}: kind must be one of {OBSTACLE_KINDS}, got {self.kind!r}")
        poly = _polygon(self.polygon_m, where)
        if self.kind == "box":
            xs, ys = sorted({p[0] for p in poly}), sorted({p[1] for p in poly})
            if len(poly) != 4 or len(xs) != 2 or len(ys) != 2:
                raise ConfigError(f"{where}: a box's footprint must be an axis-aligned rectangle")
        object.__setattr__(self, "polygon_m", poly)
        for name in ("z_min_m", "z_max_m"):
            if not _finite(getattr(self, name)):
                raise ConfigError(f"{where}: {name} must be a finite number, got {getattr(self, name)!r}")
            object.__setattr__(self, name, float(getattr(self, name)))
        if not self.z_min_m < self.z_max_m:
            raise ConfigError(f"{where}: its bottom {self.z_min_m:g} m is not below its top {self.z_max_m:g} m")
        object.__setattr__(self, "active_steps", _window(self.active_steps, where))
        ex = self.exempt
        if isinstance(ex, (str, bytes)) or not isinstance(ex, Sequence) or not all(isinstance(u, str) for u in ex):
            raise ConfigError(f"{where}: exempt must be a list of UAV ids, got {ex!r}")
        object.__setattr__(self, "exempt", tuple(ex))
        if not isinstance(self.source, str) or not self.source:
            raise ConfigError(f"{where}: source must be a non-empty string, got {self.source!r}")

    @classmethod
    def box(cls, id: str, min_m: Sequence[float], max_m: Sequence[float], **kw: Any) -> "Obstacle":
        """The axis-aligned box ``min_m`` .. ``max_m`` (each [x, y, z])."""
        where = f"obstacle {id!r}"
        for name, v in (("min_m", min_m), ("max_m", max_m)):
            if isinstance(v, (str, bytes)) or not isinstance(v, Sequence) or len(v) != 3 or not all(map(_finite, v)):
                raise ConfigError(f"{where}: {name} must be [x, y, z], three finite numbers, got {v!r}")
        lo, hi = [float(c) for c in min_m], [float(c) for c in max_m]
        for axis, a, b in zip("xyz", lo, hi):
            if not a < b:
                raise ConfigError(f"{where}: min_m {axis} = {a:g} is not below max_m {axis} = {b:g}")
        rect = ((lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1]))
        return cls(id, "box", rect, lo[2], hi[2], **kw)

    @property
    def min_m(self) -> tuple[float, float, float]:
        """The lower corner of its bounding box (a box's own corner)."""
        xy = np.array(self.polygon_m)
        return (float(xy[:, 0].min()), float(xy[:, 1].min()), self.z_min_m)

    @property
    def max_m(self) -> tuple[float, float, float]:
        xy = np.array(self.polygon_m)
        return (float(xy[:, 0].max()), float(xy[:, 1].max()), self.z_max_m)

    def binds(self, uav_id: str) -> bool:
        """Whether it constrains UAV ``uav_id`` (at the steps it is active)."""
        return uav_id not in self.exempt

    def active_at(self, step: int) -> bool:
        """Whether it binds at ``step`` of the airspace clock."""
        return self.active_steps is None or self.active_steps[0] <= step <= self.active_steps[1]

    def active_mask(self, steps: np.ndarray) -> np.ndarray:
        """:meth:`active_at` for an array of airspace-clock steps."""
        steps = np.asarray(steps)
        if self.active_steps is None:
            return np.ones(steps.shape, dtype=bool)
        return (steps >= self.active_steps[0]) & (steps <= self.active_steps[1])

    def half_spaces(self) -> tuple[np.ndarray, np.ndarray]:
        """Outward unit normals (n, 3) and offsets (n,): the solid is ``normals @ x <= offsets``.

        The polygon's edges first (horizontal normals), then the top (+z) and the bottom (-z)."""
        xy = np.array(self.polygon_m)
        edges = np.roll(xy, -1, axis=0) - xy
        lengths = np.linalg.norm(edges, axis=1)
        side = np.column_stack([edges[:, 1] / lengths, -edges[:, 0] / lengths, np.zeros(len(xy))])
        normals = np.vstack([side, [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]])
        offsets = np.concatenate([np.einsum("ij,ij->i", side[:, :2], xy), [self.z_max_m, -self.z_min_m]])
        return normals, offsets

    def signed_distance_m(self, points: np.ndarray) -> np.ndarray:
        """Exact Euclidean distance from each point (k, 3) to the solid; minus the depth inside.

        The solid is the product of the polygon and the interval [z_min, z_max], so outside it the
        distance is the norm of the two distances (horizontal to the polygon, vertical to the
        interval), and inside it the depth is the smaller of the two depths."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        q = pts[:, :2]
        xy = np.array(self.polygon_m)
        b = np.roll(xy, -1, axis=0)
        e = b - xy  # (m, 2)
        rel = q[:, None, :] - xy[None, :, :]  # (k, m, 2)
        s = np.clip(np.einsum("kmi,mi->km", rel, e) / np.einsum("mi,mi->m", e, e), 0.0, 1.0)
        seg = np.linalg.norm(rel - s[:, :, None] * e[None, :, :], axis=2).min(axis=1)
        normals, offsets = self.half_spaces()
        side = q @ normals[:-2, :2].T - offsets[:-2]  # (k, m): > 0 outside that edge
        inside_h = np.all(side <= 0.0, axis=1)
        horizontal = np.where(inside_h, side.max(axis=1), seg)
        z = pts[:, 2]
        vertical = np.maximum(self.z_min_m - z, z - self.z_max_m)
        outside = np.hypot(np.maximum(horizontal, 0.0), np.maximum(vertical, 0.0))
        return outside + np.minimum(np.maximum(horizontal, vertical), 0.0)

    def to_dict(self) -> dict[str, Any]:
        """The plan file's and the messages' form (``kind`` box: ``min_m``/``max_m``)."""
        out: dict[str, Any] = {"id": self.id, "kind": self.kind}
        if self.kind == "box":
            out["min_m"], out["max_m"] = list(self.min_m), list(self.max_m)
        else:
            out["polygon_m"] = [list(p) for p in self.polygon_m]
            out["z_min_m"], out["z_max_m"] = self.z_min_m, self.z_max_m
        out["active_steps"] = None if self.active_steps is None else list(self.active_steps)
        out["exempt"] = list(self.exempt)
        out["source"] = self.source
        return out


def obstacle_from_dict(data: Any, where: str) -> Obstacle:
    """The :class:`Obstacle` of :meth:`Obstacle.to_dict`'s form (``exempt``, ``source`` and
    ``active_steps`` optional); ConfigError naming ``where`` on anything else."""
    if isinstance(data, Obstacle):
        return data
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a table, got {type(data).__name__}")
    ident = data.get("id")
    if isinstance(ident, str):
        where = f"{where} (id {ident!r})"
    kind = data.get("kind")
    if kind not in OBSTACLE_KINDS:
        raise ConfigError(f"{where}: kind must be one of {OBSTACLE_KINDS}, got {kind!r}")
    keys = BOX_KEYS if kind == "box" else PRISM_KEYS
    unknown = set(data) - set(keys)
    if unknown:
        raise ConfigError(f"unknown key(s) in {where}: {sorted(unknown)} (allowed: {sorted(keys)})")
    required = keys[:4] if kind == "box" else keys[:5]
    missing = [k for k in required if k not in data]
    if missing:
        raise ConfigError(f"{where}: missing required key(s) {missing}")
    extra = {k: data[k] for k in ("active_steps", "exempt", "source") if k in data}
    try:
        if kind == "box":
            return Obstacle.box(ident, data["min_m"], data["max_m"], **extra)
        return Obstacle(ident, "prism", data["polygon_m"], data["z_min_m"], data["z_max_m"], **extra)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def circumscribed_polygon(centre_m: Sequence[float], radius_m: float, sides: int) -> tuple[tuple[float, float], ...]:
    """The regular polygon with ``sides`` sides whose inscribed circle is the circle (it contains it)."""
    r = radius_m / math.cos(math.pi / sides)
    return tuple((float(centre_m[0] + r * math.cos(2 * math.pi * k / sides)),
                  float(centre_m[1] + r * math.sin(2 * math.pi * k / sides))) for k in range(sides))



def zone_obstacles(entry: Any, where: str) -> tuple[Obstacle, ...]:
    """The obstacles of one geofence in local metres (keys :data:`ZONE_KEYS`): one prism per
    window of its ``active_steps`` (ids ``Z``, ``Z#2``, ...; always active without it), exempting
    the UAVs it authorises; none if its restriction does not constrain. ConfigError naming
    ``where`` on anything else."""
    if not isinstance(entry, dict):
        raise ConfigError(f"{where} must be a table, got {type(entry).__name__}")
    unknown = set(entry) - ZONE_KEYS
    if unknown:
        raise ConfigError(f"unknown key(s) in {where}: {sorted(unknown)} (allowed: {sorted(ZONE_KEYS)})")
    for key in ("id", "restriction", "z_min_m", "z_max_m"):
        if key not in entry:
            raise ConfigError(f"{where}: missing required key {key!r}")
    if not isinstance(entry["id"], str) or not entry["id"]:
        raise ConfigError(f"{where}: id must be a non-empty string")
    if "name" in entry and not isinstance(entry["name"], str):
        raise ConfigError(f"{where}: name must be a string, got {entry['name']!r}")
    restriction = entry["restriction"]
    if restriction not in ZONE_RESTRICTIONS:
        raise ConfigError(f"{where}: restriction must be one of {ZONE_RESTRICTIONS}, got {restriction!r}")
    authorised = entry.get("authorised", [])
    if not isinstance(authorised, list) or not all(isinstance(u, str) for u in authorised):
        raise ConfigError(f"{where}: authorised must be a list of UAV ids, got {authorised!r}")
    if authorised and restriction != "REQ_AUTHORISATION":
        raise ConfigError(f"{where}: authorised UAVs need restriction 'REQ_AUTHORISATION', not {restriction!r}")
    circle = "circle_centre_m" in entry or "circle_radius_m" in entry
    if circle == ("polygon_m" in entry):
        raise ConfigError(f"{where}: give exactly one of polygon_m or circle_centre_m with circle_radius_m")
    if circle:
        centre = entry.get("circle_centre_m")
        if not isinstance(centre, list) or len(centre) != 2 or not all(_finite(c) for c in centre):
            raise ConfigError(f"{where}: circle_centre_m must be [x, y], two finite numbers, got {centre!r}")
        radius = entry.get("circle_radius_m")
        if not _finite(radius):
            raise ConfigError(f"{where} circle_radius_m must be a finite number, got {radius!r}")
        if radius <= 0:
            raise ConfigError(f"{where}: circle_radius_m must be > 0, got {radius!r}")
        polygon: Any = circumscribed_polygon(centre, radius, CIRCLE_SIDES)
    else:
        polygon = entry["polygon_m"]
    windows: list[Any] = [None]
    if "active_steps" in entry:
        windows = entry["active_steps"]
        if not isinstance(windows, list) or not windows:
            raise ConfigError(f"{where}: active_steps must be a non-empty list of [a, b] windows")
    out = []
    for w, window in enumerate(windows, start=1):
        ident = entry["id"] if w == 1 else f"{entry['id']}#{w}"
        try:
            out.append(Obstacle(ident, "prism", polygon, entry["z_min_m"], entry["z_max_m"], active_steps=window,
                                exempt=tuple(authorised), source=f"zone {restriction}"))
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    return tuple(out) if restriction in CONSTRAINING_RESTRICTIONS else ()
