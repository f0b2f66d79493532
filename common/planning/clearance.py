"""Whether plans keep clear of each other: the steps at which a plan enters the polyhedron (or the
exact sphere) about another, used by constraint generation and the obstacle-free screens."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.planning.motion import min_distance_m
from atm4d.common.types import UavPlan


def separation_violations(plan: UavPlan, obstacle: UavPlan, poly, params: Params, margin_m: float) -> np.ndarray:
    """Steps t >= 1 (where separation applies) at which ``plan`` is inside the polyhedron
    about ``obstacle`` grown by ``margin_m`` (``poly`` None: the exact sphere)."""
    d_min = min_distance_m(obstacle.vehicle, plan.vehicle, params.safety)
    offsets = np.ones(1) if poly is None else poly.offsets
    need = np.outer(obstacle.radii_m + plan.radii_m + d_min, offsets) + margin_m
    diff = plan.positions_m - obstacle.positions_m  # (T+1, 3)
    if poly is None:
        ok = np.linalg.norm(diff, axis=1) >= need[:, 0]
    else:
        ok = np.any(diff @ poly.normals.T >= need, axis=1)
    last = plan.horizon_steps
    if params.safety.scope == "until_arrival":
        last = min(last, obstacle.arrival_step, plan.arrival_step)
    return np.nonzero(~ok[1 : last + 1])[0] + 1


def polyhedron_clear(plan: UavPlan, others: Sequence[UavPlan], poly, params: Params) -> bool:
    """True if ``plan`` lies outside the polyhedron about every plan in ``others`` at every
    step (t >= 1) where separation applies -- i.e. it satisfies Eq. 17h-17j as it is."""
    return all(len(separation_violations(plan, obs, poly, params, 2 * fm.SEP_MARGIN_M)) == 0 for obs in others)


def all_clear(plans: Sequence[UavPlan], committed: Sequence[UavPlan], poly, params: Params) -> bool:
    """True if each plan keeps clear of the committed plans and of the plans before it."""
    return all(polyhedron_clear(p, list(committed) + list(plans[:i]), poly, params) for i, p in enumerate(plans))
