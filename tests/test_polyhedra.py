"""Tests of the regular polyhedra about the separation sphere (common/planning/polyhedra.py, Section 5.1/5.4).

Semantics used by the formulation: a polyhedron about a sphere of radius d is
``{x : n_k . x <= h_k d for all k}``; a point is *outside* it when ``n_k . x >= h_k d`` for at
least one face k. The circumscribed one must contain the sphere (outside it => outside the
sphere: the Dodecahedron constraints are safe); the inscribed one must lie in the sphere
(outside the sphere => outside it: the Bound constraints are a relaxation).

The checks go through the radial function ``rho(u) = min_{k: n_k.u > 0} h_k / (n_k . u)`` (the
distance from the centre to the boundary along the unit direction u), computed here.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from atm4d.common.errors import ConfigError
from atm4d.common.planning.polyhedra import GOLDEN, NAMES, dodecahedron_vertices, polyhedron

SETTINGS = settings(max_examples=200, deadline=None, derandomize=True)
FACES = {"dodecahedron": 12, "cube": 6, "octahedron": 8, "icosahedron": 20}
VERTICES = {"dodecahedron": 20, "cube": 8, "octahedron": 6, "icosahedron": 12}

coords = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
directions = st.tuples(coords, coords, coords).map(np.array).filter(lambda v: np.linalg.norm(v) > 1e-3)
radii = st.floats(min_value=1e-3, max_value=1e3)


def radial(poly, u: np.ndarray) -> float:
    """Distance from the centre to the boundary of the polyhedron (sphere radius 1) along u."""
    u = u / np.linalg.norm(u)
    dots = poly.normals @ u
    pos = dots > 1e-15
    return float(np.min(poly.offsets[pos] / dots[pos]))


def outside(poly, x: np.ndarray, d: float) -> bool:
    """The formulation's 'outside': some face k with n_k . x >= h_k d."""
    return bool(np.any(poly.normals @ x >= poly.offsets * d))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("kind", ["circumscribed", "inscribed"])
def test_face_counts_and_unit_normals(name, kind):
    poly = polyhedron(name, kind)
    assert poly.n_faces == FACES[name]
    assert poly.normals.shape == (FACES[name], 3) and poly.offsets.shape == (FACES[name],)
    np.testing.assert_allclose(np.linalg.norm(poly.normals, axis=1), 1.0, atol=1e-12)
    # a regular solid about its centre: all faces at the same distance
    np.testing.assert_allclose(poly.offsets, poly.offsets[0], rtol=1e-12)
    # normals are distinct
    gram = poly.normals @ poly.normals.T - np.eye(poly.n_faces)
    assert gram.max() < 1 - 1e-6
    # bounded: the normals positively span R^3 (every direction hits a face)
    for u in np.vstack([np.eye(3), -np.eye(3)]):
        assert np.max(poly.normals @ u) > 1e-6
    assert poly.name == name and poly.kind == kind


@pytest.mark.parametrize("name", NAMES)
def test_circumscribed_has_inradius_one_and_inscribed_has_circumradius_one(name):
    circ = polyhedron(name, "circumscribed")
    insc = polyhedron(name, "inscribed")
    np.testing.assert_allclose(circ.offsets, 1.0, rtol=0, atol=1e-12)  # every face plane at distance d
    vi = insc.vertices(1.0)
    assert len(vi) == VERTICES[name]
    np.testing.assert_allclose(np.linalg.norm(vi, axis=1), 1.0, atol=1e-12)  # vertices on the sphere
    # the vertices really are the vertices of the inscribed polyhedron: inside every face, each on >= 3 faces
    slack = insc.offsets[None, :] - vi @ insc.normals.T
    assert slack.min() > -1e-12
    assert np.all((np.abs(slack) < 1e-9).sum(axis=1) >= 3)
    vc = circ.vertices(1.0)
    slack_c = circ.offsets[None, :] - vc @ circ.normals.T
    assert slack_c.min() > -1e-12
    assert np.all((np.abs(slack_c) < 1e-9).sum(axis=1) >= 3)
    # same solid, two scales: the inscribed one is the circumscribed one shrunk by in/circ radius
    ratio = 1.0 / np.linalg.norm(vc, axis=1).max()
    np.testing.assert_allclose(insc.offsets, ratio, rtol=1e-10)
    assert insc.offsets[0] < 1.0


