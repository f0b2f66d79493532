"""The public Python API: plan, run a swarm or a live traffic session, in a script.

Each function does what its command does (``atm4d plan``, ``atm4d swarm``, ``atm4d traffic``),
in process, over the same code, and returns a result with tidy rows: :meth:`~PlanResult.rows`
(flat dicts of JSON-able values), :meth:`~PlanResult.to_csv`, :meth:`~PlanResult.to_dataframe`
(with the optional extra ``atm4d[pandas]``) and :meth:`~PlanResult.summary`. Bad input is
refused with :class:`~atm4d.common.errors.ConfigError` before any work starts.

A scenario is a packaged name (``"toy_6_2"``), a TOML path, or a
:class:`~atm4d.scenarios.loader.Scenario` from :func:`load_scenario`. Given by name or path,
``seed`` and ``overrides`` act exactly as ``--seed`` and ``--set`` of the command (the seed also
draws a generated scenario's UAVs). A loaded :class:`Scenario` keeps its UAVs: ``seed`` then
replaces only its seed (the planning order ``random`` and the noise follow it) and
``overrides`` change its parameters -- load it with the seed to draw its UAVs anew.

Overrides are ``{"section.field": value}`` or ``["section.field=value", ...]`` (the ``--set``
syntax, values read as TOML).

Importing this module is light (no SCIP, Zenoh or Rerun); each function imports what it runs.
"""

from __future__ import annotations

import csv
import math
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping, Protocol, Sequence

from atm4d.common import choices
from atm4d.common.errors import ConfigError
from atm4d.common.wire.faults import DEFAULT_HOLD_S, DEFAULT_KEYEXPR, Delay, FaultSpec, parse_fault_spec

if TYPE_CHECKING:
    import pandas

    from atm4d.common.types import RunResult, UavOutcome, UavPlan
    from atm4d.scenarios.loader import Scenario
    from atm4d.swarm.result import SwarmResult as SwarmRun
    from atm4d.traffic.launcher import TrafficResult as TrafficRun

__all__ = ["Fault", "PlanResult", "SwarmResult", "TrafficResult", "load_scenario", "plan", "swarm", "traffic"]

class ChoiceLike(Protocol):
    """What a plan is made with: the separation ``variant``, the ``polyhedron`` replacing the
    sphere and the ``formulation`` of the MIQCP (names of :mod:`atm4d.common.choices`)."""

    variant: str
    polyhedron: str
    formulation: str


# --------------------------------------------------------------------------- faults


