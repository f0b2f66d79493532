""":func:`run_traffic`: the live NM as a process and one agent process per arriving UAV.

The NM starts first (``atm4d nm --live``, a Zenoh router on a free loopback port). Request times
come from :func:`atm4d.traffic.arrivals.poisson_times` (or a list); at each one, in scaled real
time, the launcher gives the UAV a free pad (:func:`~atm4d.traffic.arrivals.choose_pair`) and
starts its agent (on the simulated clock the agents of the next arrivals are started ahead and
handed their request on stdin when their UAV arrives: :data:`AHEAD_AGENTS`), which requests,
plans its turn in the window the NM grants, waits on the
ground for its slot, flies on the airspace clock and exits once it has landed. A cap on the
agents running at once turns an arrival away (counted, with a message) instead of overloading
the machine. When the session's duration is over and every agent has exited, the NM is
stopped; its summary (the live figures of :mod:`atm4d.nm.live`) and every agent's make the
:class:`TrafficResult`.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from atm4d.common.errors import ConfigError
from atm4d.common.process.contract import (AGENT_MODULE, AGENT_SUMMARY, NM_MODULE, NM_SUMMARY, command, read_summary,
                                           secrets_env, stop_signals_deferred)
from atm4d.swarm.children import Workdir
from atm4d.swarm.procs import INTERRUPT_GRACE_S, signal_group, start_child, stop_all, wait_ready
from atm4d.traffic.arrivals import choose_pair, poisson_times, session_pool, traffic_request

PROGRESS_EVERY_S = 2.0

#: the simulated clock: an agent's own safety timeout (its steps take what the session's decisions take)
SIM_AGENT_TIMEOUT_S = 3600.0

#: the simulated clock: the arrivals whose agents are started ahead (``--request -``), each waiting
#: for its request on stdin, so that a process's start-up (its imports, its Zenoh session, SCIP's
#: start-up) is paid while the airspace runs the steps before its arrival instead of at its step
AHEAD_AGENTS = 4

#: the simulated clock: wall seconds without a new step after which the session is given up (beyond
#: the NM's own safety timeout, LiveConfig.sim_wait_s, which ends a step that waits for a dead process)
SIM_STALL_S = 1200.0


@dataclass
class TrafficResult:
    """What a traffic session did: the launcher's counts, the NM's live summary, every agent's."""

    ok: bool
    arrivals: int
    started: int
    skipped_no_pad: int
    skipped_cap: int
    peak_agents: int
    wall_time_s: float
    duration_s: float
    nm: dict[str, Any]
    agents: dict[str, dict[str, Any]] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    workdir: str | None = None
    plan_file: str | None = None
    peak_agent_rss_mib: float = math.nan
    planted: list[str] = field(default_factory=list)  # the UAVs that flew on the --plant
    recording: str | None = None
    request_times_s: dict[str, float] = field(default_factory=dict)  # every arrival's id -> its request time
    turned_away: dict[str, str] = field(default_factory=dict)  # id -> "no_free_pad" or "agent_cap"

    def figures(self) -> dict[str, Any]:
        live = self.nm.get("live", {})
        flown = live.get("flown", {})
        landed = sum(1 for a in self.agents.values() if a.get("status") == "flown")
        nc = live.get("non_conforming", [])
        flagged = {e["uav_id"] for e in nc}
        return {
            "arrivals": self.arrivals, "agents_started": self.started, "skipped_no_free_pad": self.skipped_no_pad,
            "skipped_agent_cap": self.skipped_cap, "requests": live.get("requests"), "admitted": live.get("admitted"),
            "admitted_after_delay": live.get("admitted_after_delay"), "delay_s": live.get("delay_s"),
            "admitted_unproven": live.get("admitted_unproven"),
            "rejected": live.get("rejected"), "late_regrants": live.get("late_regrants"),
            "undecided_regrants": live.get("undecided_regrants"), "turns_within_step": live.get("turns_within_step"),
            "decision_latency_s": live.get("decision_latency_s"), "step_wall_s": live.get("step_wall_s"),
            "turn_s": live.get("turn_s"), "lead_steps": live.get("lead_steps"),
            "non_conforming": len(nc), "non_conforming_detected_after_steps": [e["detected_after_steps"] for e in nc],
            "on_plant": len(self.planted), "on_plant_flown": sum(1 for u in self.planted
                                                                 if self.agents.get(u, {}).get("status") == "flown"),
            "on_plant_non_conforming": len(flagged & set(self.planted)),
            "non_conforming_not_on_plant": len(flagged - set(self.planted)),
            "replans": live.get("replans"),
            "min_flown_distance_m": flown.get("min_flown_distance_m"),
            "min_margin_to_d_min_m": flown.get("min_margin_to_d_min_m"), "collisions": flown.get("collisions"),
            "min_obstacle_gap_m": flown.get("min_obstacle_gap_m"), "min_obstacle": flown.get("min_obstacle"),
            "obstacle_collisions": flown.get("obstacle_collisions"),
            "landed": landed, "landed_per_hour": landed / (self.duration_s / 3600.0) if self.duration_s else None,
            "agents_lost": self.nm.get("agents_lost"), "peak_concurrent_agents": self.peak_agents,
            "mean_airborne": live.get("mean_airborne"), "peak_airborne": flown.get("peak_airborne"),
            "peak_agent_rss_mib": self.peak_agent_rss_mib,
            "nm_cpu_s": live.get("nm_cpu_s"), "nm_peak_rss_mib": self.nm.get("peak_rss_mib"),
            "wall_time_s": self.wall_time_s, "clock": live.get("clock"),
            "real_time_factor": live.get("real_time_factor"), "planning_wall_share": live.get("planning_wall_share"),
            "deterministic": live.get("deterministic"), "not_deterministic_because": live.get("why"),
            **({"zones": live["zones"]} if live.get("zones") else {}),  # published mid-session (nm/zones.py)
        }

    def summary_lines(self) -> list[str]:
        f = self.figures()

        def pct(d: Any, unit: str) -> str:
            if not isinstance(d, dict):
                return "n/a"
            return " / ".join("n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3g}"
                              for v in (d.get("p50"), d.get("p95"), d.get("max"))) + f" {unit} (p50/p95/max)"

        rej = f["rejected"] or {}
        lines = [
            f"traffic: {f['arrivals']} arrivals over {self.duration_s:g} s of the airspace clock; {f['agents_started']} "
            f"agents started ({f['skipped_no_free_pad']} skipped: no free pad; {f['skipped_agent_cap']}: agent cap)",
            f"requests {f['requests']}, admitted {f['admitted']} ({f['admitted_after_delay']} after a delay: "
            f"{pct(f['delay_s'], 's')}; {f['admitted_unproven']} on a plan not proven the earliest), "
            f"rejected {sum(rej.values())}"
            + (f" ({', '.join(f'{k} {v}' for k, v in sorted(rej.items()))})" if rej else ""),
            f"decision latency (request to decision) {pct(f['decision_latency_s'], 's wall')}; turns (grant to "
            f"submission) {pct(f['turn_s'], 's wall')}; against a step of "
            + (f"{f['step_wall_s']} s wall" if f["clock"] != "sim" else "the simulated clock (as long as it takes)"),
            f"{f['late_regrants']} turn(s) planned again for a later slot (late), {f['undecided_regrants']} after a "
            f"turn ended undecided within its budget; turns within one step: {_share(f['turns_within_step'])}; "
            f"lead at the end {f['lead_steps']} step(s)",
            f"flown: smallest distance {_num(f['min_flown_distance_m'])} m (margin to d_min "
            f"{_num(f['min_margin_to_d_min_m'])} m), collisions {f['collisions']}, landed {f['landed']} "
            f"({_num(f['landed_per_hour'])} per hour), agents lost {f['agents_lost']}; airborne "
            f"{_num(f['mean_airborne'])} on average, {f['peak_airborne']} at most"
            + ("" if f["obstacle_collisions"] is None else
               f"; smallest gap between a chassis and an obstacle {_num(f['min_obstacle_gap_m'])} m"
               + (f" ({f['min_obstacle'][1]} to {f['min_obstacle'][0]} at step {f['min_obstacle'][2]})"
                  if f["min_obstacle"] else "")
               + f", collisions with obstacles {f['obstacle_collisions']}"),
            f"on the plant: {f['on_plant']} UAVs ({f['on_plant_flown']} flew), {f['on_plant_non_conforming']} of them "
            f"non-conforming; non-conforming UAVs on the planning model: {f['non_conforming_not_on_plant']}",
            f"re-plans (after non-conformance or a zone): {f['replans']}",
            f"non-conforming {f['non_conforming']} (detected after {f['non_conforming_detected_after_steps']} step(s)); "
            f"peak concurrent agents {f['peak_concurrent_agents']} (largest agent {_num(f['peak_agent_rss_mib'])} MiB)",
            f"NM: {_num(f['nm_cpu_s'])} s CPU, {_num(f['nm_peak_rss_mib'])} MiB peak; wall {self.wall_time_s:.1f} s",
            f"clock {f['clock']}: real-time factor {_num(f['real_time_factor'])} (simulated s per wall s), "
            f"a turn open {_share(f['planning_wall_share'])} of the wall time; "
            + ("deterministic (the outcome depends only on the seed and the scenario)" if f["deterministic"]
               else f"not deterministic: {'; '.join(f['not_deterministic_because'] or ['?'])}"),
        ]
        for z in f.get("zones", []):
            ends = ", ".join(f"{u} {how or 'open'}" for u, how in z["replan_outcomes"].items())
            lines.append(f"zone {z['zone_id']} published at step {z['step']}, binding from step {z['effective_step']}: "
                         f"{len(z['replans'])} committed plan(s) entered it" + (f" (re-plans: {ends})" if ends else ""))
        if self.recording:
            lines.append(f"recording: {self.recording} (timeline 'step' is the airspace clock)")
        lines += [f"problem: {p}" for p in self.problems]
        return lines

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "figures": self.figures(), "problems": self.problems, "nm": self.nm,
                "agents": self.agents, "plan_file": self.plan_file, "workdir": self.workdir}


