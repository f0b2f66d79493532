"""The command-line flags shared by ``atm4d nm``, ``atm4d agent``, ``atm4d swarm`` (and ``atm4d plan``).

Light on purpose (argparse only): ``atm4d.cli`` imports this to build its parser, so nothing
here may import Zenoh, SCIP or numpy. The names of every choice come from
:mod:`atm4d.common.choices`, whose descriptions make the ``--help`` of each value.
"""

from __future__ import annotations

import argparse

from atm4d.common import choices

_SET_HELP = ("override a parameter, e.g. planning.time_limit_s=5 (repeatable; value parsed as TOML, "
             "else a string)")


def add_planning_args(p: argparse.ArgumentParser) -> None:
    """``--mode``, ``--order``, ``--variant``, ``--polyhedron``, ``--formulation``."""
    for kind, what in (("mode", "planning mode"), ("order", "planning order of the requests of a batch"),
                       ("variant", "separation constraint"), ("polyhedron", "polyhedron replacing the sphere"),
                       ("formulation", "how the MIQCP is written")):
        p.add_argument(f"--{kind}", choices=choices.names(kind), default=choices.default(kind),
                       help=choices.help_text(kind, what))


def plan_choice(args: argparse.Namespace) -> choices.PlanChoice:
    """The :class:`~atm4d.common.choices.PlanChoice` of :func:`add_planning_args`' flags."""
    return choices.PlanChoice(args.variant, args.polyhedron, args.formulation)


def add_set_arg(p: argparse.ArgumentParser, help: str = _SET_HELP) -> None:
    """``--set SECTION.FIELD=VALUE`` (repeatable) into ``args.overrides``."""
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE", help=help)


def add_params_args(p: argparse.ArgumentParser, *, scenario_positional: bool) -> None:
    """Where the parameters come from: the scenario (positional, or ``--scenario``/``--params``),
    ``--seed``, ``--time-limit`` and ``--set`` (see :func:`atm4d.scenarios.overrides.overrides_from_args`)."""
    if scenario_positional:
        p.add_argument("scenario", help="scenario file or packaged name (see `atm4d scenarios`)")
    else:
        p.add_argument("--scenario", default=None, help="take the parameters from this scenario")
        p.add_argument("--params", default=None, metavar="FILE.json",
                       help="parameters as JSON (Params.to_dict()); instead of --scenario")
    p.add_argument("--seed", type=int, default=None,
                   help="overrides the scenario's seed (generator and order; default: the scenario's)")
    p.add_argument("--time-limit", type=float, default=None, metavar="SEC",
                   help="bound each planning call by SEC seconds of the wall clock (planning.time_limit_s, and "
                        "planning.budget=time unless --set gives a budget; default: the scenario's budget, "
                        "work: the solver's LP iterations, planning.work_lp_iterations)")
    add_set_arg(p)


def add_deadline_args(p: argparse.ArgumentParser) -> None:
    """The NM's grant deadline and what happens to an agent that misses it."""
    p.add_argument("--grant-timeout", type=float, default=None, metavar="SEC",
                   help="the NM's grant deadline (default 2 x time limit + 15 s)")
    p.add_argument("--on-deadline", choices=choices.names("on_deadline"), default=choices.default("on_deadline"),
                   help=choices.help_text("on_deadline", "what the NM does with an agent that misses its "
                                                         "grant's deadline"))


def add_fault_args(p: argparse.ArgumentParser, *, swarm: bool = False) -> None:
    """``--fault SPEC`` (repeatable) and ``--fault-seed`` (see :mod:`atm4d.common.wire.faults`)."""
    g = p.add_argument_group("fault injection (atm4d.common.wire.faults)")
    g.add_argument("--fault", dest="faults", action="append", default=[], metavar="SPEC",
                   help="inject faults into this process's publications, e.g. "
                        "'atm4d/**:delay=0.5..2.0,drop=0.2,dup=0.1,reorder=0.1' (repeatable; first match wins)"
                        + ("; applied in the NM and every agent, ahead of the scenario's [[fault]] tables" if swarm else ""))
    g.add_argument("--fault-seed", type=int, default=None, metavar="N",
                   help="seed of the fault decisions (default: " + ("the scenario's seed)" if swarm else "0)"))


def figure_suffixes() -> str:
    """The suffixes a figure option takes, for its help: ``.png, .pdf or .svg``."""
    names = [f".{f}" for f in choices.FIGURE_FORMATS]
    return ", ".join(names[:-1]) + " or " + names[-1]


def add_view_args(p: argparse.ArgumentParser) -> None:
    """``--png FILE`` (a picture of the plans) and ``--serve-web [PORT]`` (watch live in a browser)."""
    g = p.add_argument_group("looking at the result without a GUI")
    g.add_argument("--png", default=None, metavar="FILE.png",
                   help=f"draw the plans here ({figure_suffixes()}): 3-D paths with safety spheres, pair distances "
                        "against d_t")
    g.add_argument("--serve-web", nargs="?", type=int, const=0, default=None, metavar="PORT",
                   help="serve Rerun's web viewer on 127.0.0.1:PORT (default: a free port) with the recording as "
                        "it is made; the address is printed; Ctrl-C stops serving")


def add_verbose_arg(p: argparse.ArgumentParser) -> None:
    """``-v``: debug logging (see :func:`atm4d.common.process.contract.setup_logging`)."""
    p.add_argument("-v", "--verbose", action="count", default=0)
