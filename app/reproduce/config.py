"""The options of one ``atm4d reproduce`` invocation, validated from the command line."""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from atm4d.common import choices
from atm4d.common.choices import FORMULATIONS
from atm4d.common.errors import ConfigError
from atm4d.reproduce.paper import (
    APPROACHES,
    DEFAULT_FIG6_READING_SIMS,
    DEFAULT_MC_RUNS,
    DEFAULT_OUT,
    DEFAULT_READINGS,
    DEFAULT_SIMS,
)
from atm4d.reproduce.readings import _reading_counts
from atm4d.scenarios.overrides import parse_overrides, with_time_limit


def _merge(base: Mapping[str, Mapping[str, Any]], extra: Mapping[str, Mapping[str, Any]]) -> dict:
    out = {k: dict(v) for k, v in base.items()}
    for sec, fields in extra.items():
        out.setdefault(sec, {}).update(fields)
    return out


@dataclass
class Config:
    """Options of one ``atm4d reproduce`` invocation."""

    out: Path
    sims: int = DEFAULT_SIMS
    seed: int = 0
    time_limit_s: float | None = None  # --time-limit: solves bounded by seconds (budget time); None: work
    jobs: int = 1
    uavs: int | None = None
    approaches: tuple[str, ...] = ("DD", "CD", "DB", "CB")
    readings: tuple[str, ...] = DEFAULT_READINGS
    reading_sims: dict = field(default_factory=dict)  # reading -> simulations (``--readings r@N``)
    fig6_readings: dict = field(default_factory=dict)  # reading -> fig6 simulations (``--fig6-readings r@N``)
    mc_runs: int = DEFAULT_MC_RUNS
    formulation: str = FORMULATIONS[0]
    sets: dict = field(default_factory=dict)
    docs: Path | None = None

    def overrides(self, extra: Mapping[str, Mapping[str, Any]] | None = None) -> dict:
        return _merge(with_time_limit(_merge(self.sets, {}), self.time_limit_s), extra or {})

    def describe(self) -> dict[str, Any]:
        return {"sims": self.sims, "seed": self.seed, "time_limit_s": self.time_limit_s, "jobs": self.jobs,
                "uavs": self.uavs, "approaches": list(self.approaches), "readings": list(self.readings),
                "reading_sims": dict(self.reading_sims), "fig6_readings": dict(self.fig6_readings), "mc_runs": self.mc_runs, "formulation": self.formulation, "sets": self.sets}


def config_from_args(args: argparse.Namespace) -> Config:
    """Validate the command-line options (ConfigError on bad input)."""

    def positive_int(name: str, v: Any, minimum: int = 1) -> int:
        if v is None:
            return v
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise ConfigError(f"--{name} must be an integer >= {minimum}, got {v!r}")
        return v

    sims = positive_int("sims", getattr(args, "sims", None)) or DEFAULT_SIMS
    seed = getattr(args, "seed", 0) or 0
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"--seed must be an integer >= 0, got {seed!r}")
    tl = getattr(args, "time_limit", None)
    if tl is not None and (not isinstance(tl, (int, float)) or not math.isfinite(tl) or tl <= 0):
        raise ConfigError(f"--time-limit must be > 0 seconds, got {tl!r}")
    jobs = getattr(args, "jobs", None)
    jobs = (os.cpu_count() or 1) if jobs is None else positive_int("jobs", jobs)
    uavs = positive_int("uavs", getattr(args, "uavs", None))
    approaches = tuple(a.strip().upper() for a in (getattr(args, "approaches", None) or "DD,CD,DB,CB").split(",")
                       if a.strip())
    for a in approaches:
        if a not in APPROACHES:
            raise ConfigError(f"--approaches: unknown approach {a!r} (known: {', '.join(APPROACHES)})")
    counts = _reading_counts(getattr(args, "readings", None) or ",".join(DEFAULT_READINGS), "--readings")
    readings = tuple(counts)
    reading_sims = {r: n for r, n in counts.items() if n is not None}  # "reading@N" instead of --sims
    fig6_readings = {r: DEFAULT_FIG6_READING_SIMS if n is None else n
                     for r, n in _reading_counts(getattr(args, "fig6_readings", None) or "", "--fig6-readings").items()}
    mc_runs = positive_int("mc-runs", getattr(args, "mc_runs", None)) or DEFAULT_MC_RUNS
    formulation = choices.check("formulation", getattr(args, "formulation", None) or choices.default("formulation"))
    sets = parse_overrides(list(getattr(args, "overrides", None) or []))
    docs = getattr(args, "docs", None)
    return Config(out=Path(getattr(args, "out", None) or DEFAULT_OUT), sims=sims, seed=seed,
                  time_limit_s=None if tl is None else float(tl), jobs=jobs, uavs=uavs, approaches=approaches, readings=readings,
                  reading_sims=reading_sims, fig6_readings=fig6_readings, mc_runs=mc_runs, formulation=formulation, sets=sets,
                  docs=Path(docs) if docs else None)