@pytest.mark.parametrize("name", NAMES)
@given(u=directions, d=radii)
@SETTINGS
def test_circumscribed_contains_the_sphere(name, u, d):
    poly = polyhedron(name, "circumscribed")
    rho = radial(poly, u)
    assert rho >= 1.0 - 1e-12  # boundary never inside the sphere
    unit = u / np.linalg.norm(u)
    on_sphere = d * unit
    assert np.all(poly.normals @ on_sphere <= poly.offsets * d * (1 + 1e-12))  # sphere point inside
    # a point 'outside' the polyhedron is outside the sphere
    for s in (0.5, 0.999, 1.0 - 1e-9):
        assert not outside(poly, s * d * unit, d)
    assert outside(poly, rho * d * unit * (1 + 1e-9), d)


@pytest.mark.parametrize("name", NAMES)
@given(u=directions, d=radii)
@SETTINGS
def test_inscribed_lies_inside_the_sphere(name, u, d):
    poly = polyhedron(name, "inscribed")
    rho = radial(poly, u)
    assert rho <= 1.0 + 1e-12  # boundary never outside the sphere
    unit = u / np.linalg.norm(u)
    # any point outside the sphere is 'outside' the inscribed polyhedron (Bound is a relaxation)
    for s in (1.0 + 1e-9, 1.001, 2.0, 50.0):
        assert outside(poly, s * d * unit, d)
    # and every point inside the polyhedron is inside the sphere
    inner = 0.999999 * rho * d * unit
    assert np.all(poly.normals @ inner <= poly.offsets * d)
    assert np.linalg.norm(inner) <= d


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("kind", ["circumscribed", "inscribed"])
def test_radial_function_touches_the_sphere(name, kind):
    """Tightness: the circumscribed boundary touches the sphere at the face centres, the
    inscribed one at its vertices (so neither is looser than it has to be)."""
    poly = polyhedron(name, kind)
    if kind == "circumscribed":
        touch = [radial(poly, n) for n in poly.normals]
    else:
        touch = [radial(poly, v) for v in poly.vertices(1.0)]
    np.testing.assert_allclose(touch, 1.0, atol=1e-10)


@given(x=st.tuples(*(st.floats(min_value=-3, max_value=3, allow_nan=False),) * 3).map(np.array), d=radii)
@SETTINGS
def test_outside_implications_on_random_points(x, d):
    """Random points (not only along rays): circumscribed-outside => |x| >= d; |x| > d => inscribed-outside."""
    p = x * d
    r = np.linalg.norm(p)
    for name in NAMES:
        if outside(polyhedron(name, "circumscribed"), p, d):
            assert r >= d * (1 - 1e-12)
        if r > d * (1 + 1e-12):
            assert outside(polyhedron(name, "inscribed"), p, d)


# --------------------------------------------------------------------------- the paper's dodecahedron


def _expected_face_normals() -> np.ndarray:
    """Face normals of the dodecahedron with vertices (+-1,+-1,+-1), (0,+-phi,+-1/phi) cyclic:
    the 12 directions (0, +-1, +-phi) and their cyclic permutations (icosahedron vertices)."""
    out = []
    for a, b in itertools.product((-1.0, 1.0), repeat=2):
        out += [(0.0, a, b * GOLDEN), (a, b * GOLDEN, 0.0), (b * GOLDEN, 0.0, a)]
    n = np.array(out)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


