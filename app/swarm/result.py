"""What a swarm run gives back: how each agent process ended (:class:`AgentInfo`), the run as a
whole (:class:`SwarmResult`, with its summary table), and the check that the NM's committed
result agrees with how each agent ended (:func:`check_run`)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

from atm4d.common.process.contract import AGENT_OK


@dataclass
class AgentInfo:
    """One agent process and how it ended."""

    uav_id: str
    index: int
    pid: int
    returncode: int | None = None
    status: str = ""  # from the agent's summary: flown, admitted, rejected, error
    reason: str = ""
    solve_time_s: float = 0.0  # SCIP solving time reported by the agent
    plan_wall_s: float = 0.0  # the agent's planning wall time (model build + solve)
    pre_turn_solve_s: float = 0.0  # its obstacle-free solve while waiting for the turn (not in the two above)
    peak_rss_mib: float = math.nan
    wall_time_s: float = 0.0
    decided_s: float = math.nan  # the agent's time from its start to the NM's decision
    messages: dict[str, Any] = field(default_factory=dict)
    log_path: str = ""
    faults: dict[str, Any] = field(default_factory=dict)  # the agent's fault-injector counters
    chaos: str = ""  # kill_agent / stop_agent if the launcher did that to it
    arrival_step: int | None = None  # as the agent saw its committed plan
    version: int = 0  # the newest committed-set version the agent saw
    uncertainty: str = ""  # the policy the agent flew (open_loop / closed_loop)
    max_deviation_m: float = 0.0  # largest flown ||x_t - mu_t||
    max_deviation_ratio: float = 0.0  # largest ||x_t - mu_t|| / r_t, t >= 1
    saturated_steps: int = 0  # closed loop: steps whose feedback the limits cut

    def take_summary(self, s: dict[str, Any]) -> None:
        """Fill in what the agent's summary line (``ATM4D-AGENT-SUMMARY``) says; {} leaves defaults."""
        self.status = str(s.get("status", ""))
        self.reason = str(s.get("reason", ""))
        self.solve_time_s = float(s.get("solve_time_s", 0.0) or 0.0)
        self.plan_wall_s = float(s.get("plan_wall_s", 0.0) or 0.0)
        self.pre_turn_solve_s = float(s.get("pre_turn_solve_s", 0.0) or 0.0)
        self.peak_rss_mib = float(s.get("peak_rss_mib", math.nan))
        self.wall_time_s = float(s.get("wall_time_s", 0.0) or 0.0)
        self.decided_s = float(s.get("decided_s", math.nan) if s.get("decided_s") is not None else math.nan)
        self.messages = s.get("messages", {}) or {}
        self.faults = s.get("faults", {}) or {}
        self.arrival_step = s.get("arrival_step")
        self.version = int(s.get("version", 0) or 0)
        self.uncertainty = str(s.get("uncertainty") or "")
        self.max_deviation_m = float(s.get("max_deviation_m", 0.0) or 0.0)
        self.max_deviation_ratio = float(s.get("max_deviation_ratio", 0.0) or 0.0)
        self.saturated_steps = int(s.get("saturated_steps", 0) or 0)


