"""Command-line flags of ``atm4d nm`` (and ``python -m atm4d.nm.main``).

Light on purpose (argparse only): ``atm4d.cli`` imports this to build its parser, so nothing
here may import Zenoh, SCIP or numpy.
"""

from __future__ import annotations

import argparse

from atm4d.common.choices import CLOCKS

from atm4d.common.process.flags import (add_deadline_args, add_fault_args, add_params_args, add_planning_args,
                                        add_verbose_arg)
from atm4d.common.wire.zenoh_transport import add_connection_args


def add_live_clock_args(p: argparse.ArgumentParser, clock: str = "wall") -> None:
    """How the live service keeps time and turns (``atm4d nm --live`` and ``atm4d traffic``, which
    passes them on to its NM); ``clock``: the default of ``--clock``."""
    p.add_argument("--clock", choices=CLOCKS, default=clock,
                   help="live: the airspace clock: 'sim' steps in lockstep (a step ends when every decision due "
                        "in it is in; as fast as the machine allows; the same outcome on any machine), 'wall' a "
                        f"step every dt_s x --time-scale wall seconds (default {clock})")
    p.add_argument("--time-scale", type=float, default=None, metavar="X",
                   help="live, --clock wall only: wall seconds per second of the airspace clock (default 1: real "
                        "time; 0.05 runs a 1 s step in 50 ms but leaves planning 20x less of a step); refused "
                        "with --clock sim, whose steps take what their decisions take")
    p.add_argument("--lead", type=float, default=None, metavar="SEC",
                   help="live, --clock wall only: wall time a grant leaves for planning before the earliest "
                        "departure it allows (default 1); refused with --clock sim, whose lead is "
                        "planning.latency_steps")
    p.add_argument("--turn-budget", type=float, default=None, metavar="SEC",
                   help="live: wall seconds an agent may plan in one turn (sent in the grant; default: a share of "
                        "the grant's deadline); a turn that ends undecided within it is granted again later")
    p.add_argument("--max-undecided", type=int, default=3, metavar="N",
                   help="live, with --turn-budget: turns that may end undecided (no plan, no proof) before a "
                        "request is rejected time_limit (default 3; its window's end rejects it too)")
    p.add_argument("--fallback-after", type=fallback_after, default=0, metavar="N|never",
                   help="live: from the N-th undecided turn of a request on (default 0: at once; and always at its "
                        "last allowed turn), a turn that decides no departure slot answers with the first slot at "
                        "which the UAV's obstacle-free plan keeps clear of every committed plan -- a safe departure, "
                        "maybe later than the earliest feasible one; 'never': the turn ends undecided")
    p.add_argument("--parallel-turns", type=int, default=1, metavar="K",
                   help="live, --clock wall only above 1: turns open at once (default 1, Eq. 17's one at a time); "
                        "above 1 a plan made against an older committed set is committed only if it still passes "
                        "the validator")


#: LiveConfig field -> the flag of add_live_clock_args that sets it (for the messages of a refusal)
LIVE_CLOCK_FLAGS = {"clock": "--clock", "time_scale": "--time-scale", "lead_s": "--lead", "parallel_turns": "--parallel-turns",
                    "turn_budget_s": "--turn-budget", "max_undecided": "--max-undecided",
                    "fallback_after": "--fallback-after"}


def fallback_after(text: str) -> int | None:
    """``--fallback-after``: an int >= 0, or ``never`` (None)."""
    if text.strip().lower() == "never":
        return None
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0 or 'never', got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0 or 'never', got {text!r}")
    return n


def live_clock_config(args: argparse.Namespace, **more):
    """The :class:`atm4d.nm.config.LiveConfig` of the flags of :func:`add_live_clock_args` (and
    ``more`` fields); ConfigError naming the flag that is wrong."""
    from atm4d.common.errors import ConfigError

    fields = {f: getattr(args, flag[2:].replace("-", "_")) for f, flag in LIVE_CLOCK_FLAGS.items()}
    try:
        return live_config(**fields, **more)
    except ConfigError as exc:
        text = str(exc)
        for field, flag in LIVE_CLOCK_FLAGS.items():
            text = text.replace(f"live.{field}", flag)
        raise ConfigError(text) from None


