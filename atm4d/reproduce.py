"""``atm4d reproduce``: Section 6 of Vitale et al. (JIRS 2022) as resumable commands.

::

    atm4d reproduce EXPERIMENT [--sims N] [--seed S] [--time-limit SEC] [--jobs J] [--out DIR]
                               [--uavs K] [--approaches DD,CD,DB,CB] [--readings R1,R2,...]
                               [--mc-runs N] [--formulation NAME] [--set SECTION.FIELD=VALUE ...]
                               [--docs DIR]

Experiments
-----------
``toy``
    Section 6.2 (``toy_6_2``, l = 60 m): each lone UAV, Distributed Dodecahedron (scenario order
    uav1..uavK and a seeded random order) and Centralized Dodecahedron for k = 2..K UAVs
    (K = 4), the trajectories as in Fig. 3, Table 1 (minimum expected pair distance of the
    K-UAV centralized plan) and a Monte Carlo of that plan (Fig. 4, ``--mc-runs`` runs).
``table2``
    Section 6.3 on the Section 6.1 set-up (``paper_6_1``): per simulation i the 8 UAVs generated
    with seed S + i request access one after another (arrival order); for each approach
    (Distributed/Centralized Dodecahedron/Bound) the number admitted before the first solve
    without a plan. Centralized = joint re-solve of the admitted UAVs plus the newcomer, warm
    started from the previous joint plans. A time limit without a plan is a failure, counted
    separately. CDF table and plot, means with bootstrap CIs.
``fig5``
    Flying time (mean, 20th-80th percentile) against the number of UAVs in the airspace, from
    the same simulations as ``table2`` (shared records, stored under ``table2/``).
``fig6``
    ``large_6_3_l70`` and ``large_6_3_l100``: 25 UAVs, T = 25, Distributed Dodecahedron;
    admitted counts and flying-time curves. A UAV without a plan is rejected and the next one
    goes on (both the count before the first failure and the total are recorded).
``sensitivity``
    ``table2`` (Distributed and Centralized Dodecahedron) and ``toy`` under each reading of the
    paper's ambiguous set-up (``--readings``; see :func:`parse_reading`), with a score of how
    well each reproduces the paper's numbers.
``report``
    Writes ``docs/reproduction.md`` (and ``docs/figures/repro_*.png``) from the summaries in DIR.

Storage
-------
Every simulation is a pure function of its *spec* (kind, scenario, seed, the full effective
parameter set, approach, ...) -- up to solver time limits, which make results depend on the
machine's speed. Its record ``DIR/<experiment>/<key>.json`` (``key`` = first 16 hex digits of the
SHA-256 of the canonical JSON of the spec and :data:`SCHEMA`) is written atomically when it
finishes; a rerun skips every key found in any ``DIR/*/`` (so ``sensitivity``'s baseline reuses
``table2``'s and ``toy``'s records). Each experiment writes ``DIR/<experiment>/summary.json``,
CSV tables and ``figures/*.png``.

Exit codes: 0 success; 1 a simulation crashed or an admitted Dodecahedron plan failed the
independent validator (both reported loudly); 2 bad input.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from atm4d.common.errors import ConfigError

SCHEMA = "atm4d.repro/1"
EXPERIMENTS = ("toy", "table2", "fig5", "fig6", "sensitivity", "report")

#: approach code -> (mode, variant, label)
APPROACHES: dict[str, tuple[str, str, str]] = {
    "DD": ("distributed", "dodecahedron", "Distributed Dodecahedron"),
    "CD": ("centralized", "dodecahedron", "Centralized Dodecahedron"),
    "DB": ("distributed", "bound", "Distributed Bound"),
    "CB": ("centralized", "bound", "Centralized Bound"),
}

#: The paper's numbers (Section 6.2-6.3 text and Table 1; Table 2 and Fig. 5-6 are images in
#: the text we have, so only the numbers quoted in the text are here).
PAPER: dict[str, Any] = {
    "toy_savings_s": {2: 1.0, 3: 2.0, 4: 3.0},
    "toy_total_4_s": 62.0,
    "table1_m": {("uav1", "uav2"): 13.1, ("uav1", "uav3"): 18.4, ("uav1", "uav4"): 13.96,
                 ("uav2", "uav3"): 14.73, ("uav2", "uav4"): 18.65, ("uav3", "uav4"): 15.05},
    "mc_runs": 100_000,
    "mc_min_m": 7.04,
    "mc_peaks_m": (14.0, 18.0),
    "mc_collisions": 0,
    "table2_mean": {"CD": 7.79, "DD": 5.91},
    "table2_sims": 100,
    "fig6_admitted": 25,
    "fig6_sims": 100,
    "solver": "GUROBI (8 GB RAM, 2.6 GHz CPU; time limit not stated)",
}

DEFAULT_SIMS = 100
DEFAULT_TIME_LIMIT_S = 60.0
DEFAULT_MC_RUNS = 100_000
TOY_SCENARIO = "toy_6_2"
TABLE2_SCENARIO = "paper_6_1"
FIG6_SCENARIOS = ("large_6_3_l70", "large_6_3_l100")
DEFAULT_FIG6_READING_SIMS = 3  # fig6 under a sensitivity reading (l = 70 m costs ~100 s per simulation)
SENSITIVITY_APPROACHES = ("DD", "CD")
DEFAULT_READINGS = (
    "baseline", "std", "until_arrival", "du_large",
    "std+until_arrival", "du_large+std", "du_large+until_arrival", "du_large+std+until_arrival",
    "sigma_x0.5", "sigma_x2", "sigma_x4",
)
N_BOOT = 10_000


# =============================================================================================
# small helpers
# =============================================================================================


def _canon(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def spec_key(spec: Mapping[str, Any]) -> str:
    """16 hex digits of SHA-256 over the canonical JSON of ``spec`` and the record schema."""
    return hashlib.sha256(_canon({"schema": SCHEMA, "spec": spec}).encode()).hexdigest()[:16]


def _merge(base: Mapping[str, Mapping[str, Any]], extra: Mapping[str, Mapping[str, Any]]) -> dict:
    out = {k: dict(v) for k, v in base.items()}
    for sec, fields in extra.items():
        out.setdefault(sec, {}).update(fields)
    return out


def _fmt_hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--:--"
    s = int(round(seconds))
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _num(x: Any, spec: str = ".2f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(x, spec)


def _write_json(path: Path, data: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False, default=_json_default) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _json_default(obj: Any) -> Any:
    try:
        import numpy as np

        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            return float(obj)
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:  # pragma: no cover
        pass
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _finite_or_none(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow(["" if v is None else v for v in r])
    os.replace(tmp, path)


_ENV: dict[str, Any] | None = None


def env_info() -> dict[str, Any]:
    """Versions and machine of this process (stored in every record, not part of the key)."""
    global _ENV
    if _ENV is None:
        info: dict[str, Any] = {"python": platform.python_version(), "host": platform.node(),
                                "cpus": os.cpu_count()}
        try:
            import pyscipopt

            info["pyscipopt"] = getattr(pyscipopt, "__version__", "?")
            info["scip"] = str(pyscipopt.Model().version())
        except Exception:  # pragma: no cover - informational only
            pass
        try:
            root = Path(__file__).resolve().parent.parent
            head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                                  capture_output=True, text=True, timeout=5).stdout.strip()
            dirty = subprocess.run(["git", "-C", str(root), "diff", "--quiet", "HEAD", "--", "common", "scenarios"],
                                   capture_output=True, timeout=5).returncode == 1
            info["git"] = (head + ("-dirty" if dirty else "")) or None
        except Exception:  # pragma: no cover
            info["git"] = None
        _ENV = info
    return dict(_ENV)


# =============================================================================================
# statistics
# =============================================================================================


def bootstrap_ci(values: Sequence[float], *, n_boot: int = N_BOOT, seed: int = 0,
                 level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean (seeded, so reproducible)."""
    import numpy as np

    v = np.asarray(list(values), dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (math.nan, math.nan)
    if v.size == 1 or np.all(v == v[0]):
        return (float(v[0]), float(v[0])) if v.size == 1 else (float(v.mean()), float(v.mean()))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n_boot, v.size))].mean(axis=1)
    a = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(means, [a, 100.0 - a])
    return (float(lo), float(hi))


def cluster_bootstrap_ci(groups: Sequence[Sequence[float]], *, n_boot: int = N_BOOT, seed: int = 0,
                         level: float = 0.95) -> tuple[float, float]:
    """Bootstrap CI of the pooled mean, resampling whole groups (one group = one simulation)."""
    import numpy as np

    groups = [np.asarray(g, dtype=float) for g in groups if len(g)]
    if not groups:
        return (math.nan, math.nan)
    sums = np.array([g.sum() for g in groups])
    counts = np.array([g.size for g in groups], dtype=float)
    if len(groups) == 1:
        m = float(sums[0] / counts[0])
        return (m, m)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(groups), size=(n_boot, len(groups)))
    means = sums[idx].sum(axis=1) / counts[idx].sum(axis=1)
    a = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(means, [a, 100.0 - a])
    return (float(lo), float(hi))


def empirical_cdf(values: Sequence[int], support: Sequence[int]) -> list[float]:
    """P(X <= n) for each n of ``support`` (right-continuous; ends at 1 when max(values) <= max(support))."""
    vals = list(values)
    if not vals:
        return [math.nan for _ in support]
    return [sum(1 for v in vals if v <= n) / len(vals) for n in support]