def _share(v: Any) -> str:
    return "n/a" if not isinstance(v, (int, float)) or math.isnan(v) else f"{100 * v:.1f} %"


def _num(v: Any) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.3g}"


#: what a session runs when neither the caller nor the scenario's ``[traffic]`` table says
DEFAULTS = {"rate_per_min": 20.0, "duration_s": 600.0, "max_delay_s": 60.0, "times_s": None, "pads": None,
            "plant": None, "plant_share": 0.1}


def live_nm_args(*, variant: str, formulation: str, turn_budget_s: float | None, max_undecided: int,
                 fallback_after: int | None, parallel_turns: int) -> list[str]:
    """The live NM's flags for what a traffic session passes on to it as it is."""
    out = ["--variant", variant, "--formulation", formulation]
    out += ["--turn-budget", repr(float(turn_budget_s))] if turn_budget_s is not None else []
    out += ["--max-undecided", str(max_undecided)]
    out += ["--fallback-after", "never" if fallback_after is None else str(fallback_after)]
    return out + (["--parallel-turns", str(parallel_turns)] if parallel_turns != 1 else [])


def run_traffic(scenario: Any, *, rate_per_min: float | None = None, duration_s: float | None = None,
                time_scale: float = 1.0, seed: int = 0, max_delay_s: float | None = None, max_agents: int = 32,
                lead_s: float = 1.0, times_s: Sequence[float] | None = None,
                overrides: dict | None = None, out: str | os.PathLike | None = None, plant: str | None = None,
                plant_share: float | None = None, record: str | os.PathLike | None = None, pads: int | None = None,
                workdir: str | os.PathLike | None = None, python: str = sys.executable,
                progress: Callable[[str], None] | None = None, nm_args: Sequence[str] = (),
                faults: Sequence[Any] = (), clock: str = "wall",
                zones: Sequence[tuple[int, Mapping[str, Any]]] = ()) -> TrafficResult:
    """Run a traffic session of ``scenario`` (see the module docstring); ConfigError on bad input
    before anything starts. ``times_s`` replaces the Poisson arrivals by these request times.
    An argument left None takes the scenario's ``[traffic]`` value, else :data:`DEFAULTS`.
    ``faults`` (:class:`~atm4d.common.wire.faults.FaultSpec` s) are injected in the NM and in every
    agent, their decisions seeded by ``seed`` (the scenario's ``[[fault]]`` tables are not used).
    ``clock``: ``"wall"`` (arrivals and steps in scaled wall time) or ``"sim"`` (the simulated
    clock, :mod:`atm4d.traffic.simclock`: arrivals at their steps in lockstep with the NM;
    ``time_scale`` and ``lead_s`` play no part). ``zones``: (step, ``[[zone]]`` table) pairs, each
    published at that simulated step signed by an airspace authority the session makes (its public
    half given to the NM; :mod:`atm4d.nm.zones`)."""
    from atm4d.common.registry import Registry
    from atm4d.common.wire.signing import NmSigner, public_key_path
    from atm4d.common.wire.zenoh_transport import connection_argv, free_port, loopback_endpoint
    from atm4d.swarm.children import fault_argv
    from atm4d.swarm.launcher import OwnedWorkdir, load_scenario_for_swarm

    sc = load_scenario_for_swarm(scenario, seed, overrides)
    given = {"rate_per_min": rate_per_min, "duration_s": duration_s, "max_delay_s": max_delay_s, "times_s": times_s,
             "pads": pads, "plant": plant, "plant_share": plant_share}
    cfg = {k: v if v is not None else sc.traffic.get(k, DEFAULTS[k]) for k, v in given.items()}
    rate_per_min, duration_s, max_delay_s, times_s = (cfg[k] for k in ("rate_per_min", "duration_s", "max_delay_s",
                                                                     "times_s"))
    pads, plant, plant_share = cfg["pads"], cfg["plant"], cfg["plant_share"]
    from atm4d.common.choices import CLOCKS

    if clock not in CLOCKS:
        raise ConfigError(f"--clock must be one of {CLOCKS}, got {clock!r}")
    if not (time_scale > 0 and math.isfinite(time_scale)):
        raise ConfigError(f"--time-scale must be > 0, got {time_scale!r}")
    if not (max_delay_s >= 0 and math.isfinite(max_delay_s)):
        raise ConfigError(f"--max-delay must be >= 0 s, got {max_delay_s!r}")
    if isinstance(max_agents, bool) or not isinstance(max_agents, int) or max_agents < 1:
        raise ConfigError(f"--max-agents must be an int >= 1, got {max_agents!r}")
    if plant is not None:
        from atm4d.common.planning.plants import parse_plant_spec

        parse_plant_spec(f"x:{plant}")  # refused here, before anything starts
    if not 0.0 <= plant_share <= 1.0:  # (also without --plant: a share of nothing is still a typo)
        raise ConfigError(f"--plant-share must be in [0, 1], got {plant_share!r}")
    from atm4d.scenarios.overrides import with_budget_default

    # the wall clock's session must answer within its steps: seconds bound its solves; the
    # simulated clock waits for every decision, so the solver's work bounds them, as in a batch run
    params = with_budget_default(sc.params, overrides, "time" if clock == "wall" else "work")
    if params.safety.scope == "horizon":
        raise ConfigError("live traffic needs UAVs that land: set safety.scope = \"dwell\" (or until_arrival); "
                          "under \"horizon\" every plan holds the airspace to the end of its horizon")
    times = sorted(float(t) for t in times_s) if times_s is not None else poisson_times(rate_per_min, duration_s, seed)
    if times_s is not None and any(not (0 <= t < duration_s) for t in times):
        raise ConfigError(f"every request time must be in [0, {duration_s:g}) s")
    dt = params.planning.dt_s
    max_delay_steps = int(round(max_delay_s / dt))
    pool = session_pool(sc.requests, params, pads, seed, sc.vertiports)
    d_min = 2 * params.vehicle.chassis_radius_m + params.safety.separation_m
    ids = [f"t{i + 1:04d}" for i in range(len(times))]
    fault_flags = fault_argv(tuple(faults), seed)
    from atm4d.common.wire.faults import in_steps

    if in_steps(faults) and clock != "sim":
        raise ConfigError("--fault: a delay in steps is the simulated clock's (--clock sim)")
    from atm4d.common.obstacles import zone_obstacles

    session_steps = math.ceil(duration_s / dt - 1e-9)
    for step, zone in zones:
        if clock != "sim":
            raise ConfigError("--zone-at: a zone is published at a step of the simulated clock (--clock sim)")
        zone_obstacles(zone, f"--zone-at {step}")
        if step >= session_steps:
            raise ConfigError(f"--zone-at {step}: the session's last step is {session_steps - 1}")
    ids_of = [str(z["id"]) for _, z in zones]
    if len(set(ids_of)) != len(ids_of):
        raise ConfigError(f"--zone-at: zone ids must differ, got {ids_of}")
    agent_faults = fault_flags if clock == "wall" else []  # on the simulated clock the NM applies them
    own = workdir is None
    wd = Workdir.at(workdir, "atm4d-traffic-")  # a new temporary folder is private (0700)
    with OwnedWorkdir(wd, own) as owned:
        wd.path.mkdir(mode=0o700, parents=True, exist_ok=True)
        wd.clear_stale()
        wd.params.write_text(json.dumps(params.to_dict()))
        NmSigner.generate().save(wd.nm_key)
        authority = None
        if zones:  # the private half stays here; the NM takes zones signed with it only
            from atm4d.common.wire.signing import AuthoritySigner

            authority = AuthoritySigner.generate()
            wd.authority_pub.write_bytes(authority.verifier().pem())
        wd.registry.write_text(json.dumps(Registry(tuple(ids), tuple(params.vehicle for _ in ids)).to_dict()))
        wd.vertiports.write_text(json.dumps([v.to_dict() for v in sc.vertiports]))
        say = progress or (lambda line: None)
        env = secrets_env(dict(os.environ, PYTHONUNBUFFERED="1"), wd.secret_paths())
        t_start = time.monotonic()
        listen = loopback_endpoint(free_port())
        pace = ["--time-scale", str(time_scale), "--lead", str(lead_s)] if clock == "wall" else []
        nm_argv = ["--params", str(wd.params), "--live", "--clock", clock, *pace,
                   "--seed", str(seed), "--registry", str(wd.registry), "--vertiports", str(wd.vertiports),
                   "--signing-key", str(wd.nm_key),
                   *(["--authority-key", str(wd.authority_pub)] if authority is not None else []),
                   "--out", str(wd.nm_plans), "--summary", str(wd.nm_summary), "--ready-file", str(wd.nm_ready),
                   *connection_argv("router", listen=[listen]), *nm_args, *fault_flags]
        if record:
            nm_argv += ["--records", str(wd.nm_records(0))]
        nm: subprocess.Popen | None = None
        nm_thread = None
        procs: dict[str, subprocess.Popen] = {}
        ahead: dict[str, subprocess.Popen] = {}  # simulated clock: agents started before their arrival
        dismissed: list[subprocess.Popen] = []  # ... and told their UAV did not arrive (turned away)
        pairs: dict[str, tuple] = {}
        running: set[str] = set()
        started = skipped_pad = skipped_cap = peak = 0
        problems: list[str] = []
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xBAD5])
        plant_rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x91A7])
        planted: list[str] = []
        turned_away: dict[str, str] = {}
        horizon_s = params.planning.horizon_steps * dt
        agent_timeout = ((max_delay_s + horizon_s) * time_scale + 8 * lead_s + 120.0 if clock == "wall"
                         else SIM_AGENT_TIMEOUT_S)
        peak_rss = math.nan
        interrupted = False
        try:
            nm, nm_thread = start_child(command(python, NM_MODULE, nm_argv), out=wd.nm_out, log_path=wd.nm_log,
                                        env=env, cwd=wd.path, forward=True, echo=None)
            if not wait_ready(nm, wd.nm_ready, time.monotonic() + 60):
                raise RuntimeError(f"the live NM did not start (rc {nm.poll()}); see {wd.nm_log}")
            t0 = time.monotonic()
            say(f"traffic: live NM pid {nm.pid} on {listen}; {len(times)} requests over {duration_s:g} s "
                + (f"(time scale {time_scale:g}: {duration_s * time_scale:.0f} s wall)" if clock == "wall"
                   else "(simulated clock: in lockstep, as fast as the decisions allow)"))

            def start_agent(uid: str, req: Any, index: int | None, plant_spec: str | None) -> subprocess.Popen:
                return _start_agent(python, wd, uid, req, index, seed, agent_timeout, time_scale, listen, env,
                                    public_key_path(wd.nm_key), plant_spec, wd.agent_records(uid) if record else None,
                                    agent_faults, clock)

            def start_ahead(uid: str) -> None:
                """Start the agent of ``uid`` before its arrival; it waits for its request."""
                ahead[uid] = start_agent(uid, None, None, None)

            def arrive(uid: str, in_use: set[str]) -> bool:
                """Start the agent of ``uid`` on a free pad, or hand it its request if it was started
                ahead (True), or turn it away (counted)."""
                nonlocal skipped_cap, skipped_pad, started, peak
                waiting = ahead.pop(uid, None)
                if len(in_use) >= max_agents:
                    skipped_cap += 1
                    turned_away[uid] = "agent_cap"
                    say(f"traffic: {uid} turned away: {max_agents} agents running (--max-agents)")
                    _dismiss(waiting, dismissed)
                    return False
                pair = choose_pair(pool, [p for u in sorted(in_use) for p in (pairs[u][0][:3], pairs[u][1])], d_min,
                                   rng, sc.vertiports)
                if pair is None:
                    skipped_pad += 1
                    turned_away[uid] = "no_free_pad"
                    _dismiss(waiting, dismissed)
                    return False
                req = traffic_request(uid, pair, max_delay_steps)
                pairs[uid] = pair
                on_plant = plant is not None and plant_rng.random() < plant_share
                if on_plant:
                    planted.append(uid)
                plant_spec = f"{uid}:{plant}" if on_plant else None
                if waiting is not None and _hand_off(waiting, req, started, plant_spec):
                    procs[uid] = waiting
                else:  # (none started ahead, or it is gone: a new one, as without the lookahead)
                    _dismiss(waiting, dismissed)
                    procs[uid] = start_agent(uid, req, started, plant_spec)
                running.add(uid)
                started += 1
                peak = max(peak, len(running))
                return True

            if clock == "sim":
                peak_rss = _sim_session(nm, wd, listen, ids, times, dt, duration_s, arrive, start_ahead, running,
                                        procs, problems, say, peak_rss, authority, zones)
            else:
                next_progress = t0
                i = 0
                end_at = t0 + duration_s * time_scale
                while True:
                    now = time.monotonic()
                    for uid in list(running):
                        if procs[uid].poll() is not None:
                            running.discard(uid)
                    if i < len(times) and now >= t0 + times[i] * time_scale:
                        i += 1
                        arrive(ids[i - 1], running)
                        continue
                    if now >= next_progress:
                        next_progress = now + PROGRESS_EVERY_S
                        peak_rss = _max_rss([procs[u] for u in running], peak_rss)
                        say(f"traffic: t = {(now - t0) / time_scale:6.0f} s of {duration_s:g} s, {started} started, "
                            f"{len(running)} running (peak {peak})")
                    if i >= len(times) and now >= end_at and not running:
                        break
                    if nm.poll() is not None:
                        problems.append(f"the NM exited with {nm.returncode} during the session; see {wd.nm_log}")
                        break
                    if now > end_at + agent_timeout:
                        problems.append(f"{len(running)} agent(s) still running {agent_timeout:.0f} s after the "
                                        "session")
                        break
                    time.sleep(0.01)
        except KeyboardInterrupt:
            interrupted = True
            say("traffic: interrupted; stopping every process")
        finally:
            with stop_signals_deferred():
                _stop_session(nm, list(procs.values()) + list(ahead.values()) + dismissed, interrupted)
                if nm_thread is not None:
                    nm_thread.join(5)
        if interrupted:  # stopped: nothing that looks like a result (no plan file, no recording)
            raise KeyboardInterrupt
        nm_summary = read_summary(wd.nm_out, NM_SUMMARY)
        if not nm_summary:
            problems.append(f"the NM wrote no summary; see {wd.nm_log}")
        agents = {u: read_summary(wd.agent_out(u), AGENT_SUMMARY) for u in procs}
        for u, a in agents.items():
            if a.get("status") not in ("flown", "rejected", "contingency"):
                problems.append(f"agent {u} ended {a.get('status', 'without a summary')}: {a.get('reason', '')}"[:300])
        live = nm_summary.get("live", {})
        if live.get("flown", {}).get("collisions"):
            problems.append(f"{live['flown']['collisions']} collision(s) in the flown telemetry")
        if live.get("flown", {}).get("obstacle_collisions"):
            problems.append(f"{live['flown']['obstacle_collisions']} chassis inside an obstacle in the flown telemetry")
        recording = None  # (before the plan file: a stop while it renders leaves neither)
        if record:
            from atm4d.swarm.launcher import render_recording

            files = [f for f in [wd.nm_records(0)] + [wd.agent_records(u) for u in procs] if f.exists()]
            try:
                recording = str(render_recording(files, record))
            except Exception as exc:
                problems.append(f"recording not rendered: {type(exc).__name__}: {exc}")
        plan_file = None
        if wd.nm_plans.exists():
            problems += _revalidate(wd.nm_plans)
            if out:
                shutil.copyfile(wd.nm_plans, out)
                plan_file = str(out)
        elif nm_summary:  # the NM ended but could not write what it committed
            problems.append(f"the NM wrote no plan file ({nm_summary.get('plan_file_error', 'no reason given')}); "
                            f"see {wd.nm_log}")
        res = TrafficResult(ok=not problems, arrivals=len(times), started=started, skipped_no_pad=skipped_pad,
                            skipped_cap=skipped_cap, peak_agents=peak, wall_time_s=time.monotonic() - t_start,
                            duration_s=float(duration_s), nm=nm_summary, agents=agents, problems=problems,
                            workdir=str(wd.path), plan_file=plan_file, peak_agent_rss_mib=peak_rss, planted=planted,
                            recording=recording, request_times_s=dict(zip(ids, times)),
                            turned_away=turned_away)
        owned.done(res.ok)
    if own and res.ok:
        res.workdir = None
    return res


