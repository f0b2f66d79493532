"""Tests of the SCIP model builders (common/planning/formulation.py): readable names, row families, big-M
validity and the reachability pruning of the fast formulation.

Models are built directly with the formulation functions (no planner). Reach boxes for pruning
are computed here, independently: per axis the extreme positions come from u_k = +-u_max at every
step (a valid outer bound, since |u| <= u_max implies |u_k| <= u_max and the dynamics are
linear and decoupled per axis).
"""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest

from atm4d.common import choices
from atm4d.common.planning import formulation as fm
from atm4d.common.params import Params
from atm4d.common.planning.polyhedra import polyhedron
from atm4d.common.planning.solver import new_model
from atm4d.common.types import UavPlan, UavRequest
from atm4d.common.validator import mean_trajectory, safety_radii_m

T = 3


def _params(n: int = T, **sections) -> Params:
    base = Params().replace(airspace={"edge_m": 40.0}, planning={"horizon_steps": n})
    return base.replace(**sections) if sections else base


def _build(params: Params, opts, first_control: str = "free", prev=None):
    model = new_model("names")
    ra = UavRequest("uavA", (5.0, 0.0, 0.0, -1.0, 0.0, 0.0), (2.0, 0.0, 0.0), prev_control_n=prev)
    rb = UavRequest("uavB", (-5.0, 1.0, 0.0, 0.5, 0.0, 0.0), (-2.0, 1.0, 0.0), prev_control_n=prev)
    uavs = []
    for req in (ra, rb):
        uv = fm.add_uav(model, req, params.vehicle, params)
        fm.add_dynamics(model, uv, params.planning.dt_s)
        fm.add_control_limits(model, uv, first_control)
        fm.add_speed_limits(model, uv)
        fm.add_target(model, uv, params, opts)
        uavs.append(uv)
    return model, uavs


def _names(model) -> list[str]:
    return [c.name for c in model.getConss()]


def test_readable_constraint_names_exist():
    params = _params()
    model, (a, b) = _build(params, choices.BASELINE)
    fm.add_separation_pair(model, a, b, polyhedron("dodecahedron", "circumscribed"), params, choices.BASELINE)
    names = set(_names(model))
    for expected in ("sep[uavA,uavB,3,0]", "sep[uavA,uavB,1,11]", "umax[uavA,0]", "umax[uavB,2]", "dyn_p[uavA,0,0]",
                     "dyn_v[uavB,2,2]", "tgt_hi[uavA,1,0]", "tgt_lo[uavB,3,2]", "du[uavA,1]", "vmax[uavA,3]",
                     "stay[uavA,1]"):
        assert expected in names, expected
    # no anonymous SCIP default names ("c1", "c2", ...)
    assert not [n for n in names if re.fullmatch(r"c\d+", n)]


def test_face_selection_row_has_its_documented_name():
    """The module and add_separation_fixed document the face-selection rows as
    ``sepsel[i,j,t]`` (Eq. 17j / 18k); the rows must carry that name."""
    params = _params()
    model, (a, b) = _build(params, choices.BASELINE)
    fm.add_separation_pair(model, a, b, polyhedron("dodecahedron", "circumscribed"), params, choices.BASELINE)
    names = set(_names(model))
    assert {f"sepsel[uavA,uavB,{t}]" for t in range(1, T + 1)} <= names, sorted(n for n in names if "sel" in n)


def test_row_family_counts():
    params = _params()
    model, (a, b) = _build(params, choices.BASELINE)
    fm.add_separation_pair(model, a, b, polyhedron("dodecahedron", "circumscribed"), params, choices.BASELINE)
    fam: dict[str, int] = {}
    for n in _names(model):
        key = n.split("[")[0]
        fam[key] = fam.get(key, 0) + 1
    per_uav = {"dyn_p": 3 * T, "dyn_v": 3 * T, "umax": T, "du": T - 1, "dudef": 3 * (T - 1), "vmax": T,
               "tgt_hi": 3 * T, "tgt_lo": 3 * T, "stay": T - 1}
    for key, count in per_uav.items():
        assert fam.get(key) == 2 * count, (key, fam.get(key))
    sep_rows = [n for n in _names(model) if re.fullmatch(r"sep\[uavA,uavB,\d+,\d+\]", n)]
    assert len(sep_rows) == 12 * T  # Eq. 18i: one row per face and step, t = 1..T


