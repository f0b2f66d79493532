"""Readings of the paper's ambiguous set-up (``--readings``) and the effective parameter set of
a scenario."""

from __future__ import annotations

import math
from typing import Any, Mapping

from atm4d.common.errors import ConfigError
from atm4d.common.choices import RATE_LIMITS, UNCERTAINTIES
from atm4d.common.params import Vehicle
from atm4d.scenarios.loader import load_scenario


def parse_reading(name: str, base_vehicle: Any) -> dict[str, dict[str, Any]]:
    """Parameter overrides of a reading such as ``"du_large+std+until_arrival"``.

    Tokens (joined by ``+``): ``baseline`` (no change), ``variance`` / ``std``
    (``Vehicle.noise_reading``), ``horizon`` / ``until_arrival`` (``Safety.scope``),
    ``du_large`` (``Vehicle.du_max_n = 2 u_max``, so the rate limit can never bind:
    ``|u_t - u_{t-1}| <= 2 u_max``), ``du_<F>`` (``du_max_n = F``), ``sigma_x<F>`` (every entry of
    Sigma_alpha scaled by F), ``eta_<F>`` (``Vehicle.air_resistance = F``; ``eta_0.2`` reads the
    paper's "eta = 0.8" as the velocity kept per second, phi = 0.8), ``open_loop`` /
    ``closed_loop`` (``Safety.uncertainty``: the paper's open-loop covariance, or the UAVs track
    their plans with the feedback of ``[tracking]``, docs/closed-loop.md), ``rate_planned`` /
    ``rate_applied`` (``Tracking.rate_limit``: Delta-u binds the planned or the applied force),
    ``track_r<F>`` (``Tracking.r_force = F``: a softer LQR gain for F > 1).
    """
    out: dict[str, dict[str, Any]] = {}
    if not isinstance(name, str) or not name.strip():
        raise ConfigError("a reading must be a non-empty name")
    for tok in name.strip().split("+"):
        tok = tok.strip()
        if tok == "baseline":
            continue
        if tok in ("variance", "std"):
            out.setdefault("vehicle", {})["noise_reading"] = tok
        elif tok in UNCERTAINTIES:
            out.setdefault("safety", {})["uncertainty"] = tok
        elif tok.startswith("rate_") and tok[5:] in RATE_LIMITS:
            out.setdefault("tracking", {})["rate_limit"] = tok[5:]
        elif tok.startswith("track_r"):
            out.setdefault("tracking", {})["r_force"] = _reading_float(tok[7:], tok)
        elif tok in ("horizon", "until_arrival"):
            out.setdefault("safety", {})["scope"] = tok
        elif tok == "du_large":
            out.setdefault("vehicle", {})["du_max_n"] = 2.0 * float(base_vehicle.u_max_n)
        elif tok.startswith("du_"):
            out.setdefault("vehicle", {})["du_max_n"] = _reading_float(tok[3:], tok)
        elif tok.startswith("eta_"):  # Eq. 2's air resistance; "eta_0.2" reads 0.8 as phi = retention
            eta = _reading_float(tok[4:], tok)
            if eta >= 1.0:
                raise ConfigError(f"reading token {tok!r}: eta must be < 1")
            out.setdefault("vehicle", {})["air_resistance"] = eta
        elif tok.startswith("sigma_x"):
            f = _reading_float(tok[7:], tok)
            out.setdefault("vehicle", {})["sigma_alpha_m_s2"] = [float(s) * f for s in base_vehicle.sigma_alpha_m_s2]
        else:
            raise ConfigError(
                f"unknown reading token {tok!r} in {name!r} (known: baseline, variance, std, horizon, "
                "until_arrival, du_large, du_<N>, sigma_x<F>, eta_<F>, open_loop, closed_loop, rate_planned, "
                "rate_applied, track_r<F>)")
    return out


def _reading_float(text: str, tok: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"reading token {tok!r}: {text!r} is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise ConfigError(f"reading token {tok!r}: the number must be > 0")
    return v


def effective_params(scenario: str, overrides: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The full, canonical parameter dict of ``scenario`` with ``overrides`` applied.

    Numbers of float fields are floats (so ``5`` and ``5.0`` give the same key).
    """
    params = load_scenario(scenario, overrides=overrides or None).params
    data = params.to_dict()
    defaults = type(params)().to_dict(full=True)
    for sec, fields in data.items():
        for k, v in fields.items():
            d = defaults[sec].get(k)
            if isinstance(d, float) and isinstance(v, int) and not isinstance(v, bool):
                fields[k] = float(v)
            if isinstance(d, list):
                fields[k] = [float(x) for x in v]
    return data


def _reading_counts(text: str, flag: str) -> dict[str, int | None]:
    """``"r1,r2@N"`` -> ``{"r1": None, "r2": N}`` in the given order, each reading checked."""
    out: dict[str, int | None] = {}
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            continue
        r, at, n = entry.partition("@")
        parse_reading(r, Vehicle())
        if at and (not n.isdigit() or int(n) < 1):
            raise ConfigError(f"{flag}: {entry!r}: the count after '@' must be an integer >= 1")
        if r in out:
            raise ConfigError(f"{flag}: {r!r} is listed twice")
        out[r] = int(n) if at else None
    return out