@dataclass(frozen=True)
class Fault:
    """Transport faults on the messages published on keys matching ``key`` (first match wins).

    Its text, ``str(fault)``, is the ``--fault`` spec of the commands
    (:mod:`atm4d.common.wire.faults`), and :meth:`parse` reads one with the commands' parser:
    ``Fault.parse(str(f)) == f``. The fields are kept as that text states them (``drop`` to 6
    significant digits), which is what every process is given.

    Parameters
    ----------
    key : str
        Zenoh key expression (``*`` and ``**`` allowed).
    delay_s : float or (float, float), optional
        A fixed delay, or a delay uniform in ``[min, max]`` seconds.
    drop, duplicate, reorder : float
        Probabilities that a message is lost, sent twice, held back behind the next one.
    hold_s : float
        The longest a reordered message is held.
    delay_exp_mean_s : float, optional
        Instead of ``delay_s``: exponential delays of this mean (capped at 10 x the mean).

    Raises
    ------
    ConfigError
        A bad key expression, probability, delay or hold.
    """

    key: str = DEFAULT_KEYEXPR
    delay_s: float | tuple[float, float] | None = None
    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    hold_s: float = DEFAULT_HOLD_S
    delay_exp_mean_s: float | None = None

    def __post_init__(self) -> None:
        canonical = Fault._fields(parse_fault_spec(self._spec().text()))
        for name, value in canonical.items():
            object.__setattr__(self, name, value)

    def _spec(self) -> FaultSpec:
        if self.delay_s is not None and self.delay_exp_mean_s is not None:
            raise ConfigError("a fault has one delay: delay_s or delay_exp_mean_s, not both")
        d = self.delay_s
        if d is None:
            delay = Delay("exp", self.delay_exp_mean_s) if self.delay_exp_mean_s is not None else Delay()
        elif isinstance(d, (tuple, list)) and len(d) == 2:
            delay = Delay("uniform", d[0], d[1])
        elif isinstance(d, (tuple, list, str)):
            raise ConfigError(f"delay_s must be seconds or a (min, max) pair, got {d!r}")
        else:
            delay = Delay.parse(d, "delay_s")
        return FaultSpec(keyexpr=self.key, delay=delay, drop=self.drop, dup=self.duplicate, reorder=self.reorder,
                         hold_s=self.hold_s)

    @property
    def spec(self) -> FaultSpec:
        """The :class:`~atm4d.common.wire.faults.FaultSpec` the processes are given."""
        return self._spec()

    def __str__(self) -> str:
        return self._spec().text()

    @staticmethod
    def _fields(spec: FaultSpec) -> dict[str, Any]:
        d = spec.delay
        return {"key": spec.keyexpr, "drop": spec.drop, "duplicate": spec.dup, "reorder": spec.reorder,
                "hold_s": spec.hold_s,
                "delay_s": d.a if d.kind == "fixed" else (d.a, d.b) if d.kind == "uniform" else None,
                "delay_exp_mean_s": d.a if d.kind == "exp" else None}

    @classmethod
    def from_spec(cls, spec: FaultSpec) -> "Fault":
        """The fault of a :class:`~atm4d.common.wire.faults.FaultSpec`."""
        return cls(**cls._fields(spec))

    @classmethod
    def parse(cls, text: str) -> "Fault":
        """A ``--fault`` spec, e.g. ``"atm4d/**:delay=0.5..2.0,drop=0.2"``; ConfigError if invalid."""
        return cls.from_spec(parse_fault_spec(text))


def _fault_specs(faults: Sequence[Fault | str]) -> tuple[FaultSpec, ...]:
    if isinstance(faults, (str, Fault)):
        faults = (faults,)
    out = []
    for f in faults:
        if isinstance(f, Fault):
            out.append(f.spec)
        elif isinstance(f, str):
            out.append(Fault.parse(f).spec)
        else:
            raise ConfigError(f"faults: a Fault or a --fault spec string, got {f!r}")
    return tuple(out)


# --------------------------------------------------------------------------- inputs


def _overrides(overrides: Any, time_limit_s: float | None = None) -> dict[str, dict[str, Any]]:
    """``{section: {field: value}}`` of the API's overrides (see the module docstring)."""
    from atm4d.scenarios.overrides import parse_overrides, split_key, with_time_limit

    out: dict[str, dict[str, Any]] = {}
    if overrides is None:
        pass
    elif isinstance(overrides, Mapping):
        for key, value in overrides.items():
            if not isinstance(key, str):
                raise ConfigError(f"overrides: keys are 'section.field' strings, got {key!r}")
            section, name = split_key(key)
            out.setdefault(section, {})[name] = value
    elif isinstance(overrides, (str, bytes)) or not isinstance(overrides, Iterable):
        raise ConfigError(f"overrides: a mapping or a list of 'section.field=value' strings, got {overrides!r}")
    else:
        items = list(overrides)
        bad = [i for i in items if not isinstance(i, str)]
        if bad:
            raise ConfigError(f"overrides: each item is a 'section.field=value' string, got {bad[0]!r}")
        out = parse_overrides(items)
    if time_limit_s is not None and (isinstance(time_limit_s, bool) or not isinstance(time_limit_s, (int, float))):
        raise ConfigError(f"time_limit_s must be a number of seconds, got {time_limit_s!r}")
    return with_time_limit(out, time_limit_s)


def _seed(seed: Any) -> int | None:
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    return seed


def _choice(kind: str, value: str | None, default: str | None = None) -> str:
    return default or choices.default(kind) if value is None else choices.check(kind, value)


def _plan_choice(choice: ChoiceLike | None) -> choices.PlanChoice:
    """The :class:`~atm4d.common.choices.PlanChoice` of ``choice`` (the defaults when None), checked."""
    return choices.PlanChoice(**{kind: _choice(kind, getattr(choice, kind, None))
                                 for kind in ("variant", "polyhedron", "formulation")})


