"""Two plan files compared field by field, leaving out what is timing.

What a run planned (its parameters, choice, order, every UAV's status, arrival, controls, means and
radii) is the same from one machine to the next for the same code and inputs; how long it took is
not. :data:`TIMING_FIELDS` names the fields of :mod:`.planfile` that are wall times, and
:func:`plan_differences` compares everything else, UAVs matched by id.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

#: the wall-clock fields of a plan file (atm4d.plans/1): the run's, and each UAV's solve time
TIMING_FIELDS: dict[str, tuple[str, ...]] = {
    "run": ("wall_time_s",),
    "uav": ("solve_time_s",),
}


def _same_number(a: float, b: float, tolerance: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b or abs(a - b) <= tolerance


def _numbers(value: Any) -> list[float] | None:
    """The numbers of a (nested) list of numbers, flattened; None when it holds anything else."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return [float(value)]
    if not isinstance(value, list):
        return None
    flat: list[float] = []
    for v in value:
        inner = _numbers(v)
        if inner is None:
            return None
        flat.extend(inner)
    return flat


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _compare(a: Any, b: Any, where: str, tolerance: float, out: list[str], skip: tuple[str, ...] = ()) -> None:
    if isinstance(a, bool) or isinstance(b, bool):
        if a is not b:
            out.append(f"{where}: {_short(a)} != {_short(b)}")
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if not _same_number(float(a), float(b), tolerance):
            out.append(f"{where}: {_short(a)} != {_short(b)}")
    elif isinstance(a, Mapping) and isinstance(b, Mapping):
        for key in sorted(set(a) | set(b)):
            if key in skip:
                continue
            if key not in b:
                out.append(f"{where}.{key}: only in the first file")
            elif key not in a:
                out.append(f"{where}.{key}: only in the second file")
            else:
                _compare(a[key], b[key], f"{where}.{key}", tolerance, out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append(f"{where}: {len(a)} entries != {len(b)}")
            return
        if all(isinstance(v, str) for v in a + b):  # a list of names (the order): one line for it
            if a != b:
                out.append(f"{where}: {_short(a)} != {_short(b)}")
            return
        xs, ys = _numbers(a), _numbers(b)
        if xs is not None and ys is not None and len(xs) == len(ys):  # an array: one line for it
            off = [abs(x - y) for x, y in zip(xs, ys) if not _same_number(x, y, tolerance)]
            if off:
                largest = max(off)
                out.append(f"{where}: {len(off)} of {len(xs)} numbers differ, by up to {largest:.6g}")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            _compare(x, y, f"{where}[{i}]", tolerance, out)
    elif a != b:
        out.append(f"{where}: {_short(a)} != {_short(b)}")


def plan_differences(a: Mapping[str, Any], b: Mapping[str, Any], *, tolerance: float = 0.0) -> list[str]:
    """Every difference between two plan files' contents (as read from their JSON), one line each
    (``uavs[uav3].arrival_step: 12 != 13``), leaving out :data:`TIMING_FIELDS`; numbers equal within
    ``tolerance`` (absolute) count as equal. An empty list: the files plan the same."""
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance must be a finite number >= 0, got {tolerance!r}")
    out: list[str] = []
    _compare({k: v for k, v in a.items() if k != "uavs"}, {k: v for k, v in b.items() if k != "uavs"},
             "", tolerance, out, skip=TIMING_FIELDS["run"])
    uavs_a = {u.get("id"): u for u in a.get("uavs", [])}
    uavs_b = {u.get("id"): u for u in b.get("uavs", [])}
    order_a = [u.get("id") for u in a.get("uavs", [])]
    order_b = [u.get("id") for u in b.get("uavs", [])]
    for uid in sorted(set(uavs_a) | set(uavs_b), key=str):
        if uid not in uavs_b:
            out.append(f"uavs[{uid}]: only in the first file")
        elif uid not in uavs_a:
            out.append(f"uavs[{uid}]: only in the second file")
        else:
            _compare(uavs_a[uid], uavs_b[uid], f"uavs[{uid}]", tolerance, out, skip=TIMING_FIELDS["uav"])
    if set(order_a) == set(order_b) and order_a != order_b:
        out.append(f"uavs: listed in another order ({', '.join(map(str, order_a))} != {', '.join(map(str, order_b))})")
    return [line.lstrip(".") for line in out]
