"""EUROCAE ED-269 geographical zones (WGS84 JSON) as the ``[[zone]]`` tables of a scenario.

:func:`zones_from_ed269` is the pure conversion (a parsed JSON document in, one zone dict per
airspace volume out, in the scenario's local frame); :func:`zones_toml` writes them as TOML;
``atm4d zones import`` is the command around both.

What is read, and how
---------------------
* The document: an object with ``features`` (ED-269, as InterUSS's geo-awareness test data) or
  ``UASZoneList`` (the same zones under the CIS name), each a zone version with ``identifier``,
  optional ``name``, ``restriction`` (``PROHIBITED``, ``REQ_AUTHORISATION``, ``CONDITIONAL``,
  ``NO_RESTRICTION``), ``applicability`` and ``geometry``.
* The local frame: east-north-up about ``--origin LAT,LON,ALT`` (degrees, degrees, metres), with
  pymap3d's WGS84 ``geodetic2enu``; a vertex's x is east, y north, in metres.
* ``horizontalProjection``: ``Polygon`` (one ring of ``[lon, lat]`` points, closed or not; a
  repeated point is dropped; the ring must be convex, as the planner's prisms are) or ``Circle``
  (``center`` ``[lon, lat]`` and ``radius``, in ``uomDimensions``). A polygon with holes, or a
  non-convex one, is refused.
* Limits: ``uomDimensions`` ``M`` or ``FT``; references ``AGL`` (read as height above the ground
  at the origin: the district's ground is flat, z = 0) or ``AMSL`` (z = limit - ALT, ALT read as
  the origin's height above mean sea level). A missing lower limit is the ground (z = 0); a
  missing upper limit needs ``ceiling_m`` (else refused).
* ``applicability``: a period with ``permanent: "YES"`` makes the zone permanent; the others are
  windows ``startDateTime`` .. ``endDateTime`` (ISO 8601, UTC; a missing end: open-ended) on the
  airspace clock: steps ``floor((start - epoch) / dt)`` .. ``ceil((end - epoch) / dt)``, the
  smallest range of step instants that covers the window, clipped at step 0; a window over
  before the epoch is dropped (a zone left with none is not written). Daily ``schedule`` entries
  are refused.
* Authorised UAVs: ED-269 names no vehicles, so they come from the caller (``authorised``, by
  zone identifier); only ``REQ_AUTHORISATION`` zones take them.

A zone with several volumes is written once per volume, ids ``ID/1``, ``ID/2``, ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any, Iterable, Mapping, Sequence

from atm4d.common.errors import ConfigError
from atm4d.common.types import MAX_STEP

__all__ = ["GeoOrigin", "RESTRICTIONS", "zones_from_ed269", "zones_toml", "parse_origin", "parse_epoch"]

RESTRICTIONS = ("PROHIBITED", "REQ_AUTHORISATION", "CONDITIONAL", "NO_RESTRICTION")
UNITS_M = {"M": 1.0, "FT": 0.3048}
REFERENCES = ("AGL", "AMSL")
_DUP_M = 1e-6  # two ring points closer than this are one point


@dataclass(frozen=True)
class GeoOrigin:
    """The scenario's origin on WGS84: latitude and longitude in degrees, altitude in metres."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        for name, bound in (("lat_deg", 90.0), ("lon_deg", 180.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= bound):
                raise ConfigError(f"--origin: {name[:3]} must be a number in [-{bound:g}, {bound:g}], got {v!r}")
        if not (isinstance(self.alt_m, (int, float)) and math.isfinite(self.alt_m)):
            raise ConfigError(f"--origin: alt must be a finite number, got {self.alt_m!r}")


def parse_origin(text: str) -> GeoOrigin:
    """``"LAT,LON,ALT"`` as a :class:`GeoOrigin`."""
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(f"--origin must be LAT,LON,ALT (degrees, degrees, metres), got {text!r}") from None
    return GeoOrigin(lat, lon, alt)


def parse_epoch(text: str, what: str = "--epoch") -> datetime:
    """An ISO 8601 instant in UTC (``2026-06-01T14:00:00Z``; an offset is converted, none is UTC)."""
    if not isinstance(text, str):
        raise ConfigError(f"{what} must be an ISO 8601 date-time string, got {text!r}")
    try:
        t = datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        raise ConfigError(f"{what} must be an ISO 8601 date-time (2026-06-01T14:00:00Z), got {text!r}") from None
    return t.replace(tzinfo=timezone.utc) if t.tzinfo is None else t.astimezone(timezone.utc)


# --------------------------------------------------------------------------- pieces