def _scenario(scenario: Any, seed: int | None, overrides: dict[str, dict[str, Any]]) -> "Scenario":
    """The scenario to run (see the module docstring); ConfigError if it is none."""
    from atm4d.scenarios.loader import Scenario
    from atm4d.scenarios.loader import load_scenario as load

    if isinstance(scenario, (str, os.PathLike)):
        return load(scenario, seed=seed, overrides=overrides or None)
    if isinstance(scenario, Scenario):
        from atm4d.swarm.launcher import load_scenario_for_swarm

        return load_scenario_for_swarm(scenario, seed, overrides or None)
    raise ConfigError(f"scenario: a packaged name, a TOML path or a Scenario, got {scenario!r}")


def load_scenario(name_or_path: str | os.PathLike[str], overrides: Mapping[str, object] | Iterable[str] | None = None,
                  *, seed: int | None = None) -> "Scenario":
    """A packaged scenario by name, or a scenario TOML file, with ``overrides`` applied.

    Parameters
    ----------
    name_or_path : str or PathLike
        A packaged name (``atm4d scenarios`` lists them) or a TOML file.
    overrides : mapping or list of str, optional
        ``{"safety.uncertainty": "closed_loop"}`` or ``["safety.uncertainty=closed_loop"]``.
    seed : int, optional
        Replaces the file's seed (a generated scenario's UAVs are drawn with it).

    Returns
    -------
    atm4d.scenarios.loader.Scenario

    Raises
    ------
    ConfigError
        An unknown scenario, an invalid file or override.
    """
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise ConfigError(f"load_scenario: a packaged name or a TOML path, got {name_or_path!r}")
    return _scenario(name_or_path, _seed(seed), _overrides(overrides))


# --------------------------------------------------------------------------- results


def _plain(value: Any) -> Any:
    """A JSON-able cell: NaN and infinities are None."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _decision(o: "UavOutcome | None", dt_s: float) -> dict[str, Any]:
    """The columns of one UAV's decision in a plan or swarm row."""
    plan = o.plan if o is not None and o.admitted else None
    if o is None:
        status, reason = "undecided", ""
    else:
        status, reason = ("admitted", "") if plan is not None else ("rejected", o.reason_code or "unknown")
    return {"status": status, "reason": reason, "reason_text": "" if o is None or plan is not None else o.reason,
            "arrival_step": None if plan is None else plan.arrival_step,
            "flying_time_s": None if plan is None else plan.arrival_step * dt_s,
            "departure_step": None if plan is None else plan.start_step,
            "wait_steps": None if plan is None else plan.start_step - o.request.start_step,
            "solve_time_s": None if o is None else o.solve_time_s,
            "solve_status": None if o is None else (o.solve_status or None),
            "solve_gap": None if o is None else _plain(o.solve_gap)}


class _Table(ABC):
    """Rows, and what is made of them: a CSV file, a pandas DataFrame."""

    @abstractmethod
    def rows(self) -> list[dict[str, Any]]:
        """One flat dict of JSON-able values per row."""

    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write :meth:`rows` as CSV (a header of every column; an empty cell for None)."""
        rows = self.rows()
        columns = list(dict.fromkeys(k for r in rows for k in r))
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=columns)
            w.writeheader()
            w.writerows(rows)

    def to_dataframe(self) -> "pandas.DataFrame":
        """:meth:`rows` as a pandas DataFrame (pandas: ``pip install 'atm4d[pandas]'``)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("to_dataframe() needs pandas, an optional extra: pip install 'atm4d[pandas]'") from None
        return pd.DataFrame(self.rows())


