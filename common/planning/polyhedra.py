"""Regular polyhedra approximating the separation sphere (Section 5.1 and 5.4).

A polyhedron is given by unit outward face normals ``n_k`` and, for a sphere of radius ``d``,
face offsets ``h_k * d``: the polyhedron is ``{x : n_k . x <= h_k d for all k}``.

* ``circumscribed`` (Eq. 11-16): inradius ``d``, so ``h_k = 1``; its outside lies outside the
  sphere, and "outside" means ``n_k . (mu_j - mu_i) >= d`` for at least one face k.
* ``inscribed`` (Section 5.4): circumradius ``d``, so ``h_k = inradius / circumradius < 1``; it
  lies inside the sphere and yields the Bound formulations.

The dodecahedron is built from the paper's vertices (cube plus three golden rectangles, Eq. 11-14);
faces of every solid are found from its vertices, so the construction is the paper's, not a table.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from atm4d.common.choices import POLYHEDRA
from atm4d.common.errors import ConfigError

GOLDEN = (1.0 + 5.0**0.5) / 2.0
NAMES = POLYHEDRA  # the polyhedra this module builds
KINDS = ("circumscribed", "inscribed")


def _signs(n: int) -> list[tuple[float, ...]]:
    return list(itertools.product((-1.0, 1.0), repeat=n))


def dodecahedron_vertices(d: float, kind: str) -> np.ndarray:
    """The 20 vertices of Eq. 11-14 for a sphere of radius ``d``, shape (20, 3)."""
    phi = GOLDEN
    if kind == "circumscribed":
        v1 = (3.0 - phi) ** 0.5 / phi * d
        v2 = (3.0 - phi) ** 0.5 * d
        v3 = (3.0 - phi) ** 0.5 / phi**2 * d
    elif kind == "inscribed":
        v1 = d / 3.0**0.5
        v2 = phi / 3.0**0.5 * d
        v3 = d / (3.0**0.5 * phi)
    else:
        raise ConfigError(f"polyhedron kind must be one of {KINDS}, got {kind!r}")
    verts = [(sx * v1, sy * v1, sz * v1) for sx, sy, sz in _signs(3)]  # cube, Eq. 11
    verts += [(0.0, a * v2, b * v3) for a, b in _signs(2)]  # rectangle on yz, Eq. 12
    verts += [(a * v3, 0.0, b * v2) for a, b in _signs(2)]  # rectangle on xz, Eq. 13
    verts += [(a * v2, b * v3, 0.0) for a, b in _signs(2)]  # rectangle on xy, Eq. 14
    return np.array(verts)


def _unit_vertices(name: str) -> np.ndarray:
    """Vertices of the solid at some scale (only directions matter; faces are rescaled later)."""
    phi = GOLDEN
    if name == "dodecahedron":
        return dodecahedron_vertices(1.0, "circumscribed")
    if name == "cube":
        return np.array(_signs(3))
    if name == "octahedron":
        return np.vstack([np.eye(3), -np.eye(3)])
    if name == "icosahedron":
        v = [(0.0, a, b * phi) for a, b in _signs(2)]
        v += [(a, b * phi, 0.0) for a, b in _signs(2)]
        v += [(b * phi, 0.0, a) for a, b in _signs(2)]
        return np.array(v)
    raise ConfigError(f"polyhedron must be one of {NAMES}, got {name!r}")


def faces_from_vertices(verts: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Supporting planes of a convex vertex set containing the origin.

    Returns unit outward normals (n, 3) and offsets (n,) with ``normals @ x <= offsets`` the hull.
    """
    normals: list[np.ndarray] = []
    offsets: list[float] = []
    for a, b, c in itertools.combinations(range(len(verts)), 3):
        nrm = np.cross(verts[b] - verts[a], verts[c] - verts[a])
        norm = np.linalg.norm(nrm)
        if norm < tol:
            continue
        nrm = nrm / norm
        off = float(nrm @ verts[a])
        if off < 0:
            nrm, off = -nrm, -off
        if off <= tol or np.any(verts @ nrm > off + 1e-7 * max(1.0, off)):
            continue
        if any(np.allclose(nrm, m, atol=1e-7) for m in normals):
            continue
        normals.append(nrm)
        offsets.append(off)
    return np.array(normals), np.array(offsets)


@dataclass(frozen=True)
class Polyhedron:
    """Face normals and relative offsets of a regular polyhedron about a sphere of radius 1."""

    name: str
    kind: str
    normals: np.ndarray  # (n, 3) unit outward normals
    offsets: np.ndarray  # (n,) offsets for a sphere of radius 1: faces at n_k . x = offsets[k] * d

    @property
    def n_faces(self) -> int:
        return int(self.normals.shape[0])

    def vertices(self, d: float) -> np.ndarray:
        """Vertices for a sphere of radius ``d`` (circumradius = d * circumradius_ratio)."""
        raw = _unit_vertices(self.name)
        raw = raw / np.linalg.norm(raw, axis=1).max()  # circumradius 1
        return raw * d * self.circumradius_ratio

    @property
    def circumradius_ratio(self) -> float:
        """Circumradius of the polyhedron for a sphere of radius 1."""
        if self.kind == "inscribed":
            return 1.0
        return 1.0 / _in_over_circ(self.name)


def _in_over_circ(name: str) -> float:
    verts = _unit_vertices(name)
    _, offs = faces_from_vertices(verts)
    return float(offs.min() / np.linalg.norm(verts, axis=1).max())


@lru_cache(maxsize=None)
def polyhedron(name: str = POLYHEDRA[0], kind: str = "circumscribed") -> Polyhedron:
    """The named regular polyhedron circumscribed about (or inscribed in) the unit sphere."""
    if kind not in KINDS:
        raise ConfigError(f"polyhedron kind must be one of {KINDS}, got {kind!r}")
    verts = _unit_vertices(name)
    if name == "dodecahedron" and kind == "inscribed":
        verts = dodecahedron_vertices(1.0, "inscribed")
    normals, offs = faces_from_vertices(verts)
    circ = np.linalg.norm(verts, axis=1).max()
    if kind == "circumscribed":
        offsets = offs / offs.min()  # inradius 1 (all equal for a regular solid)
    else:
        offsets = offs / circ  # circumradius 1
    normals.setflags(write=False)
    offsets.setflags(write=False)
    return Polyhedron(name=name, kind=kind, normals=normals, offsets=offsets)
