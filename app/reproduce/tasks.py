"""The task lists: which simulations (specs) each experiment needs."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

from atm4d.reproduce.config import Config
from atm4d.reproduce.paper import APPROACHES, TOY_SCENARIO
from atm4d.reproduce.readings import effective_params
from atm4d.reproduce.store import Task


def admission_tasks(home: str, scenario: str, cfg: Config, approaches: Sequence[str], *,
                    extra: Mapping[str, Mapping[str, Any]] | None = None, stop: str = "first_failure",
                    uavs: int | None = None) -> list[Task]:
    """One task per simulation and approach, simulation i with scenario seed ``cfg.seed + i``."""
    params = effective_params(scenario, cfg.overrides(extra))
    out = []
    for i in range(cfg.sims):
        for a in approaches:
            mode, variant, _ = APPROACHES[a]
            out.append(Task(home, {"kind": "admission", "scenario": scenario, "seed": cfg.seed + i, "uavs": uavs,
                                   "params": params, "mode": mode, "variant": variant,
                                   "formulation": cfg.formulation, "stop": stop}))
    return out


def toy_tasks(home: str, cfg: Config, extra: Mapping[str, Mapping[str, Any]] | None = None, *,
              random_order: bool = True) -> dict[str, Any]:
    """Toy tasks by role: ``lone``, ``dist[k]``, ``rand[k]`` (random order), ``cent[k]``."""
    params = effective_params(TOY_SCENARIO, cfg.overrides(extra))
    kmax = min(cfg.uavs or 4, 4)
    base = {"scenario": TOY_SCENARIO, "seed": None, "params": params, "formulation": cfg.formulation}
    roles: dict[str, Any] = {"lone": Task(home, {"kind": "lone", **base, "uavs": kmax}), "dist": {}, "rand": {},
                             "cent": {}}
    for k in range(1, kmax + 1):
        roles["dist"][k] = Task(home, {"kind": "toy_case", **base, "uavs": k, "mode": "distributed",
                                       "variant": "dodecahedron", "order": "arrival"})
        if k >= 2:
            if random_order:
                roles["rand"][k] = Task(home, {"kind": "toy_case", **base, "uavs": k, "mode": "distributed",
                                               "variant": "dodecahedron", "order": "random", "order_seed": cfg.seed})
            roles["cent"][k] = Task(home, {"kind": "toy_case", **base, "uavs": k, "mode": "centralized",
                                           "variant": "dodecahedron", "warm_start": "distributed"})
    return roles


def _toy_task_list(roles: Mapping[str, Any]) -> list[Task]:
    out = [roles["lone"]]
    for name in ("dist", "rand", "cent"):
        out += list(roles[name].values())
    return out