def _sim_session(nm: subprocess.Popen, wd: Workdir, listen: str, ids: Sequence[str], times: Sequence[float],
                 dt_s: float, duration_s: float, arrive: Callable[[str, set[str]], bool],
                 start_ahead: Callable[[str], None], running: set[str], procs: dict[str, subprocess.Popen],
                 problems: list[str], say: Callable[[str], None], peak_rss: float, authority: Any = None,
                 zones: Sequence[tuple[int, Mapping[str, Any]]] = ()) -> float:
    """The session on the simulated clock (:mod:`atm4d.traffic.simclock`): at each step the NM
    announces, free the pads of the UAVs gone, start the step's arrivals (a request at ``t`` s
    arrives at step ``floor(t / dt_s)``), announce them; until the session's last step has come
    and every UAV is gone (that step is not announced: the NM's clock ends there). The step's
    ``zones`` are published with its announcement, signed with ``authority``. The agents of the
    next :data:`AHEAD_AGENTS` arrivals are started ahead (``start_ahead``), ``arrive`` hands them
    their requests. The largest agent's memory so far is returned."""
    from atm4d.common.wire.signing import NmSigner
    from atm4d.common.wire.zenoh_transport import ZenohTransport, make_config
    from atm4d.traffic.simclock import ClockFollower

    due: dict[int, list[str]] = {}
    for uid, t in zip(ids, times):
        due.setdefault(int(math.floor(t / dt_s + 1e-9)), []).append(uid)
    last_step = int(math.ceil(duration_s / dt_s - 1e-9))
    transport = ZenohTransport.open(make_config("client", connect=[listen]), retry_s=10.0)
    zones_due: dict[int, list[Mapping[str, Any]]] = {}
    for step, zone in zones:
        zones_due.setdefault(int(step), []).append(zone)
    follower = ClockFollower(transport, NmSigner.load(wd.nm_key), authority)
    in_air: set[str] = set()  # arrived and not gone (rejected, landed or lost) by the NM's clock
    last_new = next_progress = time.monotonic()
    over = False
    arrived = started_ahead = 0  # of ``ids``, in their order (the order of their steps)

    def start_next() -> None:
        nonlocal started_ahead
        while started_ahead < min(len(ids), arrived + AHEAD_AGENTS):
            start_ahead(ids[started_ahead])
            started_ahead += 1

    try:
        start_next()
        while True:
            c = follower.next_step(0.05)
            now = time.monotonic()
            for uid in list(running):
                if procs[uid].poll() is not None:
                    running.discard(uid)
            if c is not None and not over:
                last_new = now
                in_air.difference_update(c.gone)
                over = c.step >= last_step and not in_air  # the session's end: the NM stays at this step
                if not over:
                    came = tuple(uid for uid in due.get(c.step, ()) if arrive(uid, in_air))
                    in_air.update(came)
                    follower.announce(c.step, came, zones_due.get(c.step, ()))
                    if c.step in zones_due:
                        say(f"traffic: step {c.step}: zone(s) {', '.join(str(z['id']) for z in zones_due[c.step])} "
                            "published")
                    arrived += len(due.get(c.step, ()))
                    start_next()
            if over and not running:
                return peak_rss
            if now >= next_progress:
                next_progress = now + PROGRESS_EVERY_S
                peak_rss = _max_rss([procs[u] for u in running], peak_rss)
                say(f"traffic: step {follower.step} of {last_step} (simulated clock), {len(procs)} started, "
                    f"{len(in_air)} in the airspace, {len(running)} agent process(es) running")
            if nm.poll() is not None:
                problems.append(f"the NM exited with {nm.returncode} during the session; see {wd.nm_log}")
                return peak_rss
            if now - last_new > SIM_STALL_S and not over:
                problems.append(f"the simulated clock stood at step {follower.step} for {SIM_STALL_S:.0f} s")
                return peak_rss
    finally:
        follower.close()
        transport.close()


