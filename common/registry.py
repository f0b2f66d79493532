"""The registered vehicles: which UAV ids exist and what each one is.

A UAV's vehicle (mass, limits, noise, chassis radius) decides its safety radii and so how much
room every other UAV must leave it. It is therefore the NM's fact, not the UAV's claim: the NM
loads a :class:`Registry` (from its scenario, or a registry file) and plans, validates and
journals every request with the registered vehicle; a request that declares another vehicle is
refused. The registry's order is also the NM's own rank of each id (the scenario order), so the
planning order never depends on what a UAV says about itself.

A registry file is JSON: ``{"uav1": null, "uav2": {"mass_kg": 2.0, ...}, ...}`` in rank order;
``null`` (or an empty map) means the run's default vehicle, a map overrides its fields.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

from atm4d.common.errors import ConfigError
from atm4d.common.params import Vehicle, section_from_dict
from atm4d.common.types import UavRequest, check_uav_id


@dataclass(frozen=True)
class Registry:
    """Registered UAV ids, in rank order, each with its vehicle (never None)."""

    ids: tuple[str, ...]
    vehicles: tuple[Vehicle, ...]

    def __post_init__(self) -> None:
        if len(self.ids) != len(self.vehicles):
            raise ConfigError("Registry: one vehicle per id")
        for uid in self.ids:
            check_uav_id(uid)
        if len(set(self.ids)) != len(self.ids):
            raise ConfigError("Registry: duplicate uav ids")
        for v in self.vehicles:
            if not isinstance(v, Vehicle):
                raise ConfigError("Registry: vehicles must be Vehicle instances")
        object.__setattr__(self, "_rank", {u: i for i, u in enumerate(self.ids)})

    def __contains__(self, uav_id: object) -> bool:
        return uav_id in self._rank  # type: ignore[attr-defined]

    def __len__(self) -> int:
        return len(self.ids)

    def rank(self, uav_id: str) -> int:
        """The id's place in the registry (the scenario order)."""
        try:
            return self._rank[uav_id]  # type: ignore[attr-defined]
        except KeyError:
            raise ConfigError(f"{uav_id!r} is not a registered uav id") from None

    def vehicle(self, uav_id: str) -> Vehicle:
        return self.vehicles[self.rank(uav_id)]

    def mismatch(self, uav_id: str, declared: Vehicle | None, default: Vehicle) -> str:
        """Why ``declared`` (None = the run's ``default``) is not ``uav_id``'s registered vehicle;
        "" when it is."""
        registered = self.vehicle(uav_id)
        mine = declared if declared is not None else default
        if mine == registered:
            return ""
        diffs = [f"{f.name} {getattr(mine, f.name)!r} (registered {getattr(registered, f.name)!r})"
                 for f in dataclasses.fields(Vehicle) if getattr(mine, f.name) != getattr(registered, f.name)]
        return f"vehicle differs from the registered vehicle of {uav_id}: " + ", ".join(diffs[:4])

    @classmethod
    def from_requests(cls, requests: Iterable[UavRequest], default: Vehicle) -> "Registry":
        """The registry of a scenario: its UAVs in file order, a UAV without its own vehicle
        registered with ``default`` (the scenario's ``[vehicle]``)."""
        reqs = list(requests)
        return cls(tuple(r.uav_id for r in reqs), tuple(r.vehicle or default for r in reqs))

    @classmethod
    def from_dict(cls, data: Any, default: Vehicle, where: str = "registry") -> "Registry":
        """Inverse of :meth:`to_dict`; a null/empty entry is ``default``, a map overrides its fields."""
        if not isinstance(data, Mapping) or not data:
            raise ConfigError(f"{where} must be a non-empty map of uav id -> vehicle")
        base = dataclasses.asdict(default)
        ids, vehicles = [], []
        for uid, v in data.items():
            check_uav_id(uid)
            if v is not None and not isinstance(v, Mapping):
                raise ConfigError(f"{where}[{uid!r}] must be a map of vehicle fields or null")
            ids.append(uid)
            vehicles.append(section_from_dict(Vehicle, {**base, **(v or {})}, f"{where}[{uid!r}]"))
        return cls(tuple(ids), tuple(vehicles))

    def to_dict(self) -> dict[str, Any]:
        from atm4d.common.params import vehicle_to_dict

        return {u: vehicle_to_dict(v) for u, v in zip(self.ids, self.vehicles)}


def load_registry(path: str | Path, default: Vehicle) -> Registry:
    """A registry file (JSON, see the module docstring); ConfigError with the reason if unusable."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read the registry {str(path)!r}: {exc}") from None
    return Registry.from_dict(data, default, where=str(path))
