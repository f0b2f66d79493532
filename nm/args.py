"""Command-line arguments of ``atm4d nm``, ``atm4d agent`` and ``atm4d swarm``.

Light on purpose (argparse only): ``atm4d.cli`` imports this to build its parser, so nothing
here may import Zenoh, SCIP or numpy.
"""

from __future__ import annotations

import argparse

from atm4d.common.wire.zenoh_transport import add_connection_args

MODES = ("distributed", "centralized")
ORDERS = ("arrival", "random", "shortest")
VARIANTS = ("dodecahedron", "bound", "optimum")
POLYHEDRA = ("dodecahedron", "cube", "octahedron", "icosahedron")
FORMULATIONS = ("fast", "baseline")


def _planning_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=MODES, default="distributed", help="planning mode (default distributed)")
    p.add_argument("--order", choices=ORDERS, default="arrival", help="planning order of the requests")
    p.add_argument("--variant", choices=VARIANTS, default="dodecahedron")
    p.add_argument("--polyhedron", choices=POLYHEDRA, default="dodecahedron")
    p.add_argument("--formulation", choices=FORMULATIONS, default="fast")


def _params_args(p: argparse.ArgumentParser, *, scenario_positional: bool) -> None:
    if scenario_positional:
        p.add_argument("scenario", help="scenario file or packaged name (see `atm4d scenarios`)")
    else:
        p.add_argument("--scenario", default=None, help="take the parameters from this scenario")
        p.add_argument("--params", default=None, metavar="FILE.json",
                       help="parameters as JSON (Params.to_dict()); instead of --scenario")
    p.add_argument("--seed", type=int, default=None, help="overrides the scenario's seed (generator and order)")
    p.add_argument("--time-limit", type=float, default=None, metavar="SEC", help="planning.time_limit_s per solve")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a parameter, e.g. planning.time_limit_s=5 (repeatable)")


def _fault_args(p: argparse.ArgumentParser, *, swarm: bool = False) -> None:
    g = p.add_argument_group("fault injection (atm4d.common.wire.faults)")
    g.add_argument("--fault", dest="faults", action="append", default=[], metavar="SPEC",
                   help="inject faults into this process's publications, e.g. "
                        "'atm4d/**:delay=0.5..2.0,drop=0.2,dup=0.1,reorder=0.1' (repeatable; first match wins)"
                        + ("; applied in the NM and every agent, ahead of the scenario's [[fault]] tables" if swarm else ""))
    g.add_argument("--fault-seed", type=int, default=None, metavar="N",
                   help="seed of the fault decisions (default: " + ("the scenario's seed)" if swarm else "0)"))


def add_nm_args(p: argparse.ArgumentParser) -> None:
    """``atm4d nm``: the Network Manager process."""
    _params_args(p, scenario_positional=False)
    _planning_args(p)
    p.add_argument("--expect", type=int, default=None, metavar="N",
                   help="number of requests to expect: the first batch closes when they are in, and the NM "
                        "finishes once all are decided (default: serve until stopped)")
    p.add_argument("--window", type=float, default=0.0, metavar="SEC",
                   help="batch window without --expect (requests within it are ordered together)")
    p.add_argument("--collect-timeout", type=float, default=300.0, metavar="SEC",
                   help="with --expect: close the first batch this long after its first request anyway")
    p.add_argument("--grant-timeout", type=float, default=None, metavar="SEC",
                   help="deadline of a grant (default 2 x time limit + 15 s)")
    p.add_argument("--on-deadline", choices=("reject", "requeue"), default="reject",
                   help="what happens to an agent that misses its grant's deadline")
    p.add_argument("--out", default=None, metavar="PLANS.json", help="write the committed result here when done")
    p.add_argument("--records", default=None, metavar="FILE.jsonl", help="write records for the Rerun recording")
    p.add_argument("--summary", default=None, metavar="FILE.json", help="write a JSON summary at exit")
    p.add_argument("--ready-file", default=None, metavar="FILE.json",
                   help="write this file (pid, endpoints) once the NM is serving")
    p.add_argument("--linger", type=float, default=600.0, metavar="SEC",
                   help="when done, wait up to this long for the agents to leave before exiting")
    p.add_argument("--journal", default=None, metavar="FILE.sqlite",
                   help="durable journal (SQLite, WAL): every commit is on disk before it is broadcast; "
                        "restarting with the same file recovers the committed set and every decision")
    p.add_argument("--crash-after-journal", type=int, default=None, metavar="VERSION",
                   help="fault testing: SIGKILL this NM right after journaling commit VERSION, before "
                        "broadcasting it")
    p.add_argument("-v", "--verbose", action="count", default=0)
    _fault_args(p)
    add_connection_args(p, role="nm")


