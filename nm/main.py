"""``atm4d nm``: the Network Manager as a process (a Zenoh router by default).

Example (loopback, 4 agents expected, write the result when all are decided)::

    atm4d nm --scenario toy_6_2 --expect 4 --out plans.json --listen tcp/127.0.0.1:7447

Exit codes: 0 every expected request was decided (and the plan file written), 1 timed out or
failed, 2 bad input, 130 / 143 / 129 stopped by Ctrl-C / SIGTERM / SIGHUP (as every command; the
plan file of what was committed is written either way, those plans were broadcast). The last stdout line is ``ATM4D-NM-SUMMARY {json}``; both are
the agreement with the launcher in :mod:`atm4d.common.process.contract`.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from atm4d.common.errors import ConfigError
from atm4d.common.process.outpaths import check_outputs
from atm4d.common.process.contract import (entry_point, NM_FAILED, NM_OK, NM_READY, NM_SUMMARY, on_stop_signals,
                                           peak_rss_mib, print_summary, setup_logging, stopped_exit_code,
                                           write_json_atomic)

log = logging.getLogger("atm4d.nm")


def load_params(args: argparse.Namespace) -> tuple[Any, int, Any, tuple]:
    """Params, the seed, the registry (None without one) and the vertiports (the scenario's) from
    ``--scenario`` or ``--params``, with ``--set``/``--time-limit``; ``--registry FILE`` replaces
    the scenario's registry."""
    params, seed, registry, vertiports = _load_params(args)
    if getattr(args, "registry", None):
        from atm4d.common.registry import load_registry

        registry = load_registry(args.registry, params.vehicle)
    if getattr(args, "vertiports", None):
        vertiports = load_vertiports(args.vertiports)
    return params, seed, registry, vertiports


def load_vertiports(path: str) -> tuple:
    """The vertiports of a ``--vertiports`` file: a JSON list of their tables."""
    from atm4d.common.vertiports import check_vertiports, vertiport_from_dict

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read --vertiports {path!r}: {exc}") from None
    if not isinstance(data, list):
        raise ConfigError(f"--vertiports {path!r} must hold a JSON list of vertiports")
    return check_vertiports(vertiport_from_dict(d, f"--vertiports [{k}]") for k, d in enumerate(data))


def _load_params(args: argparse.Namespace) -> tuple[Any, int, Any, tuple]:
    from atm4d.common.params import Params
    from atm4d.scenarios.overrides import overrides_from_args

    overrides = overrides_from_args(args)
    scenario = getattr(args, "scenario", None)
    params_file = getattr(args, "params", None)
    if scenario and params_file:
        raise ConfigError("give either --scenario or --params, not both")
    seed = getattr(args, "seed", None)
    if scenario:
        from atm4d.scenarios.loader import load_scenario

        from atm4d.common.registry import Registry

        sc = load_scenario(scenario, seed=seed, overrides=overrides)
        return sc.params, sc.seed, Registry.from_requests(sc.requests, sc.params.vehicle), sc.vertiports
    params = Params()
    if params_file:
        try:
            data = json.loads(Path(params_file).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read --params {params_file!r}: {exc}") from None
        params = Params.from_dict(data)
    if overrides:
        from atm4d.scenarios.overrides import apply_overrides

        params = apply_overrides(params, overrides)
    return params, 0 if seed is None else int(seed), None, ()


def live_config(args: argparse.Namespace) -> Any:
    """The LiveConfig of ``--live`` (None without it); ConfigError (exit 2) for a bad combination."""
    if not getattr(args, "live", False):
        return None
    from atm4d.nm.flags import live_clock_config

    if args.expect is not None:
        raise ConfigError("--live serves until stopped: it takes no --expect")
    cfg = live_clock_config(args, conformance_steps=args.conformance_steps)
    if cfg.simulated and args.journal:
        raise ConfigError("--journal: a recovered NM resumes the wall clock's steps; with --clock sim there is no "
                          "wall-clock epoch to resume (use --clock wall)")
    return cfg


def _write_plans(nm: Any, path: str, note: str = "") -> str:
    """Write the NM's plan file to ``path``; why it could not be written ("" when it was)."""
    from atm4d.common.outputs.planfile import write_plan_file

    try:
        write_plan_file(nm.result(), path)
    except Exception as exc:
        log.error("could not write the plan file %s: %s", path, exc)
        return f"{type(exc).__name__}: {exc}"
    log.info("wrote %s%s", path, note)
    return ""


def run(args: argparse.Namespace) -> int:
    """Handler of ``atm4d nm`` (see the module docstring)."""
    setup_logging(args.verbose, "nm")
    check_outputs(files=[("--out", args.out), ("--records", args.records), ("--summary", args.summary),
                         ("--ready-file", args.ready_file), ("--journal", args.journal)])
    if not 0.0 <= args.linger < float("inf"):
        raise ConfigError(f"--linger must be a finite number >= 0 s, got {args.linger!r}")
    if args.crash_after_journal is not None and args.crash_after_journal < 1:  # versions count from 1
        raise ConfigError(f"--crash-after-journal takes a commit version >= 1, got {args.crash_after_journal}")
    from atm4d.common.wire.faults import FaultInjector, SimFaults, in_steps, parse_fault_specs
    from atm4d.common.wire.zenoh_transport import ZenohTransport, config_from_args
    from atm4d.common.process.flags import plan_choice
    from atm4d.nm.core import NmConfig, NmCore

    params, seed, registry, vertiports = load_params(args)
    if getattr(args, "live", False) and getattr(args, "clock", "wall") == "wall":
        # the live service on the wall clock: seconds bound its solves (on the simulated clock,
        # as in a batch run, the solver's work)
        from atm4d.scenarios.overrides import overrides_from_args, with_budget_default

        params = with_budget_default(params, overrides_from_args(args), "time")
    cfg = NmConfig(params, mode=args.mode, order=args.order, seed=seed, choice=plan_choice(args), expect=args.expect,
                   window_s=args.window, collect_timeout_s=args.collect_timeout,
                   grant_timeout_s=args.grant_timeout, on_deadline=args.on_deadline,
                   registry=registry, index_hint=not args.auth_file,  # secure: a UAV's index is never trusted
                   live=live_config(args), vertiports=vertiports)
    from atm4d.common.wire.signing import NmSigner

    signer = NmSigner.load_or_create(args.signing_key) if args.signing_key else NmSigner.generate()
    authority = None
    if args.authority_key:
        from atm4d.common.wire.signing import AuthorityVerifier

        if cfg.live is None:
            raise ConfigError("--authority-key: zones are published into a live session (--live)")
        authority = AuthorityVerifier.load(args.authority_key)
    zcfg = config_from_args(args, role="nm")
    stop = threading.Event()
    reason: dict[str, Any] = {"why": "", "signal": None}

    def on_signal(sig: signal.Signals) -> None:
        reason.update(why=sig.name, signal=sig)
        stop.set()

    on_stop_signals(on_signal)  # SIGINT and SIGHUP only unless started with them ignored
    records = None
    if args.records:
        from atm4d.common.outputs.records import RecordWriter

        records = RecordWriter(args.records)
    t0 = time.monotonic()
    rc = NM_FAILED
    summary: dict[str, Any] = {}
    specs = parse_fault_specs(args.faults)
    simulated = cfg.live is not None and cfg.live.simulated
    if in_steps(specs) and not simulated:
        raise ConfigError("--fault: a delay in steps is the simulated clock's (atm4d nm --live --clock sim)")
    # on the simulated clock the NM applies the faults in simulated time to what it receives (nm/simfaults.py)
    sim_faults = SimFaults(specs, seed=args.fault_seed or 0, dt_s=params.planning.dt_s) if simulated and specs else None
    try:
        transport = ZenohTransport.open(zcfg, declared_publishers=not args.auth_file)
    except ConnectionError as exc:
        log.error("%s", exc)
        return NM_FAILED
    if specs and sim_faults is None:
        transport = FaultInjector(transport, specs, seed=args.fault_seed or 0, name="nm")
        log.info("fault injection: %s (seed %d)", "; ".join(s.text() for s in specs), args.fault_seed or 0)
    journal = None
    after_write = None
    if args.journal:
        from atm4d.nm.journal import Journal

        try:
            journal = Journal(args.journal)
        except ConfigError:
            transport.close()
            if records is not None:
                records.close()
            raise
    if args.crash_after_journal is not None:
        crash_at = int(args.crash_after_journal)

        def after_write(version: int) -> None:
            if version == crash_at:
                log.warning("fault testing: SIGKILL after journaling version %d, before its broadcast", version)
                os.kill(os.getpid(), signal.SIGKILL)

    nm = NmCore(transport, cfg, records=records, journal=journal, after_journal_commit=after_write, signer=signer,
                sim_faults=sim_faults, authority=authority)
    plan_error = ""  # why the plan file could not be written (the summary says it)
    try:
        nm.start()  # a journal of another configuration raises ConfigError (exit 2)
        if args.ready_file:
            write_json_atomic(args.ready_file, {"pid": os.getpid(), "listen": list(args.listen),
                                                 "connect": list(args.connect), "mode": cfg.mode,
                                                 "public_key_pem": signer.verifier().pem().decode("ascii")})
        print(NM_READY, flush=True)
        while not stop.is_set() and not nm.done.is_set():
            stop.wait(0.1)
        if nm.done.is_set():
            rc = NM_OK
            if args.out and (plan_error := _write_plans(nm, args.out)):
                rc = NM_FAILED
            linger_end = time.monotonic() + args.linger
            while nm.alive and not stop.is_set() and time.monotonic() < linger_end:
                stop.wait(0.1)
            if nm.alive:
                log.warning("exiting with %d agent(s) still connected: %s", len(nm.alive), sorted(nm.alive))
        elif cfg.live is not None:  # a live service ends when it is stopped: what it committed is its result
            nm.stop()
            rc = NM_OK if reason["signal"] is None else stopped_exit_code(reason["signal"])
            log.info("live service stopped (%s) at step %d", reason["why"] or "?", nm.live.step)
            if args.out and (plan_error := _write_plans(nm, args.out)):
                rc = NM_FAILED
        else:
            nm.stop()  # first: no decision after the stop (e.g. an agent "lost" because it was stopped too)
            if reason["signal"] is not None:
                rc = stopped_exit_code(reason["signal"])
            log.warning("stopped (%s) before all requests were decided; undecided: %s", reason["why"] or "?",
                        nm.undecided())
            if args.out:  # what was committed so far (decided UAVs only), never lost to a stop
                plan_error = _write_plans(nm, args.out, f" with the {len(nm.outcomes)} decided request(s)")
        summary = {"rc": rc, "pid": os.getpid(), "wall_time_s": time.monotonic() - t0,
                   "peak_rss_mib": peak_rss_mib(), "stopped_by": reason["why"], **nm.snapshot()}
        if plan_error:
            summary["plan_file_error"] = plan_error[:500]
    finally:
        nm.stop()
        transport.close()
        if journal is not None:
            journal.close()
        if isinstance(transport, FaultInjector) and summary:
            summary["faults"] = transport.stats.as_dict()
        elif nm.held is not None and summary:
            summary["faults"] = nm.held.as_dict()
        if records is not None:
            records.close()
    if args.summary:
        write_json_atomic(args.summary, summary)
    print_summary(NM_SUMMARY, summary)
    return rc


def main(argv: list[str] | None = None) -> int:
    """``python -m atm4d.nm.main ...`` (same arguments as ``atm4d nm``)."""
    from atm4d.nm.flags import add_nm_args

    return entry_point("atm4d nm", "the Network Manager process", add_nm_args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