def _number(x: Any, what: str) -> float:
    """ED-269 limits come as numbers, and in some data sets as numeric strings."""
    if isinstance(x, bool):
        raise ConfigError(f"{what} must be a number, got {x!r}")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a number, got {x!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{what} must be finite, got {x!r}")
    return v


def _lonlat(p: Any, what: str) -> tuple[float, float]:
    if not isinstance(p, (list, tuple)) or len(p) != 2:
        raise ConfigError(f"{what} must be a [lon, lat] pair, got {p!r}")
    lon, lat = _number(p[0], what), _number(p[1], what)
    if abs(lat) > 90 or abs(lon) > 180:
        raise ConfigError(f"{what}: [lon, lat] out of range, got {p!r}")
    return lon, lat


def _enu(lon: float, lat: float, origin: GeoOrigin) -> tuple[float, float]:
    import pymap3d

    e, n, _ = pymap3d.geodetic2enu(lat, lon, origin.alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return float(e), float(n)


def _convex_ccw(points: list[tuple[float, float]], what: str) -> list[tuple[float, float]]:
    """The ring counter-clockwise; ConfigError if it is not a convex polygon."""
    n = len(points)
    if n < 3:
        raise ConfigError(f"{what}: a polygon needs 3 distinct points, got {n}")
    area2 = sum(points[i][0] * points[(i + 1) % n][1] - points[(i + 1) % n][0] * points[i][1] for i in range(n))
    if abs(area2) < 1e-9:
        raise ConfigError(f"{what}: the polygon has no area")
    if area2 < 0:
        points = points[::-1]
    for i in range(n):
        (ax, ay), (bx, by), (cx, cy) = points[i], points[(i + 1) % n], points[(i + 2) % n]
        if (bx - ax) * (cy - by) - (by - ay) * (cx - bx) < -1e-9 * max(1.0, abs(area2)):
            raise ConfigError(f"{what}: the polygon is not convex (the planner takes convex prisms: split it)")
    return points


def _projection(hp: Any, uom: float, origin: GeoOrigin, what: str) -> dict[str, Any]:
    if not isinstance(hp, Mapping):
        raise ConfigError(f"{what}.horizontalProjection must be an object")
    kind = hp.get("type")
    if kind == "Polygon":
        rings = hp.get("coordinates")
        if not isinstance(rings, list) or not rings:
            raise ConfigError(f"{what}: a Polygon needs coordinates [[[lon, lat], ...]]")
        if len(rings) != 1:
            raise ConfigError(f"{what}: polygons with holes are not supported ({len(rings)} rings)")
        ring = rings[0]
        if not isinstance(ring, list):
            raise ConfigError(f"{what}: a Polygon's ring must be a list of [lon, lat] points")
        pts: list[tuple[float, float]] = []
        for k, p in enumerate(ring):
            xy = _enu(*_lonlat(p, f"{what} point {k}"), origin)
            if not pts or math.dist(pts[-1], xy) > _DUP_M:
                pts.append(xy)
        if len(pts) > 1 and math.dist(pts[0], pts[-1]) <= _DUP_M:
            pts.pop()  # the closing point of the ring
        return {"polygon_m": [list(p) for p in _convex_ccw(pts, what)]}
    if kind == "Circle":
        centre = _enu(*_lonlat(hp.get("center"), f"{what} center"), origin)
        radius = _number(hp.get("radius"), f"{what} radius") * uom
        if radius <= 0:
            raise ConfigError(f"{what}: the circle's radius must be > 0")
        return {"circle_centre_m": list(centre), "circle_radius_m": radius}
    raise ConfigError(f"{what}: horizontalProjection type {kind!r} is not supported (Polygon, Circle)")


def _height(volume: Mapping[str, Any], which: str, uom: float, origin: GeoOrigin,
            ceiling_m: float | None, what: str) -> float:
    value = volume.get(f"{which}Limit")
    if value is None:
        if which == "lower":
            return 0.0
        if ceiling_m is None:
            raise ConfigError(f"{what}: no upper limit (unbounded above): give --ceiling-m")
        return float(ceiling_m)
    ref = volume.get(f"{which}VerticalReference", "AGL")
    if ref not in REFERENCES:
        raise ConfigError(f"{what}: {which}VerticalReference {ref!r} is not supported {REFERENCES}")
    h = _number(value, f"{what} {which}Limit") * uom
    return h if ref == "AGL" else h - origin.alt_m


def _windows(applicability: Any, epoch: datetime | None, dt_s: float, what: str) -> list[list[int]] | None:
    """None: permanent; else the windows as inclusive step ranges (possibly none left)."""
    if not isinstance(applicability, list) or not applicability:
        raise ConfigError(f"{what}: applicability must be a non-empty list")
    out: list[list[int]] = []
    for k, period in enumerate(applicability):
        pwhere = f"{what} applicability[{k}]"
        if not isinstance(period, Mapping):
            raise ConfigError(f"{pwhere} must be an object")
        if period.get("permanent") == "YES":
            return None
        if period.get("schedule"):
            raise ConfigError(f"{pwhere}: daily schedules are not supported (give start/end windows)")
        if epoch is None:
            raise ConfigError(f"{pwhere}: a time window needs --epoch (the instant of step 0)")
        start, end = period.get("startDateTime"), period.get("endDateTime")
        a = 0 if start is None else math.floor((parse_epoch(start, f"{pwhere} startDateTime") - epoch)
                                               .total_seconds() / dt_s)
        b = MAX_STEP - 1 if end is None else math.ceil((parse_epoch(end, f"{pwhere} endDateTime") - epoch)
                                                       .total_seconds() / dt_s)
        if b < a:
            raise ConfigError(f"{pwhere}: endDateTime is before startDateTime")
        if b >= 0:
            out.append([max(a, 0), min(b, MAX_STEP - 1)])
    return out


# --------------------------------------------------------------------------- public


def zones_from_ed269(data: Any, origin: GeoOrigin, *, epoch: datetime | None = None, dt_s: float = 1.0,
                     authorised: Mapping[str, Sequence[str]] | None = None,
                     ceiling_m: float | None = None) -> list[dict[str, Any]]:
    """The ``[[zone]]`` tables (as dicts, in the agreed keys) of an ED-269 document.

    Parameters
    ----------
    data : mapping
        The parsed JSON document (``features`` or ``UASZoneList``).
    origin : GeoOrigin
        The scenario's origin: local (0, 0, 0).
    epoch : datetime, optional
        The UTC instant of step 0 of the airspace clock (needed by time-windowed zones).
    dt_s : float
        The length of one step.
    authorised : mapping, optional
        Zone identifier -> the UAV ids a ``REQ_AUTHORISATION`` zone does not constrain.
    ceiling_m : float, optional
        The local height written for a volume without an upper limit.

    Raises
    ------
    ConfigError
        One line naming the zone and what of it is not supported or not valid.
    """
    if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s > 0):
        raise ConfigError(f"--dt-s must be a number > 0, got {dt_s!r}")
    if not isinstance(data, Mapping):
        raise ConfigError("an ED-269 document must be a JSON object")
    features = data.get("features", data.get("UASZoneList"))
    if not isinstance(features, list):
        raise ConfigError("an ED-269 document needs a list 'features' (or 'UASZoneList') of zones")
    authorised = dict(authorised or {})
    out: list[dict[str, Any]] = []
    seen: set[str] = set()
    for k, zone in enumerate(features):
        what = f"zone #{k + 1}"
        if not isinstance(zone, Mapping):
            raise ConfigError(f"{what} must be an object")
        ident = zone.get("identifier")
        if not isinstance(ident, str) or not ident.strip():
            raise ConfigError(f"{what}: missing identifier")
        what = f"zone {ident!r}"
        if ident in seen:
            raise ConfigError(f"{what}: the identifier repeats (a zone id names one zone)")
        seen.add(ident)
        restriction = zone.get("restriction")
        if restriction not in RESTRICTIONS:
            raise ConfigError(f"{what}: restriction {restriction!r} is not one of {RESTRICTIONS}")
        exempt = list(authorised.pop(ident, ()))
        if exempt and restriction != "REQ_AUTHORISATION":
            raise ConfigError(f"{what}: only REQ_AUTHORISATION zones take authorised UAVs, it is {restriction}")
        windows = _windows(zone.get("applicability"), epoch, float(dt_s), what)
        if windows == []:
            continue  # every window is over before step 0
        volumes = zone.get("geometry")
        if not isinstance(volumes, list) or not volumes:
            raise ConfigError(f"{what}: geometry must be a non-empty list of volumes")
        for j, volume in enumerate(volumes, start=1):
            vid = ident if len(volumes) == 1 else f"{ident}/{j}"
            vwhere = f"zone {vid!r}"
            if not isinstance(volume, Mapping):
                raise ConfigError(f"{vwhere}: a volume must be an object")
            unit = volume.get("uomDimensions", "M")
            if unit not in UNITS_M:
                raise ConfigError(f"{vwhere}: uomDimensions {unit!r} is not supported {tuple(UNITS_M)}")
            uom = UNITS_M[unit]
            entry: dict[str, Any] = {"id": vid}
            if isinstance(zone.get("name"), str) and zone["name"]:
                entry["name"] = zone["name"]
            entry["restriction"] = restriction
            if exempt:
                entry["authorised"] = exempt
            entry.update(_projection(volume.get("horizontalProjection"), uom, origin, vwhere))
            entry["z_min_m"] = _height(volume, "lower", uom, origin, ceiling_m, vwhere)
            entry["z_max_m"] = _height(volume, "upper", uom, origin, ceiling_m, vwhere)
            if entry["z_max_m"] <= entry["z_min_m"]:
                raise ConfigError(f"{vwhere}: the upper limit is not above the lower one")
            if windows is not None:
                entry["active_steps"] = windows
            out.append(entry)
    if authorised:
        raise ConfigError(f"--authorise names zones the file does not have: {sorted(authorised)}")
    return out


def _toml_value(v: Any) -> str:
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(round(v, 3) + 0.0)  # millimetres; +0.0: no -0.0
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def zones_toml(zones: Iterable[Mapping[str, Any]], header: Sequence[str] = ()) -> str:
    """The zones as ``[[zone]]`` tables, after ``header`` lines written as comments."""
    lines = [f"# {h}" for h in header]
    for z in zones:
        lines += ["", "[[zone]]"] + [f"{key} = {_toml_value(value)}" for key, value in z.items()]
    return "\n".join(lines) + "\n"