def add_agent_args(p: argparse.ArgumentParser) -> None:
    """``atm4d agent``: one UAV process."""
    src = p.add_argument_group("the UAV's request (one of)")
    src.add_argument("--request", default=None, metavar="JSON|FILE",
                     help='request as JSON or a JSON file: {"uav_id", "start_state", "target_m", "vehicle"?, '
                          '"prev_control_n"?}')
    src.add_argument("--scenario", default=None, help="take the request of --uav from this scenario")
    src.add_argument("--uav", default=None, metavar="ID", help="the UAV id within --scenario")
    p.add_argument("--params", default=None, metavar="FILE.json",
                   help="local parameters (only dt is used, for flying in centralized mode; a grant overrides)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="parameter override for --scenario (repeatable)")
    p.add_argument("--index", type=int, default=None, help="rank of this UAV in the scenario (arrival order)")
    p.add_argument("--seed", type=int, default=0, help="seed of the flight noise (and of --scenario)")
    p.add_argument("--time-scale", type=float, default=1.0, metavar="F",
                   help="wall seconds per simulated second while flying (0 = as fast as possible)")
    p.add_argument("--no-fly", action="store_true", help="exit once admitted, without flying")
    p.add_argument("--timeout", type=float, default=3600.0, metavar="SEC", help="give up (exit 1) after this long")
    p.add_argument("--nm-grace", type=float, default=10.0, metavar="SEC",
                   help="how long the NM may be gone before the agent gives up")
    p.add_argument("--records", default=None, metavar="FILE.jsonl", help="write records for the Rerun recording")
    p.add_argument("-v", "--verbose", action="count", default=0)
    _fault_args(p)
    add_connection_args(p, role="agent")


def add_swarm_args(p: argparse.ArgumentParser) -> None:
    """``atm4d swarm``: an NM process plus one process per UAV of a scenario."""
    _params_args(p, scenario_positional=True)
    _planning_args(p)
    p.add_argument("--out", default=None, metavar="PLANS.json", help="write the plan file (atm4d.plans/1) here")
    p.add_argument("--record", default=None, metavar="OUT.rrd", help="render a Rerun recording of the run")
    p.add_argument("--time-scale", type=float, default=0.0, metavar="F",
                   help="wall seconds per simulated second while the UAVs fly (default 0: as fast as possible)")
    p.add_argument("--no-fly", action="store_true", help="agents exit once admitted, without flying")
    p.add_argument("--timeout", type=float, default=None, metavar="SEC",
                   help="give up (and kill everything) after this long (default from the scenario size)")
    p.add_argument("--workdir", default=None, metavar="DIR", help="where logs and intermediate files go "
                   "(default: a temporary directory, removed unless something failed)")
    p.add_argument("--summary-json", default=None, metavar="FILE.json", help="write the swarm summary as JSON")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--grant-timeout", type=float, default=None, metavar="SEC",
                   help="the NM's grant deadline (default 2 x time limit + 15 s)")
    p.add_argument("--on-deadline", choices=("reject", "requeue"), default="reject",
                   help="what the NM does with an agent that misses its grant's deadline")
    _fault_args(p, swarm=True)
    add_connection_args(p, role="swarm")