@dataclass(frozen=True)
class PlanResult(_Table):
    """What :func:`plan` made: the scenario as planned and the run (every UAV's outcome)."""

    scenario: "Scenario"
    run: "RunResult"

    @property
    def plans(self) -> tuple["UavPlan", ...]:
        """The admitted UAVs' plans, in planning order."""
        return tuple(o.plan for o in self.run.outcomes if o.admitted and o.plan is not None)

    def rows(self) -> list[dict[str, Any]]:
        """One row per UAV in planning order: ``uav``, ``status`` (admitted / rejected),
        ``reason`` (a code of :data:`atm4d.common.choices.REASONS`), ``reason_text``,
        ``arrival_step``, ``flying_time_s``, ``departure_step``, ``wait_steps``, ``solve_time_s``,
        ``solve_status``, ``solve_gap``."""
        dt = self.run.params.planning.dt_s  # type: ignore[attr-defined]
        return [{"uav": o.request.uav_id, **_decision(o, dt)} for o in self.run.outcomes]

    def summary(self) -> dict[str, Any]:
        """``admitted``, ``rejected``, ``uavs``, ``aggregate_flying_time_s``, ``solve_time_s``
        (summed), ``wall_time_s``, ``mode``, ``variant``, ``polyhedron``, ``formulation``, ``seed``."""
        r = self.run
        return {"scenario": self.scenario.name, "seed": self.scenario.seed, "uavs": len(r.outcomes),
                "admitted": len(r.admitted), "rejected": len(r.outcomes) - len(r.admitted),
                "aggregate_flying_time_s": r.aggregate_flying_time_s,
                "solve_time_s": sum(o.solve_time_s for o in r.outcomes), "wall_time_s": r.wall_time_s,
                "mode": r.mode, "variant": r.choice.variant, "polyhedron": r.choice.polyhedron,
                "formulation": r.choice.formulation}

    def to_plan_file(self, path: str | os.PathLike[str]) -> None:
        """Write the plan file (``atm4d.plans/1``) ``atm4d plan --out`` writes."""
        from atm4d.common.outputs.planfile import write_plan_file

        write_plan_file(self.run, path)


@dataclass(frozen=True)
class SwarmResult(_Table):
    """What :func:`swarm` ran: the scenario and the launcher's result (``detail``: every process,
    the NM's committed run, the checks)."""

    scenario: "Scenario"
    detail: "SwarmRun"

    @property
    def ok(self) -> bool:
        """Every process ended as it should and every check passed."""
        return self.detail.ok

    @property
    def run(self) -> "RunResult | None":
        """The NM's committed result (None if it wrote none)."""
        return self.detail.run

    def rows(self) -> list[dict[str, Any]]:
        """One row per UAV, in launch order: the NM's decision (the columns of
        :meth:`PlanResult.rows`; ``status`` undecided without one; ``solve_time_s`` the agent's
        own when undecided) and the agent's ``agent_status`` (flown, admitted, rejected, error),
        ``agent_returncode``, ``decision_latency_s`` (from the agent's start to the NM's
        decision), ``peak_rss_mib`` and ``max_deviation_m`` (flown)."""
        run = self.detail.run
        dt = self.scenario.params.planning.dt_s
        outcomes = {o.request.uav_id: o for o in run.outcomes} if run is not None else {}
        rows = []
        for a in self.detail.agents:
            row = {"uav": a.uav_id, **_decision(outcomes.get(a.uav_id), dt)}
            if row["solve_time_s"] is None:
                row["solve_time_s"] = a.solve_time_s
            row.update(agent_status=a.status or None, agent_returncode=a.returncode,
                       decision_latency_s=_plain(a.decided_s), peak_rss_mib=_plain(a.peak_rss_mib),
                       max_deviation_m=a.max_deviation_m if a.status == "flown" else None)
            rows.append(row)
        return rows

    def summary(self) -> dict[str, Any]:
        """``ok``, ``uavs``, ``admitted``, ``rejected``, ``undecided``, ``aggregate_flying_time_s``,
        ``wall_time_s``, ``ready_s``, ``planning_s``, ``messages_sent``, ``faults`` (the
        injectors' counters), ``problems``."""
        d, rows = self.detail, self.rows()
        count = {s: sum(1 for r in rows if r["status"] == s) for s in ("admitted", "rejected", "undecided")}
        return {"scenario": self.scenario.name, "seed": self.scenario.seed, "ok": d.ok, "uavs": len(rows), **count,
                "aggregate_flying_time_s": None if d.run is None else d.run.aggregate_flying_time_s,
                "wall_time_s": d.wall_time_s, "ready_s": _plain(d.ready_s), "planning_s": _plain(d.planning_s),
                "messages_sent": d.message_counts()["total_sent"], "faults": d.fault_counts(),
                "problems": list(d.problems)}

    def summary_lines(self) -> list[str]:
        """The table and totals ``atm4d swarm`` prints."""
        return self.detail.summary_lines()


