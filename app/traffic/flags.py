"""Command-line flags of ``atm4d traffic``.

Light on purpose (argparse only): ``atm4d.cli`` imports this to build its parser.
"""

from __future__ import annotations

import argparse
import re

from atm4d.common import choices
from atm4d.common.process.flags import add_params_args
from atm4d.nm import add_live_clock_args

_UNITS_S = {"": 1.0, "s": 1.0, "min": 60.0, "h": 3600.0}


def parse_duration(text: str) -> float:
    """``600``, ``600s``, ``10min`` or ``1h`` in seconds (argparse type: a bad one is exit 2)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(s|min|h)?\s*", text)
    if not m or float(m.group(1)) <= 0:
        raise argparse.ArgumentTypeError(f"not a duration > 0 (e.g. 600s, 10min, 1h): {text!r}")
    return float(m.group(1)) * _UNITS_S[m.group(2) or ""]


def parse_rate(text: str) -> float:
    """``20/min``, ``0.5/s``, ``600/h`` or ``20`` (per minute) in requests per minute."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(?:/\s*(s|min|h))?\s*", text)
    if not m or float(m.group(1)) <= 0:
        raise argparse.ArgumentTypeError(f"not a rate > 0 (e.g. 20/min, 0.5/s): {text!r}")
    return float(m.group(1)) * 60.0 / _UNITS_S[m.group(2) or "min"]


def parse_times(text: str) -> list[float]:
    """A comma-separated list of request times in seconds of the airspace clock."""
    try:
        out = [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of seconds: {text!r}") from None
    if not out or any(not (t >= 0) for t in out):
        raise argparse.ArgumentTypeError(f"request times must be seconds >= 0: {text!r}")
    return out


def parse_zone_at(text: str) -> tuple[int, str]:
    """``STEP:FILE``: publish the zone of FILE (one ``[[zone]]`` table as JSON) at that simulated step."""
    step, sep, path = text.partition(":")
    if not sep or not path or not step.strip().isdigit():
        raise argparse.ArgumentTypeError(f"not STEP:ZONE.json (a step >= 0, a file): {text!r}")
    return int(step), path


def add_traffic_args(p: argparse.ArgumentParser) -> None:
    """``atm4d traffic``: the live NM plus one agent process per arriving UAV."""
    add_params_args(p, scenario_positional=True)
    add_live_clock_args(p, clock="sim")  # --clock, --time-scale, --lead, --parallel-turns: passed on to the live NM
    # a traffic session flies its plans: the bound variant (not a safe plan) is not offered
    p.add_argument("--variant", choices=[v for v in choices.VARIANTS if v != "bound"], default=choices.default("variant"),
                   help="separation constraint of the live NM's plans: dodecahedron (the paper) or optimum (the "
                        "exact sphere; with --formulation realtime) (default dodecahedron)")
    p.add_argument("--formulation", choices=choices.names("formulation"), default=choices.default("formulation"),
                   help=choices.help_text("formulation", "how the agents' MIQCPs are written")
                   + " (passed on to the live NM)")
    p.add_argument("--rate", type=parse_rate, default=None, metavar="N/min",
                   help="Poisson arrivals per minute of the airspace clock (20/min, 0.5/s, 600/h; default: the "
                        "scenario's [traffic] rate_per_min, else 20/min)")
    p.add_argument("--duration", type=parse_duration, default=None, metavar="T",
                   help="length of the session on the airspace clock (600s, 10min, 1h; default: the scenario's "
                        "[traffic] duration_s, else 10min)")
    p.add_argument("--times", type=parse_times, default=None, metavar="S1,S2,...",
                   help="request times (s of the airspace clock) instead of Poisson arrivals")
    p.add_argument("--max-delay", type=float, default=None, metavar="SEC",
                   help="the longest a UAV accepts to wait on the ground for a slot (default: [traffic] max_delay_s, "
                        "else 60 s)")
    p.add_argument("--pads", type=int, default=None, metavar="N",
                   help="start and target pads on an N x N grid on each face of the cube (default: the scenario's "
                        "pairs and their images under the cube's 24 rotations)")
    p.add_argument("--max-agents", type=int, default=32, metavar="N",
                   help="agents running at once; an arrival beyond it is turned away (default 32)")
    p.add_argument("--plant", default=None, metavar="SPEC",
                   help="a nonlinear plant some UAVs fly on, e.g. 'gust=3m/s' or 'drag=0.05,thrust=0.5@8' "
                        "(common/planning/plants.py); with --plant-share")
    p.add_argument("--plant-share", type=float, default=None, metavar="F",
                   help="with --plant: the share of the UAVs (chosen at random, seeded) that fly on it (default 0.1)")
    p.add_argument("--fault", dest="faults", action="append", default=[], metavar="SPEC",
                   help="inject message faults in the NM and every agent, e.g. 'atm4d/**:delay=0.5..2.0,drop=0.1' "
                        "(repeatable, first match wins; the fault decisions seeded by --seed; see atm4d swarm --fault)")
    p.add_argument("--zone-at", dest="zones_at", type=parse_zone_at, action="append", default=[],
                   metavar="STEP:ZONE.json",
                   help="publish this zone (one [[zone]] table in local metres, as JSON) at this step of the "
                        "simulated clock, signed by an airspace authority the session makes; the NM re-plans the "
                        "committed plans that enter it (repeatable; --clock sim only)")
    p.add_argument("--out", default=None, metavar="PLANS.json", help="the session's committed plans (atm4d.plans/1)")
    p.add_argument("--record", default=None, metavar="OUT.rrd",
                   help="a Rerun recording of the session on the airspace clock (plans appear when they depart, "
                        "vanish when they land; every decision and non-conformance in the log)")
    p.add_argument("--summary-json", default=None, metavar="FILE.json", help="the summary and figures as JSON")
    p.add_argument("--workdir", default=None, metavar="DIR", help="logs and intermediate files (default: a "
                   "temporary directory, removed unless something failed)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