def test_rate_from_previous_adds_the_first_rate_row():
    params = _params(planning={"horizon_steps": T, "first_control": "rate_from_previous"})
    model, _ = _build(params, choices.BASELINE, first_control="rate_from_previous", prev=(0.0, 0.0, 0.0))
    names = set(_names(model))
    assert "du[uavA,0]" in names and "du[uavB,0]" in names
    model2, _ = _build(_params(), choices.BASELINE)
    assert "du[uavA,0]" not in set(_names(model2))


def test_sphere_rows_are_named():
    params = _params()
    model, (a, b) = _build(params, choices.BASELINE)
    fm.add_sphere_separation_pair(model, a, b, params)
    names = set(_names(model))
    assert {f"sph[uavA,uavB,{t}]" for t in range(1, T + 1)} <= names


# --------------------------------------------------------------------------- big-M validity


def _box_of(var, reach=None) -> tuple[float, float]:
    lo, hi = var.getLbOriginal(), var.getUbOriginal()
    if reach is not None:
        lo, hi = max(lo, reach[0]), min(hi, reach[1])
    return lo, hi


def _relaxed_rows_hold_everywhere(model, uavs, prefix: str) -> int:
    """Each sep row with its binary relaxed must hold at every position the variables can take."""
    reach = {}
    for uv in uavs:
        for t, row in enumerate(uv.p):
            for k, var in enumerate(row):
                box = None
                if uv.reach_lo is not None:
                    box = (float(uv.reach_lo[t, k]), float(uv.reach_hi[t, k]))
                reach[var.name] = box
    checked = 0
    for cons in model.getConss():
        if not re.fullmatch(prefix + r"\[[^\]]*,\d+\]", cons.name) or cons.getConshdlrName() != "linear":
            continue
        coefs = model.getValsLinear(cons)
        lhs = model.getLhs(cons)
        worst = 0.0
        relaxed = 0
        for name, coef in coefs.items():
            if name.startswith("p["):
                var = next(v for v in model.getVars() if v.name == name)
                lo, hi = _box_of(var, reach.get(name))
                worst += min(coef * lo, coef * hi)
            else:  # the face binary (relax: b_k = 1) -- every non-position term is a relaxation term
                relaxed += 1
                worst += coef  # b = 1
        assert relaxed >= 1, cons.name
        assert worst >= lhs - 1e-6 * max(1.0, abs(lhs)), (cons.name, worst, lhs)
        checked += 1
    return checked


@pytest.mark.parametrize("opts", [choices.BASELINE, choices.FAST], ids=["baseline", "fast"])
def test_big_m_of_pair_rows_is_valid(opts):
    params = _params(4)
    model, (a, b) = _build(params, opts)
    if opts.prune:
        for uv in (a, b):
            uv.reach_lo, uv.reach_hi = _reach_boxes(uv.request, params)
    fm.add_separation_pair(model, a, b, polyhedron("dodecahedron", "circumscribed"), params, opts)
    assert _relaxed_rows_hold_everywhere(model, [a, b], "sep") > 0


@pytest.mark.parametrize("opts", [choices.BASELINE, choices.FAST], ids=["baseline", "fast"])
def test_big_m_of_fixed_obstacle_rows_is_valid(opts):
    params = _params(6)
    model, (a, _) = _build(params, opts)
    obs = _obstacle(params, [(3.0, 0.0, 0.0)] * 7)
    if opts.prune:
        a.reach_lo, a.reach_hi = _reach_boxes(a.request, params)
    fm.add_separation_fixed(model, a, obs, polyhedron("dodecahedron", "circumscribed"), params, opts)
    assert _relaxed_rows_hold_everywhere(model, [a], "sep") > 0


