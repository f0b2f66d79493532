"""The UAV agent process (``atm4d agent``, ``python -m atm4d.uav_agent.main``).

Its public surface is what ``__all__`` lists, imported from this package (``from
atm4d.uav_agent import request_to_json``), and the process's entry point
``atm4d.uav_agent.main.run``, which the CLI names as a command; every other module and name of
the package is the agent's own. ``tests/test_layers.py`` fails when the application or the
benchmarks use anything else.
"""

from atm4d.uav_agent.flags import add_agent_args
from atm4d.uav_agent.request_json import FROM_STDIN, handoff_to_json, request_to_json

__all__ = ["FROM_STDIN", "add_agent_args", "handoff_to_json", "request_to_json"]
