"""atm4d: safe 4D trajectories for many UAVs (Vitale et al., JIRS 2022) as a distributed system.

Installed, everything lives under this one import name: ``atm4d.common`` (shared maths, wire and
outputs), ``atm4d.nm`` (the Network Manager process), ``atm4d.uav_agent`` (the UAV agent
process), ``atm4d.scenarios`` (scenario files and their loader) and, in this package itself,
the application layer: the ``atm4d`` command line, the swarm launcher, the fault matrix and the
reproduction of the paper. ``docs/architecture.md`` lists every module.
"""

__version__ = "0.1.0"
