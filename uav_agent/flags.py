"""Command-line flags of ``atm4d agent`` (and ``python -m atm4d.uav_agent.main``).

Light on purpose (argparse only): ``atm4d.cli`` imports this to build its parser, so nothing
here may import Zenoh, SCIP or numpy.
"""

from __future__ import annotations

import argparse

from atm4d.common.choices import CLOCKS

from atm4d.common.process.flags import add_fault_args, add_set_arg, add_verbose_arg
from atm4d.common.wire.zenoh_transport import add_connection_args


def add_agent_args(p: argparse.ArgumentParser) -> None:
    """``atm4d agent``: one UAV process."""
    src = p.add_argument_group("the UAV's request (one of)")
    src.add_argument("--request", default=None, metavar="JSON|FILE",
                     help='request as JSON or a JSON file: {"uav_id", "start_state", "target_m", "vehicle"?, '
                          '"prev_control_n"?}')
    src.add_argument("--scenario", default=None, help="take the request of --uav from this scenario")
    src.add_argument("--uav", default=None, metavar="ID", help="the UAV id within --scenario")
    p.add_argument("--params", default=None, metavar="FILE.json",
                   help="local parameters: dt for flying in centralized mode, and the obstacle-free solve made "
                        "while waiting for the turn (used by the turn when the grant's are the same); a "
                        "grant overrides them")
    add_set_arg(p, help="parameter override for --scenario (repeatable)")
    p.add_argument("--nm-key", default=None, metavar="FILE.pub",
                   help="the NM's public key (PEM; `atm4d nm --signing-key FILE` writes FILE.pub, `atm4d swarm` "
                        "passes it): required, the agent takes only NM messages this key signed")
    p.add_argument("--index", type=int, default=None,
                   help="rank of this UAV in the scenario (arrival order; default: its place in --scenario, else none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the flight noise (and of --scenario) (default 0)")
    p.add_argument("--time-scale", type=float, default=1.0, metavar="F",
                   help="wall seconds per simulated second while flying (default 1: real time, as a UAV flies; "
                        "0 = as fast as possible, as `atm4d swarm` does by default)")
    p.add_argument("--clock", choices=CLOCKS, default="wall",
                   help="in the live airspace: 'wall' flies each step on this agent's monotonic clock from the "
                        "grant, 'sim' when the NM's clock message announces it (the NM's --clock sim; default wall)")
    p.add_argument("--no-fly", action="store_true", help="exit once admitted, without flying")
    p.add_argument("--timeout", type=float, default=3600.0, metavar="SEC", help="give up (exit 1) after this long (default 3600)")
    p.add_argument("--nm-grace", type=float, default=10.0, metavar="SEC",
                   help="how long the NM may be gone before the agent gives up (default 10)")
    p.add_argument("--records", default=None, metavar="FILE.jsonl", help="write records for the Rerun recording")
    p.add_argument("--plant", default=None, metavar="ID:SPEC",
                   help="fly on a nonlinear plant instead of the planning model, e.g. 'uav3:gust=3,drag=0.05,"
                        "thrust=0.5@10,wind=2/0/0' (the id must be this UAV's; see common/planning/plants.py)")
    add_verbose_arg(p)
    add_fault_args(p)
    add_connection_args(p, role="agent")
