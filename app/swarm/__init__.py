"""``atm4d swarm``: run a scenario as a real distributed system, one OS process per UAV.

:func:`run_swarm` starts the NM process (a Zenoh router listening on a free loopback port, or on
``listen``), waits until it serves, starts one agent process per UAV (Zenoh clients of the NM),
forwards the NM's log to stderr as progress, and collects the outcome: the NM's committed
result (a :class:`~atm4d.common.types.RunResult`, saved as a plan file), each agent's summary (exit
code, solve time, message counts, pid, peak RSS), and optionally a Rerun recording rendered
from the records every process wrote. Process faults (:class:`Chaos`) fire on the NM's status
messages, received by the launcher's own Zenoh session.

Every child runs in its own session (its own process group), so a Ctrl-C in the terminal
reaches only the launcher, which then terminates each child's group (SIGTERM, then SIGKILL
after a grace period). Every wait has a timeout; whatever happens, no child is left running.

With ``connect`` an external Zenoh router is used instead of the NM's own: the NM and the
agents are all its clients.

The package, one idea per module:

* :mod:`~atm4d.swarm.launcher`: :func:`run_swarm` (start, wait, collect);
* :mod:`~atm4d.swarm.children`: the children's command lines and the work directory's files;
* :mod:`~atm4d.swarm.procs`: starting, forwarding and stopping process groups;
* :mod:`~atm4d.swarm.chaos`: the process faults and when they fire;
* :mod:`~atm4d.swarm.flood`: a bounded flood of fake requests next to a swarm (fault matrix, flood figure);
* :mod:`~atm4d.swarm.status`: the launcher's Zenoh session receiving the NM's statuses;
* :mod:`~atm4d.swarm.result`: :class:`AgentInfo`, :class:`SwarmResult` and its summary table;
* :mod:`~atm4d.swarm.flags` / :mod:`~atm4d.swarm.command`: the ``atm4d swarm`` flags and handler.

Importing the package is light (no Zenoh, SCIP or numpy): ``atm4d --help`` imports its flags.
"""

from atm4d.swarm.chaos import Chaos
from atm4d.swarm.command import cmd_swarm, main
from atm4d.swarm.launcher import load_scenario_for_swarm, render_recording, run_swarm
from atm4d.swarm.result import AgentInfo, SwarmResult

__all__ = ["AgentInfo", "Chaos", "SwarmResult", "cmd_swarm", "load_scenario_for_swarm", "main", "render_recording",
           "run_swarm"]
