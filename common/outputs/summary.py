"""Lines shared by the summaries of ``atm4d plan``, ``atm4d swarm`` and ``atm4d show``: how each
solve ended, why each rejected UAV was rejected (counted per reason), the solver's final status."""

from __future__ import annotations

from typing import Any

from atm4d.common.budget import Budget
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
    """How an outcome's solve ended, for a table: ``optimal``, ``time_limit gap 2.7%`` (stopped
    at the time limit with a plan, not proven optimal; ``feasible gap ...`` in older files),
    ``infeasible``, ``time_limit`` (without a plan)..."""
    status = getattr(o, "solve_status", "") or "-"
    gap = getattr(o, "solve_gap", float("nan"))
    if _unproven(o):
        return f"{status} gap {100 * gap:.1f}%" if gap == gap else f"{status} (gap unknown)"
    return status


def _unproven(o: Any) -> bool:
    """An admitted plan whose solve stopped before proving it optimal."""
    return bool(o.admitted) and getattr(o, "solve_status", "") not in ("", "optimal")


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
    unproven = [o for o in admitted if _unproven(o)]
    unknown = [o for o in admitted if not getattr(o, "solve_status", "")]
    if unproven:
        groups: dict[str, list[str]] = {}  # one joint solve: one gap shared by its UAVs
        for o in unproven:
            groups.setdefault(solve_text(o), []).append(o.request.uav_id)
        return ("solver: NOT proven optimal (stopped with a plan): "
                + "; ".join(f"{', '.join(ids)} {text}" for text, ids in groups.items()))
    if unknown and len(unknown) == len(admitted):
        return "solver: status not recorded"
    return f"solver: every admitted plan proven optimal ({len(admitted) - len(unknown)} of {len(admitted)})"


def budget_line(run: Any) -> str:
    """What bounded a run's solves (``planning.budget`` and its limits) and how many decisions
    another run may make otherwise: under ``time`` all of them, under ``work`` those a wall-clock
    safety cap stopped (``RunResult.nondeterministic``)."""
    params, outcomes, odd = run.params, list(run.outcomes), list(run.nondeterministic)
    head = f"budget: {Budget.of(params.planning).describe()}"
    if not odd:
        return f"{head}; every decision deterministic"
    if len(odd) == len(outcomes) and not Budget.of(params.planning).work:
        return f"{head}; no decision deterministic (bounded by the wall clock)"
    return (f"{head}; {len(odd)} of {len(outcomes)} decisions NOT deterministic: "
            + "; ".join(f"{o.request.uav_id} {o.nondeterminism}" for o in odd))
