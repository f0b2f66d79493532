"""``atm4d agent``: one UAV as a process (a Zenoh client of the NM by default).

Examples::

    atm4d agent --scenario toy_6_2 --uav uav1 --index 0 --connect tcp/127.0.0.1:7447
    atm4d agent --request '{"uav_id": "u1", "start_state": [30,0,0,0,0,0], "target_m": [-30,0,0]}'

Exit codes: 0 admitted and flown (or admitted with ``--no-fly``), 3 rejected, 1 error (timeout,
NM lost, connection failure), 2 bad input. The last stdout line is
``ATM4D-AGENT-SUMMARY {json}`` (status, solve time, message counts, pid, peak RSS); both are the
agreement with the launcher in :mod:`atm4d.common.process.contract`.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any

from atm4d.common.errors import ConfigError
from atm4d.common.process.outpaths import check_outputs
from atm4d.common.process.contract import (entry_point, AGENT_FAILED, AGENT_SUMMARY, on_stop_signals, peak_rss_mib,
                                           print_summary, setup_logging)

log = logging.getLogger("atm4d.agent")


def load_request(args: argparse.Namespace) -> tuple[Any, Any]:
    """The UAV's request and local parameters from ``--request`` or ``--scenario``/``--uav``."""
    from atm4d.common.params import Params

    params = None
    if args.request and args.scenario:
        raise ConfigError("give either --request or --scenario/--uav, not both")
    if args.request:
        text = args.request
        if not text.lstrip().startswith("{"):
            try:
                text = Path(text).read_text()
            except OSError as exc:
                raise ConfigError(f"cannot read --request file {args.request!r}: {exc}") from None
        from atm4d.uav_agent.request_json import request_from_json

        req = request_from_json(text)
    elif args.scenario:
        if not args.uav:
            raise ConfigError("--scenario needs --uav ID")
        from atm4d.scenarios.loader import load_scenario
        from atm4d.scenarios.overrides import overrides_from_args

        sc = load_scenario(args.scenario, seed=args.seed, overrides=overrides_from_args(args))
        by_id = {r.uav_id: (i, r) for i, r in enumerate(sc.requests)}
        if args.uav not in by_id:
            raise ConfigError(f"scenario {sc.name} has no UAV {args.uav!r} (it has {sorted(by_id)})")
        idx, req = by_id[args.uav]
        if args.index is None:
            args.index = idx
        params = sc.params
    else:
        raise ConfigError("give --request JSON or --scenario NAME --uav ID")
    if args.params:
        try:
            params = Params.from_dict(json.loads(Path(args.params).read_text()))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"cannot read --params {args.params!r}: {exc}") from None
    return req, params


def run(args: argparse.Namespace) -> int:
    """Handler of ``atm4d agent`` (see the module docstring)."""
    check_outputs(files=[("--records", args.records)])
    from atm4d.uav_agent.request_json import FROM_STDIN

    if args.request != FROM_STDIN:
        return _serve(args, None)
    # started ahead of its request: the Zenoh session and the planner's start-up are paid while
    # the UAV has not arrived yet, and the hand-off on stdin names the request when it does
    setup_logging(args.verbose, "agent")
    _check_flags(args)
    from atm4d.common.wire.zenoh_transport import ZenohTransport, config_from_args
    from atm4d.uav_agent.core import load_planner
    from atm4d.uav_agent.request_json import handoff_from_json

    try:
        load_planner()
    except Exception as exc:  # only an optimisation: the turn's warm-up tries again
        log.debug("planner start-up failed: %s", exc)
    try:
        transport = ZenohTransport.open(config_from_args(args, role="agent"), retry_s=10.0,
                                        declared_publishers=not args.auth_file)
    except ConnectionError as exc:
        log.error("%s", exc)
        print_summary(AGENT_SUMMARY, {"uav_id": None, "pid": os.getpid(), "status": "error",
                                      "exit_code": AGENT_FAILED, "reason": str(exc)})
        return AGENT_FAILED
    try:  # (closing twice is harmless: _serve closes it too)
        line = sys.stdin.readline()
        if not line.strip():  # the launcher closed it: the UAV did not arrive (turned away)
            log.info("no request on stdin: the UAV did not arrive")
            return AGENT_OK
        args.request, index, args.plant = handoff_from_json(line)
        args.index = index if index is not None else args.index
        return _serve(args, transport)
    finally:
        transport.close()