@dataclass
class SwarmResult:
    """Outcome of :func:`run_swarm`; ``ok`` is False if any process failed or a check failed."""

    ok: bool
    run: Any  # RunResult | None
    agents: list[AgentInfo]
    nm_pid: int
    nm_returncode: int | None
    nm_summary: dict[str, Any]
    wall_time_s: float
    startup_s: float  # until every agent process was started
    problems: list[str]
    ready_s: float = math.nan  # until the NM had every request (first batch closed)
    planning_s: float = math.nan  # from then until every request was decided
    plan_file: str | None = None
    recording: str | None = None
    workdir: str | None = None
    chaos: list[dict[str, Any]] = field(default_factory=list)  # process faults injected, with wall times
    nm_restarts: int = 0
    journal: dict[str, Any] | None = None  # atm4d.nm.journal.read_journal() at the end
    secure: bool = False
    nm_pids: list[int] = field(default_factory=list)  # every NM process (restarts included)

    @property
    def sum_solve_time_s(self) -> float:
        return float(sum(a.solve_time_s for a in self.agents))

    @property
    def sum_plan_wall_s(self) -> float:
        return float(sum(a.plan_wall_s for a in self.agents))

    def message_counts(self) -> dict[str, Any]:
        """Messages sent/received by type, NM and agents added up, plus dropped counts."""
        sent: dict[str, int] = {}
        dropped: dict[str, int] = {}
        total_bytes = 0
        parts = [self.nm_summary.get("messages", {})] + [a.messages for a in self.agents]
        for m in parts:
            for k, v in (m.get("sent") or {}).items():
                sent[k] = sent.get(k, 0) + int(v)
            for k, v in (m.get("dropped") or {}).items():
                dropped[k] = dropped.get(k, 0) + int(v)
            total_bytes += int(m.get("bytes_sent", 0))
        return {"sent": sent, "total_sent": sum(sent.values()), "bytes_sent": total_bytes, "dropped": dropped}

    def fault_counts(self) -> dict[str, int]:
        """The fault injectors' counters, NM and agents added up ({} without faults)."""
        out: dict[str, int] = {}
        for f in [self.nm_summary.get("faults") or {}] + [a.faults for a in self.agents]:
            for k, v in f.items():
                out[k] = out.get(k, 0) + int(v)
        return out

    def summary_lines(self) -> list[str]:
        from atm4d.common.outputs.summary import budget_line, reason_lines, solve_text, status_line

        dt = self.run.params.planning.dt_s if self.run is not None else 1.0
        outcomes = {o.request.uav_id: o for o in self.run.outcomes} if self.run is not None else {}
        rows = [("uav", "pid", "rc", "agent", "nm decision", "solver", "arrival", "flying_s", "solve_s", "rss_MiB")]
        for a in self.agents:
            o = outcomes.get(a.uav_id)
            if o is None:
                decision, arr, fly = "undecided", "-", "-"
            elif o.admitted and o.plan is not None:
                decision, arr, fly = "admitted", str(o.plan.arrival_step), f"{o.plan.arrival_step * dt:.1f}"
            else:
                decision, arr, fly = f"rejected ({o.reason_code or 'see below'})", "-", "-"
            # the solve that decided it: the agent's own (distributed) or its share of the NM's
            # joint solve (centralized), as the NM recorded it
            solve_s = o.solve_time_s if o is not None else a.solve_time_s
            rows.append((a.uav_id, str(a.pid), "-" if a.returncode is None else str(a.returncode),
                         a.status or "?", decision, solve_text(o) if o is not None else "-", arr, fly,
                         f"{solve_s:.2f}", "-" if math.isnan(a.peak_rss_mib) else f"{a.peak_rss_mib:.0f}"))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        if self.run is not None:
            lines += reason_lines(self.run.outcomes)
        mc = self.message_counts()
        admitted = len(self.run.admitted) if self.run is not None else 0
        lines.append("")
        undecided = [a.uav_id for a in self.agents if a.uav_id not in outcomes]
        planning = (f"planning {self.planning_s:.2f} s" if not math.isnan(self.planning_s) else
                    "planning not finished" if not math.isnan(self.ready_s) else "requests not all in")
        lines.append(f"admitted {admitted}/{len(self.agents)}"
                     + (f" ({len(undecided)} undecided: {', '.join(undecided)})" if undecided else "")
                     + f"; wall {self.wall_time_s:.2f} s = start-up "
                     f"{self.ready_s:.2f} s (all requests in) + {planning} + rest; "
                     f"NM pid {self.nm_pid} rc {self.nm_returncode}, peak RSS "
                     f"{self.nm_summary.get('peak_rss_mib', math.nan):.0f} MiB")
        rss = [a.peak_rss_mib for a in self.agents if not math.isnan(a.peak_rss_mib)]
        pre = sum(a.pre_turn_solve_s for a in self.agents)
        lines.append(f"agents: sum of SCIP solve times {self.sum_solve_time_s:.2f} s, sum of planning wall "
                     f"times (build + solve) {self.sum_plan_wall_s:.2f} s"
                     + (f" (+ {pre:.2f} s of obstacle-free solves before the turns)" if pre > 0 else "")
                     + "; peak RSS per agent "
                     + (f"{min(rss):.0f}-{max(rss):.0f} MiB (mean {sum(rss) / len(rss):.0f})" if rss else "-"))
        if self.run is not None and self.run.mode == "centralized":
            lines.append(f"NM: joint solves {sum(o.solve_time_s for o in self.run.outcomes):.2f} s, shared out as "
                         "each UAV's solve_s (the agents solve nothing in centralized mode)")
        if self.run is not None:
            lines.append(status_line(self.run.outcomes))
            lines.append(budget_line(self.run))
        lines.append(f"messages sent: {mc['total_sent']} ({mc['bytes_sent']} bytes) "
                     + ", ".join(f"{k} {v}" for k, v in sorted(mc["sent"].items()))
                     + (f"; dropped: {mc['dropped']}" if mc["dropped"] else ""))
        flown = [a for a in self.agents if a.status == "flown"]
        if flown:
            worst = max(flown, key=lambda a: a.max_deviation_ratio)
            kinds = sorted({a.uncertainty or "?" for a in flown})
            lines.append(f"flown: {len(flown)} agents ({', '.join(kinds)}); largest deviation / safety radius at that "
                         f"step {worst.max_deviation_ratio:.3f} ({worst.uav_id}); largest deviation "
                         f"{max(a.max_deviation_m for a in flown):.3f} m; saturated feedback steps "
                         f"{sum(a.saturated_steps for a in flown)}")
        fs = self.fault_counts()
        if fs:
            lines.append("faults injected: " + ", ".join(f"{k} {v}" for k, v in fs.items()
                                                           if k in ("faulted", "dropped", "duplicated", "reordered",
                                                                    "delayed")))
        for c in self.chaos:
            what = c.get("uav_id") or "NM"
            lines.append(f"chaos: {c['kind']}: {c['action']} {what} (pid {c.get('pid')})"
                         + (f", down {c['down_s']:.2f} s" if "down_s" in c else ""))
        rec = self.nm_summary.get("recovered")
        if self.nm_restarts or rec:
            lines.append(f"NM restarts: {self.nm_restarts}; the last NM recovered {rec}")
        if self.secure:
            lines.append("secure: user/password authentication and per-UAV access control over TLS")
        else:
            lines.append("INSECURE (--insecure): no authentication, no access control, no TLS")
        if self.plan_file:
            lines.append(f"plan file: {self.plan_file}")
        if self.recording:
            lines.append(f"recording: {self.recording}")
        for p in self.problems:
            lines.append(f"PROBLEM: {p}")
        lines.append("OK" if self.ok else "FAILED")
        return lines

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "wall_time_s": self.wall_time_s, "startup_s": self.startup_s,
                "ready_s": self.ready_s, "planning_s": self.planning_s,
                "sum_solve_time_s": self.sum_solve_time_s, "sum_plan_wall_s": self.sum_plan_wall_s, "nm_pid": self.nm_pid,
                "nm_returncode": self.nm_returncode, "nm_summary": self.nm_summary,
                "agents": [dataclasses.asdict(a) for a in self.agents], "messages": self.message_counts(),
                "problems": self.problems, "plan_file": self.plan_file, "recording": self.recording,
                "faults": self.fault_counts(), "chaos": self.chaos, "nm_restarts": self.nm_restarts,
                "journal": self.journal, "secure": self.secure, "nm_pids": self.nm_pids,
                "admitted": None if self.run is None else [o.request.uav_id for o in self.run.admitted]}


