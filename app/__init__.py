"""atm4d: safe 4D trajectories for many UAVs (Vitale et al., JIRS 2022) as a distributed system.

Installed, everything lives under this one import name: ``atm4d.common`` (shared maths, wire and
outputs), ``atm4d.nm`` (the Network Manager process), ``atm4d.uav_agent`` (the UAV agent
process), ``atm4d.scenarios`` (scenario files and their loader) and, in this package itself,
the application layer: the ``atm4d`` command line, the swarm launcher, the fault matrix and the
reproduction of the paper. ``docs/architecture.md`` lists every module.

The Python API (:mod:`atm4d.api`) is re-exported here: ``atm4d.plan``, ``atm4d.swarm``,
``atm4d.traffic``, ``atm4d.load_scenario``, ``atm4d.Fault``... Each name is imported when it is
first used, so ``import atm4d`` imports no solver, network or viewer.

``atm4d.swarm`` and ``atm4d.traffic`` are the API's functions, not the subpackages of the same
names: import from those by their full names (``from atm4d.swarm.launcher import run_swarm``,
``from atm4d.swarm import launcher``; ``import atm4d.swarm.launcher as x`` finds the function).
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: public name -> the module it comes from (imported on first use)
_EXPORTS = {
    "load_scenario": "atm4d.api",
    "plan": "atm4d.api",
    "swarm": "atm4d.api",
    "traffic": "atm4d.api",
    "Fault": "atm4d.api",
    "PlanResult": "atm4d.api",
    "SwarmResult": "atm4d.api",
    "TrafficResult": "atm4d.api",
    "PlanChoice": "atm4d.common.choices",
    "ConfigError": "atm4d.common.errors",
}

__all__ = list(_EXPORTS)

if TYPE_CHECKING:
    from atm4d.api import Fault, PlanResult, SwarmResult, TrafficResult, load_scenario, plan, swarm, traffic
    from atm4d.common.choices import PlanChoice
    from atm4d.common.errors import ConfigError


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'atm4d' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Package(types.ModuleType):
    """This package's module: importing a subpackage whose name is also an exported function
    (``atm4d.swarm``) does not bind the subpackage over the function."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _EXPORTS and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
