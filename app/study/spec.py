"""The study file (TOML): its fields, checked whole before any cell runs, and the grid of cells.

The user's reference is docs/study.md. Every refusal is a :class:`ConfigError` of one line that
names the study file and the field.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from atm4d.common import choices
from atm4d.common.errors import ConfigError
from atm4d.common.wire.faults import parse_fault_spec

#: the record schema of a cell; part of every cell's key, so a new schema reruns every cell
SCHEMA = "atm4d.study/1"
#: what a cell runs: the public API's function of that name
RUNS = ("plan", "swarm", "traffic")
#: the grid's list axes (besides the tables [grid.set] and [grid.options])
AXES = ("scenarios", "seeds", "readings", "modes", "faults")
#: what a metric's column is summarised as
PROPORTION, MEAN = "proportion", "mean"

_TOP_KEYS = frozenset({"study", "grid", "options"})
_STUDY_KEYS = frozenset({"run", "out", "metrics"})
_GRID_KEYS = frozenset(AXES) | {"set", "options"}


@dataclass(frozen=True)
class Metric:
    """A figure of the study: a table column summarised per group.

    ``column=value`` (e.g. ``status=admitted``) is the proportion of rows whose ``column`` is
    ``value`` (Wilson interval); a bare ``column`` is the mean of its numbers (bootstrap interval
    over the cells).
    """

    column: str
    equals: str | None = None

    @property
    def kind(self) -> str:
        return PROPORTION if self.equals is not None else MEAN

    @property
    def name(self) -> str:
        return self.column if self.equals is None else f"{self.column}={self.equals}"

    @classmethod
    def parse(cls, text: str) -> "Metric":
        column, eq, value = text.partition("=")
        if not column.strip() or (eq and not value.strip()):
            raise ValueError(f"{text!r} is not COLUMN or COLUMN=VALUE")
        return cls(column.strip(), value.strip() if eq else None)


#: what a study plots when its file names no metrics
DEFAULT_METRICS = ("status=admitted", "flying_time_s", "solve_time_s")


@dataclass(frozen=True)
class Cell:
    """One run of the grid: the whole of what decides its outcome, and nothing else.

    ``scenario`` as written in the study file (a relative path is resolved against the study
    file's folder, ``scenario_ref``); ``sets`` the cell's values of the ``[grid.set]`` axes
    (``section.field -> value``; its reading's overrides come from ``reading``); ``options`` the
    keyword arguments of its run, of ``[options]`` and the ``[grid.options]`` axes, by name.
    """

    run: str
    scenario: str
    seed: int
    reading: str
    mode: str | None
    fault: str | None
    sets: tuple[tuple[str, Any], ...]
    options: tuple[tuple[str, Any], ...]
    scenario_ref: str = field(compare=False)

    def params(self) -> dict[str, Any]:
        """The cell's parameters as JSON: what its key is the hash of, and its columns in the table."""
        return {"run": self.run, "scenario": self.scenario, "seed": self.seed, "reading": self.reading,
                "mode": self.mode, "fault": self.fault, "set": dict(self.sets), "options": dict(self.options)}

    @property
    def key(self) -> str:
        """16 hex digits of SHA-256 over the canonical JSON of the schema and :meth:`params`."""
        return cell_key(self.params())


def cell_key(params: Mapping[str, Any]) -> str:
    text = json.dumps({"schema": SCHEMA, "cell": params}, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class Study:
    """A checked study file."""

    path: Path
    run: str
    out: Path
    metrics: tuple[Metric, ...]
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    readings: tuple[str, ...]
    modes: tuple[str | None, ...]
    faults: tuple[str | None, ...]
    sets: tuple[tuple[str, tuple[Any, ...]], ...]
    options: tuple[tuple[str, Any], ...]
    option_axes: tuple[tuple[str, tuple[Any, ...]], ...] = ()

    def cells(self) -> list[Cell]:
        """Every cell of the grid, in the order of the axes (scenarios outermost, then seeds,
        readings, modes, faults, ``[grid.set]``, ``[grid.options]`` innermost)."""
        set_names = [name for name, _ in self.sets]
        option_names = [name for name, _ in self.option_axes]
        out = []
        for scenario, seed, reading, mode, fault, *values in itertools.product(
                self.scenarios, self.seeds, self.readings, self.modes, self.faults,
                *(v for _, v in self.sets), *(v for _, v in self.option_axes)):
            sets = tuple(zip(set_names, values[:len(set_names)]))
            options = tuple(sorted(self.options + tuple(zip(option_names, values[len(set_names):]))))
            out.append(Cell(self.run, scenario, seed, reading, mode, fault, sets, options,
                            scenario_ref=self.scenario_ref(scenario)))
        return out

    def scenario_ref(self, scenario: str) -> str:
        """A packaged name as it is; a path (it has a suffix or a separator) relative to the study file."""
        if scenario.endswith(".toml") or "/" in scenario:
            p = Path(scenario)
            return str(p if p.is_absolute() else (self.path.parent / p))
        return scenario

    def varied(self) -> list[str]:
        """The cell parameters (table columns) other than the seed that take several values: a
        figure's groups."""
        axes = {"scenario": self.scenarios, "reading": self.readings, "mode": self.modes, "fault": self.faults}
        out = [name for name, values in axes.items() if len(values) > 1]
        out += [f"set.{name}" for name, values in self.sets if len(values) > 1]
        return out + [f"option.{name}" for name, values in self.option_axes if len(values) > 1]


def load_study(path: str | Path, out: str | Path | None = None) -> Study:
    """Read and check a study file (every field, every cell's scenario and overrides); ``out``
    overrides its ``[study] out``. Raises ConfigError naming the field."""
    path = Path(path)
    where = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read study file {where}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: not a TOML file: {exc}") from None
    _known(data, _TOP_KEYS, where, "the top level")
    study = _table(data, "study", where)
    _known(study, _STUDY_KEYS, where, "[study]")
    grid = _table(data, "grid", where)
    _known(grid, _GRID_KEYS, where, "[grid]")

    run = study.get("run")
    if run not in RUNS:
        raise ConfigError(f"{where}: [study] run must be one of {', '.join(RUNS)}, got {run!r}")
    out_path = Path(out) if out is not None else _out(study, path, where)
    metrics = _metrics(study.get("metrics", list(DEFAULT_METRICS)), where)

    scenarios = tuple(_strings(grid, "scenarios", where, required=True))
    seeds = tuple(_seeds(grid.get("seeds", [0]), where))
    readings = tuple(_strings(grid, "readings", where) or ["baseline"])
    named_modes = _strings(grid, "modes", where)
    if named_modes:
        _takes(run, "mode", "modes", where)
    for m in named_modes:
        if m not in choices.MODES:
            raise ConfigError(f"{where}: [grid] modes: {m!r} is not one of {', '.join(choices.MODES)}")
    modes: tuple[str | None, ...] = tuple(named_modes) or (None,)
    faults = _faults(grid, run, where)
    sets = _axes(grid.get("set", {}), "[grid.set]", where)
    for name, _ in sets:
        section, dot, fname = name.partition(".")
        if not dot or not section or not fname or "." in fname:
            raise ConfigError(f"{where}: [grid.set] {name!r}: a key must be \"section.field\"")
    options = _options(data.get("options", {}), run, "[options]", where)
    option_axes = _axes(grid.get("options", {}), "[grid.options]", where)
    _options({name: values[0] for name, values in option_axes}, run, "[grid.options]", where)
    both = sorted({n for n, _ in options} & {n for n, _ in option_axes})
    if both:
        raise ConfigError(f"{where}: [grid.options] {both[0]}: also set in [options]")

    st = Study(path=path, run=run, out=out_path, metrics=metrics, scenarios=scenarios, seeds=seeds,
               readings=readings, modes=modes, faults=faults, sets=sets, options=options, option_axes=option_axes)
    _check_scenarios(st, where)
    return st


# --------------------------------------------------------------------------- fields


def _known(table: Mapping[str, Any], keys: frozenset[str], where: str, what: str) -> None:
    unknown = sorted(set(table) - keys)
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} in {what} (allowed: {', '.join(sorted(keys))})")


def _table(data: Mapping[str, Any], name: str, where: str) -> dict[str, Any]:
    t = data.get(name)
    if not isinstance(t, dict):
        raise ConfigError(f"{where}: a [{name}] table is required")
    return t


def _out(study: Mapping[str, Any], path: Path, where: str) -> Path:
    out = study.get("out")
    if out is None:
        return Path(f"study-{path.stem}")
    if not isinstance(out, str) or not out.strip():
        raise ConfigError(f"{where}: [study] out must be a folder name, got {out!r}")
    return Path(out)


def _metrics(value: Any, where: str) -> tuple[Metric, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: [study] metrics must be a non-empty list of COLUMN or COLUMN=VALUE strings")
    out = []
    for text in value:
        try:
            out.append(Metric.parse(text))
        except ValueError as exc:
            raise ConfigError(f"{where}: [study] metrics: {exc}") from None
    if len({m.name for m in out}) != len(out):
        raise ConfigError(f"{where}: [study] metrics: a metric is listed twice")
    return tuple(out)


def _strings(grid: Mapping[str, Any], name: str, where: str, required: bool = False) -> list[str]:
    value = grid.get(name)
    if value is None and not required:
        return []
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v.strip() for v in value):
        raise ConfigError(f"{where}: [grid] {name} must be a non-empty list of strings")
    if len(set(value)) != len(value):
        raise ConfigError(f"{where}: [grid] {name}: a value is listed twice")
    return [v.strip() for v in value]


def _seeds(value: Any, where: str) -> list[int]:
    """A list of integers >= 0, or ``{ first = A, count = N }`` for A .. A+N-1."""
    if isinstance(value, dict):
        _known(value, frozenset({"first", "count"}), where, "[grid] seeds")
        first, count = value.get("first", 0), value.get("count")
        if not _int(first, 0) or not _int(count, 1):
            raise ConfigError(f"{where}: [grid] seeds: first must be an integer >= 0 and count an integer >= 1")
        return list(range(first, first + count))
    if not isinstance(value, list) or not value or not all(_int(v, 0) for v in value):
        raise ConfigError(f"{where}: [grid] seeds must be a non-empty list of integers >= 0 "
                          "(or a table { first = 0, count = 4 })")
    if len(set(value)) != len(value):
        raise ConfigError(f"{where}: [grid] seeds: a seed is listed twice")
    return list(value)


def _int(v: Any, lowest: int) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= lowest


def _takes(run: str, argument: str, axis: str, where: str) -> None:
    """ConfigError unless the API's ``run`` function takes ``argument`` (the ``axis`` sets it)."""
    from atm4d.study.cells import takes

    if not takes(run, argument):
        raise ConfigError(f"{where}: [grid] {axis}: a {run} run takes no {argument}")


def _faults(grid: Mapping[str, Any], run: str, where: str) -> tuple[str | None, ...]:
    """Each a fault spec (``--fault`` text, several joined by ``;``), ``""`` for none."""
    value = grid.get("faults")
    if value is None:
        return (None,)
    _takes(run, "faults", "faults", where)
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: [grid] faults must be a non-empty list of fault specs (\"\" for none)")
    out: list[str | None] = []
    for spec in value:
        try:
            canon = ";".join(parse_fault_spec(part).text() for part in spec.split(";") if part.strip())
        except ConfigError as exc:
            raise ConfigError(f"{where}: [grid] faults: {spec!r}: {exc}") from None
        if canon in out:
            raise ConfigError(f"{where}: [grid] faults: {spec!r} is listed twice")
        out.append(canon)
    return tuple(out)


def _axes(value: Any, what: str, where: str) -> tuple[tuple[str, tuple[Any, ...]], ...]:
    """A table of ``name = [v1, v2, ...]`` (``[grid.set]``, ``[grid.options]``): every value of
    each, crossed."""
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: {what} must be a table of names = [values]")
    out = []
    for name, values in value.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}: {what} {name}: must be a non-empty list of values")
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f"{where}: {what} {name}: {v} is not a finite number")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise ConfigError(f"{where}: {what} {name}: a value is listed twice")
        out.append((name, tuple(values)))
    return tuple(out)


