"""A UAV's request as JSON: what ``atm4d agent --request`` takes and the launcher writes.

An agent started with ``--request -`` (:data:`FROM_STDIN`) is started ahead of its request: it
opens its Zenoh session and loads its planner, then reads one line on stdin, the hand-off
(:func:`handoff_to_json`), which names its request and the flags that are decided with it."""

from __future__ import annotations

import json
from typing import Any

from atm4d.common.errors import ConfigError


def request_to_json(req: Any) -> str:
    """A :class:`~atm4d.common.types.UavRequest` as JSON (floats round-trip exactly)."""
    from atm4d.common.params import vehicle_to_dict

    d = {
        "uav_id": req.uav_id,
        "start_state": list(req.start_state),
        "target_m": list(req.target_m),
        "vehicle": None if req.vehicle is None else vehicle_to_dict(req.vehicle),
        "prev_control_n": None if req.prev_control_n is None else list(req.prev_control_n),
    }
    # the departure window on the airspace clock, only when there is one (batch JSON unchanged)
    if req.start_step:
        d["start_step"] = req.start_step
    if req.latest_step is not None:
        d["latest_step"] = req.latest_step
    return json.dumps(d)


#: the ``--request`` of an agent that reads its request on stdin (the hand-off)
FROM_STDIN = "-"


def handoff_to_json(req: Any, index: int | None, plant: str | None) -> str:
    """The hand-off line of an agent started with ``--request -``: the values of its ``--request``,
    ``--index`` and ``--plant`` (one line: JSON has no newline outside its strings)."""
    return json.dumps({"request": json.loads(request_to_json(req)), "index": index, "plant": plant})


def handoff_from_json(text: str) -> tuple[str, int | None, str | None]:
    """Inverse of :func:`handoff_to_json`: the ``--request`` (JSON text), ``--index`` and ``--plant``;
    ConfigError on anything else."""
    try:
        d = json.loads(text)
    except ValueError as exc:
        raise ConfigError(f"the hand-off on stdin is not valid JSON: {exc}") from None
    if not isinstance(d, dict) or set(d) != {"request", "index", "plant"} or not isinstance(d["request"], dict):
        raise ConfigError("the hand-off on stdin must be a JSON object of request (an object), index and plant")
    index, plant = d["index"], d["plant"]
    if index is not None and (isinstance(index, bool) or not isinstance(index, int)):
        raise ConfigError(f"the hand-off's index must be an int or null, got {index!r}")
    if plant is not None and not isinstance(plant, str):
        raise ConfigError(f"the hand-off's plant must be a string or null, got {plant!r}")
    return json.dumps(d["request"]), index, plant


def request_from_json(text: str) -> Any:
    """Inverse of :func:`request_to_json`; ConfigError on anything invalid."""
    from atm4d.common.params import Vehicle, section_from_dict
    from atm4d.common.types import UavRequest

    try:
        d = json.loads(text)
    except ValueError as exc:
        raise ConfigError(f"--request is not valid JSON: {exc}") from None
    if not isinstance(d, dict):
        raise ConfigError("--request must be a JSON object")
    allowed = {"uav_id", "start_state", "target_m", "vehicle", "prev_control_n", "start_step", "latest_step"}
    unknown = set(d) - allowed
    if unknown or not {"uav_id", "start_state", "target_m"} <= set(d):
        raise ConfigError(f"--request needs uav_id, start_state, target_m (optional vehicle, prev_control_n, "
                          f"start_step, latest_step); unknown: {sorted(unknown)}")
    vehicle = None if d.get("vehicle") is None else section_from_dict(Vehicle, d["vehicle"], "request.vehicle")
    try:
        return UavRequest(d["uav_id"], d["start_state"], d["target_m"], vehicle, d.get("prev_control_n"),
                          start_step=d.get("start_step", 0), latest_step=d.get("latest_step"))
    except TypeError as exc:
        raise ConfigError(f"--request: {exc}") from None
