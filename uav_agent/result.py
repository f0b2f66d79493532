"""How a UAV agent's run ends: its :class:`AgentResult` and the process's exit codes.

The launcher (``atm4d swarm``) reads the exit codes and the summary
(:mod:`atm4d.common.process.contract`); :class:`~atm4d.uav_agent.core.AgentCore` builds the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from atm4d.common.process.contract import AGENT_FAILED, AGENT_OK, AGENT_REJECTED
from atm4d.common.types import UavPlan

# the exit codes of the agent process, as the launcher reads them (common/process/contract.py)
EXIT_OK, EXIT_ERROR, EXIT_REJECTED = AGENT_OK, AGENT_FAILED, AGENT_REJECTED


@dataclass
class AgentResult:
    """How an agent's run ended (``status``: flown, admitted, rejected or error)."""

    uav_id: str
    status: str
    reason: str = ""
    plan: UavPlan | None = None
    solve_time_s: float = 0.0  # SCIP's solving time, summed over this agent's solves
    plan_wall_s: float = 0.0  # wall time of planning (model build + solve), summed
    pre_turn_solve_s: float = 0.0  # the obstacle-free solve while waiting for the turn (not in the two above)
    solves: int = 0
    turn: int = 0
    version: int = 0
    telemetry_steps: int = 0
    max_deviation_m: float = 0.0
    # largest ||x_t - mu_t|| / r_t over the flown steps t >= 1, and the steps whose feedback was cut
    max_deviation_ratio: float = 0.0
    saturated_steps: int = 0
    non_conforming: tuple = ()  # live: the NM's non-conformance notices (step, deviation_m, radius_m)
    replans: int = 0  # live: re-plans flown after a non-conformance
    wall_time_s: float = 0.0
    decided_s: float = math.nan  # from the start to the NM's decision (the commit holding its plan, or a final reject)
    counters: dict[str, Any] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        if self.status in ("flown", "admitted", "contingency"):  # a contingency landing is a safe end
            return EXIT_OK
        return EXIT_REJECTED if self.status == "rejected" else EXIT_ERROR

    def summary(self) -> dict[str, Any]:
        return {"uav_id": self.uav_id, "status": self.status, "exit_code": self.exit_code, "reason": self.reason,
                "solve_time_s": self.solve_time_s, "plan_wall_s": self.plan_wall_s,
                "pre_turn_solve_s": self.pre_turn_solve_s, "solves": self.solves, "turn": self.turn,
                "version": self.version, "arrival_step": None if self.plan is None else self.plan.arrival_step,
                "telemetry_steps": self.telemetry_steps, "max_deviation_m": self.max_deviation_m,
                "max_deviation_ratio": self.max_deviation_ratio, "saturated_steps": self.saturated_steps,
                "uncertainty": None if self.plan is None else self.plan.uncertainty,
                **({"start_step": self.plan.start_step} if self.plan is not None and self.plan.start_step else {}),
                **({"non_conforming": list(self.non_conforming), "replans": self.replans}
                   if self.non_conforming else {}),
                "wall_time_s": self.wall_time_s, "decided_s": self.decided_s, "messages": self.counters}