def _stop_session(nm: subprocess.Popen | None, agents: list[subprocess.Popen], interrupted: bool) -> None:
    """Every process of the session: the NM first at the end of a session (its summary is what it
    decided by then), everything at once and soon when the session was stopped."""
    procs = agents + ([nm] if nm is not None else [])
    for p in procs:
        if p.poll() is None:
            signal_group(p, signal.SIGCONT)
    if interrupted:
        stop_all(procs, grace_s=INTERRUPT_GRACE_S)
        return
    if nm is not None:
        stop_all([nm])
    stop_all(agents)


def _start_agent(python: str, wd: Workdir, uav_id: str, req: Any | None, index: int | None, seed: int,
                 timeout_s: float, time_scale: float, listen: str, env: dict, nm_pub: Path, plant: str | None,
                 records: Path | None, fault_flags: Sequence[str], clock: str = "wall") -> subprocess.Popen:
    """The agent of ``uav_id``; with ``req`` None started ahead of its request (``--request -``),
    which :func:`_hand_off` gives it, with its index and plant, when it arrives."""
    from atm4d.common.wire.zenoh_transport import connection_argv
    from atm4d.uav_agent import FROM_STDIN, request_to_json

    argv = ["--request", FROM_STDIN if req is None else request_to_json(req),
            *(["--index", str(index)] if index is not None else []), "--seed", str(seed), "--params",
            str(wd.params), "--time-scale", str(time_scale), "--timeout", str(timeout_s), "--nm-key", str(nm_pub),
            *connection_argv("client", connect=[listen]), *(["--plant", plant] if plant else []),
            *(["--records", str(records)] if records else []), *fault_flags, "--clock", clock]
    p, _ = start_child(command(python, AGENT_MODULE, argv), out=wd.agent_out(uav_id), log_path=wd.agent_log(uav_id),
                       env=env, cwd=wd.path, stdin_pipe=req is None)
    return p


