"""One cell of a study: its parameter overrides and its run through the public API (:mod:`atm4d.api`).

:func:`run_cell` is what the worker processes (or Dask workers) run: it takes a cell's
parameters as plain JSON (they pickle anywhere) and returns its record, plain JSON too.
"""

from __future__ import annotations

import inspect
import time
from typing import Any, Mapping

from atm4d.common.errors import ConfigError

#: the keyword arguments of a run that the grid itself sets, per cell
GRID_OWNED = frozenset({"scenario", "seed", "mode", "faults", "overrides"})
#: those a study file cannot set: objects no TOML value is, and files every cell would write over
NOT_IN_FILE = frozenset({"choice", "progress", "out", "record", "workdir"})


def _api_function(run: str) -> Any:
    from atm4d import api

    return getattr(api, run)


def option_names(run: str) -> tuple[frozenset[str], bool]:
    """The keyword arguments of the API's ``run`` function that ``[options]`` may set (none that
    the grid sets), and whether it takes others too (``**options``, which it checks itself)."""
    params = inspect.signature(_api_function(run)).parameters.values()
    named = frozenset(p.name for p in params
                      if p.kind is inspect.Parameter.KEYWORD_ONLY and p.name not in GRID_OWNED | NOT_IN_FILE)
    return named, any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)


def takes(run: str, argument: str) -> bool:
    """Whether the API's ``run`` function has the keyword argument ``argument``."""
    return argument in inspect.signature(_api_function(run)).parameters


def reading_overrides(scenario_ref: str, reading: str) -> dict[str, Any]:
    """The ``section.field -> value`` overrides of a reading (:func:`atm4d.reproduce.readings.parse_reading`)
    on the scenario's own vehicle."""
    from atm4d.api import load_scenario
    from atm4d.reproduce.readings import parse_reading

    base = load_scenario(scenario_ref).params.vehicle
    return {f"{sec}.{name}": v for sec, fields in parse_reading(reading, base).items() for name, v in fields.items()}


def cell_overrides(params: Mapping[str, Any], scenario_ref: str) -> dict[str, Any]:
    """The overrides of a cell (its reading's, then its ``set`` values), checked by loading the
    scenario with them. ConfigError when they do not load or a reading and ``set`` both change a field."""
    from atm4d.api import load_scenario

    out = reading_overrides(scenario_ref, params["reading"])
    both = sorted(set(out) & set(params["set"]))
    if both:
        raise ConfigError(f"the reading and [grid.set] both change {both[0]}")
    out.update(params["set"])
    load_scenario(scenario_ref, overrides=out)
    return out


def run_cell(params: Mapping[str, Any], scenario_ref: str) -> dict[str, Any]:
    """Run one cell and return its record: ``rows`` and ``summary`` of its result, ``elapsed_s``."""
    from atm4d import api

    t0 = time.perf_counter()
    kwargs: dict[str, Any] = dict(params["options"])
    kwargs.update(seed=params["seed"], overrides=cell_overrides(params, scenario_ref))
    if params["mode"] is not None:
        kwargs["mode"] = params["mode"]
    if params["fault"] is not None:
        kwargs["faults"] = tuple(api.Fault.parse(part) for part in params["fault"].split(";") if part)
    result = _api_function(params["run"])(scenario_ref, **kwargs)
    return {"rows": result.rows(), "summary": result.summary(), "elapsed_s": time.perf_counter() - t0}