def check_run(run: Any, agents: Sequence[AgentInfo]) -> list[str]:
    """The committed result passes the validator and agrees with how each agent ended."""
    from atm4d.common.validator import validate_run

    problems = [f"plan file violation: {v}" for v in validate_run(run)[:20]]
    decided = {o.request.uav_id: o for o in run.outcomes}
    for a in agents:
        o = decided.get(a.uav_id)
        if o is None:
            problems.append(f"{a.uav_id}: no decision in the NM's result")
        elif a.status in ("flown", "admitted") and not o.admitted:
            problems.append(f"{a.uav_id}: the agent flew a committed plan the NM's result does not have (lost commit)")
        elif a.status in ("flown", "admitted") and a.arrival_step is not None \
                and o.plan is not None and a.arrival_step != o.plan.arrival_step:
            problems.append(f"{a.uav_id}: the agent's plan (arrival {a.arrival_step}) differs from the NM's "
                            f"(arrival {o.plan.arrival_step})")
        elif a.chaos == "kill_agent":
            continue  # killed on purpose
        elif o.admitted and a.returncode not in (AGENT_OK, None):
            problems.append(f"{a.uav_id}: admitted by the NM but the agent exited {a.returncode}")
        elif not o.admitted and a.returncode == AGENT_OK:
            problems.append(f"{a.uav_id}: rejected by the NM but the agent exited 0")
    return problems
