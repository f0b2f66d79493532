"""What the NM records for the Rerun recording and the plots: the airspace, its decisions, the
plans it committed or refused, and each solve (record, then render: never fatal)."""

from __future__ import annotations

import math
import time
from typing import Any, Callable

from atm4d.common.outputs.records import AirspaceRecord, DecisionRecord, PlanRecord, SolveRecord
from atm4d.common.params import Params
from atm4d.common.types import UavPlan


class NmRecorder:
    """Writes the NM's records to ``records`` (an object with ``write_quietly(make)``, e.g. a
    :class:`atm4d.common.outputs.records.RecordWriter`), or nothing when it is None."""

    def __init__(self, records: Any, params: Params) -> None:
        self.records = records
        self.params = params

    def _write(self, make: Callable[[], Any]) -> None:
        if self.records is not None:
            self.records.write_quietly(make)

    def airspace(self) -> None:
        self._write(lambda: AirspaceRecord.of(self.params.airspace))

    def decision(self, text: str, level: str = "INFO") -> None:
        self._write(lambda: DecisionRecord(wall_time_s=time.time(), text=text, level=level, source="nm"))

    def plan(self, plan: UavPlan, status: str, version: int | None) -> None:
        self._write(lambda: PlanRecord.from_plan(plan, source="nm", status=status,
                                                 target_edge_m=self.params.airspace.target_edge_m,
                                                 dt_s=self.params.planning.dt_s, version=version))

    def solve(self, uav_id: str, solve_time_s: float, status: str, objective: float = math.nan) -> None:
        self._write(lambda: SolveRecord(uav_id, float(solve_time_s), status[:64], objective, wall_time_s=time.time()))