def _hand_off(p: subprocess.Popen, req: Any, index: int, plant: str | None) -> bool:
    """Give an agent started ahead its request (False if it is gone: nothing was handed off)."""
    from atm4d.uav_agent import handoff_to_json

    if p.poll() is not None:
        return False
    try:
        p.stdin.write((handoff_to_json(req, index, plant) + "\n").encode())
        p.stdin.close()
    except OSError:  # (it exited meanwhile)
        return False
    return True


def _dismiss(p: subprocess.Popen | None, dismissed: list[subprocess.Popen]) -> None:
    """An agent started ahead whose UAV does not arrive: the end of its stdin tells it so (it exits)."""
    if p is None:
        return
    try:
        p.stdin.close()
    except OSError:
        pass
    dismissed.append(p)


def _max_rss(procs: Sequence[subprocess.Popen], so_far: float) -> float:
    """The largest resident set (MiB) of the running agents, and of those seen before."""
    import psutil

    best = so_far
    for p in procs:
        try:
            rss = psutil.Process(p.pid).memory_info().rss / 2**20
        except Exception:
            continue
        best = rss if math.isnan(best) else max(best, rss)
    return best


def _revalidate(plan_file: Path) -> list[str]:
    """Every committed plan of the session, re-verified on the absolute time line."""
    from atm4d.common.outputs.planfile import read_plan_file
    from atm4d.common.validator import validate_run

    try:
        run = read_plan_file(plan_file)
    except Exception as exc:
        return [f"cannot read the NM's plan file: {exc}"]
    violations = validate_run(run)
    return [f"validator: {v}" for v in violations[:10]] + (
        [f"validator: {len(violations) - 10} more"] if len(violations) > 10 else [])