@dataclass(frozen=True)
class TrafficResult(_Table):
    """What :func:`traffic` ran: the scenario and the launcher's result (``detail``: the NM's
    live figures and every agent's summary)."""

    scenario: "Scenario"
    detail: "TrafficRun"

    @property
    def ok(self) -> bool:
        """Every process ended as it should and every check passed."""
        return self.detail.ok

    def rows(self) -> list[dict[str, Any]]:
        """One row per request, in arrival order: ``uav``, ``request_time_s`` (airspace clock),
        ``status`` (the agent's: flown, rejected, contingency, error...; ``turned_away`` when no
        agent started), ``reason`` (``no_free_pad`` or ``agent_cap`` when turned away),
        ``arrival_step``, ``flying_time_s``, ``departure_step``, ``solve_time_s``,
        ``decision_latency_s`` (from the agent's start to the NM's decision)."""
        d = self.detail
        dt = self.scenario.params.planning.dt_s
        rows = []
        for uid, t in d.request_times_s.items():
            a = d.agents.get(uid)
            if a is None:
                status, reason = ("turned_away", d.turned_away[uid]) if uid in d.turned_away else ("unknown", "")
                a = {}
            else:
                status, reason = str(a.get("status") or "unknown"), str(a.get("reason") or "")
            arrival = a.get("arrival_step")
            rows.append({"uav": uid, "request_time_s": t, "status": status, "reason": reason,
                         "arrival_step": arrival, "flying_time_s": None if arrival is None else arrival * dt,
                         "departure_step": a.get("start_step", 0 if arrival is not None else None),
                         "solve_time_s": a.get("solve_time_s"), "decision_latency_s": _plain(a.get("decided_s"))})
        return rows

    def summary(self) -> dict[str, Any]:
        """The session's figures (those ``atm4d traffic --summary-json`` writes), with ``ok``,
        ``rejected`` as a count and ``rejected_by_reason``, and ``problems``."""
        f = dict(self.detail.figures())
        by_reason = dict(f.get("rejected") or {})
        f.update(ok=self.detail.ok, rejected=sum(by_reason.values()), rejected_by_reason=by_reason,
                 problems=list(self.detail.problems), scenario=self.scenario.name)
        return {k: _plain(v) for k, v in f.items()}

    def summary_lines(self) -> list[str]:
        """The lines ``atm4d traffic`` prints."""
        return self.detail.summary_lines()


# --------------------------------------------------------------------------- the functions


def plan(scenario: "Scenario | str | os.PathLike[str]", *, seed: int | None = None, mode: str | None = None,
         choice: ChoiceLike | None = None, order: str | None = None, time_limit_s: float | None = None,
         overrides: Mapping[str, object] | Iterable[str] | None = None,
         progress: Callable[[int, int, str], None] | None = None) -> PlanResult:
    """Plan a scenario in process, as ``atm4d plan`` does.

    Parameters
    ----------
    scenario : Scenario, str or PathLike
        A packaged name, a TOML file or a loaded scenario (see the module docstring).
    seed : int, optional
        As ``--seed`` (default: the scenario's).
    mode, order : str, optional
        Names of :data:`atm4d.common.choices.MODES` and ``ORDERS`` (default: the first of each).
    choice : PlanChoice, optional
        The variant, polyhedron and formulation (default: the commands' default).
    time_limit_s : float, optional
        Seconds per planning call, as ``--time-limit`` (it wins over an override of it, and
        bounds the solves by the wall clock: ``planning.budget = "time"`` unless the overrides
        choose a budget; without it the solves are bounded by the solver's work).
    overrides : mapping or list of str, optional
        As ``--set``.
    progress : callable(done, total, message), optional
        Told before and after each solve.

    Returns
    -------
    PlanResult

    Raises
    ------
    ConfigError
        Bad input, before any solve.
    """
    ov = _overrides(overrides, time_limit_s)
    mode, order = _choice("mode", mode), _choice("order", order)
    plan_choice = _plan_choice(choice)
    sc = _scenario(scenario, _seed(seed), ov)
    from atm4d.common.planning.run import run_scenario

    run = run_scenario(sc.requests, sc.params, mode=mode, order=order, seed=sc.seed, progress=progress,
                       choice=plan_choice, vertiports=sc.vertiports)
    return PlanResult(scenario=sc, run=run)


