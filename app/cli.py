"""The ``atm4d`` command line: one sub-command per entry of :data:`COMMANDS` (``atm4d --help``
lists them with their one-line help from :data:`ARGUMENTS`; ``atm4d COMMAND --help`` their flags).

Exit codes: 0 success (``plan`` also when some UAVs are rejected), 1 a check failed
(``validate``: a violation; ``montecarlo``: a collision; ``swarm``, ``traffic``, ``faults``: a
process or an invariant), 2 bad input (invalid scenario, option or plan file; the message is
printed without a traceback), 130 / 143 / 129 stopped by Ctrl-C / SIGTERM / SIGHUP (each stops a
command the same way: :mod:`atm4d.common.process.contract`), 141 when the reader of its output
left (``atm4d diff A B | head``). The processes ``nm`` and ``agent``
have their own (:mod:`atm4d.nm.main`, :mod:`atm4d.uav_agent.main`).

Adding a sub-command
--------------------
Argument parsing happens only in :func:`main`; each sub-command's code is imported lazily, so
``atm4d --help`` and ``atm4d scenarios`` never import SCIP, Zenoh or rerun. To add one, ``foo``:

1. write its handler ``def run(args: argparse.Namespace) -> int`` in its own module (the handler
   may import anything; it returns the exit code and may raise ConfigError for bad input);
2. write a light ``def _args_foo(p: argparse.ArgumentParser) -> None`` here that adds its
   arguments (no heavy imports);
3. register both: ``COMMANDS["foo"] = ("atm4d.foo", "run")`` and
   ``ARGUMENTS["foo"] = ("one-line help", _args_foo)``.

``COMMANDS`` maps a sub-command name to ``(module, function)``; the module is imported only
when that sub-command runs.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from importlib.metadata import version
from typing import Any, Callable

from atm4d.common import choices
from atm4d.common.errors import ConfigError, PlanFormatError
from atm4d.common.process import contract
from atm4d.common.process.outpaths import check_outputs

Handler = Callable[[argparse.Namespace], int]

#: sub-command name -> (module, function); imported only when the sub-command runs.
COMMANDS: dict[str, tuple[str, str]] = {
    "plan": ("atm4d.cli", "cmd_plan"),
    "validate": ("atm4d.cli", "cmd_validate"),
    "diff": ("atm4d.cli", "cmd_diff"),
    "montecarlo": ("atm4d.cli", "cmd_montecarlo"),
    "scenarios": ("atm4d.cli", "cmd_scenarios"),
    "zones": ("atm4d.cli", "cmd_zones"),
    "show": ("atm4d.cli", "cmd_show"),
    "nm": ("atm4d.nm.main", "run"),
    "agent": ("atm4d.uav_agent.main", "run"),
    "swarm": ("atm4d.swarm.command", "cmd_swarm"),
    "traffic": ("atm4d.traffic.command", "cmd_traffic"),
    "reproduce": ("atm4d.reproduce", "run"),
    "faults": ("atm4d.faults", "run"),
    "study": ("atm4d.study.command", "run"),
}

EXIT_OK, EXIT_FAIL, EXIT_BAD_INPUT = contract.OK, contract.FAILED, contract.BAD_INPUT
#: stdout closed by its reader: 128 + SIGPIPE, what a shell reports for a filter stopped so
EXIT_BROKEN_PIPE = 141


# --------------------------------------------------------------------------- argument adders


def _args_plan(p: argparse.ArgumentParser) -> None:
    from atm4d.common.process.flags import add_params_args, add_planning_args, add_view_args  # argparse only

    add_params_args(p, scenario_positional=True)
    add_planning_args(p)
    p.add_argument("--out", default=None, metavar="PLANS.json", help="write the plan file here")
    add_view_args(p)


def _args_show(p: argparse.ArgumentParser) -> None:
    from atm4d.common.process.flags import add_view_args

    p.add_argument("plans", help="plan file (atm4d.plans/1)")
    add_view_args(p)


def _args_validate(p: argparse.ArgumentParser) -> None:
    p.add_argument("plans", help="plan file (atm4d.plans/1)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--scenario", default=None,
                   help="also check every admitted UAV against this scenario's registered vehicles")
    g.add_argument("--registry", default=None, metavar="FILE.json",
                   help="also check every admitted UAV against this registry file (as `atm4d nm --registry`)")


def _args_diff(p: argparse.ArgumentParser) -> None:
    p.add_argument("first", help="plan file (atm4d.plans/1)")
    p.add_argument("second", help="plan file (atm4d.plans/1)")
    p.add_argument("--tolerance", type=float, default=0.0, metavar="X",
                   help="numbers within X of each other count as equal (default 0: exactly equal)")


def _args_montecarlo(p: argparse.ArgumentParser) -> None:
    from atm4d.common.process.flags import figure_suffixes  # argparse only

    p.add_argument("plans", help="plan file (atm4d.plans/1)")
    p.add_argument("--runs", type=int, default=None,
                   help="number of noisy simulations (default: the fewest that can show each pair and step "
                        "within 2 eps, in whole chunks of 10000: 150000 at the default confidence 1 - 1e-5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    p.add_argument("--out-png", default=None, metavar="FILE.png",
                   help=f"write a histogram of the minimum pair distance here ({figure_suffixes()})")
    p.add_argument("--per-step", action="store_true", help="one line per pair and step (rate, bound, verdict)")


def _args_scenarios(p: argparse.ArgumentParser) -> None:
    del p  # no arguments


def _args_zones(p: argparse.ArgumentParser) -> None:
    from atm4d.common.wire.zenoh_transport import add_connection_args  # argparse only: no Zenoh import

    p.add_argument("action", choices=("import", "keygen", "publish"),
                   help="import: an ED-269 JSON file as [[zone]] tables; keygen: an airspace authority's key pair "
                        "(FILE, public half FILE.pub); publish: one zone (FILE.json, a [[zone]] table in local "
                        "metres) to a live NM, signed with --key")
    p.add_argument("file", metavar="FILE.json",
                   help="import: EUROCAE ED-269 zones (WGS84 JSON); keygen: the key file to make; publish: the zone")
    p.add_argument("--origin", default=None, metavar="LAT,LON,ALT",
                   help="import (required): the scenario's origin (degrees, degrees, metres AMSL): local (0, 0, 0)")
    p.add_argument("--epoch", default=None, metavar="ISO-UTC",
                   help="the instant of step 0 (2026-06-01T14:00:00Z); needed by time-windowed zones")
    p.add_argument("--dt-s", type=float, default=None, metavar="S",
                   help="step length of the airspace clock (default: the planning default)")
    p.add_argument("--ceiling-m", type=float, default=None, metavar="M",
                   help="local height written for a volume without an upper limit (else it is refused)")
    p.add_argument("--authorise", action="append", default=[], metavar="ZONE=UAV,UAV",
                   help="UAVs a REQ_AUTHORISATION zone does not constrain (ED-269 names no vehicles); repeatable")
    p.add_argument("--out", default=None, metavar="ZONES.toml", help="write the tables here (default: stdout)")
    p.add_argument("--key", default=None, metavar="AUTH.key",
                   help="publish (required): the authority's private key (`atm4d zones keygen`); the NM takes "
                        "zones signed with it only (`atm4d nm --authority-key AUTH.key.pub`)")
    p.add_argument("--nm-key", default=None, metavar="NM.pub",
                   help="publish (required): the NM's public key; the zone is signed for the run of the NM "
                        "messages that verify with it")
    p.add_argument("--at-step", type=int, default=None, metavar="S",
                   help="publish: the step of the airspace clock the zone is published at (the NM holds it until "
                        "then; default: when the NM takes it)")
    p.add_argument("--wait", type=float, default=10.0, metavar="SEC",
                   help="publish: how long to wait for a message of the NM (default 10)")
    add_connection_args(p, role="agent")


def _args_reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("experiment", choices=("toy", "table2", "fig5", "fig6", "sensitivity", "report"),
                   help="Section 6 experiment to run, or `report` to write reproduction.md (into --docs) from DIR")
    p.add_argument("--sims", type=int, default=None, help="simulations (table2/fig5/fig6/sensitivity; default 100)")
    p.add_argument("--seed", type=int, default=0, help="base seed: simulation i uses seed S+i (default 0)")
    p.add_argument("--time-limit", type=float, default=None, metavar="SEC",
                   help="bound each planning call by SEC seconds of the wall clock (the time budget: results then "
                        "depend on the machine); default: the work budget, planning.work_lp_iterations")
    p.add_argument("--jobs", type=int, default=None, help="parallel processes (default: all cores)")
    p.add_argument("--out", default="runs/reproduce", metavar="DIR", help="data directory (default runs/reproduce)")
    p.add_argument("--uavs", type=int, default=None, metavar="K", help="use only the first K UAVs of each instance")
    p.add_argument("--approaches", default=None, help="table2/fig5 subset of DD,CD,DB,CB (default all) or DO (the "
                   "exact-sphere Distributed Optimum, beyond the paper: never by default); sensitivity: DD, CD and/or DO")
    p.add_argument("--readings", default=None, help="sensitivity readings, comma separated, each optionally @N simulations (e.g. baseline@100,du_large+std)")
    p.add_argument("--fig6-readings", default=None, metavar="R@N,...",
                   help="sensitivity: also run fig6 (l = 70 and 100 m) under these readings, N simulations each (default 3)")
    p.add_argument("--mc-runs", type=int, default=None, help="toy Monte Carlo runs (default 100000)")
    p.add_argument("--formulation", default=choices.default("formulation"),
                   help=f"planner formulation (default {choices.default('formulation')})")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a parameter in every simulation (repeatable)")
    p.add_argument("--docs", default=None, metavar="DIR",
                   help="report: where reproduction.md and figures/ go (default ./docs of the current directory)")


def _args_nm(p: argparse.ArgumentParser) -> None:
    from atm4d.nm import add_nm_args  # argparse only: no Zenoh/SCIP import

    add_nm_args(p)


def _args_agent(p: argparse.ArgumentParser) -> None:
    from atm4d.uav_agent import add_agent_args

    add_agent_args(p)


def _args_swarm(p: argparse.ArgumentParser) -> None:
    from atm4d.swarm.flags import add_swarm_args

    add_swarm_args(p)


def _args_traffic(p: argparse.ArgumentParser) -> None:
    from atm4d.traffic.flags import add_traffic_args

    add_traffic_args(p)


def _args_faults(p: argparse.ArgumentParser) -> None:
    from atm4d.faults import add_args  # argparse only: no Zenoh/SCIP import

    add_args(p)


def _args_study(p: argparse.ArgumentParser) -> None:
    from atm4d.study.command import add_args  # argparse only: no SCIP/Zenoh import

    add_args(p)


#: sub-command name -> (help, function adding its arguments). Keep these light.
ARGUMENTS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None]]] = {
    "plan": ("plan a scenario and write a plan file", _args_plan),
    "validate": ("check a plan file with the independent validator", _args_validate),
    "diff": ("compare two plan files field by field, timings left out (exit 1 when they differ)", _args_diff),
    "montecarlo": ("Monte Carlo of the noisy dynamics under a plan file's policies (open or closed loop; exit 1 "
                   "when the runs show a collision rate above its bound)", _args_montecarlo),
    "scenarios": ("list the packaged scenarios", _args_scenarios),
    "zones": ("import EUROCAE ED-269 geographical zones (WGS84 JSON) as a scenario's [[zone]] tables, or publish "
              "a zone to a live NM as an airspace authority", _args_zones),
    "show": ("print a plan file's summary; draw it (--png) or serve it to a browser (--serve-web)", _args_show),
    "nm": ("run the Network Manager process (Zenoh router on loopback by default)", _args_nm),
    "agent": ("run one UAV agent process (Zenoh client of the NM)", _args_agent),
    "swarm": ("run a scenario as an NM process plus one process per UAV", _args_swarm),
    "traffic": ("live airspace: the NM on the airspace clock and one agent process per arriving UAV", _args_traffic),
    "reproduce": ("reproduce the paper's Section 6 experiments (resumable) and write the report", _args_reproduce),
    "faults": ("fault matrix: delay, loss, duplication/reordering, agent and NM crashes; checks no commit is "
               "unsafe, lost or duplicated", _args_faults),
    "study": ("a grid of plan, swarm or traffic runs (resumable), one tidy table and a figure per metric "
              "with confidence intervals", _args_study),
}


# --------------------------------------------------------------------------- helpers


def _err(msg: str) -> None:
    print(f"atm4d: error: {msg}", file=sys.stderr)


def _progress(done: int, total: int, message: str) -> None:
    line = f"[{done}/{total}] {message}"
    if sys.stderr.isatty():
        print(f"\r\033[K{line}", end="" if done < total else "\n", file=sys.stderr, flush=True)
    else:
        print(line, file=sys.stderr, flush=True)


def _fmt(x: float, spec: str = ".2f") -> str:
    return format(x, spec)


def summary_lines(run: Any) -> list[str]:
    """The per-UAV summary table of a RunResult and its totals, as lines."""
    from atm4d.common.outputs.summary import budget_line, reason_lines, solve_text, status_line

    dt = run.params.planning.dt_s
    rows = [("uav", "status", "solver", "arrival", "flying_s", "solve_s")]
    for o in run.outcomes:
        if o.admitted and o.plan is not None:
            status, arr, fly = "admitted", str(o.plan.arrival_step), _fmt(o.plan.arrival_step * dt, ".1f")
            if o.plan.start_step != o.request.start_step:  # waited on the ground for a later slot
                status += f" (departs step {o.plan.start_step}, +{o.plan.start_step - o.request.start_step})"
            elif o.plan.start_step:
                status += f" (departs step {o.plan.start_step})"
        else:
            status, arr, fly = f"rejected ({o.reason_code or 'see below'})", "-", "-"
        rows.append((o.request.uav_id, status, solve_text(o), arr, fly, _fmt(o.solve_time_s)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines += reason_lines(run.outcomes)
    total_solve = sum(o.solve_time_s for o in run.outcomes)
    lines.append("")
    # the polyhedron is named only where one replaces the sphere (not for the exact 'optimum')
    c = run.choice
    how = c.variant if c.variant == "optimum" else f"{c.variant} / {c.polyhedron}"
    lines.append(
        f"{run.mode} / {how} / {c.formulation}: "
        f"admitted {len(run.admitted)}/{len(run.outcomes)}, "
        f"aggregate flying time {run.aggregate_flying_time_s:.1f} s, "
        f"total solve time {total_solve:.2f} s (wall {run.wall_time_s:.2f} s)"
    )
    lines.append(status_line(run.outcomes))
    lines.append(budget_line(run))
    return lines


def _registry(args: argparse.Namespace, run: Any) -> Any:
    """The registry of ``--scenario`` or ``--registry`` (None without either; a registry file's
    null entries are ``run``'s default vehicle). A plan file checked against a scenario must have
    been planned with the scenario's parameters in all that the check reads, else ConfigError
    naming each field that differs (a 60 m airspace is no 30 m one)."""
    from atm4d.common.registry import Registry, load_registry

    if getattr(args, "scenario", None):
        from atm4d.common.validator import params_differences
        from atm4d.scenarios.loader import load_scenario

        sc = load_scenario(args.scenario)
        diff = params_differences(run.params, sc.params)
        if diff:
            raise ConfigError(f"{args.plans}: not planned with the parameters of scenario {sc.name}: "
                              + ", ".join(f"{k} is {a!r} in the plan file, {b!r} in the scenario" for k, a, b in diff))
        return Registry.from_requests(sc.requests, sc.params.vehicle)
    if getattr(args, "registry", None):
        return load_registry(args.registry, run.params.vehicle)
    return None


def _read_plans(path: str) -> Any:
    from atm4d.common.outputs.planfile import read_plan_file

    try:
        return read_plan_file(path)
    except (PlanFormatError, ConfigError, OSError, ValueError) as exc:
        raise ConfigError(f"cannot read plan file {path!r}: {exc}") from None


# --------------------------------------------------------------------------- handlers


def decision_records(d: Any, params: Any, wall_s: float) -> list:
    """Records of one admission decision, for the live viewer: the admitted set's plans right
    after it (in centralized mode earlier ones may have moved) and a line saying what happened."""
    from atm4d.common.outputs.records import DecisionRecord, PlanRecord

    out: list = [PlanRecord.from_plan(p, source="nm", status="committed", target_edge_m=params.airspace.target_edge_m,
                                      dt_s=params.planning.dt_s, wall_time_s=wall_s) for p in d.plans]
    uav = d.request.uav_id
    text = f"{uav} admitted ({d.result.status.value})" if d.admitted else \
        f"{uav} rejected: {d.diagnosis.reason if d.diagnosis is not None else d.result.status.value}"
    out.append(DecisionRecord(wall_time_s=wall_s, text=text, level="INFO" if d.admitted else "WARN"))
    return out


def write_png(run: Any, path: str | None) -> None:
    if path:
        from atm4d.common.outputs.plan_plot import plot_run

        plot_run(run, path)
        print(f"wrote {path}")


def cmd_plan(args: argparse.Namespace) -> int:
    """``atm4d plan``: load, plan, print the summary, write the plan file."""
    check_outputs(files=[("--out", args.out)], figures=[("--png", args.png)])
    from atm4d.scenarios.loader import load_scenario
    from atm4d.scenarios.overrides import overrides_from_args

    scenario = load_scenario(args.scenario, seed=args.seed, overrides=overrides_from_args(args))

    from atm4d.common.outputs.live import LiveLine
    from atm4d.common.planning.run import run_scenario
    from atm4d.common.process.flags import plan_choice
    from atm4d.common.planning.solver import watch_solves

    print(
        f"scenario {scenario.name}: {len(scenario.requests)} UAVs, l = {scenario.params.airspace.edge_m:g} m, "
        f"T = {scenario.params.planning.horizon_steps}, seed {scenario.seed}",
        file=sys.stderr,
    )
    from atm4d.common.outputs.web_viewer import open_viewer, serve_until_interrupted

    viewer = open_viewer(getattr(args, "serve_web", None))
    try:
        if viewer is not None:
            from atm4d.common.outputs.records import AirspaceRecord

            viewer.log([AirspaceRecord.of(scenario.params.airspace)])
        with LiveLine() as live, watch_solves(live.update):
            def progress(done: int, total: int, message: str) -> None:
                _progress(done, total, message)
                live.begin(f"[{done}/{total}] {message}" if done < total else "")

            def shown(d: Any) -> None:
                viewer.log(decision_records(d, scenario.params, time.time()))

            run = run_scenario(
                scenario.requests,
                scenario.params,
                mode=args.mode,
                choice=plan_choice(args),
                order=args.order,
                seed=scenario.seed,
                progress=progress,
                on_decision=shown if viewer is not None else None,
                vertiports=scenario.vertiports,
            )
        print("\n".join(summary_lines(run)))
        if args.out:
            from atm4d.common.outputs.planfile import write_plan_file

            write_plan_file(run, args.out)
            print(f"wrote {args.out}")
        write_png(run, args.png)
        if viewer is not None:
            serve_until_interrupted(viewer)
    finally:
        if viewer is not None:
            viewer.close()
    return EXIT_OK


def cmd_show(args: argparse.Namespace) -> int:
    """``atm4d show``: a plan file's summary table, its picture (``--png``), its recording served
    to a browser (``--serve-web``)."""
    check_outputs(figures=[("--png", args.png)])
    run = _read_plans(args.plans)
    from atm4d.common.outputs.web_viewer import open_viewer, serve_until_interrupted

    viewer = open_viewer(getattr(args, "serve_web", None))
    try:
        print("\n".join(summary_lines(run)))
        write_png(run, args.png)
        if viewer is not None:
            from atm4d.common.outputs.records import records_from_run

            viewer.log(records_from_run(run))
            serve_until_interrupted(viewer)
    finally:
        if viewer is not None:
            viewer.close()
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    """``atm4d validate``: independent check of every plan in a plan file."""
    run = _read_plans(args.plans)
    registry = _registry(args, run)
    from atm4d.common.validator import validate_run

    violations = list(validate_run(run, registry=registry))
    n_plans = sum(1 for o in run.outcomes if o.admitted and o.plan is not None)
    if not violations:
        print(f"OK: {n_plans} plans, 0 violations")
        return EXIT_OK
    for v in violations:
        print(f"VIOLATION: {v}")
    print(f"FAILED: {n_plans} plans, {len(violations)} violations")
    return EXIT_FAIL


def cmd_diff(args: argparse.Namespace) -> int:
    """``atm4d diff``: two plan files compared field by field, their wall times left out; exit 0
    when they plan the same, 1 with every difference listed."""
    import json
    import math

    from atm4d.common.outputs.plandiff import TIMING_FIELDS, plan_differences

    if not (math.isfinite(args.tolerance) and args.tolerance >= 0):
        raise ConfigError(f"--tolerance must be a finite number >= 0, got {args.tolerance}")
    contents = []
    for path in (args.first, args.second):
        _read_plans(path)  # a plan file, checked whole, before anything is compared
        with open(path, encoding="utf-8") as fh:
            contents.append(json.load(fh))
    differences = plan_differences(*contents, tolerance=args.tolerance)
    ignored = ", ".join(f for fields in TIMING_FIELDS.values() for f in fields)
    if not differences:
        print(f"equal (timings left out: {ignored})")
        return EXIT_OK
    for line in differences:
        print(line)
    print(f"{len(differences)} difference(s) (timings left out: {ignored})")
    return EXIT_FAIL


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """``atm4d montecarlo``: noisy simulation of the admitted plans under the policy each states
    (open loop, or closed loop with saturation), with Clopper-Pearson bounds and verdicts."""
    check_outputs(figures=[("--out-png", args.out_png)])
    if args.runs is not None and args.runs < 1:
        raise ConfigError(f"--runs must be >= 1, got {args.runs}")
    if args.seed < 0:  # (numpy's generator refused it with a traceback after the plans were read)
        raise ConfigError(f"--seed must be an integer >= 0, got {args.seed}")
    run = _read_plans(args.plans)
    plans = [o.plan for o in run.outcomes if o.admitted and o.plan is not None]
    if not plans:
        raise ConfigError(f"{args.plans}: no admitted plans to simulate")
    from atm4d.common.planning.montecarlo import monte_carlo, runs_for_verdict

    def mc_progress(done: int, total: int) -> None:
        _progress(done, total, "Monte Carlo runs")

    runs = args.runs if args.runs is not None else runs_for_verdict(run.params.safety.epsilon)
    result = monte_carlo(plans, run.params, runs=runs, seed=args.seed, progress=mc_progress)
    print(result.summary(per_step=getattr(args, "per_step", False)))
    if args.out_png:
        if len(result.pair_ids) == 0:
            print(f"no pairs of UAVs: {args.out_png} not written")
        elif len(result.pairs_never_together) == len(result.pair_ids):
            print(f"no pair of UAVs is in the air on the same step: {args.out_png} not written")
        else:
            _histogram(result, args.out_png)
            print(f"wrote {args.out_png}")
    collided = result.total_collisions + result.obstacle_collisions
    if result.bound_exceeded:
        print("risk bound EXCEEDED: the collision rate is above its bound at some step (95 % family-wise)")
        return EXIT_FAIL
    print(f"risk bound not exceeded: {collided} collision(s) in {result.runs} runs, none at a rate the runs show "
          "above its bound (95 % family-wise)" if collided else
          f"risk bound not exceeded: no collision in {result.runs} runs")
    return EXIT_OK


def _histogram(result: Any, path: str) -> None:
    """Empirical PDF of the per-run minimum pair distance, all pairs pooled (as Fig. 4), each
    sample against its own pair's d_min."""
    from atm4d.common.outputs.plots import plot_min_distance_pdf

    n = len(result.pair_ids)
    plot_min_distance_pdf(result.min_distance_m, result.d_min_m, path,
                          title=f"Monte Carlo: {result.runs} runs, {n} pair{'s' if n != 1 else ''}, seed {result.seed}",
                          xlabel="minimum pair distance over the horizon [m]")


def cmd_scenarios(args: argparse.Namespace) -> int:
    """``atm4d scenarios``: name, description and file of every packaged scenario."""
    del args
    from atm4d.scenarios.loader import list_scenarios, load_scenario, scenario_path

    names = list_scenarios()
    width = max((len(n) for n in names), default=0)
    for name in names:
        path = scenario_path(name)
        try:
            desc = load_scenario(path).description
        except ConfigError as exc:  # a broken packaged file should not hide the others
            desc = f"(invalid: {exc})"
        print(f"{name.ljust(width)}  {desc}")
        print(f"{''.ljust(width)}  {path}")
    print("run one by name (atm4d plan NAME); copy its file to start your own scenario")
    return EXIT_OK


# --------------------------------------------------------------------------- entry point


def cmd_zones(args: argparse.Namespace) -> int:
    """``atm4d zones import``: ED-269 zones in the scenario's local frame, as ``[[zone]]`` tables;
    ``keygen``: an authority's key pair; ``publish``: one zone to a live NM (:func:`publish_zone`)."""
    if args.action == "keygen":
        return _zones_keygen(args)
    if args.action == "publish":
        return _zones_publish(args)
    if args.origin is None:
        raise ConfigError("atm4d zones import: --origin LAT,LON,ALT is required")
    import json
    from pathlib import Path

    from atm4d.common.params import Planning
    from atm4d.common.types import check_uav_id
    from atm4d.scenarios.ed269 import parse_epoch, parse_origin, zones_from_ed269, zones_toml

    check_outputs(files=[("--out", args.out)])
    origin = parse_origin(args.origin)
    epoch = None if args.epoch is None else parse_epoch(args.epoch)
    dt_s = Planning().dt_s if args.dt_s is None else args.dt_s
    authorised: dict[str, list[str]] = {}
    for spec in args.authorise:
        zone, sep, ids = spec.partition("=")
        if not sep or not zone or not ids:
            raise ConfigError(f"--authorise must be ZONE=UAV,UAV, got {spec!r}")
        authorised.setdefault(zone, []).extend(check_uav_id(u.strip()) for u in ids.split(","))
    try:
        data = json.loads(Path(args.file).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{args.file}: cannot read: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{args.file}: not JSON: {exc}") from None
    try:
        zones = zones_from_ed269(data, origin, epoch=epoch, dt_s=dt_s, authorised=authorised,
                                 ceiling_m=args.ceiling_m)
    except ConfigError as exc:
        raise ConfigError(f"{args.file}: {exc}") from None
    header = [f"{len(zones)} zone(s) of {Path(args.file).name} (EUROCAE ED-269), written by `atm4d zones import`",
              f"origin {origin.lat_deg:g}, {origin.lon_deg:g}, {origin.alt_m:g} m (local east, north, up in metres)"]
    if epoch is not None:
        header.append(f"step 0 at {epoch.isoformat().replace('+00:00', 'Z')}, dt = {dt_s:g} s")
    text = zones_toml(zones, header)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        print(f"wrote {args.out}: {len(zones)} zone(s)")
    else:
        sys.stdout.write(text)
    return EXIT_OK


def _zones_keygen(args: argparse.Namespace) -> int:
    from pathlib import Path

    from atm4d.common.wire.signing import AuthoritySigner

    if Path(args.file).exists():
        raise ConfigError(f"{args.file}: exists; an authority's key is not replaced")
    pub = AuthoritySigner.generate().save(args.file)
    print(f"wrote {args.file} (private, 0600) and {pub} (give it to the NM: --authority-key {pub})")
    return EXIT_OK


def _zones_publish(args: argparse.Namespace) -> int:
    from atm4d.common.wire.signing import AuthoritySigner, NmVerifier
    from atm4d.common.wire.zenoh_transport import config_from_args
    from atm4d.scenarios.loader import load_zone

    if args.key is None or args.nm_key is None:
        raise ConfigError("atm4d zones publish: --key AUTH.key and --nm-key NM.pub are required")
    if args.at_step is not None and args.at_step < 0:
        raise ConfigError(f"--at-step must be a step >= 0, got {args.at_step}")
    if not args.wait > 0:
        raise ConfigError(f"--wait must be > 0 s, got {args.wait!r}")
    zone = load_zone(args.file)
    authority, nm_key = AuthoritySigner.load(args.key), NmVerifier.load(args.nm_key)
    run_id = publish_zone(zone, authority, nm_key, config_from_args(args, role="agent"), args.at_step, args.wait)
    if run_id is None:
        print(f"atm4d zones publish: no message of the NM within {args.wait:g} s; nothing published",
              file=sys.stderr)
        return EXIT_FAIL
    at = "" if args.at_step is None else f" for step {args.at_step}"
    print(f"published zone {zone['id']!r}{at} to NM run {run_id.hex()}")
    return EXIT_OK


def publish_zone(zone: dict, authority: Any, nm_key: Any, config: Any, at_step: int | None,
                 wait_s: float) -> bytes | None:
    """Publish ``zone`` signed with ``authority`` for the run of the first NM message (its status,
    its clock) that verifies with ``nm_key``; the run id, or None if none came within ``wait_s``."""
    import queue

    from atm4d.common.errors import ProtocolError
    from atm4d.common.wire import protocol as P
    from atm4d.common.wire.zenoh_transport import ZenohTransport

    runs: queue.Queue = queue.Queue()

    def on_nm(key: str, payload: bytes) -> None:
        try:
            runs.put(nm_key.open(key, payload).run_id)
        except ProtocolError:
            pass  # not the NM's: its run is not learnt from it

    transport = ZenohTransport.open(config, retry_s=wait_s, declared_publishers=False)
    try:
        handle = transport.subscribe(f"{P.PREFIX}/nm/*", on_nm)
        try:
            run_id = runs.get(timeout=wait_s)
        except queue.Empty:
            return None
        finally:
            handle.undeclare()
        body = P.encode(P.Zone(1, zone, at_step))
        transport.publish(P.KEY_AUTHORITY_ZONE, authority.for_run(run_id).sign(P.KEY_AUTHORITY_ZONE, body))
        time.sleep(0.5)  # the put is routed before the session closes
        return run_id
    finally:
        transport.close()


def build_parser() -> argparse.ArgumentParser:
    parser = contract.Parser(prog="atm4d", description="Safe 4D trajectory planning for many UAVs.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {version('atm4d')}",
                        help="print the installed version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        help_text, add_args = ARGUMENTS.get(name, ("", lambda p: None))
        add_args(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the ``atm4d`` command; returns the exit code (see the module docstring)."""
    contract.raise_on_stop_signals()  # SIGTERM and SIGHUP as Ctrl-C: the same cleanup, exit 143 / 129
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2)
        return int(exc.code) if isinstance(exc.code, int) else EXIT_BAD_INPUT
    module_name, func_name = COMMANDS[args.command]
    handler: Handler = getattr(importlib.import_module(module_name), func_name)
    try:
        return int(handler(args))
    except ConfigError as exc:
        _err(str(exc))
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        contract.ignore_stop_signals()  # stopped and cleaned up: the exit code is decided
        _err(contract.interrupted_text())
        return contract.interrupted_exit_code()
    except BrokenPipeError:
        # the reader of stdout left (``atm4d diff A B | head``): stop quietly, as a filter does;
        # stdout goes to devnull so that the interpreter's own flush at exit cannot fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
