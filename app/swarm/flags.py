"""Command-line flags of ``atm4d swarm`` (and ``python -m atm4d.swarm``).

Light on purpose (argparse only): ``atm4d.cli`` imports this to build its parser, so nothing
here may import Zenoh, SCIP or numpy.
"""

from __future__ import annotations

import argparse

from atm4d.common.process.flags import (add_deadline_args, add_fault_args, add_params_args, add_planning_args,
                                        add_view_args)
from atm4d.common.wire.zenoh_transport import add_connection_args


def add_swarm_args(p: argparse.ArgumentParser) -> None:
    """``atm4d swarm``: an NM process plus one process per UAV of a scenario."""
    add_params_args(p, scenario_positional=True)
    add_planning_args(p)
    p.add_argument("--out", default=None, metavar="PLANS.json", help="write the plan file (atm4d.plans/1) here")
    p.add_argument("--record", default=None, metavar="OUT.rrd", help="render a Rerun recording of the run")
    p.add_argument("--time-scale", type=float, default=0.0, metavar="F",
                   help="wall seconds per simulated second while the UAVs fly (default 0: as fast as possible; "
                        "`atm4d agent` alone flies in real time, 1, by default)")
    p.add_argument("--no-fly", action="store_true", help="agents exit once admitted, without flying")
    p.add_argument("--timeout", type=float, default=None, metavar="SEC",
                   help="give up (and kill everything) after this long (default from the scenario size)")
    p.add_argument("--workdir", default=None, metavar="DIR", help="where logs and intermediate files go "
                   "(default: a temporary directory, removed unless something failed)")
    p.add_argument("--summary-json", default=None, metavar="FILE.json", help="write the swarm summary as JSON")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    add_view_args(p)
    add_deadline_args(p)
    add_fault_args(p, swarm=True)
    add_connection_args(p, role="swarm")
