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
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name or "." in name:
            raise ConfigError(f"--set expects section.field=value, got {item!r}")
        out.setdefault(section, {})[name] = parse_value(value.strip())
    return out


def overrides_from_args(args: Any) -> Overrides:
    """The overrides a command's flags ask for: every ``--set``, then ``--time-limit`` (which wins).

    ``args`` is an :class:`argparse.Namespace` with ``overrides`` (the ``--set`` list) and,
    optionally, ``time_limit`` (seconds or None).
    """
    overrides = parse_overrides(list(getattr(args, "overrides", None) or []))
    time_limit = getattr(args, "time_limit", None)
    if time_limit is not None:
        overrides.setdefault("planning", {})["time_limit_s"] = time_limit
    return overrides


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
