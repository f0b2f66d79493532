"""A solve's plans read back: the forces re-propagated with their uncertainty model, checked by the
independent validator, and the solve's result made of them."""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from atm4d.common.params import Params
from atm4d.common.planning import formulation as fm
from atm4d.common.planning.motion import propagate_means
from atm4d.common.planning.reach import arrival_step
from atm4d.common.planning.tracking import tracking_model
from atm4d.common.types import SolveResult, SolveStatus, UavPlan, UavRequest


def plan_from_controls(uv: fm.UavVars, controls: np.ndarray, params: Params) -> UavPlan:
    return plan_of(uv.request, uv.vehicle, controls, params)


def plan_of(req: UavRequest, vehicle, controls: np.ndarray, params: Params) -> UavPlan:
    """The plan of forces ``controls`` for ``req``: means re-propagated, radii of its policy."""
    means = propagate_means(np.array(req.start_state), controls, vehicle, params.planning.dt_s)
    track = tracking_model(vehicle, params, req.start_age_steps)
    return UavPlan(
        uav_id=req.uav_id,
        vehicle=vehicle,
        start_state=req.start_state,
        target_m=req.target_m,
        controls_n=controls,
        mean_states=means,
        radii_m=track.radii_m,
        arrival_step=arrival_step(means, req.target_m, params.airspace.target_edge_m),
        start_step=req.start_step,
        uncertainty=track.uncertainty,
        feedback_gain=track.gain,
        control_margin_n=track.control_margin_n,
        rate_margin_n=track.rate_margin_n,
        start_age_steps=req.start_age_steps,
    )


def validate_plans(plans: Sequence[UavPlan], params: Params, against: Sequence[UavPlan], variant: str,
              requests: Sequence[UavRequest] = ()) -> list:
    from atm4d.common.validator import check_plans

    prev = {r.uav_id: r.prev_control_n for r in requests if r.prev_control_n is not None}
    return check_plans(plans, params, against=against, separation=(variant != "bound"), prev_controls=prev or None)


def failed_validation(violations: Sequence) -> str:
    """The message of an ``error`` result whose plans failed the independent validator (they are
    never passed on)."""
    text = "; ".join(str(v) for v in violations[:10])
    more = f" (+{len(violations) - 10} more)" if len(violations) > 10 else ""
    return f"solver plan failed independent validation: {text}{more}"


def finish(raw: SolveResult, uavs, params: Params, committed: Sequence[UavPlan], variant: str) -> SolveResult:
    """The adapter's result ``raw`` of a model of ``uavs`` with its values read back as plans,
    checked by the independent validator (``error``, with its bounds and cost, if they fail)."""
    if not raw.has_plan:
        return raw
    plans = tuple(plan_from_controls(uv, vals.reshape(-1, 3), params) for uv, vals in zip(uavs, raw.values))
    violations = validate_plans(plans, params, committed, variant, [uv.request for uv in uavs])
    if violations:
        return dataclasses.replace(raw, status=SolveStatus.ERROR, values=(),
                                   message=failed_validation(violations))
    return dataclasses.replace(raw, plans=plans, values=())