@pytest.mark.parametrize("d", [1.0, 2.5, 17.3])
def test_paper_dodecahedron_vertices_eq_11_to_14(d):
    phi = GOLDEN
    for kind, (v1, v2, v3) in {
        "circumscribed": (np.sqrt(3 - phi) / phi * d, np.sqrt(3 - phi) * d, np.sqrt(3 - phi) / phi**2 * d),
        "inscribed": (d / np.sqrt(3), phi / np.sqrt(3) * d, d / (np.sqrt(3) * phi)),
    }.items():
        verts = dodecahedron_vertices(d, kind)
        assert verts.shape == (20, 3)
        assert len({tuple(np.round(v, 9)) for v in verts}) == 20  # 20 distinct vertices
        expected = [(sx * v1, sy * v1, sz * v1) for sx, sy, sz in itertools.product((-1, 1), repeat=3)]
        for a, b in itertools.product((-1, 1), repeat=2):
            expected += [(0.0, a * v2, b * v3), (a * v3, 0.0, b * v2), (a * v2, b * v3, 0.0)]
        got = sorted(map(tuple, np.round(verts, 9)))
        assert got == sorted(map(tuple, np.round(np.array(expected), 9)))
        norms = np.linalg.norm(verts, axis=1)
        np.testing.assert_allclose(norms, norms[0], rtol=1e-12)  # regular: all on one sphere
        # faces of the paper's vertex set, found independently: 12 planes, 5 vertices each
        normals = _expected_face_normals()
        proj = verts @ normals.T  # (20, 12)
        top = proj.max(axis=0)
        assert np.all((np.abs(proj - top) < 1e-9 * d).sum(axis=0) == 5)
        assert np.all((np.abs(proj - top) < 1e-9 * d).sum(axis=1) == 3)  # 3 faces meet at a vertex
        if kind == "circumscribed":
            np.testing.assert_allclose(top, d, rtol=1e-12)  # inradius d (Eq. 11-14)
        else:
            np.testing.assert_allclose(norms, d, rtol=1e-12)  # circumradius d (Section 5.4)
            assert np.all(top < d)


@pytest.mark.parametrize("kind", ["circumscribed", "inscribed"])
def test_dodecahedron_faces_are_the_papers(kind):
    poly = polyhedron("dodecahedron", kind)
    expected = _expected_face_normals()
    # same set of normals (order free)
    match = np.abs(poly.normals @ expected.T - 1.0) < 1e-9
    assert np.all(match.sum(axis=0) == 1) and np.all(match.sum(axis=1) == 1)
    # faces touch the paper's vertices: the plane n_k . x = h_k d passes through 5 of them
    d = 3.0
    verts = dodecahedron_vertices(d, kind)
    proj = verts @ poly.normals.T
    np.testing.assert_allclose(proj.max(axis=0), poly.offsets * d, rtol=1e-12)
    assert np.all((np.abs(proj - poly.offsets * d) < 1e-9).sum(axis=0) == 5)
    if kind == "inscribed":
        # inradius / circumradius of a regular dodecahedron: phi^2 / (sqrt(3) sqrt(phi^2 + 1)) = 0.7947
        np.testing.assert_allclose(poly.offsets, GOLDEN**2 / np.sqrt(3.0) / np.sqrt(GOLDEN**2 + 1.0), rtol=1e-12)


def test_polyhedron_rejects_unknown_names():
    with pytest.raises(ConfigError, match="polyhedron"):
        polyhedron("tetrahedron", "circumscribed")
    with pytest.raises(ConfigError, match="kind"):
        polyhedron("cube", "inside")
    with pytest.raises(ConfigError, match="kind"):
        dodecahedron_vertices(1.0, "midsphere")


def test_polyhedron_arrays_are_read_only():
    poly = polyhedron("dodecahedron", "circumscribed")
    with pytest.raises(ValueError):
        poly.normals[0, 0] = 5.0
    with pytest.raises(ValueError):
        poly.offsets[0] = 5.0


def test_cube_and_octahedron_known_ratios():
    """Inradius / circumradius: cube 1/sqrt(3), octahedron 1/sqrt(3), icosahedron 0.7947 (= dodecahedron)."""
    np.testing.assert_allclose(polyhedron("cube", "inscribed").offsets, 1 / np.sqrt(3), rtol=1e-12)
    np.testing.assert_allclose(polyhedron("octahedron", "inscribed").offsets, 1 / np.sqrt(3), rtol=1e-12)
    ico = polyhedron("icosahedron", "inscribed").offsets
    dod = polyhedron("dodecahedron", "inscribed").offsets
    np.testing.assert_allclose(ico, dod[0], rtol=1e-12)
    # cube normals are the axes
    cube = polyhedron("cube", "circumscribed")
    assert sorted(map(tuple, np.round(cube.normals, 12))) == sorted(map(tuple, np.vstack([np.eye(3), -np.eye(3)])))