def _options(value: Any, run: str, what: str, where: str) -> tuple[tuple[str, Any], ...]:
    """``[options]``: keyword arguments of every cell's run that the grid does not own (their
    values are the run's to check)."""
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: {what} must be a table")
    from atm4d.study.cells import GRID_OWNED, NOT_IN_FILE, option_names

    if not value:
        return ()
    allowed, more = option_names(run)
    for name, v in value.items():
        if name in GRID_OWNED | NOT_IN_FILE or (name not in allowed and not more):
            raise ConfigError(f"{where}: {what} {name}: not an option of a {run} run "
                              f"(allowed: {', '.join(sorted(allowed))})")
        if isinstance(v, dict):
            raise ConfigError(f"{where}: {what} {name}: must be a value, not a table")
    return tuple(sorted(value.items()))


def _check_scenarios(st: Study, where: str) -> None:
    """Every scenario loads with every reading and every combination of ``set`` values; readings
    and ``set`` may not both change one field."""
    from atm4d.study.cells import cell_overrides

    for scenario in st.scenarios:
        for reading in st.readings:
            for values in itertools.product(*(v for _, v in st.sets)):
                cell = Cell(st.run, scenario, 0, reading, None, None, tuple(zip([n for n, _ in st.sets], values)),
                            st.options, scenario_ref=st.scenario_ref(scenario))
                try:
                    cell_overrides(cell.params(), cell.scenario_ref)
                except ConfigError as exc:
                    raise ConfigError(f"{where}: [grid] scenario {scenario!r}, reading {reading!r}: {exc}") from None