def _check_flags(args: argparse.Namespace) -> None:
    """The flags refused before anything else is done (ConfigError)."""
    if args.time_scale < 0 or args.timeout <= 0:
        raise ConfigError("--time-scale must be >= 0 and --timeout > 0")
    if not args.nm_key:
        raise ConfigError("give --nm-key FILE: the NM's public key (the agent takes only messages it signed)")
    if args.faults and args.clock == "sim":
        raise ConfigError("--fault with --clock sim: on the simulated clock the NM applies the faults, in "
                          "simulated time (atm4d nm --live --clock sim --fault SPEC)")


def _serve(args: argparse.Namespace, transport: Any) -> int:
    """The UAV of ``args``'s request, on ``transport`` (None: its own, opened here and closed at the end)."""
    req, params = load_request(args)
    setup_logging(args.verbose, req.uav_id)
    from atm4d.common.wire.faults import FaultInjector, parse_fault_specs
    from atm4d.common.wire.zenoh_transport import ZenohTransport, config_from_args
    from atm4d.uav_agent.core import AgentCore

    _check_flags(args)
    from atm4d.common.wire.signing import NmVerifier

    nm_key = NmVerifier.load(args.nm_key)
    plant = None
    if args.plant:
        from atm4d.common.planning.plants import parse_plant_spec

        uid, plant = parse_plant_spec(args.plant)
        if uid != req.uav_id:
            raise ConfigError(f"--plant names {uid}, this agent is {req.uav_id}")
    zcfg = config_from_args(args, role="agent")
    specs = parse_fault_specs(args.faults)
    records = None
    if args.records:
        from atm4d.common.outputs.records import RecordWriter

        records = RecordWriter(args.records)
    summary: dict[str, Any] = {"uav_id": req.uav_id, "pid": os.getpid()}
    rc = AGENT_FAILED
    try:
        try:
            if transport is None:
                transport = ZenohTransport.open(zcfg, retry_s=10.0, declared_publishers=not args.auth_file)
        except ConnectionError as exc:
            log.error("%s", exc)
            summary.update(status="error", exit_code=AGENT_FAILED, reason=str(exc))
            return AGENT_FAILED
        if specs:
            transport = FaultInjector(transport, specs, seed=args.fault_seed or 0, name=req.uav_id)
            log.info("fault injection: %s (seed %d)", "; ".join(s.text() for s in specs), args.fault_seed or 0)
        try:
            core = AgentCore(transport, req, index=args.index, seed=args.seed, time_scale=args.time_scale,
                             fly=not args.no_fly, nm_grace_s=args.nm_grace, records=records, params=params,
                             nm_key=nm_key, plant=plant, sim_clock=args.clock == "sim")
            on_stop_signals(lambda sig: core.stop(f"stopped by {sig.name}"))
            res = core.run(timeout_s=args.timeout)
        finally:
            transport.close()
        summary.update(res.summary())
        if isinstance(transport, FaultInjector):
            summary["faults"] = transport.stats.as_dict()
        rc = res.exit_code
    finally:
        if records is not None:
            records.close()
        summary["peak_rss_mib"] = peak_rss_mib()
        print_summary(AGENT_SUMMARY, summary)
    return rc


def main(argv: list[str] | None = None) -> int:
    """``python -m atm4d.uav_agent.main ...`` (same arguments as ``atm4d agent``)."""
    from atm4d.uav_agent.flags import add_agent_args

    return entry_point("atm4d agent", "one UAV agent process", add_agent_args, run, argv)


if __name__ == "__main__":
    sys.exit(main())
