"""Lines shared by the summaries of ``atm4d plan``, ``atm4d swarm`` and ``atm4d show``: how each
solve ended, why each rejected UAV was rejected (counted per reason), the solver's final status."""

from __future__ import annotations

from typing import Any

from atm4d.common.choices import DESCRIPTIONS, REASONS


def count_reasons(codes: Any) -> str:
    """``"5 rejected: target_blocked 4, no_gap 1"`` ('' if none), in :data:`REASONS` order."""
    codes = list(codes)
    if not codes:
        return ""
    counts = {c: codes.count(c) for c in dict.fromkeys(codes)}
    order = [c for c in REASONS if c in counts] + [c for c in counts if c not in REASONS]
    return f"{len(codes)} rejected: " + ", ".join(f"{c} {counts[c]}" for c in order)


def solve_text(o: Any) -> str:
    """How an outcome's solve ended, for a table: ``optimal``, ``feasible gap 2.7%`` (stopped at
    the time limit with a plan, not proven optimal), ``infeasible``, ``time_limit``..."""
    status = getattr(o, "solve_status", "") or "-"
    gap = getattr(o, "solve_gap", float("nan"))
    if status == "feasible":
        return f"feasible gap {100 * gap:.1f}%" if gap == gap else "feasible (gap unknown)"
    return status


def reason_lines(outcomes: Any) -> list[str]:
    """Below a table: each rejected UAV's reason in full, then the count per reason and what to
    do about the most frequent one."""
    rejected = [o for o in outcomes if not o.admitted]
    if not rejected:
        return []
    lines = [""] + [f"{o.request.uav_id}: {o.reason or 'no reason given'}" for o in rejected]
    codes = [o.reason_code or "unknown" for o in rejected]
    lines.append(count_reasons(codes))
    top = max(dict.fromkeys(codes), key=codes.count)
    if top in REASONS:
        lines.append(f"{top}: {DESCRIPTIONS['reason'][top]}")
    return lines


def status_line(outcomes: Any) -> str:
    """The solver's final status over a run: all proven optimal, or which plans are not."""
    admitted = [o for o in outcomes if o.admitted]
    unproven = [o for o in admitted if getattr(o, "solve_status", "") == "feasible"]
    unknown = [o for o in admitted if not getattr(o, "solve_status", "")]
    if unproven:
        groups: dict[str, list[str]] = {}  # one joint solve: one gap shared by its UAVs
        for o in unproven:
            groups.setdefault(solve_text(o), []).append(o.request.uav_id)
        return ("solver: NOT proven optimal (stopped at the time limit with a plan): "
                + "; ".join(f"{', '.join(ids)} {text}" for text, ids in groups.items()))
    if unknown and len(unknown) == len(admitted):
        return "solver: status not recorded"
    return f"solver: every admitted plan proven optimal ({len(admitted) - len(unknown)} of {len(admitted)})"