def pdf_peaks(samples: Sequence[float], *, bin_m: float = 0.25, top: int = 2, min_sep_m: float = 1.5) -> list[float]:
    """Modes of an empirical PDF: local maxima of a 5-bin moving average, highest first, then sorted."""
    import numpy as np

    v = np.asarray(samples, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size < 10:
        return []
    edges = np.arange(math.floor(v.min()), math.ceil(v.max()) + 2 * bin_m, bin_m)
    hist, _ = np.histogram(v, bins=edges, density=True)
    smooth = np.convolve(hist, np.ones(5) / 5.0, mode="same")
    centres = 0.5 * (edges[:-1] + edges[1:])
    cand = [i for i in range(1, len(smooth) - 1)
            if smooth[i] >= smooth[i - 1] and smooth[i] > smooth[i + 1] and smooth[i] > 0.05 * smooth.max()]
    cand.sort(key=lambda i: -smooth[i])
    chosen: list[float] = []
    for i in cand:
        if all(abs(centres[i] - c) >= min_sep_m for c in chosen):
            chosen.append(float(centres[i]))
        if len(chosen) == top:
            break
    return sorted(chosen)


# =============================================================================================
# readings of the ambiguous set-up
# =============================================================================================


def parse_reading(name: str, base_vehicle: Any) -> dict[str, dict[str, Any]]:
    """Parameter overrides of a reading such as ``"du_large+std+until_arrival"``.

    Tokens (joined by ``+``): ``baseline`` (no change), ``variance`` / ``std``
    (``Vehicle.noise_reading``), ``horizon`` / ``until_arrival`` (``Safety.scope``),
    ``du_large`` (``Vehicle.du_max_n = 2 u_max``, so the rate limit can never bind:
    ``|u_t - u_{t-1}| <= 2 u_max``), ``du_<F>`` (``du_max_n = F``), ``sigma_x<F>`` (every entry of
    Sigma_alpha scaled by F), ``eta_<F>`` (``Vehicle.air_resistance = F``; ``eta_0.2`` reads the
    paper's "eta = 0.8" as the velocity kept per second, phi = 0.8).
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
                "until_arrival, du_large, du_<N>, sigma_x<F>, eta_<F>)")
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
    from atm4d.scenarios.loader import load_scenario

    params = load_scenario(scenario, overrides=overrides or None).params
    data = params.to_dict()
    defaults = type(params)().to_dict()
    for sec, fields in data.items():
        for k, v in fields.items():
            d = defaults[sec][k]
            if isinstance(d, float) and isinstance(v, int) and not isinstance(v, bool):
                fields[k] = float(v)
            if isinstance(d, list):
                fields[k] = [float(x) for x in v]
    return data


# =============================================================================================
# simulations (each a pure function of its spec; run in worker processes)
# =============================================================================================


class SolveInterrupted(RuntimeError):
    """SCIP stopped on a user interrupt (Ctrl-C): the simulation must not be recorded."""


def _guard(res: Any) -> Any:
    if "userinterrupt" in (res.message or ""):
        raise SolveInterrupted("a solve was interrupted; the simulation is not recorded")
    if res.status.value == "error":
        print(f"atm4d reproduce: SOLVER ERROR (counted as a failure): {res.message[:300]}", file=sys.stderr, flush=True)
    return res


class SimContext:
    """Per-simulation state: the store root (for Monte Carlo sources) and solve counters."""

    #: the independent plan check (atm4d.common.validator.check_plans when None; tests may replace it)
    checker: Callable[..., list] | None = None

    def __init__(self, root: Path, home: str, key: str) -> None:
        self.root = root
        self.home = home
        self.key = key
        self.n_solves = 0
        self.violations: list[str] = []

    def distributed(self, req: Any, committed: Sequence[Any], params: Any, variant: str, formulation: str) -> Any:
        from atm4d.common.planning import planner

        self.n_solves += 1
        return _guard(planner.plan_distributed(req, list(committed), params, variant=variant, formulation=formulation))

    def centralized(self, reqs: Sequence[Any], params: Any, variant: str, formulation: str,
                    warm_start: Sequence[Any] = ()) -> Any:
        from atm4d.common.planning import planner

        self.n_solves += 1
        return _guard(planner.plan_centralized(list(reqs), params, variant=variant, formulation=formulation,
                                               warm_start=tuple(warm_start)))

    def check(self, plans: Sequence[Any], params: Any, variant: str, what: str, against: Sequence[Any] = ()) -> int:
        """Independent validator on admitted plans (separation only for safe variants)."""
        from atm4d.common.validator import check_plans

        checker = type(self).checker or check_plans
        violations = checker(list(plans), params, against=list(against), separation=(variant != "bound"))
        for v in violations:
            msg = f"{what}: {v}"
            self.violations.append(msg)
            print(f"atm4d reproduce: VALIDATION FAILURE in record {self.key}: {msg}", file=sys.stderr, flush=True)
        return len(violations)


def _load(spec: Mapping[str, Any]) -> Any:
    from atm4d.scenarios.loader import load_scenario

    sc = load_scenario(spec["scenario"], seed=spec.get("seed"), overrides=spec["params"])
    k = spec.get("uavs")
    reqs = list(sc.requests if k is None else sc.requests[:k])
    return sc, reqs


def _solve_info(res: Any, uav_id: str, n_planned: int) -> dict[str, Any]:
    return {
        "uav": uav_id, "n_planned": n_planned, "status": res.status.value,
        "solve_time_s": float(res.solve_time_s), "objective": _finite_or_none(res.objective),
        "dual_bound": _finite_or_none(res.dual_bound), "gap": _finite_or_none(res.gap),
        "nodes": int(res.nodes), "message": res.message[:500],
    }


def _plans_dict(params: Any, mode: str, variant: str, formulation: str, considered: Sequence[Any],
                plans: Sequence[Any], reasons: Mapping[str, str]) -> dict[str, Any]:
    """An ``atm4d.plans/1`` dict of the considered requests (admitted ones with their plans)."""
    from atm4d.common.outputs.planfile import run_to_dict
    from atm4d.common.types import RunResult, UavOutcome

    by_id = {p.uav_id: p for p in plans}
    outcomes = []
    for req in considered:
        if req.uav_id in by_id:
            outcomes.append(UavOutcome(req, True, by_id[req.uav_id]))
        else:
            outcomes.append(UavOutcome(req, False, reason=reasons.get(req.uav_id, "not admitted")))
    run = RunResult(params=params, mode=mode, variant=variant, polyhedron="dodecahedron",
                    order=tuple(r.uav_id for r in considered), outcomes=tuple(outcomes), formulation=formulation)
    return run_to_dict(run)


def _failure_kind(status: str) -> str:
    return {"infeasible": "infeasible", "time_limit": "time_limit"}.get(status, "error")


def sim_admission(spec: Mapping[str, Any], ctx: SimContext) -> dict[str, Any]:
    """UAVs request access one after another; count admissions before the first failure.

    ``spec["stop"] == "first_failure"`` stops there (Table 2); ``"continue"`` rejects the UAV
    and goes on (Fig. 6), recording every failure.
    """
    sc, reqs = _load(spec)
    params = sc.params
    mode, variant, form = spec["mode"], spec["variant"], spec["formulation"]
    stop_first = spec["stop"] == "first_failure"
    dt = params.planning.dt_s
    solves: list[dict] = []
    stages: list[dict] = []  # after each admission: ids and arrival steps of the admitted set
    failures: list[dict] = []
    reasons: dict[str, str] = {}
    considered: list[Any] = []
    plans: list[Any] = []
    admitted_reqs: list[Any] = []
    n_checks = 0
    for idx, req in enumerate(reqs):
        considered.append(req)
        if mode == "distributed":
            res = ctx.distributed(req, plans, params, variant, form)
            n_planned = len(plans) + 1
        else:
            res = ctx.centralized(admitted_reqs + [req], params, variant, form, warm_start=plans)
            n_planned = len(admitted_reqs) + 1
        solves.append(_solve_info(res, req.uav_id, n_planned))
        if res.status.has_plan:
            if mode == "distributed":
                n_checks += 1
                ctx.check([res.plans[0]], params, variant, f"{req.uav_id} against {len(plans)} committed",
                          against=plans)
                plans = plans + [res.plans[0]]
            else:
                n_checks += 1
                ctx.check(res.plans, params, variant, f"joint plan of {len(res.plans)}")
                plans = list(res.plans)
            admitted_reqs.append(req)
            stages.append({"ids": [p.uav_id for p in plans], "arrival_steps": [int(p.arrival_step) for p in plans],
                           "flying_times_s": [float(p.arrival_step * dt) for p in plans]})
            continue
        fail = {"uav": req.uav_id, "index": idx, "n_admitted": len(admitted_reqs), "status": res.status.value,
                "kind": _failure_kind(res.status.value), "message": res.message[:500]}
        if n_planned > 1:  # would it fit in an empty airspace?
            alone = ctx.distributed(req, [], params, variant, form)
            solves.append(_solve_info(alone, req.uav_id, 1) | {"alone_check": True})
            fail["alone_status"] = alone.status.value
        else:
            fail["alone_status"] = res.status.value
        failures.append(fail)
        reasons[req.uav_id] = f"{res.status.value}: {res.message}"[:500]
        if stop_first:
            break
    final_check = 0
    if mode == "distributed" and len(plans) > 1:  # whole committed set once more, all pairs
        final_check = ctx.check(plans, params, variant, "final committed set")
    first = failures[0] if failures else None
    return {
        "n_requests": len(reqs),
        "admitted": first["n_admitted"] if first else len(admitted_reqs),
        "admitted_total": len(admitted_reqs),
        "stop": first,
        "failures": failures,
        "solves": solves,
        "stages": stages,
        "dt_s": dt,
        "validation": {"checks": n_checks + (1 if mode == "distributed" and len(plans) > 1 else 0),
                       "violations": list(ctx.violations), "final_check_violations": final_check},
        "plans": _plans_dict(params, mode, variant, form, considered, plans, reasons),
    }


def sim_toy_case(spec: Mapping[str, Any], ctx: SimContext) -> dict[str, Any]:
    """The first k UAVs of the toy: distributed (given order, a rejected UAV is skipped) or one joint solve."""
    from atm4d.common.planning.planner import order_requests

    sc, reqs = _load(spec)
    params = sc.params
    variant, form = spec["variant"], spec["formulation"]
    dt = params.planning.dt_s
    solves: list[dict] = []
    reasons: dict[str, str] = {}
    hint_info = None
    if spec["mode"] == "distributed":
        ordered = order_requests(reqs, spec["order"], spec.get("order_seed", 0))
        plans: list[Any] = []
        for req in ordered:
            res = ctx.distributed(req, plans, params, variant, form)
            solves.append(_solve_info(res, req.uav_id, len(plans) + 1))
            if res.status.has_plan:
                ctx.check([res.plans[0]], params, variant, f"{req.uav_id} against {len(plans)} committed",
                          against=plans)
                plans.append(res.plans[0])
            else:
                reasons[req.uav_id] = f"{res.status.value}: {res.message}"[:500]
        if len(plans) > 1:
            ctx.check(plans, params, variant, "final committed set")
        status = "all_admitted" if len(plans) == len(ordered) else "some_rejected"
        considered = ordered
    else:
        hint: list[Any] = []
        if spec.get("warm_start") == "distributed":
            for req in reqs:
                res = ctx.distributed(req, hint, params, variant, form)
                solves.append(_solve_info(res, req.uav_id, len(hint) + 1) | {"hint": True})
                if res.status.has_plan:
                    hint.append(res.plans[0])
            hint_info = {"plans": len(hint), "of": len(reqs)}
        res = ctx.centralized(reqs, params, variant, form, warm_start=hint)
        solves.append(_solve_info(res, "+".join(r.uav_id for r in reqs), len(reqs)))
        plans = list(res.plans) if res.status.has_plan else []
        if plans:
            ctx.check(plans, params, variant, f"joint plan of {len(plans)}")
        else:
            for r in reqs:
                reasons[r.uav_id] = f"joint solve {res.status.value}: {res.message}"[:500]
        status = res.status.value
        considered = reqs
    arrivals = {p.uav_id: int(p.arrival_step) for p in plans}
    complete = len(plans) == len(considered)
    return {
        "k": len(reqs),
        "status": status,
        "order": [r.uav_id for r in considered],
        "arrival_steps": arrivals,
        "flying_times_s": {u: a * dt for u, a in arrivals.items()},
        "aggregate_flying_time_s": float(sum(arrivals.values()) * dt) if complete else None,
        "aggregate_paper_convention_s": float(sum(a - 1 for a in arrivals.values()) * dt) if complete else None,
        "gap": _finite_or_none(solves[-1]["gap"]) if spec["mode"] == "centralized" else None,
        "hint": hint_info,
        "solves": solves,
        "dt_s": dt,
        "validation": {"violations": list(ctx.violations)},
        "plans": _plans_dict(params, spec["mode"], variant, form, considered, plans, reasons),
    }


def sim_lone(spec: Mapping[str, Any], ctx: SimContext) -> dict[str, Any]:
    """Each UAV of the scenario alone in the airspace: its minimum flying time."""
    sc, reqs = _load(spec)
    params = sc.params
    out = {}
    solves = []
    for req in reqs:
        res = ctx.distributed(req, [], params, "dodecahedron", spec["formulation"])
        solves.append(_solve_info(res, req.uav_id, 1))
        if res.status.has_plan:
            ctx.check(res.plans, params, "dodecahedron", f"{req.uav_id} alone")
            out[req.uav_id] = int(res.plans[0].arrival_step)
        else:
            out[req.uav_id] = None
    return {"arrival_steps": out, "dt_s": params.planning.dt_s, "solves": solves,
            "validation": {"violations": list(ctx.violations)}}


def sim_montecarlo(spec: Mapping[str, Any], ctx: SimContext) -> dict[str, Any]:
    """Monte Carlo of the admitted plans of a source record (its samples go to ``<key>.npz``)."""
    import numpy as np

    from atm4d.common.planning.montecarlo import monte_carlo
    from atm4d.common.outputs.planfile import run_from_dict

    src = Store(ctx.root).load(spec_key(spec["source"]))
    if src is None:
        raise ConfigError("Monte Carlo source record is missing")
    run = run_from_dict(src["result"]["plans"])
    plans = [o.plan for o in run.outcomes if o.admitted and o.plan is not None]
    if len(plans) < 2:
        raise ConfigError("Monte Carlo source has fewer than 2 plans")
    mc = monte_carlo(plans, run.params, runs=int(spec["runs"]), seed=int(spec["seed"]))
    npz = ctx.root / ctx.home / f"{ctx.key}.npz"
    npz.parent.mkdir(parents=True, exist_ok=True)
    tmp = npz.with_name(f".{npz.name}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, min_distance_m=mc.min_distance_m, pair_ids=np.array(mc.pair_ids, dtype=str))
    os.replace(tmp, npz)
    pairs = []
    for k, (a, b) in enumerate(mc.pair_ids):
        col = mc.min_distance_m[:, k].astype(float)
        pairs.append({"pair": [a, b], "d_min_m": float(mc.d_min_m[k]), "mean_path_min_m": float(mc.mean_min_distance_m[k]),
                      "sim_min_m": float(col.min()), "p01_m": float(np.percentile(col, 1)),
                      "median_m": float(np.median(col)), "collisions": int(mc.collisions[k])})
    return {
        "runs": mc.runs, "seed": mc.seed, "chunk": mc.chunk, "scope": mc.scope,
        "overall_min_distance_m": float(mc.overall_min_distance_m), "total_collisions": mc.total_collisions,
        "max_step_collision_rate": mc.max_step_collision_rate, "bound_per_pair_step": mc.bound_per_pair_step,
        "outside_fraction_uav": mc.outside_fraction_uav, "outside_fraction_pair": mc.outside_fraction_pair,
        "epsilon": mc.epsilon, "pairs": pairs, "pdf_peaks_m": pdf_peaks(mc.min_distance_m.astype(float)),
        "samples_file": npz.name,
    }


SIMULATIONS: dict[str, Callable[[Mapping[str, Any], SimContext], dict[str, Any]]] = {
    "admission": sim_admission,
    "toy_case": sim_toy_case,
    "lone": sim_lone,
    "montecarlo": sim_montecarlo,
}


def execute(home: str, spec: Mapping[str, Any], root: str | os.PathLike) -> dict[str, Any]:
    """Run one simulation and write its record atomically; returns a short summary.

    This is the function the worker processes run.
    """
    root = Path(root)
    key = spec_key(spec)
    ctx = SimContext(root, home, key)
    t0 = time.perf_counter()
    result = SIMULATIONS[spec["kind"]](spec, ctx)
    wall = time.perf_counter() - t0
    record = {
        "schema": SCHEMA, "key": key, "experiment": home, "spec": dict(spec), "result": result,
        "wall_time_s": wall, "n_solves": ctx.n_solves,
        "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"), "env": env_info(),
    }
    _write_json(root / home / f"{key}.json", record)
    return {"key": key, "wall_time_s": wall, "n_solves": ctx.n_solves, "violations": len(ctx.violations)}


# =============================================================================================
# store, progress, runner
# =============================================================================================


@dataclass(frozen=True)
class Task:
    """One simulation: its spec and the experiment directory a new record goes to."""

    home: str
    spec: dict

    @property
    def key(self) -> str:
        return spec_key(self.spec)


class Store:
    """Records ``ROOT/<experiment>/<key>.json``; a key is found in any experiment directory."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    def find(self, key: str) -> Path | None:
        if not self.root.is_dir():
            return None
        for d in sorted(self.root.iterdir()):
            p = d / f"{key}.json"
            if d.is_dir() and p.is_file():
                return p
        return None

    def load(self, key: str) -> dict[str, Any] | None:
        """The record of ``key``, or None if missing, unreadable or not a complete record."""
        p = self.find(key)
        if p is None:
            return None
        try:
            rec = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(rec, dict) or rec.get("schema") != SCHEMA or rec.get("key") != key or "result" not in rec:
            return None
        if spec_key(rec.get("spec", {})) != key:
            return None
        return rec

    def records(self, tasks: Sequence[Task]) -> dict[str, dict[str, Any]]:
        out = {}
        for t in tasks:
            rec = self.load(t.key)
            if rec is not None:
                out[t.key] = rec
        return out


class Progress:
    """A text progress bar on stderr: done/total, resumed, elapsed and ETA."""

    def __init__(self, label: str, total: int, resumed: int, stream: Any = None) -> None:
        self.label, self.total, self.resumed = label, total, resumed
        self.done = resumed
        self.ran = 0
        self.t0 = time.perf_counter()
        self.stream = stream if stream is not None else sys.stderr
        self._last = 0.0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.show(force=True)

    def advance(self, n: int = 1) -> None:
        self.done += n
        self.ran += n
        self.show()

    def show(self, force: bool = False) -> None:
        now = time.perf_counter()
        final = self.done >= self.total
        if not (force or final or self.tty or now - self._last >= 2.0):
            return
        self._last = now
        elapsed = now - self.t0
        remaining = self.total - self.done
        eta = elapsed / self.ran * remaining if self.ran else (0.0 if remaining == 0 else math.inf)
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        bar = "#" * filled + "." * (width - filled)
        line = (f"reproduce {self.label}: [{bar}] {self.done}/{self.total}"
                f"{f' ({self.resumed} resumed)' if self.resumed else ''} "
                f"elapsed {_fmt_hms(elapsed)} ETA {_fmt_hms(eta)}")
        if self.tty:
            print(f"\r\033[K{line}", end="\n" if final else "", file=self.stream, flush=True)
        else:
            print(line, file=self.stream, flush=True)


@dataclass
class RunStats:
    """What :func:`run_tasks` did."""

    total: int = 0
    resumed: int = 0
    ran: int = 0
    solves: int = 0
    violations: int = 0
    errors: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0

    def add(self, other: "RunStats") -> None:
        self.total += other.total
        self.resumed += other.resumed
        self.ran += other.ran
        self.solves += other.solves
        self.violations += other.violations
        self.errors += other.errors
        self.elapsed_s += other.elapsed_s


def _limit_threads() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def run_tasks(tasks: Sequence[Task], store: Store, jobs: int, label: str) -> RunStats:
    """Run the tasks whose records are missing, ``jobs`` at a time, with a progress bar.

    ``jobs == 1`` runs in this process; otherwise in a ``forkserver`` process pool. A crashed
    simulation is reported (and left without a record, so a rerun retries it); the others go on.
    """
    unique: dict[str, Task] = {}
    for t in tasks:
        unique.setdefault(t.key, t)
    pending = [t for t in unique.values() if store.load(t.key) is None]
    # longest first (centralized, many UAVs) keeps the workers busy to the end
    pending.sort(key=lambda t: (t.spec.get("mode") != "centralized", -(t.spec.get("uavs") or 100)))
    stats = RunStats(total=len(unique), resumed=len(unique) - len(pending))
    t0 = time.perf_counter()
    bar = Progress(label, stats.total, stats.resumed)

    def done(summary: dict[str, Any]) -> None:
        stats.ran += 1
        stats.solves += int(summary["n_solves"])
        stats.violations += int(summary["violations"])
        bar.advance()

    def failed(task: Task, exc: BaseException) -> None:
        msg = f"simulation {task.key} ({task.spec.get('kind')}, seed {task.spec.get('seed')}) crashed: " \
              f"{type(exc).__name__}: {exc}"
        print(f"\natm4d reproduce: ERROR: {msg}", file=sys.stderr, flush=True)
        stats.errors.append(msg)
        bar.advance()

    if jobs <= 1 or len(pending) <= 1:
        for t in pending:
            try:
                done(execute(t.home, t.spec, store.root))
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as exc:  # noqa: BLE001 - reported and counted
                failed(t, exc)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        _limit_threads()
        ctx = multiprocessing.get_context("forkserver")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futures = {pool.submit(execute, t.home, t.spec, str(store.root)): t for t in pending}
            try:
                for fut in as_completed(futures):
                    exc = fut.exception()
                    if exc is None:
                        done(fut.result())
                    else:
                        failed(futures[fut], exc)
            except KeyboardInterrupt:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
    stats.elapsed_s = time.perf_counter() - t0
    return stats


# =============================================================================================
# configuration
# =============================================================================================


@dataclass
class Config:
    """Options of one ``atm4d reproduce`` invocation."""

    out: Path
    sims: int = DEFAULT_SIMS
    seed: int = 0
    time_limit_s: float = DEFAULT_TIME_LIMIT_S
    jobs: int = 1
    uavs: int | None = None
    approaches: tuple[str, ...] = ("DD", "CD", "DB", "CB")
    readings: tuple[str, ...] = DEFAULT_READINGS
    reading_sims: dict = field(default_factory=dict)  # reading -> simulations (``--readings r@N``)
    fig6_readings: dict = field(default_factory=dict)  # reading -> fig6 simulations (``--fig6-readings r@N``)
    mc_runs: int = DEFAULT_MC_RUNS
    formulation: str = "fast"
    sets: dict = field(default_factory=dict)
    docs: Path | None = None

    def overrides(self, extra: Mapping[str, Mapping[str, Any]] | None = None) -> dict:
        base = _merge(self.sets, {"planning": {"time_limit_s": float(self.time_limit_s)}})
        return _merge(base, extra or {})

    def describe(self) -> dict[str, Any]:
        return {"sims": self.sims, "seed": self.seed, "time_limit_s": self.time_limit_s, "jobs": self.jobs,
                "uavs": self.uavs, "approaches": list(self.approaches), "readings": list(self.readings),
                "reading_sims": dict(self.reading_sims), "fig6_readings": dict(self.fig6_readings), "mc_runs": self.mc_runs, "formulation": self.formulation, "sets": self.sets}


def _reading_counts(text: str, flag: str) -> dict[str, int | None]:
    """``"r1,r2@N"`` -> ``{"r1": None, "r2": N}`` in the given order, each reading checked."""
    from atm4d.common.params import Vehicle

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


def config_from_args(args: argparse.Namespace) -> Config:
    """Validate the command-line options (ConfigError on bad input)."""
    from atm4d.scenarios.overrides import parse_overrides
    from atm4d.common.planning.planner import formulation_options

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
    tl = DEFAULT_TIME_LIMIT_S if tl is None else tl
    if not isinstance(tl, (int, float)) or not math.isfinite(tl) or tl <= 0:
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
    formulation = getattr(args, "formulation", None) or "fast"
    formulation_options(formulation)
    sets = parse_overrides(list(getattr(args, "overrides", None) or []))
    docs = getattr(args, "docs", None)
    return Config(out=Path(getattr(args, "out", None) or "runs/reproduce"), sims=sims, seed=seed,
                  time_limit_s=float(tl), jobs=jobs, uavs=uavs, approaches=approaches, readings=readings,
                  reading_sims=reading_sims, fig6_readings=fig6_readings, mc_runs=mc_runs, formulation=formulation, sets=sets,
                  docs=Path(docs) if docs else None)


# =============================================================================================
# task lists
# =============================================================================================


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


# =============================================================================================
# aggregation (pure functions of records) and figures
# =============================================================================================


def _admission_stats(records: Sequence[dict], approach: str) -> dict[str, Any]:
    """Table 2 numbers of one approach from its records (one per simulation)."""
    recs = sorted(records, key=lambda r: r["spec"]["seed"])
    admitted = [int(r["result"]["admitted"]) for r in recs]
    n_req = max((int(r["result"]["n_requests"]) for r in recs), default=0)
    stops = {"none": 0, "infeasible": 0, "time_limit": 0, "error": 0}
    alone_infeasible = 0
    solves = [s for r in recs for s in r["result"]["solves"] if not s.get("alone_check")]
    for r in recs:
        st = r["result"]["stop"]
        if st is None:
            stops["none"] += 1
            continue
        stops[st["kind"]] += 1
        if st.get("alone_status") in ("infeasible",):
            alone_infeasible += 1
    status_counts: dict[str, int] = {}
    for s in solves:
        status_counts[s["status"]] = status_counts.get(s["status"], 0) + 1
    times = [s["solve_time_s"] for s in solves]
    support = list(range(0, n_req + 1))
    lo, hi = bootstrap_ci(admitted)
    return {
        "approach": approach, "label": APPROACHES[approach][2], "n_sims": len(recs),
        "seeds": [r["spec"]["seed"] for r in recs], "admitted": admitted,
        "mean": sum(admitted) / len(admitted) if admitted else None, "ci95": [lo, hi],
        "cdf_support": support, "cdf": empirical_cdf(admitted, support),
        "stops": stops, "stops_alone_infeasible": alone_infeasible,
        "solve_status_counts": status_counts, "n_solves": len(solves),
        "solve_time_s": {"mean": sum(times) / len(times) if times else None, "max": max(times) if times else None,
                         "total": sum(times)},
        "violations": sum(len(r["result"]["validation"]["violations"]) for r in recs),
        "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs),
    }


def _paired(records_a: Mapping[int, dict], records_b: Mapping[int, dict]) -> dict[str, Any]:
    """b - a admitted per common seed; 'comparable' excludes seeds where b stopped on a time limit."""
    seeds = sorted(set(records_a) & set(records_b))
    diffs = [records_b[s]["result"]["admitted"] - records_a[s]["result"]["admitted"] for s in seeds]
    comparable = [s for s in seeds if (records_b[s]["result"]["stop"] or {}).get("kind") != "time_limit"]
    cdiffs = [records_b[s]["result"]["admitted"] - records_a[s]["result"]["admitted"] for s in comparable]
    lo, hi = bootstrap_ci(diffs)
    return {"n": len(seeds), "mean_diff": sum(diffs) / len(diffs) if diffs else None, "ci95": [lo, hi],
            "n_ge": sum(1 for d in diffs if d >= 0), "n_comparable": len(comparable),
            "n_ge_comparable": sum(1 for d in cdiffs if d >= 0),
            "mean_diff_comparable": sum(cdiffs) / len(cdiffs) if cdiffs else None}


def _flying_bands(records: Sequence[dict]) -> dict[str, Any]:
    """Flying times after k admissions (the k admitted UAVs' times), pooled over simulations."""
    from atm4d.common.outputs.plots import band_stats

    by_k: dict[int, list[float]] = {}
    groups: dict[int, list[list[float]]] = {}
    newcomer: dict[int, list[float]] = {}
    for r in records:
        for k, stage in enumerate(r["result"]["stages"], start=1):
            by_k.setdefault(k, []).extend(stage["flying_times_s"])
            groups.setdefault(k, []).append(stage["flying_times_s"])
            newcomer.setdefault(k, []).append(stage["flying_times_s"][-1] if r["spec"]["mode"] == "distributed"
                                              else max(stage["flying_times_s"]))
    x, mean, p20, p80 = band_stats(by_k)
    rows = []
    for i, k in enumerate(x.astype(int).tolist()):
        lo, hi = cluster_bootstrap_ci(groups[k])
        rows.append({"k": k, "n_sims": len(groups[k]), "n_samples": len(by_k[k]), "mean_s": float(mean[i]),
                     "p20_s": float(p20[i]), "p80_s": float(p80[i]), "ci95": [lo, hi],
                     "last_or_max_mean_s": sum(newcomer[k]) / len(newcomer[k])})
    return {"rows": rows}


def code_versions(records: Iterable[dict]) -> dict[str, int]:
    """How many records each code version (git commit at run time) produced."""
    out: dict[str, int] = {}
    for r in records:
        v = str((r.get("env") or {}).get("git") or "unknown")
        out[v] = out.get(v, 0) + 1
    return out


def _by_seed(records: Iterable[dict]) -> dict[int, dict]:
    return {int(r["spec"]["seed"]): r for r in records}


def _records_of(store: Store, tasks: Sequence[Task]) -> list[dict]:
    recs = store.records(tasks)
    return [recs[t.key] for t in tasks if t.key in recs]


def summarize_table2(store: Store, tasks: Sequence[Task]) -> dict[str, Any]:
    """Per-approach Table 2 statistics and the paired comparisons on the same instances."""
    recs = _records_of(store, tasks)
    by_app: dict[str, list[dict]] = {}
    for r in recs:
        code = next(c for c, (m, v, _) in APPROACHES.items() if m == r["spec"]["mode"] and v == r["spec"]["variant"])
        by_app.setdefault(code, []).append(r)
    stats = {a: _admission_stats(rs, a) for a, rs in by_app.items()}
    paired = {}
    for a, b in (("DD", "CD"), ("CD", "CB"), ("DD", "DB")):
        if a in by_app and b in by_app:
            paired[f"{b}-{a}"] = _paired(_by_seed(by_app[a]), _by_seed(by_app[b]))
    return {"approaches": stats, "paired": paired, "n_records": len(recs), "n_tasks": len(tasks),
            "params": recs[0]["spec"]["params"] if recs else None,
            "n_requests": recs[0]["result"]["n_requests"] if recs else None,
            "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs), "code_versions": code_versions(recs)}


def summarize_fig5(store: Store, tasks: Sequence[Task]) -> dict[str, Any]:
    recs = _records_of(store, tasks)
    by_app: dict[str, list[dict]] = {}
    for r in recs:
        code = next(c for c, (m, v, _) in APPROACHES.items() if m == r["spec"]["mode"] and v == r["spec"]["variant"])
        by_app.setdefault(code, []).append(r)
    return {"approaches": {a: {"label": APPROACHES[a][2], "n_sims": len(rs), **_flying_bands(rs)}
                           for a, rs in by_app.items()},
            "n_records": len(recs), "n_tasks": len(tasks),
            "params": recs[0]["spec"]["params"] if recs else None,
            "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs), "code_versions": code_versions(recs)}


def reach_analysis(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Which requests of admission records are out of reach even for a lone UAV at full thrust.

    A request is *beyond reach* when the distance from its start to the nearest point of its
    target cube exceeds :func:`atm4d.common.planning.motion.travel_bound_m` at T: no plan exists whatever the
    other UAVs do (the bound ignores rate limits and stopping, so it never excludes a plan).
    """
    import numpy as np

    from atm4d.common.planning.motion import top_speed_m_s, travel_bound_m

    n_req = n_beyond = fail_alone = fail_alone_beyond = sims_beyond = 0
    top = bound_rest = trip_max = None
    for r in records:
        sc, reqs = _load(r["spec"])
        before = n_beyond
        p = sc.params
        failed_alone = {f["uav"] for f in r["result"]["failures"] if f.get("alone_status") == "infeasible"}
        for req in reqs:
            veh = req.vehicle or p.vehicle
            x0 = np.array(req.start_state)
            gap = np.maximum(np.abs(np.array(req.target_m) - x0[:3]) - 0.5 * p.airspace.target_edge_m, 0.0)
            trip = float(np.linalg.norm(gap))
            bound = travel_bound_m(veh, p.planning.dt_s, p.planning.horizon_steps, float(np.linalg.norm(x0[3:])))
            beyond = trip > bound[-1]
            n_req += 1
            n_beyond += beyond
            if req.uav_id in failed_alone:
                fail_alone += 1
                fail_alone_beyond += beyond
            trip_max = trip if trip_max is None else max(trip_max, trip)
        sims_beyond += n_beyond > before
        if top is None:
            veh = p.vehicle
            rest = travel_bound_m(veh, p.planning.dt_s, p.planning.horizon_steps, 0.0)
            bound_rest = float(rest[-1])
            top = top_speed_m_s(veh, p.planning.dt_s)
    return {"n_requests": n_req, "beyond_reach": n_beyond, "sims_with_beyond_reach": sims_beyond,
            "n_sims": len(records), "failed_alone": fail_alone,
            "failed_alone_beyond_reach": fail_alone_beyond, "top_speed_m_s": top,
            "travel_bound_from_rest_m": bound_rest, "longest_trip_m": trip_max}


def summarize_fig6(store: Store, tasks: Sequence[Task]) -> dict[str, Any]:
    recs = _records_of(store, tasks)
    by_sc: dict[str, list[dict]] = {}
    for r in recs:
        by_sc.setdefault(r["spec"]["scenario"], []).append(r)
    out = {}
    for sc, rs in by_sc.items():
        rs = sorted(rs, key=lambda r: r["spec"]["seed"])
        first = [int(r["result"]["admitted"]) for r in rs]
        total = [int(r["result"]["admitted_total"]) for r in rs]
        n_req = max(int(r["result"]["n_requests"]) for r in rs)
        fails = [f for r in rs for f in r["result"]["failures"]]
        solves = [s for r in rs for s in r["result"]["solves"]]
        all_ft = [r["result"]["stages"][-1]["flying_times_s"] for r in rs if r["result"]["stages"]]
        lo, hi = cluster_bootstrap_ci(all_ft)
        n_ft = sum(len(g) for g in all_ft)
        out[sc] = {
            "edge_m": rs[0]["spec"]["params"]["airspace"]["edge_m"], "n_sims": len(rs), "n_requests": n_req,
            "seeds": [r["spec"]["seed"] for r in rs], "admitted_before_first_failure": first,
            "admitted_total": total, "n_all_admitted": sum(1 for t in total if t == n_req),
            "mean_admitted_total": sum(total) / len(total), "ci95_admitted_total": list(bootstrap_ci(total)),
            "failures": {k: sum(1 for f in fails if f["kind"] == k) for k in ("infeasible", "time_limit", "error")},
            "failures_alone_infeasible": sum(1 for f in fails if f.get("alone_status") == "infeasible"),
            "n_solves": len(solves), "nonoptimal_solves": sum(1 for s in solves if s["status"] == "feasible"),
            "mean_flying_time_s": (sum(sum(g) for g in all_ft) / n_ft) if n_ft else None,
            "ci95_mean_flying_time_s": [lo, hi],
            "violations": sum(len(r["result"]["validation"]["violations"]) for r in rs),
            "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in rs),
            "params": rs[0]["spec"]["params"], "reach": reach_analysis(rs),
            **_flying_bands(rs),
        }
    return {"scenarios": out, "n_records": len(recs), "n_tasks": len(tasks),
            "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs), "code_versions": code_versions(recs)}


def _pair_min_distances(plans: Sequence[Any], params: Any) -> dict[tuple[str, str], float]:
    """Table 1: minimum distance between the expected positions of each pair (steps in scope)."""
    import numpy as np

    from atm4d.common.validator import pair_last_step

    plans = sorted(plans, key=lambda p: p.uav_id)
    out = {}
    for i in range(len(plans)):
        for j in range(i + 1, len(plans)):
            last = pair_last_step(plans[i], plans[j], params)
            d = np.linalg.norm(plans[i].positions_m[: last + 1] - plans[j].positions_m[: last + 1], axis=1)
            out[(plans[i].uav_id, plans[j].uav_id)] = float(d.min())
    return out


def _run_of(rec: dict) -> Any:
    from atm4d.common.outputs.planfile import run_from_dict

    return run_from_dict(rec["result"]["plans"])


def summarize_toy(store: Store, roles: Mapping[str, Any], mc_task: Task | None) -> dict[str, Any]:
    """Toy aggregates (per k), savings, lone times, Table 1 and the Monte Carlo summary."""

    def res(task: Task | None) -> dict | None:
        rec = store.load(task.key) if task is not None else None
        return rec["result"] if rec else None

    lone = res(roles["lone"])
    cases = []
    kmax = max(roles["dist"]) if roles["dist"] else 0
    for k in range(1, kmax + 1):
        d, r, c = res(roles["dist"].get(k)), res(roles["rand"].get(k)), res(roles["cent"].get(k))
        row: dict[str, Any] = {"k": k}
        for name, x in (("dist", d), ("rand", r), ("cent", c)):
            if x is None:
                continue
            row[name] = {"status": x["status"], "order": x["order"], "arrival_steps": x["arrival_steps"],
                         "aggregate_s": x["aggregate_flying_time_s"],
                         "aggregate_paper_convention_s": x["aggregate_paper_convention_s"], "gap": x.get("gap"),
                         "solve_time_s": sum(s["solve_time_s"] for s in x["solves"] if not s.get("hint")),
                         "violations": len(x["validation"]["violations"])}
        if k == 1 and d is not None:
            row["cent"] = dict(row["dist"], note="one UAV: the centralized problem is the distributed one")
        for name in ("dist", "rand"):
            if name in row and "cent" in row and row[name]["aggregate_s"] is not None \
                    and row["cent"]["aggregate_s"] is not None:
                row[f"saving_{name}_s"] = row[name]["aggregate_s"] - row["cent"]["aggregate_s"]
        if k in PAPER["toy_savings_s"]:
            row["paper_saving_s"] = PAPER["toy_savings_s"][k]
        cases.append(row)
    out: dict[str, Any] = {"cases": cases, "lone": lone, "kmax": kmax}
    # Table 1 from the largest centralized plan available (the paper: 4 UAVs)
    for k in sorted(roles["cent"], reverse=True):
        rec = store.load(roles["cent"][k].key)
        if rec and rec["result"]["aggregate_flying_time_s"] is not None:
            run = _run_of(rec)
            plans = [o.plan for o in run.outcomes if o.admitted]
            table = _pair_min_distances(plans, run.params)
            out["table1"] = {"k": k, "pairs": [{"pair": list(p), "min_m": v,
                                                "paper_m": PAPER["table1_m"].get(p) if k == 4 else None}
                                               for p, v in table.items()]}
            break
    if mc_task is not None:
        mc = res(mc_task)
        if mc is not None:
            out["montecarlo"] = mc
            out["montecarlo_key"] = mc_task.key
            out["montecarlo_k"] = mc_task.spec["source"].get("uavs")
    recs = list(store.records(_toy_task_list(roles) + ([mc_task] if mc_task is not None else [])).values())
    total = sum(float(r["wall_time_s"]) for r in recs)
    out["code_versions"] = code_versions(recs)
    out["sim_wall_time_s"] = total
    out["n_tasks"] = len(_toy_task_list(roles)) + (1 if mc_task is not None else 0)
    first = store.load(roles["lone"].key)
    out["params"] = first["spec"]["params"] if first else None
    return out


def _fig(figsize: tuple[float, float] = (6.4, 4.0)) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=150)
    FigureCanvasAgg(fig)
    return fig


def figures_toy(store: Store, roles: Mapping[str, Any], mc_task: Task | None, fig_dir: Path) -> list[str]:
    """Fig. 3-style trajectory plots per case and the Fig. 4 PDF; returns the file names."""
    import numpy as np

    from atm4d.common.outputs.plots import plot_min_distance_pdf, plot_trajectories_3d

    names = []
    for role, title in (("dist", "Distributed Dodecahedron (order uav1..uavk)"),
                        ("rand", "Distributed Dodecahedron (random order)"), ("cent", "Centralized Dodecahedron")):
        for k, task in sorted(roles[role].items()):
            if k < 2:
                continue
            rec = store.load(task.key)
            if rec is None:
                continue
            run = _run_of(rec)
            plans = sorted((o.plan for o in run.outcomes if o.admitted), key=lambda p: p.uav_id)
            if not plans:
                continue
            r = rec["result"]
            agg = r["aggregate_flying_time_s"]
            sub = f"{k} UAVs, aggregate {agg:g} s" if agg is not None else f"{k} UAVs, {r['status']}"
            if role == "rand":
                sub += f", order {'-'.join(u[3:] for u in r['order'])}"
            name = f"toy_{role}_k{k}.png"
            plot_trajectories_3d(plans, run.params.airspace.edge_m, fig_dir / name, f"{title}\n{sub}",
                                 target_edge_m=run.params.airspace.target_edge_m,
                                 labels=[f"UAV {p.uav_id[3:]}" for p in plans])
            names.append(name)
    if mc_task is not None:
        rec = store.load(mc_task.key)
        npz = store.root / mc_task.home / f"{mc_task.key}.npz"
        if rec is not None and npz.is_file():
            data = np.load(npz)
            mc = rec["result"]
            samples = {f"{a[3:]}-{b[3:]}": data["min_distance_m"][:, k].astype(float)
                       for k, (a, b) in enumerate(data["pair_ids"].tolist())}
            dmin = min(p["d_min_m"] for p in mc["pairs"])
            plot_min_distance_pdf(np.concatenate(list(samples.values())), dmin, fig_dir / "toy_mc_pdf.png",
                                  title=f"Monte Carlo, {mc['runs']} runs, all pairs pooled")
            plot_min_distance_pdf(samples, dmin, fig_dir / "toy_mc_pdf_pairs.png",
                                  title=f"Monte Carlo, {mc['runs']} runs, per pair")
            names += ["toy_mc_pdf.png", "toy_mc_pdf_pairs.png"]
    return names


def figures_table2(summary: Mapping[str, Any], fig_dir: Path) -> list[str]:
    from atm4d.common.outputs.plots import plot_cdf

    series = {s["label"]: s["admitted"] for s in summary["approaches"].values() if s["admitted"]}
    if not series:
        return []
    plot_cdf(series, fig_dir / "table2_cdf.png", "number of UAVs admitted before the first failure",
             title="Table 2: empirical CDF of admitted UAVs")
    return ["table2_cdf.png"]


def _band_figure(groups: Mapping[str, Mapping[str, Any]], path: Path, title: str) -> bool:
    import numpy as np

    from atm4d.common.outputs.plots import plot_band

    xs, bands = {}, {}
    for label, g in groups.items():
        rows = g["rows"]
        if not rows:
            continue
        xs[label] = np.array([r["k"] for r in rows], dtype=float)
        bands[label] = (np.array([r["mean_s"] for r in rows]), np.array([r["p20_s"] for r in rows]),
                        np.array([r["p80_s"] for r in rows]))
    if not bands:
        return False
    plot_band(xs, bands, path, "number of UAVs in the airspace", "flying time [s]", title=title)
    return True


def figures_fig5(summary: Mapping[str, Any], fig_dir: Path) -> list[str]:
    groups = {s["label"]: s for s in summary["approaches"].values()}
    ok = _band_figure(groups, fig_dir / "fig5_flying_time.png", "Fig. 5: flying time vs UAVs in the airspace")
    return ["fig5_flying_time.png"] if ok else []


def figures_fig6(summary: Mapping[str, Any], fig_dir: Path) -> list[str]:
    groups = {f"l = {s['edge_m']:g} m": s for s in summary["scenarios"].values()}
    ok = _band_figure(groups, fig_dir / "fig6_flying_time.png",
                      "Fig. 6: Distributed Dodecahedron, larger airspaces")
    return ["fig6_flying_time.png"] if ok else []


# =============================================================================================
# sensitivity scoring
# =============================================================================================


def toy_total_match(cases: Sequence[Mapping[str, Any]]) -> dict[str, Any] | None:
    """The 4-UAV total closest to the paper's 62 s over the four interpretations."""
    row = next((c for c in cases if c["k"] == 4), None)
    if row is None:
        return None
    cands = []
    for who in ("cent", "dist"):
        x = row.get(who)
        if x is None or x["aggregate_s"] is None:
            continue
        cands.append((abs(x["aggregate_s"] - PAPER["toy_total_4_s"]), who, "arrival_step*dt", x["aggregate_s"]))
        cands.append((abs(x["aggregate_paper_convention_s"] - PAPER["toy_total_4_s"]), who,
                      "(arrival_step-1)*dt", x["aggregate_paper_convention_s"]))
    if not cands:
        return None
    err, who, conv, val = min(cands)
    return {"approach": who, "convention": conv, "value_s": val, "abs_error_s": err}


def reading_score(t2: Mapping[str, Any] | None, toy: Mapping[str, Any] | None) -> dict[str, Any]:
    """Relative errors against the paper's numbers and their mean (lower = closer).

    Metrics: mean admitted of DD and CD (relative to 5.91 and 7.79), the 4-UAV toy total closest
    to 62 s (relative), and the toy savings at k = 2, 3, 4 (absolute error / paper saving).
    A metric without data (e.g. a time-limited case) is left out and listed in ``missing``.
    """
    errs: dict[str, float] = {}
    missing = []
    for a in ("DD", "CD"):
        s = (t2 or {}).get("approaches", {}).get(a)
        if s and s["mean"] is not None:
            errs[f"{a}_mean"] = abs(s["mean"] - PAPER["table2_mean"][a]) / PAPER["table2_mean"][a]
        else:
            missing.append(f"{a}_mean")
    cases = (toy or {}).get("cases", [])
    m = toy_total_match(cases)
    if m:
        errs["toy_total_4"] = m["abs_error_s"] / PAPER["toy_total_4_s"]
    else:
        missing.append("toy_total_4")
    for k, paper in PAPER["toy_savings_s"].items():
        row = next((c for c in cases if c["k"] == k), None)
        if row and row.get("saving_dist_s") is not None:
            errs[f"toy_saving_{k}"] = abs(row["saving_dist_s"] - paper) / paper
        else:
            missing.append(f"toy_saving_{k}")
    score = sum(errs.values()) / len(errs) if errs else None
    return {"errors": errs, "missing": missing, "score": score, "toy_total_match": m}


def figures_sensitivity(summary: Mapping[str, Any], fig_dir: Path) -> list[str]:
    import numpy as np

    rows = summary["readings"]
    names = [r["reading"] for r in rows]
    if not names:
        return []
    fig = _fig((max(6.4, 0.7 * len(names) + 2), 4.2))
    ax = fig.add_subplot()
    x = np.arange(len(names))
    for off, a, color in ((-0.12, "DD", "tab:blue"), (0.12, "CD", "tab:orange")):
        m, lo, hi = [], [], []
        for r in rows:
            s = (r.get("table2") or {}).get("approaches", {}).get(a)
            if s and s["mean"] is not None:
                m.append(s["mean"])
                lo.append(s["mean"] - s["ci95"][0])
                hi.append(s["ci95"][1] - s["mean"])
            else:
                m.append(np.nan)
                lo.append(0.0)
                hi.append(0.0)
        ax.errorbar(x + off, m, yerr=[lo, hi], fmt="o", color=color, capsize=3, label=f"{APPROACHES[a][2]} (95% CI)")
        ax.axhline(PAPER["table2_mean"][a], color=color, linestyle="--", linewidth=1,
                   label=f"paper {APPROACHES[a][2]}: {PAPER['table2_mean'][a]}")
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=35, ha="right", fontsize="small")
    ax.set_ylabel("mean admitted UAVs (Table 2)")
    ax.set_title("Sensitivity of Table 2 to the readings of the set-up")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="x-small")
    fig_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(fig_dir / "sensitivity_table2.png", dpi=150, bbox_inches="tight")
    return ["sensitivity_table2.png"]


# =============================================================================================
# experiments
# =============================================================================================


def _summary_path(cfg: Config, exp: str) -> Path:
    return cfg.out / exp / "summary.json"


def _finish(cfg: Config, exp: str, summary: dict[str, Any], stats: RunStats, figures: list[str]) -> dict:
    summary = dict(summary)
    summary.update({
        "experiment": exp, "schema": SCHEMA, "config": cfg.describe(),
        "run": {"total": stats.total, "resumed": stats.resumed, "ran": stats.ran, "solves": stats.solves,
                "violations": stats.violations, "errors": stats.errors, "elapsed_s": stats.elapsed_s,
                "jobs": cfg.jobs},
        "figures": figures, "written_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "env": env_info(),
    })
    _write_json(_summary_path(cfg, exp), summary)
    return summary


def exp_table2(cfg: Config) -> tuple[dict, RunStats]:
    store = Store(cfg.out)
    tasks = admission_tasks("table2", TABLE2_SCENARIO, cfg, cfg.approaches, uavs=cfg.uavs)
    stats = run_tasks(tasks, store, cfg.jobs, "table2")
    summary = summarize_table2(store, tasks)
    d = cfg.out / "table2"
    rows = []
    for a, s in summary["approaches"].items():
        for seed, n in zip(s["seeds"], s["admitted"]):
            rows.append([a, s["label"], seed, n])
    _write_csv(d / "table2_admitted.csv", ["approach", "label", "seed", "admitted"], rows)
    support = max((len(s["cdf_support"]) for s in summary["approaches"].values()), default=0)
    _write_csv(d / "table2_cdf.csv", ["approach", "label", *[f"P(N<={n})" for n in range(support)], "mean",
                                      "ci95_lo", "ci95_hi"],
               [[a, s["label"], *[round(c, 4) for c in s["cdf"]], s["mean"], *s["ci95"]]
                for a, s in summary["approaches"].items()])
    figs = figures_table2(summary, d / "figures")
    return _finish(cfg, "table2", summary, stats, figs), stats


def exp_fig5(cfg: Config) -> tuple[dict, RunStats]:
    store = Store(cfg.out)
    tasks = admission_tasks("table2", TABLE2_SCENARIO, cfg, cfg.approaches, uavs=cfg.uavs)
    stats = run_tasks(tasks, store, cfg.jobs, "fig5 (table2 simulations)")
    summary = summarize_fig5(store, tasks)
    d = cfg.out / "fig5"
    _write_csv(d / "fig5_bands.csv", ["approach", "k", "n_sims", "n_samples", "mean_s", "p20_s", "p80_s",
                                      "ci95_lo", "ci95_hi"],
               [[a, r["k"], r["n_sims"], r["n_samples"], r["mean_s"], r["p20_s"], r["p80_s"], *r["ci95"]]
                for a, s in summary["approaches"].items() for r in s["rows"]])
    figs = figures_fig5(summary, d / "figures")
    return _finish(cfg, "fig5", summary, stats, figs), stats


def exp_fig6(cfg: Config) -> tuple[dict, RunStats]:
    store = Store(cfg.out)
    tasks = []
    for sc in FIG6_SCENARIOS:
        tasks += admission_tasks("fig6", sc, cfg, ("DD",), stop="continue", uavs=cfg.uavs)
    stats = run_tasks(tasks, store, cfg.jobs, "fig6")
    summary = summarize_fig6(store, tasks)
    d = cfg.out / "fig6"
    _write_csv(d / "fig6_admitted.csv", ["scenario", "seed", "admitted_before_first_failure", "admitted_total"],
               [[sc, seed, a, t] for sc, s in summary["scenarios"].items()
                for seed, a, t in zip(s["seeds"], s["admitted_before_first_failure"], s["admitted_total"])])
    _write_csv(d / "fig6_bands.csv", ["scenario", "k", "n_sims", "n_samples", "mean_s", "p20_s", "p80_s"],
               [[sc, r["k"], r["n_sims"], r["n_samples"], r["mean_s"], r["p20_s"], r["p80_s"]]
                for sc, s in summary["scenarios"].items() for r in s["rows"]])
    figs = figures_fig6(summary, d / "figures")
    return _finish(cfg, "fig6", summary, stats, figs), stats


def _mc_task(home: str, cfg: Config, roles: Mapping[str, Any], store: Store) -> Task | None:
    # the largest toy case with a centralized plan (the paper's Fig. 4 uses all 4 UAVs; under
    # some readings only fewer fit)
    for k in sorted(roles["cent"], reverse=True):
        if k < 2:
            break
        src = roles["cent"][k]
        rec = store.load(src.key)
        if rec is not None and rec["result"]["aggregate_flying_time_s"] is not None:
            return Task(home, {"kind": "montecarlo", "source": src.spec, "runs": cfg.mc_runs, "seed": cfg.seed})
    return None


def exp_toy(cfg: Config) -> tuple[dict, RunStats]:
    store = Store(cfg.out)
    roles = toy_tasks("toy", cfg)
    # the lone flying time under the large-Delta-u reading explains the 62 s total (cheap)
    from atm4d.common.params import Vehicle

    du_lone = toy_tasks("toy", cfg, parse_reading("du_large", Vehicle()))["lone"]
    stats = run_tasks(_toy_task_list(roles) + [du_lone], store, cfg.jobs, "toy")
    mc = _mc_task("toy", cfg, roles, store)
    if mc is not None:
        stats.add(run_tasks([mc], store, 1, "toy Monte Carlo"))
    summary = summarize_toy(store, roles, mc)
    rec = store.load(du_lone.key)
    summary["lone_du_large"] = rec["result"] if rec else None
    d = cfg.out / "toy"
    rows = []
    for c in summary["cases"]:
        for who in ("dist", "rand", "cent"):
            x = c.get(who)
            if x:
                rows.append([c["k"], who, x["status"], "-".join(x["order"]), x["aggregate_s"],
                             x["aggregate_paper_convention_s"], json.dumps(x["arrival_steps"], sort_keys=True)])
    _write_csv(d / "toy_aggregates.csv", ["k", "approach", "status", "order", "aggregate_s",
                                          "aggregate_paper_convention_s", "arrival_steps"], rows)
    if "table1" in summary:
        _write_csv(d / "toy_table1.csv", ["pair", "min_expected_distance_m", "paper_m"],
                   [["-".join(p["pair"]), p["min_m"], p["paper_m"]] for p in summary["table1"]["pairs"]])
    figs = figures_toy(store, roles, mc, d / "figures")
    return _finish(cfg, "toy", summary, stats, figs), stats


def exp_sensitivity(cfg: Config) -> tuple[dict, RunStats]:
    from atm4d.common.params import Vehicle

    # --approaches DD (or CD) runs only that half, e.g. the cheap distributed runs first
    approaches = tuple(a for a in SENSITIVITY_APPROACHES if a in cfg.approaches)
    if not approaches:
        raise ConfigError(f"sensitivity runs {' and '.join(SENSITIVITY_APPROACHES)}; --approaches selects none of them")

    store = Store(cfg.out)
    base_vehicle = Vehicle()
    plan = []
    all_tasks: list[Task] = []
    for reading in cfg.readings:
        extra = parse_reading(reading, base_vehicle)
        rcfg = dataclasses.replace(cfg, sims=cfg.reading_sims.get(reading, cfg.sims))
        t2 = admission_tasks("sensitivity", TABLE2_SCENARIO, rcfg, approaches, extra=extra, uavs=cfg.uavs)
        roles = toy_tasks("sensitivity", cfg, extra, random_order=False)
        plan.append((reading, extra, t2, roles))
        all_tasks += t2 + _toy_task_list(roles)
    f6_plan = []
    for reading, n in cfg.fig6_readings.items():
        extra = parse_reading(reading, base_vehicle)
        fcfg = dataclasses.replace(cfg, sims=n)
        f6 = [t for sc in FIG6_SCENARIOS
              for t in admission_tasks("sensitivity", sc, fcfg, ("DD",), extra=extra, stop="continue", uavs=cfg.uavs)]
        f6_plan.append((reading, extra, f6))
        all_tasks += f6
    stats = run_tasks(all_tasks, store, cfg.jobs, "sensitivity")
    rows = []
    for reading, extra, t2, roles in plan:
        s2 = summarize_table2(store, t2)
        st = summarize_toy(store, roles, None)
        lone = st.get("lone") or {}
        rows.append({"reading": reading, "overrides": extra, "table2": s2, "toy": st,
                     "lone_arrival_steps": lone.get("arrival_steps"), "score": reading_score(s2, st)})
    ranked = sorted((r for r in rows if r["score"]["score"] is not None), key=lambda r: r["score"]["score"])
    recs = list(store.records(all_tasks).values())
    fig6_rows = [{"reading": reading, "overrides": extra, "scenarios": summarize_fig6(store, f6)["scenarios"]}
                 for reading, extra, f6 in f6_plan]
    summary = {"readings": rows, "fig6_readings": fig6_rows, "ranking": [r["reading"] for r in ranked],
               "sim_wall_time_s": sum(float(r["wall_time_s"]) for r in recs), "code_versions": code_versions(recs),
               "n_tasks": len({t.key for t in all_tasks})}
    d = cfg.out / "sensitivity"
    hdr = ["reading", "score", "DD_mean", "CD_mean", "DD_time_limit_stops", "CD_time_limit_stops",
           "toy_saving_2", "toy_saving_3", "toy_saving_4", "toy_total_4_best", "lone_uav1_steps"]
    out_rows = []
    for r in rows:
        a = r["table2"]["approaches"]
        cases = {c["k"]: c for c in r["toy"]["cases"]}
        m = r["score"]["toy_total_match"]
        out_rows.append([r["reading"], r["score"]["score"], (a.get("DD") or {}).get("mean"),
                         (a.get("CD") or {}).get("mean"), (a.get("DD") or {}).get("stops", {}).get("time_limit"),
                         (a.get("CD") or {}).get("stops", {}).get("time_limit"),
                         *[cases.get(k, {}).get("saving_dist_s") for k in (2, 3, 4)],
                         m["value_s"] if m else None, (r["lone_arrival_steps"] or {}).get("uav1")])
    _write_csv(d / "sensitivity.csv", hdr, out_rows)
    figs = figures_sensitivity(summary, d / "figures")
    return _finish(cfg, "sensitivity", summary, stats, figs), stats


# =============================================================================================
# report
# =============================================================================================

REPORT_EXPERIMENTS = ("toy", "table2", "fig5", "fig6", "sensitivity")


def _verdict(paper: float, measured: float | None, ci: Sequence[float] | None = None) -> str:
    if measured is None:
        return "no data"
    if ci is not None and all(c is not None and math.isfinite(c) for c in ci):
        if ci[0] <= paper <= ci[1]:
            return "within 95% CI"
        return f"**deviation** ({measured - paper:+.2f})"
    return "match" if abs(measured - paper) < 1e-9 else f"**deviation** ({measured - paper:+.2f})"


def _param_lines(params: Mapping[str, Any] | None) -> list[str]:
    if not params:
        return ["(no data)"]
    a, v, s, p = params["airspace"], params["vehicle"], params["safety"], params["planning"]
    return [
        f"l = {a['edge_m']:g} m, target cube {a['target_edge_m']:g} m, dt = {p['dt_s']:g} s, T = {p['horizon_steps']}, "
        f"m = {v['mass_kg']:g} kg, eta = {v['air_resistance']:g}, u_max = {v['u_max_n']:g} N, "
        f"Delta-u = {v['du_max_n']:g} N, v_max = {v['v_max_m_s']:g} m/s, "
        f"Sigma_alpha = {v['sigma_alpha_m_s2']} read as **{v['noise_reading']}**, "
        f"1-eps = {s['confidence']}, s = {s['separation_m']:g} m, separation scope **{s['scope']}**, "
        f"first control {p['first_control']}, arrival rule {p['arrival']}, "
        f"time limit {p['time_limit_s']:g} s per solve"
    ]


def _md_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        out.append("| " + " | ".join("" if c is None else str(c) for c in r) + " |")
    return out


def _ci_text(ci: Sequence[float] | None) -> str:
    if not ci or any(c is None or not math.isfinite(c) for c in ci):
        return "n/a"
    return f"[{ci[0]:.2f}, {ci[1]:.2f}]"


def _load_summaries(out: Path) -> dict[str, dict]:
    res = {}
    for exp in REPORT_EXPERIMENTS:
        p = out / exp / "summary.json"
        if p.is_file():
            try:
                res[exp] = json.loads(p.read_text(encoding="utf-8"))
            except ValueError:
                continue
    return res


def _copy_figures(out: Path, exp: str, summary: Mapping[str, Any], docs: Path) -> dict[str, str]:
    """Copy an experiment's PNGs to docs/figures/repro_<exp>_<name>; returns name -> relative link."""
    links = {}
    dst_dir = docs / "figures"
    for name in summary.get("figures", []):
        src = out / exp / "figures" / name
        if not src.is_file():
            continue
        dst_dir.mkdir(parents=True, exist_ok=True)
        dst = dst_dir / f"repro_{exp}_{name}"
        shutil.copyfile(src, dst)
        links[name] = f"figures/{dst.name}"
    return links


def _config_line(s: Mapping[str, Any]) -> str:
    c = s.get("config", {})
    run = s.get("run", {})
    if s.get("experiment") == "toy":
        what = (f"Deterministic solves (one per case), Monte Carlo {c.get('mc_runs')} runs with seed {c.get('seed')}, "
                f"random planning order drawn with seed {c.get('seed')}")
    else:
        what = f"Simulations: {c.get('sims')} (seeds {c.get('seed')}..{c.get('seed', 0) + (c.get('sims') or 1) - 1})"
        if c.get("reading_sims"):
            what += " except " + ", ".join(f"`{r}` {n}" for r, n in sorted(c["reading_sims"].items()))
    uavs = f", only the first {c['uavs']} UAVs of each instance" if c.get("uavs") else ""
    return (f"{what}, time limit {c.get('time_limit_s'):g} s per solve, formulation `{c.get('formulation')}`{uavs}, "
            f"extra settings {c.get('sets') or 'none'}; the last invocation ran {run.get('ran')} simulations "
            f"({run.get('resumed')} resumed) with {run.get('jobs')} jobs in {_fmt_hms(run.get('elapsed_s', math.nan))}.")


def build_report(out: Path, docs: Path) -> str:
    """The markdown of docs/reproduction.md, from the summaries in ``out`` (figures copied to docs)."""
    S = _load_summaries(out)
    L: list[str] = []
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    env = next((s.get("env") for s in S.values() if s.get("env")), {}) or {}
    L += [
        "# Reproduction of Section 6 of Vitale et al. (JIRS 2022)",
        "",
        f"*Generated by `atm4d reproduce report --out {out}` on {now} from the data in `{out}`; "
        "do not edit by hand -- rerun the command instead.*",
        "",
        f"Solver: SCIP {env.get('scip', '?')} via PySCIPOpt {env.get('pyscipopt', '?')}, one thread per solve "
        f"(paper: {PAPER['solver']}). Machine: {env.get('cpus', '?')} CPUs, Python {env.get('python', '?')}, "
        f"code {env.get('git') or '?'}.",
        "",
        "Flying time of a UAV = `arrival_step * dt`, where `arrival_step` is the first step from which its "
        "mean position stays in its target cube. The paper's objective `sum_{t=1..T} b_t` counts one step "
        "less (`arrival_step - 1`); where the convention matters both are given.",
        "",
        "Experiments present: " + (", ".join(f"`{e}`" for e in S) if S else "none") + ".",
        "",
    ]
    versions: dict[str, int] = {}
    for s in S.values():
        for v, n in (s.get("code_versions") or {}).items():
            versions[v] = versions.get(v, 0) + n
    if versions:
        L += ["Records by code version (git commit when each simulation ran): "
              + ", ".join(f"`{v}` {n}" for v, n in sorted(versions.items())) + "."
              + (" **The records come from more than one code version**; results of a changed planner are not "
                 "re-run automatically (the key holds the parameters, not the code): use a fresh `--out` to redo "
                 "everything." if len(versions) > 1 else ""), ""]
    L += _report_summary_table(S)
    for exp, fn in (("toy", _report_toy), ("table2", _report_table2), ("fig5", _report_fig5),
                    ("fig6", _report_fig6), ("sensitivity", _report_sensitivity)):
        if exp in S:
            links = _copy_figures(out, exp, S[exp], docs)
            L += fn(S[exp], links, S)
        else:
            L += [f"## {_TITLES[exp]}", "", f"Not run yet (`atm4d reproduce {exp} --out {out}`).", ""]
    L += _report_deviations(S)
    L += _report_walltime(S)
    L += ["## How to reproduce", "", "```",
          *[_command_line(e, S.get(e), out) for e in REPORT_EXPERIMENTS],
          f"atm4d reproduce report --out {out}", "```", "",
          "Every simulation's record (`<key>.json`: spec, result, plans in `atm4d.plans/1` form, solver "
          "statistics, wall time) lies under the experiment's directory; reruns skip finished keys.", ""]
    return "\n".join(L)


def _command_line(exp: str, s: Mapping[str, Any] | None, out: Path) -> str:
    """The command that reproduces ``exp`` with the configuration its summary records."""
    c = (s or {}).get("config", {})
    parts = [f"atm4d reproduce {exp} --out {out} --jobs 2"]
    if exp != "toy" and c.get("sims"):
        parts.append(f"--sims {c['sims']}")
    if c.get("time_limit_s") is not None:
        parts.append(f"--time-limit {c['time_limit_s']:g}")
    if c.get("uavs"):
        parts.append(f"--uavs {c['uavs']}")
    if exp in ("table2", "fig5", "sensitivity") and c.get("approaches") and list(c["approaches"]) != ["DD", "CD", "DB", "CB"]:
        parts.append("--approaches " + ",".join(c["approaches"]))
    if exp == "sensitivity" and c.get("readings"):
        n = c.get("reading_sims") or {}
        parts.append("--readings " + ",".join(f"{r}@{n[r]}" if r in n else r for r in c["readings"]))
        if c.get("fig6_readings"):
            parts.append("--fig6-readings " + ",".join(f"{r}@{k}" for r, k in c["fig6_readings"].items()))
    if exp == "toy" and c.get("mc_runs"):
        parts.append(f"--mc-runs {c['mc_runs']}")
    if c.get("formulation") and c["formulation"] != "fast":
        parts.append(f"--formulation {c['formulation']}")
    for sec, fields in sorted((c.get("sets") or {}).items()):
        for k, v in sorted(fields.items()):
            parts.append(f"--set {sec}.{k}={v}")
    return " ".join(parts)


_TITLES = {"toy": "Toy example (Section 6.2, Fig. 3-4, Table 1)", "table2": "Table 2: admitted UAVs (Section 6.3)",
           "fig5": "Fig. 5: flying time vs number of UAVs", "fig6": "Fig. 6: larger airspaces",
           "sensitivity": "Sensitivity to the readings of the set-up"}


def _report_summary_table(S: Mapping[str, Any]) -> list[str]:
    rows = []
    toy = S.get("toy")
    if toy:
        for c in toy["cases"]:
            if c["k"] in PAPER["toy_savings_s"]:
                sv = c.get("saving_dist_s")
                rows.append([f"toy: centralized saving, {c['k']} UAVs (order uav1..)", f"{PAPER['toy_savings_s'][c['k']]:g} s",
                             _num(sv, "g") + " s" if sv is not None else _toy_missing(c), "-", "1 run",
                             _verdict(PAPER["toy_savings_s"][c["k"]], sv)])
        m = toy_total_match(toy["cases"])
        rows.append(["toy: 4-UAV aggregate flying time", "62 s",
                     f"{m['value_s']:g} s ({m['approach']}, {m['convention']})" if m else "no 4-UAV total",
                     "-", "1 run", _verdict(62.0, m["value_s"] if m else None)])
        if "table1" in toy and toy["table1"]["k"] == 4:
            vals = [p["min_m"] for p in toy["table1"]["pairs"]]
            rows.append(["toy Table 1: min expected pair distance range", "13.1-18.65 m",
                         f"{min(vals):.2f}-{max(vals):.2f} m", "-", "1 plan", "see Table 1"])
        mc = toy.get("montecarlo")
        if mc:
            rows.append(["toy Monte Carlo: min distance over all runs", f"{PAPER['mc_min_m']} m",
                         f"{mc['overall_min_distance_m']:.2f} m", "-", f"{mc['runs']} runs",
                         "above d_min" if mc["overall_min_distance_m"] >= min(p["d_min_m"] for p in mc["pairs"])
                         else "**below d_min**"])
            rows.append(["toy Monte Carlo: collisions", "0", str(mc["total_collisions"]), "-", f"{mc['runs']} runs",
                         _verdict(0.0, float(mc["total_collisions"]))])
            rows.append(["toy Monte Carlo: PDF peaks", "~14 and ~18 m",
                         ", ".join(f"{p:.1f}" for p in mc["pdf_peaks_m"]) + " m", "-", f"{mc['runs']} runs", "see Fig. 4"])
    t2 = S.get("table2")
    if t2:
        for a in ("CD", "DD"):
            s = t2["approaches"].get(a)
            if s:
                rows.append([f"Table 2: mean admitted, {s['label']}", f"{PAPER['table2_mean'][a]}",
                             f"{s['mean']:.2f}", _ci_text(s["ci95"]), f"{s['n_sims']} sims",
                             _verdict(PAPER["table2_mean"][a], s["mean"], s["ci95"])])
        cb, cd = t2["approaches"].get("CB"), t2["approaches"].get("CD")
        if cb and cd:
            p = t2["paired"].get("CB-CD")
            rows.append(["Table 2: Centralized Bound vs Centralized Dodecahedron", "close",
                         f"{cb['mean']:.2f} vs {cd['mean']:.2f} (diff {p['mean_diff']:+.2f})" if p else f"{cb['mean']:.2f}",
                         _ci_text(p["ci95"]) if p else "n/a", f"{cb['n_sims']} sims", "see Table 2"])
    f6 = S.get("fig6")
    if f6:
        for sc, s in f6["scenarios"].items():
            rows.append([f"Fig. 6 (l = {s['edge_m']:g} m): simulations with all {s['n_requests']} admitted",
                         f"{PAPER['fig6_sims']}/{PAPER['fig6_sims']} (25 UAVs)", f"{s['n_all_admitted']}/{s['n_sims']}",
                         "-", f"{s['n_sims']} sims",
                         "match" if s["n_all_admitted"] == s["n_sims"] and s["n_requests"] == 25 else
                         ("**deviation**" if s["n_requests"] == 25 else "reduced run")])
    n_viol = sum(_violations_of(s) for s in S.values())
    if S:
        rows.append(["independent validator: violations in admitted plans", "0 (no collision)", str(n_viol), "-",
                     "all records", "match" if n_viol == 0 else "**FAILED**"])
    if not rows:
        return []
    return ["## Summary: measured beside the paper", "",
            *_md_table(["quantity", "paper", "measured", "95% CI", "n", "verdict"], rows), ""]


def _violations_of(s: Mapping[str, Any]) -> int:
    """Validator violations recorded in an experiment's summary (every kind of summary)."""
    if s.get("experiment") == "toy":
        n = sum(c[w]["violations"] for c in s.get("cases", []) for w in ("dist", "rand", "cent") if w in c)
        return n
    if s.get("experiment") == "table2":
        return sum(a["violations"] for a in s["approaches"].values())
    if s.get("experiment") == "fig6":
        return sum(x["violations"] for x in s["scenarios"].values())
    if s.get("experiment") == "sensitivity":
        return sum(_violations_of({**r["table2"], "experiment": "table2"}) + _violations_of({**r["toy"], "experiment": "toy"})
                   for r in s["readings"])
    return 0


def _toy_missing(c: Mapping[str, Any]) -> str:
    parts = []
    for who in ("dist", "cent"):
        x = c.get(who)
        if x is None:
            parts.append(f"{who}: not run")
        elif x["aggregate_s"] is None:
            parts.append(f"{who}: {x['status']}")
    return "no value (" + ", ".join(parts) + ")"


def _report_toy(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    L = [f"## {_TITLES['toy']}", "", _config_line(s), "", "Set-up: " + _param_lines(s.get("params"))[0], ""]
    lone = (s.get("lone") or {}).get("arrival_steps") or {}
    lone_du = ((s.get("lone_du_large") or {}).get("arrival_steps")) or {}
    if lone:
        L += ["Each UAV alone (its minimum flying time, arrival_step * dt):", "",
              *_md_table(["UAV", "alone, this set-up [s]", "alone, Delta-u = 2 u_max [s]"],
                         [[u, _num(a, "g") if a is not None else "infeasible",
                           _num(lone_du.get(u), "g") if lone_du.get(u) is not None else "n/a"]
                          for u, a in lone.items()]), ""]
    rows = []
    for c in s["cases"]:
        def cell(who: str) -> str:
            x = c.get(who)
            if x is None:
                return "-"
            if x["aggregate_s"] is None:
                return f"{x['status']} ({len(x['arrival_steps'])}/{c['k']} planned)"
            gap = x.get("gap")
            g = f", gap {gap:.1%}" if gap else ""
            return f"{x['aggregate_s']:g} s ({x['aggregate_paper_convention_s']:g}){g}"
        rand_order = "-".join(u[3:] for u in c["rand"]["order"]) if c.get("rand") else ""
        rows.append([c["k"], cell("dist"), cell("rand") + (f" order {rand_order}" if rand_order else ""), cell("cent"),
                     _num(c.get("saving_dist_s"), "g"), _num(c.get("saving_rand_s"), "g"),
                     _num(c.get("paper_saving_s"), "g") if c.get("paper_saving_s") is not None else "-"])
    L += ["Aggregate flying times, `arrival_step*dt` (in brackets the paper's convention `(arrival_step-1)*dt`):", "",
          *_md_table(["k", "Distributed (uav1..uavk)", "Distributed (random order)", "Centralized",
                      "saving (vs uav1..)", "saving (vs random)", "paper saving"], rows), ""]
    figs = [n for n in links if n.startswith("toy_") and not n.startswith("toy_mc")]
    if figs:
        L += ["Trajectories (expected positions, dot size growing with time; cf. Fig. 3):", ""]
        L += [f"![{n}]({links[n]})" for n in sorted(figs)] + [""]
    t1 = s.get("table1")
    if t1:
        L += [f"Table 1: minimum expected distance per pair, Centralized Dodecahedron with {t1['k']} UAVs "
              "(UAV numbers as uav1..uav4 of `toy_6_2`; the paper's numbering of the same geometry is assumed):", "",
              *_md_table(["pair", "measured [m]", "paper [m]"],
                         [["-".join(p["pair"]), f"{p['min_m']:.2f}", _num(p["paper_m"], "g") if p["paper_m"] else "-"]
                          for p in t1["pairs"]]), ""]
    else:
        L += ["Table 1: no centralized plan with several UAVs was found (see the aggregates above).", ""]
    mc = s.get("montecarlo")
    if mc:
        k_mc = s.get("montecarlo_k")
        which = f"the {k_mc}-UAV centralized plan" if k_mc else "the centralized plan"
        if k_mc and k_mc != 4:
            which += " (the largest toy case with a centralized plan; the paper's Fig. 4 uses 4 UAVs)"
        L += [f"Monte Carlo of {which}: {mc['runs']} runs (seed {mc['seed']}), scope {mc['scope']}: "
              f"{mc['total_collisions']} collisions, minimum distance {mc['overall_min_distance_m']:.2f} m "
              f"(paper {PAPER['mc_min_m']} m), PDF peaks at {', '.join(f'{p:.1f}' for p in mc['pdf_peaks_m'])} m "
              f"(paper ~14 and ~18 m); fraction of UAV samples outside their 1-eps sphere "
              f"{mc['outside_fraction_uav']:.2g} (eps = {mc['epsilon']:.0e}), largest per-pair-and-step collision "
              f"rate {mc['max_step_collision_rate']:.2g} (bound 2 eps = {mc['bound_per_pair_step']:.0e}).", "",
              *_md_table(["pair", "d_min [m]", "expected-path min [m]", "simulated min [m]", "1st pct [m]",
                          "median [m]", "collisions"],
                         [["-".join(p["pair"]), f"{p['d_min_m']:g}", f"{p['mean_path_min_m']:.2f}",
                           f"{p['sim_min_m']:.2f}", f"{p['p01_m']:.2f}", f"{p['median_m']:.2f}", p["collisions"]]
                          for p in mc["pairs"]]), ""]
        L += [f"![{n}]({links[n]})" for n in ("toy_mc_pdf.png", "toy_mc_pdf_pairs.png") if n in links] + [""]
    else:
        L += ["Monte Carlo: not run (no centralized toy plan with 2 or more UAVs).", ""]
    return L


def _report_table2(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    L = [f"## {_TITLES['table2']}", "", _config_line(s), "", "Set-up: " + _param_lines(s.get("params"))[0], "",
         f"{s.get('n_requests')} UAVs request access one after another in arrival order (uav1, uav2, ...); an "
         "approach stops at the first request without a plan. Centralized: the admitted UAVs and the newcomer are "
         "re-planned jointly, warm-started from the previous joint plans.", ""]
    apps = s["approaches"]
    if not apps:
        return L + ["No records.", ""]
    support = max(len(a["cdf_support"]) for a in apps.values())
    rows = [[a["label"], *[f"{c:.2f}" for c in a["cdf"]], f"{a['mean']:.2f}", _ci_text(a["ci95"]),
             f"{PAPER['table2_mean'].get(code, '-')}"] for code, a in apps.items()]
    L += ["CDF of the number admitted before the first failure, P(N <= n):", "",
          *_md_table(["approach", *[f"n={n}" for n in range(support)], "mean", "95% CI (bootstrap)", "paper mean"], rows),
          ""]
    rows = []
    for a in apps.values():
        st = a["stops"]
        rows.append([a["label"], a["n_sims"], st["none"], st["infeasible"], st["time_limit"], st["error"],
                     a["stops_alone_infeasible"], a["solve_status_counts"].get("feasible", 0), a["n_solves"],
                     _num(a["solve_time_s"]["mean"]), _num(a["solve_time_s"]["max"]), a["violations"]])
    L += ["Why each simulation stopped, and solver statistics (a time limit without a plan counts as a failure; "
          "'failing UAV infeasible alone' = the UAV cannot reach its target within T even in an empty airspace; "
          "'feasible, gap > 0' = admitted with a plan not proven optimal):", "",
          *_md_table(["approach", "sims", "all admitted", "infeasible", "time limit", "error",
                      "failing UAV infeasible alone", "feasible, gap > 0", "solves", "mean solve [s]",
                      "max solve [s]", "validator violations"], rows), ""]
    for name, p in s["paired"].items():
        b, a = name.split("-")
        L.append(f"* Paired on the same instances, {APPROACHES[b][2]} - {APPROACHES[a][2]}: mean {p['mean_diff']:+.2f} "
                 f"(95% CI {_ci_text(p['ci95'])}), >= in {p['n_ge']}/{p['n']} simulations; excluding simulations where "
                 f"{APPROACHES[b][2]} stopped on a time limit: >= in {p['n_ge_comparable']}/{p['n_comparable']}.")
    L.append("")
    if "table2_cdf.png" in links:
        L += [f"![Table 2 CDF]({links['table2_cdf.png']})", ""]
    return L


def _report_fig5(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    L = [f"## {_TITLES['fig5']}", "", _config_line(s), "",
         "From the same simulations as Table 2. At k UAVs in the airspace: the flying times of the k admitted "
         "UAVs (for the centralized approaches, of the latest joint plan), pooled over the simulations that "
         "admitted at least k; mean with a 95% bootstrap CI over simulations, and the 20th-80th percentiles.", ""]
    rows = []
    for a in s["approaches"].values():
        for r in a["rows"]:
            rows.append([a["label"], r["k"], r["n_sims"], f"{r['mean_s']:.2f}", _ci_text(r["ci95"]),
                         f"{r['p20_s']:.1f}", f"{r['p80_s']:.1f}", f"{r['last_or_max_mean_s']:.2f}"])
    L += _md_table(["approach", "k", "sims", "mean [s]", "95% CI", "p20 [s]", "p80 [s]",
                    "mean of newest (distributed) / longest (centralized) [s]"], rows) + [""]
    if "fig5_flying_time.png" in links:
        L += [f"![Fig. 5]({links['fig5_flying_time.png']})", ""]
    return L


def _report_fig6(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    L = [f"## {_TITLES['fig6']}", "", _config_line(s), "",
         "Distributed Dodecahedron, UAVs in arrival order; a UAV without a plan is rejected and the next one goes on.", ""]
    rows = []
    for sc, x in s["scenarios"].items():
        rows.append([f"l = {x['edge_m']:g} m", x["n_sims"], x["n_requests"], f"{x['n_all_admitted']}/{x['n_sims']}",
                     f"{x['mean_admitted_total']:.2f} {_ci_text(x['ci95_admitted_total'])}",
                     f"{sum(x['admitted_before_first_failure']) / x['n_sims']:.2f}",
                     f"{x['failures']['infeasible']}/{x['failures']['time_limit']}/{x['failures']['error']}",
                     x["failures_alone_infeasible"], _num(x["mean_flying_time_s"]), _ci_text(x["ci95_mean_flying_time_s"]),
                     x["violations"]])
    L += _md_table(["airspace", "sims", "UAVs", "all admitted", "mean admitted (95% CI)",
                    "mean admitted before first failure", "failures infeasible/time limit/error",
                    "failing UAV infeasible alone", "mean flying time [s]", "95% CI", "validator violations"], rows)
    L += ["", "Paper: all 25 UAVs admitted in all 100 simulations for both sizes; the curves stay flat in k and "
          "the l = 100 m times lie above the l = 70 m ones.", ""]
    rows = [[f"l = {x['edge_m']:g} m", r["k"], f"{r['mean_s']:.2f}", f"{r['p20_s']:.1f}", f"{r['p80_s']:.1f}"]
            for x in s["scenarios"].values() for r in x["rows"] if r["k"] in (1, 5, 10, 15, 20, 25) or r == x["rows"][-1]]
    L += _md_table(["airspace", "k", "mean [s]", "p20 [s]", "p80 [s]"], rows) + [""]
    if "fig6_flying_time.png" in links:
        L += [f"![Fig. 6]({links['fig6_flying_time.png']})", ""]
    return L


def _report_fig6_readings(s: Mapping[str, Any]) -> list[str]:
    """Fig. 6 (Distributed Dodecahedron, 25 UAVs, T = 25) under the readings run with --fig6-readings."""
    runs = s.get("fig6_readings") or []
    if not runs:
        return []
    L = ["### Fig. 6 under the readings", "",
         "Distributed Dodecahedron, 25 UAVs in arrival order, a UAV without a plan is rejected and the next one goes "
         "on (as in `fig6`), with the time limit above. Paper: all 25 admitted in all 100 simulations, flying times "
         "larger at l = 100 m than at l = 70 m.", ""]
    rows = []
    for r in runs:
        for sc, x in sorted(r["scenarios"].items(), key=lambda kv: kv[1]["edge_m"]):
            reach = x.get("reach") or {}
            ft = x["mean_flying_time_s"]
            rows.append([f"`{r['reading']}`", f"{x['edge_m']:g} m", str(x["n_sims"]),
                         f"{x['n_all_admitted']}/{x['n_sims']}",
                         f"{x['mean_admitted_total']:.2f} {_ci_text(x['ci95_admitted_total'])}",
                         f"{x['failures']['infeasible']}/{x['failures']['time_limit']}/{x['failures']['error']}",
                         f"{reach.get('beyond_reach', '-')}/{reach.get('n_requests', '-')}",
                         _num(reach.get("top_speed_m_s"), ".2f"), "-" if ft is None else f"{ft:.2f}",
                         str(x["violations"])])
    L += _md_table(["reading", "airspace", "sims", "all 25 admitted", "mean admitted (95% CI)",
                    "failures infeasible/time limit/error", "requests beyond reach", "top speed [m/s]",
                    "mean flying time [s]", "validator violations"], rows) + [""]
    return L


def _report_sensitivity(s: Mapping[str, Any], links: Mapping[str, str], S: Mapping[str, Any]) -> list[str]:
    c = s.get("config", {})
    L = [f"## {_TITLES['sensitivity']}", "", _config_line(s), "",
         "Each reading changes the set-up as named: `std` = Sigma_alpha entries are standard deviations (the "
         "default reads them as variances); `until_arrival` = separation only until the earlier UAV of a pair has "
         "arrived (the default keeps it over the whole horizon); `du_large` = Delta-u = 2 u_max, i.e. no rate "
         "limit (the default is Delta-u = 1 N); `sigma_xF` = Sigma_alpha scaled by F; `eta_F` = air resistance F "
         "(the default reads the paper's 0.8 as eta, so phi = 0.2; `eta_0.2` reads it as phi = 0.8). Table 2 uses the "
         "Distributed and Centralized Dodecahedron; the toy uses the order uav1..uav4.",
         "",
         "Score = mean relative error over the available metrics: |mean admitted - paper| / paper for both "
         "Dodecahedron approaches, |4-UAV toy total - 62| / 62 (closest interpretation), and |saving - paper| / "
         "paper for the toy savings at k = 2, 3, 4. Lower is closer; a metric without data (time limit) is "
         "left out and listed.", ""]
    rows = []
    for r in sorted(s["readings"], key=lambda r: (r["score"]["score"] is None, r["score"]["score"] or 0.0)):
        a = r["table2"]["approaches"]
        cases = {x["k"]: x for x in r["toy"]["cases"]}
        m = r["score"]["toy_total_match"]

        def mean_ci(code: str) -> str:
            x = a.get(code)
            if not x:
                return "-"
            tl = x["stops"]["time_limit"]
            return f"{x['mean']:.2f} {_ci_text(x['ci95'])}" + (f", {tl} time-limit stops" if tl else "")
        lone = (r.get("lone_arrival_steps") or {})
        n_sims = max((x.get("n_sims", 0) for x in a.values()), default=0)
        rows.append([f"`{r['reading']}`", _num(r["score"]["score"], ".3f"), str(n_sims), mean_ci("DD"), mean_ci("CD"),
                     " / ".join(_num(cases.get(k, {}).get("saving_dist_s"), "g") for k in (2, 3, 4)),
                     f"{m['value_s']:g} ({m['approach']}, {m['convention']})" if m else "-",
                     ", ".join("inf" if v is None else str(v) for v in lone.values()),
                     ", ".join(r["score"]["missing"]) or "-"])
    L += _md_table(["reading", "score", "Table-2 sims", "DD mean admitted (paper 5.91)", "CD mean admitted (paper 7.79)",
                    "toy savings k=2/3/4 (paper 1/2/3)", "toy 4-UAV total (paper 62)", "lone toy steps",
                    "missing metrics"], rows) + [""]
    if s["ranking"]:
        best = next(r for r in s["readings"] if r["reading"] == s["ranking"][0])
        base = next((r for r in s["readings"] if r["reading"] == "baseline"), None)
        txt = f"Closest reading: `{best['reading']}` (score {best['score']['score']:.3f}"
        if base and base["score"]["score"] is not None and base is not best:
            txt += f"; baseline {base['score']['score']:.3f}, i.e. {base['score']['score'] - best['score']['score']:.3f} closer"
        L += [txt + ").", ""]
    if "sensitivity_table2.png" in links:
        L += [f"![sensitivity]({links['sensitivity_table2.png']})", ""]
    L += _report_fig6_readings(s)
    del c
    return L


def _report_deviations(S: Mapping[str, Any]) -> list[str]:
    """Deviations beyond the statistical noise and what the data says about their cause."""
    L = ["## Deviations and their explanations", ""]
    notes = []
    toy = S.get("toy")
    sens = S.get("sensitivity")
    sens_rows = {r["reading"]: r for r in (sens or {}).get("readings", [])}
    if toy:
        lone = (toy.get("lone") or {}).get("arrival_steps") or {}
        lone_du = ((toy.get("lone_du_large") or {}).get("arrival_steps")) or {}
        dt = (toy.get("lone") or {}).get("dt_s", 1.0)
        if lone and all(v is not None for v in lone.values()):
            lo_sum = sum(lone.values()) * dt
            k4 = len(lone) == 4
            du = toy["params"]["vehicle"]["du_max_n"] if toy.get("params") else None
            txt = (f"**Toy total.** Alone, the {len(lone)} toy UAVs need {', '.join(f'{v * dt:g}' for v in lone.values())} s "
                   f"(Delta-u = {du:g} N), {lo_sum:g} s together ({lo_sum - len(lone) * dt:g} s in the paper's "
                   f"`arrival_step - 1` convention): no plan of these {len(lone)} UAVs can have a smaller aggregate.")
            if k4 and lo_sum - 4 * dt > PAPER["toy_total_4_s"]:
                txt += (f" The paper's 62 s is below this floor, so the paper's runs cannot have had the 1 N rate limit "
                        "binding as we model it (Eq. 17f with Delta-u = 1 N from the first step on).")
            if lone_du and all(v is not None for v in lone_du.values()):
                s_du = sum(lone_du.values()) * dt
                txt += (f" With Delta-u = 2 u_max (no rate limit) the lone times are "
                        f"{', '.join(f'{v * dt:g}' for v in lone_du.values())} s, floor {s_du:g} s "
                        f"({s_du - len(lone_du) * dt:g} s in the paper's convention).")
            notes.append(txt)
        for c in toy["cases"]:
            if c["k"] in PAPER["toy_savings_s"]:
                sv = c.get("saving_dist_s")
                if sv is None:
                    notes.append(f"**Toy, {c['k']} UAVs:** no saving measured: {_toy_missing(c)}. A time limit "
                                 f"({toy['params']['planning']['time_limit_s']:g} s per solve) means SCIP found no plan in "
                                 "time; the paper's GUROBI runs have no stated limit.")
                elif abs(sv - PAPER["toy_savings_s"][c["k"]]) > 1e-9:
                    gap = (c.get("cent") or {}).get("gap")
                    notes.append(f"**Toy, {c['k']} UAVs:** saving {sv:g} s vs the paper's {PAPER['toy_savings_s'][c['k']]:g} s. "
                                 "The toy's initial speeds are not given in the paper (ours are drawn once, see "
                                 "`toy_6_2.toml`), and the distributed result depends on the planning order (the paper "
                                 "used a random order it does not state)"
                                 + (f"; the centralized plan is not proven optimal (gap {gap:.1%})" if gap else "") + ".")
        t1 = toy.get("table1")
        if t1 and t1["k"] == 4:
            diffs = [abs(p["min_m"] - p["paper_m"]) for p in t1["pairs"] if p["paper_m"]]
            notes.append(f"**Table 1:** measured pair minima differ from the paper's by up to {max(diffs):.2f} m "
                         f"(mean {sum(diffs) / len(diffs):.2f} m). Distances of an optimal plan are not unique (many plans "
                         "share the optimal flying time), so only the range and the qualitative pattern can be compared.")
    t2 = S.get("table2")
    if t2:
        for code in ("CD", "DD"):
            a = t2["approaches"].get(code)
            if not a:
                continue
            paper = PAPER["table2_mean"][code]
            lo, hi = a["ci95"]
            if lo <= paper <= hi:
                continue
            st = a["stops"]
            stops = a["n_sims"] - st["none"]
            txt = (f"**Table 2, {a['label']}:** mean {a['mean']:.2f} (95% CI {_ci_text(a['ci95'])}) vs the paper's {paper}. "
                   f"Of {a['n_sims']} simulations {st['none']} admitted everyone; of the {stops} stops {st['infeasible']} "
                   f"were infeasible solves, {st['time_limit']} time limits without a plan "
                   f"({t2['params']['planning']['time_limit_s']:g} s per solve) and {st['error']} errors; in "
                   f"{a['stops_alone_infeasible']} stops the failing UAV cannot reach its target within T even alone.")
            if a["stops_alone_infeasible"]:
                txt += " Those UAVs are rejected by every approach, whatever the others do."
            if st["time_limit"]:
                txt += " Time-limit stops make the measured mean a lower bound of what a longer limit would admit."
            best = _best_reading_for(sens_rows, code)
            if best:
                txt += (f" In the sensitivity runs the reading `{best[0]}` gives {best[1]:.2f} (the closest to the paper"
                        f" among those run).")
            notes.append(txt)
    f6 = S.get("fig6")
    if f6:
        for sc, x in f6["scenarios"].items():
            if x["n_requests"] == 25 and x["n_all_admitted"] < x["n_sims"]:
                f = x["failures"]
                notes.append(f"**Fig. 6, l = {x['edge_m']:g} m:** all 25 admitted in {x['n_all_admitted']}/{x['n_sims']} "
                             f"simulations (paper: all). Failures: {f['infeasible']} infeasible ({x['failures_alone_infeasible']} "
                             f"of them infeasible even alone), {f['time_limit']} time limits, {f['error']} errors."
                             + _reach_text(x, sc, S.get("sensitivity")))
    notes += _radius_notes(S)
    notes.append("**Solver.** The paper used GUROBI with no stated time limit; we use SCIP with the time limit "
                 "given above per solve. Optimal values agree whenever both prove optimality; differences arise "
                 "only from time limits (counted above) and from ties between optimal plans.")
    return L + [f"* {n}" for n in notes] + [""]


def _reach_text(x: Mapping[str, Any], scenario: str, sens: Mapping[str, Any] | None) -> str:
    """Why UAVs fail even alone: the speed the dynamics allow (from :func:`reach_analysis`), and
    what fig6 gave under other readings in the sensitivity runs."""
    r = x.get("reach")
    if not r or not r["failed_alone"] or r["top_speed_m_s"] is None:
        return ""
    veh = x["params"]["vehicle"]
    T = x["params"]["planning"]["horizon_steps"]
    why = (f"gamma u_max / (1 - phi); v_max = {veh['v_max_m_s']:g} m/s never binds then"
           if r["top_speed_m_s"] < veh["v_max_m_s"] else "v_max")
    txt = (f" Why UAVs fail even alone: with phi = 1 - eta = {1.0 - veh['air_resistance']:g} the mean speed can never "
           f"exceed {r['top_speed_m_s']:.2f} m/s ({why}), so from rest a UAV covers at most {r['travel_bound_from_rest_m']:.0f} m in T = {T} steps. "
           f"{r['beyond_reach']} of the {r['n_requests']} requests ({r['beyond_reach'] / r['n_requests']:.0%}) have a "
           f"target farther than that bound (longest trip {r['longest_trip_m']:.0f} m), and they account for "
           f"{r['failed_alone_beyond_reach']} of the {r['failed_alone']} alone-infeasible failures; the others are "
           "within the bound but cannot also brake to stay in the target cube under the rate limit "
           f"(Delta-u = {veh['du_max_n']:g} N per step). {r['sims_with_beyond_reach']} of the {r['n_sims']} "
           "simulations contain at least one request beyond reach, so under this reading of Eq. 1 they cannot admit "
           "everyone whatever the planner does; faster dynamics (for instance phi = 0.8, the `eta_0.2` reading, whose "
           "speed is capped only by v_max) remove that limit.")
    other = [(f["reading"], f["scenarios"][scenario]) for f in (sens or {}).get("fig6_readings", [])
             if scenario in f["scenarios"]]
    if other:
        txt += " In the sensitivity runs: " + "; ".join(
            f"`{name}` admitted all {y['n_requests']} in {y['n_all_admitted']}/{y['n_sims']} simulations (mean "
            f"{y['mean_admitted_total']:.2f}, top speed {_num((y.get('reach') or {}).get('top_speed_m_s'), '.2f')} m/s)"
            for name, y in other) + "."
    else:
        txt += " Fig. 6 was not run under other readings (`--fig6-readings`)."
    return txt


def _radius_notes(S: Mapping[str, Any]) -> list[str]:
    """What the growing 1-eps radii r_t (Eq. 6) imply under each noise reading, from the set-up."""
    import itertools

    import numpy as np

    from atm4d.common.params import Params
    from atm4d.common.validator import safety_radii_m

    out = []
    sources = [(exp, what, (S.get(exp) or {}).get("params")) for exp, what in (("toy", "toy"), ("table2", "Table 2"))]
    for x in ((S.get("fig6") or {}).get("scenarios") or {}).values():
        sources.append(("fig6", f"Fig. 6, l = {x['edge_m']:g} m", x.get("params")))
    for exp, what, pdict in sources:
        if not pdict:
            continue
        params = Params.from_dict(pdict)
        v = params.vehicle
        sep = {}
        for reading in ("variance", "std"):
            veh = dataclasses.replace(v, noise_reading=reading)
            r = safety_radii_m(veh, params)
            sep[reading] = 2.0 * r + 2.0 * v.chassis_radius_m + params.safety.separation_m
        T = params.planning.horizon_steps
        mid = T // 2
        txt = (f"**Required separation ({what} set-up).** d_t = r_i + r_j + d_min grows with t: at t = {mid} it is "
               f"{sep['variance'][mid]:.1f} m reading Sigma_alpha as variances and {sep['std'][mid]:.1f} m as standard "
               f"deviations; at T = {T}, {sep['variance'][T]:.1f} m and {sep['std'][T]:.1f} m (this run reads them as "
               f"{v.noise_reading}, scope {params.safety.scope}).")
        if exp == "toy":
            t_star = next((t for t in range(T + 1) if sep["variance"][t] > 13.1), None)
            if t_star is not None:
                txt += (f" The paper's smallest Table 1 pair minimum (13.1 m) is below the variance-reading d_t from "
                        f"t = {t_star} on, while the standard-deviation reading never asks for more than "
                        f"{sep['std'].max():.1f} m: a crossing 13.1 m apart after t = {t_star} is allowed only under the "
                        "latter.")
        else:
            from atm4d.scenarios.loader import pool_points

            pool = pool_points("corners_edges_faces", params.airspace.edge_m)
            d = [float(np.linalg.norm(a - b)) for a, b in itertools.combinations(pool, 2)]
            for reading in ("variance", "std"):
                need = sep[reading][T] - math.sqrt(3) * params.airspace.target_edge_m  # both anywhere in their cubes
                frac = sum(1 for x in d if x < need) / len(d)
                txt += (f" Under the {reading} reading with separation over the whole horizon, two UAVs parked at "
                        f"targets less than {need:.1f} m apart (centre to centre, allowing for the {params.airspace.target_edge_m:g} m "
                        f"target cubes) cannot both stay to T: {frac:.0%} of the pairs of pool points.")
        out.append(txt)
    return out


def _best_reading_for(rows: Mapping[str, Any], code: str) -> tuple[str, float] | None:
    best = None
    for name, r in rows.items():
        a = r["table2"]["approaches"].get(code)
        if a and a["mean"] is not None:
            err = abs(a["mean"] - PAPER["table2_mean"][code])
            if best is None or err < best[2]:
                best = (name, a["mean"], err)
    return (best[0], best[1]) if best else None


def _report_walltime(S: Mapping[str, Any]) -> list[str]:
    rows = []
    for exp, s in S.items():
        run = s.get("run", {})
        sw = s.get("sim_wall_time_s")
        n = s.get("n_tasks", s.get("n_records"))
        rows.append([f"`{exp}`", n if n is not None else "-", _fmt_hms(sw) if sw is not None else "-",
                     _fmt_hms(sw / 2) if sw is not None else "-", _fmt_hms(run.get("elapsed_s", math.nan)),
                     run.get("jobs", "-"), run.get("resumed", "-")])
    L = ["## Wall time", "",
         "Sum of the per-simulation wall times (one core each), the implied time on 2 cores, and the elapsed time "
         "of the last invocation (which skips resumed simulations; `fig5` shares the `table2` simulations):", ""]
    return L + _md_table(["experiment", "simulations", "sum of simulation wall times", "on 2 cores",
                          "last invocation elapsed", "jobs", "resumed"], rows) + [""]


def exp_report(cfg: Config) -> tuple[dict, RunStats]:
    docs = cfg.docs or (Path(__file__).resolve().parent.parent / "docs")
    text = build_report(cfg.out, docs)
    docs.mkdir(parents=True, exist_ok=True)
    path = docs / "reproduction.md"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    print(f"wrote {path}", file=sys.stderr)
    return {"path": str(path)}, RunStats()


EXPERIMENT_FUNCS: dict[str, Callable[[Config], tuple[dict, RunStats]]] = {
    "toy": exp_toy, "table2": exp_table2, "fig5": exp_fig5, "fig6": exp_fig6,
    "sensitivity": exp_sensitivity, "report": exp_report,
}


# =============================================================================================
# console summaries and the CLI handler
# =============================================================================================


def _print_summary(exp: str, s: Mapping[str, Any]) -> None:
    out = []
    if exp == "table2":
        for a in s["approaches"].values():
            out.append(f"{a['label']}: mean admitted {a['mean']:.2f} {_ci_text(a['ci95'])} over {a['n_sims']} sims "
                       f"(paper {PAPER['table2_mean'].get(a['approach'], '-')}); stops {a['stops']}")
    elif exp == "fig5":
        for a in s["approaches"].values():
            out.append(a["label"] + ": " + ", ".join(f"k={r['k']}: {r['mean_s']:.1f} s" for r in a["rows"]))
    elif exp == "fig6":
        for x in s["scenarios"].values():
            out.append(f"l = {x['edge_m']:g} m: all admitted in {x['n_all_admitted']}/{x['n_sims']}, mean admitted "
                       f"{x['mean_admitted_total']:.2f}/{x['n_requests']}, mean flying time {_num(x['mean_flying_time_s'])} s")
    elif exp == "toy":
        for c in s["cases"]:
            parts = []
            for who in ("dist", "rand", "cent"):
                x = c.get(who)
                if x:
                    parts.append(f"{who} {x['aggregate_s'] if x['aggregate_s'] is not None else x['status']}")
            out.append(f"k={c['k']}: " + ", ".join(parts) + (f"; saving {c['saving_dist_s']:g} s" if
                                                            c.get("saving_dist_s") is not None else ""))
        mc = s.get("montecarlo")
        if mc:
            out.append(f"Monte Carlo: {mc['runs']} runs, {mc['total_collisions']} collisions, min distance "
                       f"{mc['overall_min_distance_m']:.2f} m, peaks {mc['pdf_peaks_m']}")
    elif exp == "sensitivity":
        for r in s["readings"]:
            out.append(f"{r['reading']}: score {_num(r['score']['score'], '.3f')}")
    for line in out:
        print(line)


def run(args: argparse.Namespace) -> int:
    """``atm4d reproduce`` handler: run one experiment (or write the report); returns the exit code."""
    exp = args.experiment
    if exp not in EXPERIMENT_FUNCS:
        raise ConfigError(f"unknown experiment {exp!r} (known: {', '.join(EXPERIMENTS)})")
    cfg = config_from_args(args)
    summary, stats = EXPERIMENT_FUNCS[exp](cfg)
    if exp != "report":
        _print_summary(exp, summary)
        print(f"wrote {cfg.out / exp}/ (summary.json, CSV, figures/); {stats.ran} simulations run, "
              f"{stats.resumed} resumed, {stats.solves} solves, {_fmt_hms(stats.elapsed_s)} elapsed")
    if stats.violations:
        print(f"atm4d reproduce: FAILED: {stats.violations} validator violation(s) in admitted plans "
              "(see the records' result.validation)", file=sys.stderr)
    if stats.errors:
        print(f"atm4d reproduce: FAILED: {len(stats.errors)} simulation(s) crashed; rerun to retry them", file=sys.stderr)
    return 1 if (stats.violations or stats.errors) else 0