def live_config(clock: str, time_scale: float | None = None, lead_s: float | None = None, **fields):
    """The :class:`atm4d.nm.config.LiveConfig` of a live session's choices (``time_scale`` and
    ``lead_s`` None: the wall clock's defaults). ConfigError for what the simulated clock does not
    take, as each would make the outcome the machine's: a time scale or a lead in wall seconds,
    and several turns at once (committed in the order their plans come in)."""
    from atm4d.common.errors import ConfigError
    from atm4d.nm.config import LiveConfig

    if clock == "sim":
        if time_scale is not None:
            raise ConfigError("live.time_scale sets the pace of the wall clock; on the simulated clock a step takes "
                              "what its decisions take (use live.clock wall to run on a scaled wall clock)")
        if lead_s is not None:
            raise ConfigError("live.lead_s is wall time a grant leaves for planning; on the simulated clock the "
                              "lead is planning.latency_steps, longer once turns have taught it (use live.clock "
                              "wall for a lead in seconds)")
        if fields.get("parallel_turns", 1) != 1:
            raise ConfigError("live.parallel_turns above 1 commits turns in the order their plans come in, which is "
                              "the machine's; the simulated clock opens one turn at a time (use live.clock wall "
                              "for several)")
    return LiveConfig(clock=clock, time_scale=1.0 if time_scale is None else time_scale,
                      lead_s=1.0 if lead_s is None else lead_s, **fields)


def add_nm_args(p: argparse.ArgumentParser) -> None:
    """``atm4d nm``: the Network Manager process."""
    add_params_args(p, scenario_positional=False)
    add_planning_args(p)
    p.add_argument("--registry", default=None, metavar="FILE.json",
                   help="the registered vehicles ({uav id: vehicle fields or null}, in rank order); default: "
                        "the --scenario's UAVs. Only registered ids are served, each with its registered vehicle")
    p.add_argument("--vertiports", default=None, metavar="FILE.json",
                   help="the vertiports whose occupancy every commit respects (a JSON list of {id, position_m, "
                        "capacity, turnaround_steps}); default: the --scenario's")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="the NM's Ed25519 signing key (PEM); made (0600, public half in FILE.pub) if missing. "
                        "Agents take only messages this key signed (`atm4d agent --nm-key FILE.pub`). Default: a "
                        "key made for this run, its public half written to the --ready-file")
    p.add_argument("--authority-key", default=None, metavar="FILE.pub",
                   help="the public key (PEM) of the airspace authority whose zones this live NM takes "
                        "(`atm4d zones publish`); zones from anyone else are refused. Default: none are taken")
    p.add_argument("--expect", type=int, default=None, metavar="N",
                   help="number of requests to expect: the first batch closes when they are in, and the NM "
                        "finishes once all are decided (default: serve until stopped)")
    p.add_argument("--window", type=float, default=0.0, metavar="SEC",
                   help="batch window without --expect (requests within it are ordered together)")
    p.add_argument("--collect-timeout", type=float, default=300.0, metavar="SEC",
                   help="with --expect: close the first batch this long after its first request anyway")
    p.add_argument("--live", action="store_true",
                   help="serve traffic on the airspace clock until stopped: requests at any time, departure "
                        "windows on the clock, no late commit, conformance monitoring (distributed mode)")
    add_live_clock_args(p)
    p.add_argument("--conformance-steps", type=int, default=1, metavar="N",
                   help="with --live: consecutive telemetry samples outside the plan's sphere that make a UAV "
                        "non-conforming")
    add_deadline_args(p)
    p.add_argument("--out", default=None, metavar="PLANS.json", help="write the committed result here when done")
    p.add_argument("--records", default=None, metavar="FILE.jsonl", help="write records for the Rerun recording")
    p.add_argument("--summary", default=None, metavar="FILE.json", help="write a JSON summary at exit")
    p.add_argument("--ready-file", default=None, metavar="FILE.json",
                   help="write this file (pid, endpoints) once the NM is serving")
    p.add_argument("--linger", type=float, default=600.0, metavar="SEC",
                   help="when done, wait up to this long for the agents to leave before exiting")
    p.add_argument("--journal", default=None, metavar="FILE.sqlite",
                   help="durable journal (SQLite, WAL): every commit is on disk before it is broadcast; "
                        "restarting with the same file recovers the committed set and every decision")
    p.add_argument("--crash-after-journal", type=int, default=None, metavar="VERSION",
                   help="fault testing: SIGKILL this NM right after journaling commit VERSION, before "
                        "broadcasting it")
    add_verbose_arg(p)
    add_fault_args(p)
    add_connection_args(p, role="nm")
