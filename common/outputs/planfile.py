"""The JSON plan file ``atm4d.plans/1`` (schema: docs/plan-format.md).

:func:`run_to_dict` / :func:`run_from_dict` convert a :class:`~atm4d.common.types.RunResult` to and
from plain JSON data; :func:`write_plan_file` / :func:`read_plan_file` do the file I/O. Floats are
written with ``repr`` precision, so a round trip reproduces every array bit for bit. Reading is
strict: anything missing, unknown, of the wrong type or shape raises
:class:`~atm4d.common.errors.PlanFormatError` naming the field (e.g. ``uavs[2].mean_states``).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from atm4d.common.choices import FORMULATIONS, MODES, POLYHEDRA, VARIANTS, PlanChoice
from atm4d.common.errors import ConfigError, PlanFormatError
from atm4d.common.params import Params, Vehicle, section_from_dict, vehicle_to_dict
from atm4d.common.types import RunResult, UavOutcome, UavPlan, UavRequest
from atm4d.common.vertiports import check_vertiports, vertiport_from_dict

FORMAT = "atm4d.plans/1"
STATUSES = ("admitted", "rejected")

_TOP_REQUIRED = ("format", "params", "mode", "variant", "polyhedron", "formulation", "order",
                 "aggregate_flying_time_s", "uavs")
_TOP_OPTIONAL = ("wall_time_s", "airspace")
# what the plans were made against besides the parameters (additive: absent means none)
_AIRSPACE_OPTIONAL = ("vertiports",)
_UAV_COMMON = ("id", "status", "start_state", "target", "solve_time_s")
_UAV_OPTIONAL = ("vehicle", "prev_control_n", "reason_code", "solve_status", "solve_gap", "earliest_step",
                 "latest_step", "start_step", "deterministic", "nondeterminism", "start_age_steps")
_UAV_ADMITTED = ("controls", "mean_states", "radii_m", "arrival_step", "flying_time_s")
# additive, closed-loop plans only (absent: flown open loop, the paper); docs/closed-loop.md
_UAV_TRACKING = ("uncertainty", "feedback_gain", "control_margin_n", "rate_margin_n")
_UAV_REJECTED = ("reason",)


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------


def _floats(values: Any) -> list:
    return np.asarray(values, dtype=float).tolist()


def run_to_dict(run: RunResult) -> dict[str, Any]:
    """The plan-file dict of a run (JSON-able: str, int, float, list, dict only).

    Raises
    ------
    PlanFormatError
        If the run cannot be represented (an admitted outcome without plan, a plan whose id,
        start, target or vehicle disagrees with its request, or ``order`` not matching the
        outcomes).
    """
    params = run.params
    if not isinstance(params, Params):
        raise PlanFormatError("params: run.params must be a Params")
    ids = [o.request.uav_id for o in run.outcomes]
    if list(run.order) != ids:
        raise PlanFormatError(f"order: {list(run.order)} does not match the outcomes' ids {ids}")
    uavs = []
    for k, o in enumerate(run.outcomes):
        where = f"uavs[{k}]"
        req = o.request
        entry: dict[str, Any] = {
            "id": req.uav_id,
            "status": "admitted" if o.admitted else "rejected",
        }
        if not o.admitted:
            entry["reason"] = str(o.reason)
        entry["start_state"] = _floats(req.start_state)
        entry["target"] = _floats(req.target_m)
        if req.vehicle is not None and req.vehicle != params.vehicle:
            entry["vehicle"] = vehicle_to_dict(req.vehicle)
        if req.prev_control_n is not None:
            entry["prev_control_n"] = _floats(req.prev_control_n)
        # the airspace clock (additive: absent means 0 / no window, so batch files stay as they were)
        if req.start_step:
            entry["earliest_step"] = int(req.start_step)
        if req.latest_step is not None:
            entry["latest_step"] = int(req.latest_step)
        if req.start_age_steps:  # (absent: the start is exact, as in every batch run)
            entry["start_age_steps"] = int(req.start_age_steps)
        if o.admitted and o.plan is not None and o.plan.start_step:
            entry["start_step"] = int(o.plan.start_step)
        entry["solve_time_s"] = float(o.solve_time_s)
        if o.reason_code and not o.admitted:
            entry["reason_code"] = str(o.reason_code)
        if o.solve_status:
            entry["solve_status"] = str(o.solve_status)
        if math.isfinite(o.solve_gap):
            entry["solve_gap"] = float(o.solve_gap)
        if o.nondeterminism:  # (absent: decided within the solver's work, the same on any machine)
            entry["deterministic"] = False
            entry["nondeterminism"] = str(o.nondeterminism)
        if o.admitted:
            p = o.plan
            if p is None:
                raise PlanFormatError(f"{where}: admitted outcome without a plan")
            if p.uav_id != req.uav_id:
                raise PlanFormatError(f"{where}.id: plan id {p.uav_id!r} != request id {req.uav_id!r}")
            if tuple(p.start_state) != tuple(req.start_state):
                raise PlanFormatError(f"{where}.start_state: plan and request start states differ")
            if tuple(p.target_m) != tuple(req.target_m):
                raise PlanFormatError(f"{where}.target: plan and request targets differ")
            if p.start_age_steps != req.start_age_steps:
                raise PlanFormatError(f"{where}.start_age_steps: plan and request differ")
            expected = req.vehicle if req.vehicle is not None else params.vehicle
            if p.vehicle != expected:
                raise PlanFormatError(f"{where}.vehicle: the plan's vehicle differs from the request's")
            if p.horizon_steps != params.planning.horizon_steps:
                raise PlanFormatError(f"{where}.controls: plan has {p.horizon_steps} steps, "
                                      f"params.planning.horizon_steps is {params.planning.horizon_steps}")
            entry["controls"] = _floats(p.controls_n)
            entry["mean_states"] = _floats(p.mean_states)
            entry["radii_m"] = _floats(p.radii_m)
            entry["arrival_step"] = int(p.arrival_step)
            entry["flying_time_s"] = float(p.arrival_step * params.planning.dt_s)
            if p.uncertainty != "open_loop":
                entry["uncertainty"] = p.uncertainty
                entry["feedback_gain"] = _floats(p.feedback_gain)
                entry["control_margin_n"] = float(p.control_margin_n)
                entry["rate_margin_n"] = float(p.rate_margin_n)
        uavs.append(entry)
    extra: dict[str, Any] = {}
    if run.vertiports:
        extra["airspace"] = {"vertiports": [v.to_dict() for v in run.vertiports]}
    return {
        "format": FORMAT,
        "params": params.to_dict(),
        "mode": run.mode,
        "variant": run.choice.variant,
        "polyhedron": run.choice.polyhedron,
        "formulation": run.choice.formulation,
        "order": list(run.order),
        "aggregate_flying_time_s": float(run.aggregate_flying_time_s),
        "wall_time_s": float(run.wall_time_s),
        **extra,
        "uavs": uavs,
    }


def write_plan_file(run: RunResult, path: str | os.PathLike[str]) -> None:
    """Write the run as an ``atm4d.plans/1`` JSON file (atomically: temp file, then rename)."""
    data = run_to_dict(run)
    try:
        text = json.dumps(data, indent=1, allow_nan=False)
    except ValueError as exc:
        raise PlanFormatError(f"run holds a non-finite number: {exc}") from None
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text + "\n", encoding="utf-8")
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------


def _get(d: dict, key: str, where: str) -> Any:
    if key not in d:
        raise PlanFormatError(f"{where}{key}: missing")
    return d[key]


def _check_keys(d: Any, required: tuple[str, ...], optional: tuple[str, ...], where: str) -> None:
    if not isinstance(d, dict):
        raise PlanFormatError(f"{where or 'plan file'}: must be a JSON object, got {type(d).__name__}")
    prefix = f"{where}." if where else ""
    for key in required:
        if key not in d:
            raise PlanFormatError(f"{prefix}{key}: missing")
    unknown = sorted(set(d) - set(required) - set(optional))
    if unknown:
        raise PlanFormatError(f"{where or 'plan file'}: unknown field(s) {unknown}")


def _str(value: Any, field: str, choices: tuple[str, ...] | None = None) -> str:
    if not isinstance(value, str):
        raise PlanFormatError(f"{field}: must be a string, got {type(value).__name__}")
    if choices is not None and value not in choices:
        raise PlanFormatError(f"{field}: must be one of {list(choices)}, got {value!r}")
    return value


def _num(value: Any, field: str, nonneg: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PlanFormatError(f"{field}: must be a finite number, got {value!r}")
    if nonneg and value < 0:
        raise PlanFormatError(f"{field}: must be >= 0, got {value!r}")
    return float(value)


def _int(value: Any, field: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise PlanFormatError(f"{field}: must be an integer, got {value!r}")
    return value


def _array(value: Any, shape: tuple[int, ...], field: str) -> np.ndarray:
    """A nested list of finite numbers of exactly ``shape``."""

    def walk(v: Any, dims: tuple[int, ...], path: str) -> None:
        if not dims:
            if isinstance(v, list):
                raise PlanFormatError(f"{field}: wrong shape, expected {list(shape)} (at {path}: a list "
                                      f"instead of a number)")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise PlanFormatError(f"{path}: must be a finite number, got {v!r}")
            return
        if not isinstance(v, list):
            raise PlanFormatError(f"{field}: wrong shape, expected {list(shape)} (at {path}: "
                                  f"{type(v).__name__} instead of a list)")
        if len(v) != dims[0]:
            raise PlanFormatError(f"{field}: wrong shape, expected {list(shape)} (at {path}: "
                                  f"{len(v)} entries instead of {dims[0]})")
        for k, item in enumerate(v):
            walk(item, dims[1:], f"{path}[{k}]")

    walk(value, shape, field)
    return np.array(value, dtype=float).reshape(shape)


def _uav_from_dict(d: Any, k: int, params: Params) -> UavOutcome:
    where = f"uavs[{k}]"
    if not isinstance(d, dict):
        raise PlanFormatError(f"{where}: must be a JSON object, got {type(d).__name__}")
    status = _str(_get(d, "status", f"{where}."), f"{where}.status", STATUSES)
    admitted = status == "admitted"
    required = _UAV_COMMON + (_UAV_ADMITTED if admitted else _UAV_REJECTED)
    _check_keys(d, required, _UAV_OPTIONAL + (_UAV_TRACKING if admitted else ()), where)
    uav_id = _str(d["id"], f"{where}.id")
    start = tuple(_array(d["start_state"], (6,), f"{where}.start_state").tolist())
    target = tuple(_array(d["target"], (3,), f"{where}.target").tolist())
    vehicle: Vehicle | None = None
    if "vehicle" in d:
        try:
            vehicle = section_from_dict(Vehicle, d["vehicle"], f"{where}.vehicle")
        except ConfigError as exc:
            raise PlanFormatError(f"{where}.vehicle: {exc}") from None
    prev = None
    if "prev_control_n" in d:
        prev = tuple(_array(d["prev_control_n"], (3,), f"{where}.prev_control_n").tolist())
    solve_time = _num(d["solve_time_s"], f"{where}.solve_time_s", nonneg=True)
    earliest = _int(d["earliest_step"], f"{where}.earliest_step") if "earliest_step" in d else 0
    latest = _int(d["latest_step"], f"{where}.latest_step") if "latest_step" in d else None
    age = _int(d["start_age_steps"], f"{where}.start_age_steps") if "start_age_steps" in d else 0
    try:
        request = UavRequest(uav_id, start, target, vehicle=vehicle, prev_control_n=prev,
                             start_step=earliest, latest_step=latest, start_age_steps=age)
    except ConfigError as exc:
        raise PlanFormatError(f"{where}: {exc}") from None
    extra: dict[str, Any] = {}
    for key in ("reason_code", "solve_status"):
        if key in d:
            extra[key] = _str(d[key], f"{where}.{key}")
    if "solve_gap" in d:
        extra["solve_gap"] = _num(d["solve_gap"], f"{where}.solve_gap", nonneg=True)
    if d.get("deterministic", True) is not True:
        if d["deterministic"] is not False or "nondeterminism" not in d:
            raise PlanFormatError(f"{where}.deterministic: false with a 'nondeterminism' reason, or absent")
        extra["nondeterminism"] = _str(d["nondeterminism"], f"{where}.nondeterminism")
    if "start_step" in d and not admitted:
        raise PlanFormatError(f"{where}.start_step: only an admitted UAV has a departure step")
    if not admitted:
        reason = _str(d["reason"], f"{where}.reason")
        return UavOutcome(request, False, None, reason, solve_time, **extra)
    n = params.planning.horizon_steps
    controls = _array(d["controls"], (n, 3), f"{where}.controls")
    means = _array(d["mean_states"], (n + 1, 6), f"{where}.mean_states")
    radii = _array(d["radii_m"], (n + 1,), f"{where}.radii_m")
    arrival = _int(d["arrival_step"], f"{where}.arrival_step")
    if not 0 <= arrival <= n:
        raise PlanFormatError(f"{where}.arrival_step: must be in [0, {n}], got {arrival}")
    flying = _num(d["flying_time_s"], f"{where}.flying_time_s", nonneg=True)
    expected = arrival * params.planning.dt_s
    if not math.isclose(flying, expected, rel_tol=1e-12, abs_tol=1e-12):
        raise PlanFormatError(f"{where}.flying_time_s: {flying!r} != arrival_step * dt_s = {expected!r}")
    departure = _int(d["start_step"], f"{where}.start_step") if "start_step" in d else 0
    tracking = _tracking_fields(d, where)
    try:
        plan = UavPlan(uav_id, vehicle if vehicle is not None else params.vehicle, start, target,
                       controls, means, radii, arrival, start_step=departure, start_age_steps=age, **tracking)
    except ConfigError as exc:
        raise PlanFormatError(f"{where}: {exc}") from None
    extra.pop("reason_code", None)
    return UavOutcome(request, True, plan, "", solve_time, **extra)


def _tracking_fields(d: dict, where: str) -> dict[str, Any]:
    """The closed-loop fields of an admitted UAV: all four or none (none: open loop)."""
    present = [k for k in _UAV_TRACKING if k in d]
    if not present:
        return {}
    missing = [k for k in _UAV_TRACKING if k not in d]
    if missing:
        raise PlanFormatError(f"{where}.{missing[0]}: missing (a closed-loop plan states all of {list(_UAV_TRACKING)})")
    unc = _str(d["uncertainty"], f"{where}.uncertainty", ("closed_loop",))
    return {"uncertainty": unc, "feedback_gain": _array(d["feedback_gain"], (3, 6), f"{where}.feedback_gain"),
            "control_margin_n": _num(d["control_margin_n"], f"{where}.control_margin_n", nonneg=True),
            "rate_margin_n": _num(d["rate_margin_n"], f"{where}.rate_margin_n", nonneg=True)}


def run_from_dict(data: Any) -> RunResult:
    """Parse plan-file data (as produced by :func:`run_to_dict`) into a RunResult.

    Raises
    ------
    PlanFormatError
        Naming the field, for anything missing, unknown, of the wrong type, shape or value.
    """
    _check_keys(data, _TOP_REQUIRED, _TOP_OPTIONAL, "")
    fmt = data["format"]
    if fmt != FORMAT:
        raise PlanFormatError(f"format: expected {FORMAT!r}, got {fmt!r}")
    try:
        params = Params.from_dict(data["params"])
    except ConfigError as exc:
        raise PlanFormatError(f"params: {exc}") from None
    mode = _str(data["mode"], "mode", MODES)
    choice = PlanChoice(_str(data["variant"], "variant", VARIANTS), _str(data["polyhedron"], "polyhedron", POLYHEDRA),
                        _str(data["formulation"], "formulation", FORMULATIONS))
    order = data["order"]
    if not isinstance(order, list) or not all(isinstance(x, str) for x in order):
        raise PlanFormatError("order: must be a list of UAV id strings")
    wall = _num(data.get("wall_time_s", 0.0), "wall_time_s", nonneg=True)
    uavs = data["uavs"]
    if not isinstance(uavs, list):
        raise PlanFormatError(f"uavs: must be a list, got {type(uavs).__name__}")
    outcomes = tuple(_uav_from_dict(d, k, params) for k, d in enumerate(uavs))
    ids = [o.request.uav_id for o in outcomes]
    if len(set(ids)) != len(ids):
        raise PlanFormatError(f"uavs: duplicate UAV ids in {ids}")
    if order != ids:
        raise PlanFormatError(f"order: {order} does not match the ids of uavs {ids}")
    run = RunResult(params, mode, tuple(order), outcomes, choice, wall_time_s=wall,
                    vertiports=_vertiports(data.get("airspace", {})))
    agg = _num(data["aggregate_flying_time_s"], "aggregate_flying_time_s", nonneg=True)
    if not math.isclose(agg, run.aggregate_flying_time_s, rel_tol=1e-12, abs_tol=1e-12):
        raise PlanFormatError(f"aggregate_flying_time_s: {agg!r} != sum of the UAVs' flying times "
                              f"{run.aggregate_flying_time_s!r}")
    return run


def _vertiports(airspace: Any) -> tuple:
    _check_keys(airspace, (), _AIRSPACE_OPTIONAL, "airspace")
    entries = airspace.get("vertiports", [])
    if not isinstance(entries, list):
        raise PlanFormatError("airspace.vertiports: must be a list")
    try:
        return check_vertiports(vertiport_from_dict(d, f"airspace.vertiports[{k}]") for k, d in enumerate(entries))
    except ConfigError as exc:
        raise PlanFormatError(str(exc)) from None


def read_plan_file(path: str | os.PathLike[str]) -> RunResult:
    """Read and strictly check an ``atm4d.plans/1`` JSON file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise PlanFormatError(f"plan file is not UTF-8: {exc}") from None

    def reject_constant(name: str) -> None:
        raise PlanFormatError(f"plan file holds the non-JSON number {name}")

    try:
        data = json.loads(text, parse_constant=reject_constant)
    except json.JSONDecodeError as exc:
        raise PlanFormatError(f"plan file is not valid JSON: {exc}") from None
    return run_from_dict(data)
