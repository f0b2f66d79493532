"""Whether plans keep clear of each other: the steps at which a plan enters the polyhedron (or the
exact sphere) about another, used by constraint generation and the obstacle-free screens."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.planning.motion import min_distance_m
from atm4d.common.planning.timeline import align, last_present_step
from atm4d.common.types import UavPlan


def separation_violations(plan: UavPlan, obstacle: UavPlan, poly, params: Params, margin_m: float) -> np.ndarray:
    """Local steps t >= 1 of ``plan`` (where separation applies) at which it is inside the
    polyhedron about ``obstacle`` grown by ``margin_m`` (``poly`` None: the exact sphere).

    Both plans are put on one clock (:func:`timeline.align`): only the absolute steps at which
    both are in the air under ``params.safety.scope`` count, each plan with its own radii.
    """
    n = plan.horizon_steps
    seen = align(obstacle, plan.start_step, n, params.safety)
    here = seen.present.copy()
    here[0] = False  # t = 0 is the given start (the planner's start check)
    here[last_present_step(plan, params.safety) + 1:] = False
    if not here.any():
        return np.zeros(0, dtype=int)
    d_min = min_distance_m(obstacle.vehicle, plan.vehicle, params.safety)
    offsets = np.ones(1) if poly is None else poly.offsets
    need = np.outer(seen.radii_m[here] + plan.radii_m[here] + d_min, offsets) + margin_m
    diff = plan.positions_m[here] - seen.positions_m[here]
    if poly is None:
        ok = np.linalg.norm(diff, axis=1) >= need[:, 0]
    else:
        ok = np.any(diff @ poly.normals.T >= need, axis=1)
    return np.flatnonzero(here)[~ok]


def polyhedron_clear(plan: UavPlan, others: Sequence[UavPlan], poly, params: Params) -> bool:
    """True if ``plan`` lies outside the polyhedron about every plan in ``others`` at every
    step (t >= 1) where separation applies -- i.e. it satisfies Eq. 17h-17j as it is."""
    return all(len(separation_violations(plan, obs, poly, params, 2 * fm.SEP_MARGIN_M)) == 0 for obs in others)


def all_clear(plans: Sequence[UavPlan], committed: Sequence[UavPlan], poly, params: Params) -> bool:
    """True if each plan keeps clear of the committed plans and of the plans before it."""
    return all(polyhedron_clear(p, list(committed) + list(plans[:i]), poly, params) for i, p in enumerate(plans))