def swarm(scenario: "Scenario | str | os.PathLike[str]", *, seed: int | None = None,
          faults: Sequence[Fault | str] = (), mode: str | None = None, choice: ChoiceLike | None = None,
          timeout_s: float | None = None, record: str | os.PathLike[str] | None = None, insecure: bool = False,
          overrides: Mapping[str, object] | Iterable[str] | None = None, order: str | None = None,
          time_limit_s: float | None = None, fault_seed: int | None = None, fly: bool = True,
          time_scale: float = 0.0, out: str | os.PathLike[str] | None = None,
          workdir: str | os.PathLike[str] | None = None, progress: Callable[[str], None] | None = None) -> SwarmResult:
    """Run a scenario as an NM process plus one process per UAV on loopback, as ``atm4d swarm`` does.

    Parameters
    ----------
    scenario, seed, mode, choice, order, time_limit_s, overrides :
        As for :func:`plan`.
    faults : sequence of Fault or str
        Transport faults in the NM and every agent, ahead of the scenario's ``[[fault]]`` tables.
    timeout_s : float, optional
        Give up (and stop every process) after this long (default from the scenario's size).
    record : path, optional
        Render a Rerun recording (``.rrd``) of the run here.
    insecure : bool
        No authentication, access control or TLS (a debugging switch, as ``--insecure``).
    fault_seed : int, optional
        Seed of the fault decisions (default: the scenario's seed).
    fly : bool
        False: the agents exit once admitted (``--no-fly``).
    time_scale : float
        Wall seconds per simulated second while flying (0: as fast as possible).
    out : path, optional
        Write the committed plan file here.
    workdir : path, optional
        Logs and intermediate files (default: a temporary folder, removed unless something failed).
    progress : callable(str), optional
        Receives the progress lines the command prints on stderr.

    Returns
    -------
    SwarmResult
        ``ok`` False when a process or a check failed (its ``problems`` say which).

    Raises
    ------
    ConfigError
        Bad input, before any process starts.
    RuntimeError
        The NM did not start.
    """
    ov = _overrides(overrides, time_limit_s)
    mode, order = _choice("mode", mode), _choice("order", order)
    plan_choice = _plan_choice(choice)
    specs = _fault_specs(faults)
    _seed(fault_seed)
    sc = _scenario(scenario, _seed(seed), ov)
    from atm4d.common.process.outpaths import check_outputs
    from atm4d.swarm.launcher import run_swarm

    check_outputs(files=[("out", out), ("record", record)], dirs=[("workdir", workdir)])
    res = run_swarm(sc, secure=not insecure, mode=mode, order=order, seed=sc.seed, out=out, record=record,
                    fly=fly, time_scale=time_scale, timeout_s=timeout_s, workdir=workdir, progress=progress,
                    faults=specs, fault_seed=fault_seed, choice=plan_choice)
    return SwarmResult(scenario=sc, detail=res)