def test_big_m_of_target_rows_is_valid():
    """tgt_hi / tgt_lo with b_t = 1 hold at every position of the airspace (both M readings)."""
    params = _params()
    for opts in (choices.BASELINE, choices.FAST):
        model, uavs = _build(params, opts)
        for cons in model.getConss():
            if not cons.name.startswith(("tgt_hi[", "tgt_lo[")):
                continue
            coefs = model.getValsLinear(cons)
            rhs = model.getRhs(cons)
            worst = 0.0
            for name, coef in coefs.items():
                if name.startswith("p["):
                    var = next(v for v in model.getVars() if v.name == name)
                    worst += max(coef * var.getLbOriginal(), coef * var.getUbOriginal())
                else:
                    worst += coef  # b_t = 1
            assert worst <= rhs + 1e-9, (opts.name, cons.name, worst, rhs)


# --------------------------------------------------------------------------- pruning


def _reach_boxes(req: UavRequest, params: Params) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis reachable position boxes from u_k = +-u_max at every step, clipped to the airspace."""
    veh = params.vehicle
    n = params.planning.horizon_steps
    dt = params.planning.dt_s
    out = []
    for sign in (-1.0, 1.0):
        x = np.array(req.start_state, dtype=float)
        pos = [x[:3].copy()]
        for _ in range(n):
            p = x[:3] + dt * x[3:]
            v = veh.phi * x[3:] + dt / veh.mass_kg * sign * veh.u_max_n
            x = np.concatenate([p, v])
            pos.append(p.copy())
        out.append(np.array(pos))
    half = params.airspace.half_edge_m
    return np.maximum(out[0], -half), np.minimum(out[1], half)


def _obstacle(params: Params, positions) -> UavPlan:
    """A committed plan whose mean positions are ``positions`` (only positions and radii matter)."""
    n = params.planning.horizon_steps
    pos = np.array(positions, dtype=float)
    means = np.hstack([pos, np.zeros_like(pos)])
    return UavPlan("obs", params.vehicle, tuple(means[0]), tuple(pos[-1]), np.zeros((n, 3)), means,
                   safety_radii_m(params.vehicle, params), n)


@pytest.mark.parametrize("case", ["near", "far", "mixed"])
def test_pruning_keeps_every_row_that_can_bind(case):
    """With reachability pruning (FAST), rows are dropped only when no reachable position could
    need them: (a) a step where the reach box meets the forbidden polyhedron keeps rows; (b) a kept
    step keeps every face some reachable point can satisfy; (c) a dropped step has a face that
    every reachable point satisfies (so dropping it changes nothing)."""
    n = 10
    params = _params(n)
    model, (a, _) = _build(params, choices.FAST)
    lo, hi = _reach_boxes(a.request, params)
    a.reach_lo, a.reach_hi = lo, hi
    centre = 0.5 * (lo + hi)
    if case == "near":  # in the middle of the reach box at every step
        obs_pos = centre
    elif case == "far":  # 30 m beside the reach box
        obs_pos = centre + np.array([0.0, 0.0, 18.0])
        obs_pos[:, 2] = np.clip(obs_pos[:, 2], -20, 20)
    else:  # alternating
        obs_pos = np.where((np.arange(n + 1) % 2 == 0)[:, None], centre, centre + np.array([0.0, 19.0, -19.0]))
    obs = _obstacle(params, obs_pos)
    poly = polyhedron("dodecahedron", "circumscribed")
    fm.add_separation_fixed(model, a, obs, poly, params, choices.FAST)
    names = set(_names(model))
    d = obs.radii_m + safety_radii_m(params.vehicle, params) + params.safety.separation_m
    corners = lambda t: np.array(list(itertools.product(*zip(lo[t], hi[t]))))  # noqa: E731
    kept_steps = 0
    for t in range(1, n + 1):
        need = poly.offsets * d[t] + fm.SEP_MARGIN_M
        vals = (corners(t) - obs.positions_m[t]) @ poly.normals.T  # (8, n_faces)
        has_rows = any(f"sep[obs,uavA,{t},{k}]" in names for k in range(poly.n_faces)) or \
            f"sepinf[obs,uavA,{t}]" in names
        centre_inside = np.all(lo[t] <= obs.positions_m[t]) and np.all(obs.positions_m[t] <= hi[t])
        if centre_inside:  # (a) the obstacle itself is reachable at t
            assert has_rows, t
        if has_rows:
            kept_steps += 1
            for k in range(poly.n_faces):
                if vals[:, k].max() >= need[k] + 1e-9:  # (b) face k can hold for some reachable point
                    assert f"sep[obs,uavA,{t},{k}]" in names, (t, k)
        else:  # (c) justified: some face holds at every corner, hence on the whole box
            assert np.any(vals.min(axis=0) >= need - 1e-9), t
    if case == "near":
        assert kept_steps == n
    if case == "far":
        assert kept_steps < n  # pruning does prune


def test_baseline_keeps_all_rows_of_a_fixed_obstacle():
    n = 6
    params = _params(n)
    model, (a, _) = _build(params, choices.BASELINE)
    obs = _obstacle(params, [(0.0, 0.0, 19.0)] * (n + 1))
    fm.add_separation_fixed(model, a, obs, polyhedron("dodecahedron", "circumscribed"), params, choices.BASELINE)
    names = set(_names(model))
    assert all(f"sep[obs,uavA,{t},{k}]" in names for t in range(1, n + 1) for k in range(12))


def test_reach_box_helper_is_an_outer_bound():
    """The boxes used above contain random rate-limited control sequences' trajectories (seeded)."""
    params = _params(12)
    req = UavRequest("uavA", (5.0, 0.0, 0.0, -1.0, 0.0, 0.0), (2.0, 0.0, 0.0))
    lo, hi = _reach_boxes(req, params)
    rng = np.random.default_rng(11)
    for _ in range(200):
        u = np.zeros((12, 3))
        u[0] = rng.normal(size=3)
        u[0] *= min(1.0, 10.0 / np.linalg.norm(u[0]))
        for t in range(1, 12):
            step = rng.normal(size=3)
            step *= min(1.0, 1.0 / np.linalg.norm(step))
            u[t] = u[t - 1] + step
            u[t] *= min(1.0, 10.0 / np.linalg.norm(u[t]))
        pos = mean_trajectory(req.start_state, u, params.vehicle, 1.0)[:, :3]
        inside = np.all(np.abs(pos) <= 20.0, axis=1)
        assert np.all((pos[inside] >= lo[inside] - 1e-9) & (pos[inside] <= hi[inside] + 1e-9))


def test_a_face_bound_over_an_unbounded_box_ignores_the_axes_the_face_does_not_use() -> None:
    from atm4d.common.planning.formulation import box_support

    normals = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.6, 0.8, 0.0]])
    lo = np.array([-1.0, -2.0, -np.inf])  # unbounded in z, which none of the faces measures
    hi = np.array([3.0, 4.0, np.inf])
    low, high = box_support(normals, lo, hi)
    assert np.allclose(low, [-1.0, -4.0, 0.6 * -1 + 0.8 * -2]) and np.allclose(high, [3.0, 2.0, 0.6 * 3 + 0.8 * 4])
    low, high = box_support(np.array([[0.0, 0.0, 1.0]]), lo, hi)
    assert low[0] == -np.inf and high[0] == np.inf  # a face along the unbounded axis is unbounded, not NaN
