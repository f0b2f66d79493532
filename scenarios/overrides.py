"""Parameter overrides: ``--set section.field=value`` and ``--time-limit``, parsed and applied once.

Every command that takes a scenario (``plan``, ``nm``, ``agent``, ``swarm``, ``faults``,
``reproduce``) turns its flags into overrides with :func:`overrides_from_args` and applies them
with :func:`apply_overrides` (directly, or through ``load_scenario(..., overrides=...)``).
"""

from __future__ import annotations

import dataclasses
import tomllib
from typing import Any, Mapping

from atm4d.common.errors import ConfigError
from atm4d.common.params import SECTIONS, Params

Overrides = dict[str, dict[str, Any]]


def parse_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax (``5``, ``0.5``, ``true``, ``[0.1, 0.1, 0.1]``, ``"x"``), else the raw string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_overrides(items: list[str]) -> Overrides:
    """``["planning.time_limit_s=5", ...]`` -> ``{"planning": {"time_limit_s": 5}}``."""
    out: Overrides = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set expects section.field=value, got {item!r}")
        section, name = split_key(key, item)
        out.setdefault(section, {})[name] = parse_value(value.strip())
    return out


def split_key(key: str, given: object = None) -> tuple[str, str]:
    """``"planning.time_limit_s"`` -> ``("planning", "time_limit_s")``; ConfigError naming
    ``given`` (the whole item, default ``key``) unless it is exactly ``section.field``."""
    section, dot, name = key.strip().partition(".")
    if not dot or not section or not name or "." in name:
        raise ConfigError(f"--set expects section.field=value, got {key if given is None else given!r}")
    return section, name


def with_time_limit(overrides: Overrides, time_limit_s: float | None) -> Overrides:
    """``overrides`` with ``planning.time_limit_s`` set to ``time_limit_s`` (which wins over a
    ``--set`` of it) and the solves bounded by it (``planning.budget = "time"``, unless the
    overrides choose a budget); unchanged when None."""
    if time_limit_s is not None:
        planning = overrides.setdefault("planning", {})
        planning["time_limit_s"] = time_limit_s
        planning.setdefault("budget", "time")
    return overrides


def with_budget_default(params: Any, overrides: Any, budget: str) -> Any:
    """``params`` planned under ``budget`` (a name of ``choices.BUDGETS``) unless ``overrides``
    (``{section: {field: value}}``) choose one: the default of a command whose solves must keep
    up with the wall clock (the live service plans under ``time``, the batch commands under the
    parameters' default ``work``)."""
    if isinstance(overrides, dict) and "budget" in (overrides.get("planning") or {}):
        return params
    return params.replace(planning={"budget": budget})


def overrides_from_args(args: Any) -> Overrides:
    """The overrides a command's flags ask for: every ``--set``, then ``--time-limit`` (which wins).

    ``args`` is an :class:`argparse.Namespace` with ``overrides`` (the ``--set`` list) and,
    optionally, ``time_limit`` (seconds or None).
    """
    overrides = parse_overrides(list(getattr(args, "overrides", None) or []))
    return with_time_limit(overrides, getattr(args, "time_limit", None))


def apply_overrides(params: Params, overrides: Mapping[str, Mapping[str, Any]]) -> Params:
    """``params.replace(**overrides)`` with unknown sections/fields rejected as ConfigError."""
    changes: dict[str, dict[str, Any]] = {}
    for sec, fields in overrides.items():
        if sec not in SECTIONS:
            raise ConfigError(f"unknown params section {sec!r} in overrides (allowed: {sorted(SECTIONS)})")
        names = {f.name for f in dataclasses.fields(SECTIONS[sec])}
        unknown = set(fields) - names
        if unknown:
            raise ConfigError(f"unknown key(s) in overrides of {sec}: {sorted(unknown)} (allowed: {sorted(names)})")
        changes[sec] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in fields.items()}
    try:
        return params.replace(**changes)
    except TypeError as exc:
        raise ConfigError(str(exc)) from None