def traffic(scenario: "Scenario | str | os.PathLike[str]", *, rate_per_min: float | None = None,
            duration_s: float | None = None, seed: int = 0, faults: Sequence[Fault | str] = (),
            overrides: Mapping[str, object] | Iterable[str] | None = None, choice: ChoiceLike | None = None,
            time_limit_s: float | None = None, times_s: Sequence[float] | None = None, clock: str = "sim",
            time_scale: float | None = None, lead_s: float | None = None, turn_budget_s: float | None = None,
            max_undecided: int = 3,
            fallback_after: int | None = 0, parallel_turns: int = 1, max_delay_s: float | None = None,
            max_agents: int = 32, pads: int | None = None, plant: str | None = None, plant_share: float | None = None,
            out: str | os.PathLike[str] | None = None, record: str | os.PathLike[str] | None = None,
            workdir: str | os.PathLike[str] | None = None,
            progress: Callable[[str], None] | None = None) -> TrafficResult:
    """A live traffic session, as ``atm4d traffic`` does: the live NM as a process and one agent
    process per arriving UAV, on the airspace clock.

    Parameters
    ----------
    scenario, overrides, time_limit_s :
        As for :func:`plan`.
    rate_per_min, duration_s : float, optional
        Poisson arrivals per minute over a session this long on the airspace clock (default: the
        scenario's ``[traffic]`` table, else 20 per minute for 600 s).
    seed : int
        Arrivals, pads and flight noise (and the fault decisions).
    faults : sequence of Fault or str
        Transport faults in the NM and every agent (the scenario's ``[[fault]]`` tables are not used).
    choice : PlanChoice, optional
        Variant and formulation of the live NM's plans (default dodecahedron, realtime); the
        live service plans with the dodecahedron polyhedron and offers no ``bound``.
    times_s : sequence of float, optional
        Request times instead of Poisson arrivals.
    clock : {"sim", "wall"}
        The airspace clock, as ``--clock`` (default ``"sim"``, as ``atm4d traffic``: steps in
        lockstep, the same outcome on any machine; ``"wall"``: real time, scaled by ``time_scale``).
    time_scale, lead_s, turn_budget_s, max_undecided, fallback_after, parallel_turns :
        The live NM's clock and turns, as ``--time-scale``, ``--lead``, ``--turn-budget``,
        ``--max-undecided``, ``--fallback-after`` (None: never) and ``--parallel-turns``.
        ``time_scale`` and ``lead_s`` (None: 1) and ``parallel_turns`` above 1 are the wall
        clock's, refused with ``clock="sim"``.
    max_delay_s, max_agents, pads, plant, plant_share :
        As ``--max-delay``, ``--max-agents``, ``--pads``, ``--plant``, ``--plant-share``.
    out, record, workdir, progress :
        As for :func:`swarm`.

    Returns
    -------
    TrafficResult

    Raises
    ------
    ConfigError
        Bad input, before any process starts.
    """
    ov = _overrides(overrides, time_limit_s)
    plan_choice = _plan_choice(choice)
    if plan_choice.variant == "bound" or plan_choice.polyhedron != choices.default("polyhedron"):
        raise ConfigError("the live service flies safe plans with the dodecahedron: choose the variant dodecahedron "
                          "or optimum and the polyhedron dodecahedron")
    specs = _fault_specs(faults)
    from atm4d.nm import live_config

    live = live_config(_choice("clock", clock), time_scale, lead_s, turn_budget_s=turn_budget_s,
                       max_undecided=max_undecided, fallback_after=fallback_after, parallel_turns=parallel_turns)
    for name, value in (("rate_per_min", rate_per_min), ("duration_s", duration_s)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))
                                  or not math.isfinite(value) or value <= 0):
            raise ConfigError(f"{name} must be a number > 0, got {value!r}")
    sc = _scenario(scenario, _seed(seed), ov)
    from atm4d.common.process.outpaths import check_outputs
    from atm4d.traffic.launcher import live_nm_args, run_traffic

    check_outputs(files=[("out", out), ("record", record)], dirs=[("workdir", workdir)])
    res = run_traffic(sc, rate_per_min=rate_per_min, duration_s=duration_s, time_scale=live.time_scale,
                      clock=live.clock, seed=sc.seed, max_delay_s=max_delay_s, max_agents=max_agents,
                      lead_s=live.lead_s, times_s=times_s, plant=plant,
                      plant_share=plant_share, out=out, workdir=workdir, progress=progress, record=record, pads=pads,
                      faults=specs, nm_args=live_nm_args(variant=plan_choice.variant, formulation=plan_choice.formulation,
                                                         turn_budget_s=turn_budget_s, max_undecided=max_undecided,
                                                         fallback_after=fallback_after,
                                                         parallel_turns=parallel_turns))
    return TrafficResult(scenario=sc, detail=res)
