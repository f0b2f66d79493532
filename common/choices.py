"""The one list of the names of every choice a user, a process or a file can make.

Every layer takes its names from here (the command line's ``choices=``, the NM's configuration
check, the codec, the plan file, the planner), so that a name accepted in one place is never
refused in another. Each tuple lists the default first; :data:`DESCRIPTIONS` says in a few
words what each name means (the command line's help is built from it).
"""

from __future__ import annotations

from pathlib import PurePath

from atm4d.common.errors import ConfigError

#: planning modes: each UAV against the committed plans of earlier ones (Eq. 17) or all jointly (Eq. 18)
MODES = ("distributed", "centralized")
#: the order in which the NM takes the requests of a batch
ORDERS = ("arrival", "random", "shortest")
#: what a separation constraint is: the circumscribed polyhedron (safe), the inscribed one (a
#: lower bound on flying time, not a safe plan) or the exact sphere (global non-convex solve)
VARIANTS = ("dodecahedron", "bound", "optimum")
#: the polyhedron replacing the separation sphere
POLYHEDRA = ("dodecahedron", "cube", "octahedron", "icosahedron")
#: how the MIQCP is written (all give the same optimum; ``fast`` is the measured fastest)
FORMULATIONS = ("fast", "baseline", "fast-eager", "search", "realtime")
#: what the NM does with a UAV that misses its turn's deadline
ON_DEADLINE = ("reject", "requeue")

#: the file formats of every figure a command writes (``--png``, ``--out-png``), from the file's suffix
FIGURE_FORMATS = ("png", "pdf", "svg")

#: why a UAV was not admitted (atm4d.common.planning.diagnose), in the order they are tried; no default
REASONS = ("start_conflict", "beyond_reach", "target_blocked", "no_gap", "no_slot", "time_limit", "work_limit",
           "interrupted", "error")

DESCRIPTIONS: dict[str, dict[str, str]] = {
    "mode": {
        "distributed": "Distributed Dodecahedron: each UAV plans against the committed plans of earlier ones (Eq. 17)",
        "centralized": "Centralized Dodecahedron: the NM plans all UAVs of a batch jointly (Eq. 18)",
    },
    "order": {
        "arrival": "in the order the requests arrived",
        "random": "a seeded random permutation",
        "shortest": "shortest straight-line distance to target first",
    },
    "variant": {
        "dodecahedron": "circumscribed polyhedron about the safety sphere: a safe plan (the paper)",
        "bound": "inscribed polyhedron: a lower bound on flying time, not a safe plan",
        "optimum": "the exact sphere, solved globally (small cases)",
    },
    "polyhedron": {
        "dodecahedron": "12 faces (the paper)",
        "cube": "6 faces",
        "octahedron": "8 faces",
        "icosahedron": "20 faces",
    },
    "formulation": {
        "fast": "exact levers measured faster (constraint generation, reach boxes, tight big-M)",
        "baseline": "the literal Eq. 17/18 with one global big-M",
        "fast-eager": "fast without constraint generation (kept for measurement)",
        "search": "arrival-time search over feasibility probes (kept for measurement)",
        "realtime": "fast, plus: the obstacle-free plan screened before the presolve refutation, a face "
                    "probe's plan as each constraint-generation round's incumbent (SCIP's heuristics on their "
                    "fast emphasis, the probe without strong branching), big-Ms and pruning from directional "
                    "reach supports (one-axis LPs with the rate limit), joint incumbents repaired "
                    "from the relaxation and from Distributed chains in further orders (the joint rounds then "
                    "without SCIP's heuristics), a face probe from a "
                    "local NLP plan when a round is slow and nothing is known (the round then goes on), and the "
                    "exact-sphere Optimum between the inscribed and circumscribed polyhedra with a local NLP "
                    "(its SCIP proofs with the nonlinear cuts strengthened by efficacy; the NLP's plan first "
                    "when the relaxation stops unproven)",
    },
    "figure_format": {
        "png": "a raster image",
        "pdf": "a vector document",
        "svg": "a vector image for the web",
    },
    "on_deadline": {
        "reject": "reject the UAV",
        "requeue": "put it back at the end of the queue once",
    },
    # each with what a user can do about it
    "reason": {
        "start_conflict": "starts within d_min of another UAV (fix the scenario)",
        "beyond_reach": "target farther than the UAV can fly within the horizon (longer horizon or nearer target)",
        "target_blocked": "target cube inside another UAV's safety region to the horizon end (the paper's noise "
                          "reading makes that region large: --set vehicle.noise_reading=std, or --set "
                          "safety.scope=until_arrival, or a bigger airspace)",
        "no_gap": "no route through the committed plans (another --order, or fewer UAVs)",
        "no_slot": "no departure step of its window has a plan (a later latest_step, or a shorter safety.dwell_steps)",
        "time_limit": "no plan found within the time limit (--time-limit SEC)",
        "work_limit": "no plan found within a limit of the solver's work (nodes, gap, solutions, memory)",
        "interrupted": "the solve was interrupted (SIGINT) before it found a plan",
        "error": "solver or validator failure",
    },
}

_BY_KIND: dict[str, tuple[str, ...]] = {
    "mode": MODES,
    "order": ORDERS,
    "variant": VARIANTS,
    "polyhedron": POLYHEDRA,
    "formulation": FORMULATIONS,
    "on_deadline": ON_DEADLINE,
    "figure_format": FIGURE_FORMATS,
    "reason": REASONS,
}


def names(kind: str) -> tuple[str, ...]:
    """The names of a kind of choice (``"mode"``, ``"order"``, ...), the default first."""
    return _BY_KIND[kind]


def default(kind: str) -> str:
    """The default name of a kind of choice."""
    return _BY_KIND[kind][0]


def check(kind: str, value: str) -> str:
    """``value`` if it is a name of ``kind``; else :class:`ConfigError` naming the valid ones."""
    valid = _BY_KIND[kind]
    if value not in valid:
        raise ConfigError(f"{kind} must be one of {', '.join(valid)}; got {value!r}")
    return value


def help_text(kind: str, what: str = "", default_name: str | None = None) -> str:
    """One help line for a command-line option: each name with its meaning, and the default
    (``default_name`` where a command's default is not the kind's first name)."""
    parts = [f"{n}: {DESCRIPTIONS[kind][n]}" for n in _BY_KIND[kind]]
    head = f"{what}. " if what else ""
    return f"{head}{'; '.join(parts)} (default: {default_name or default(kind)})"


def figure_format(path: str, option: str | None = None) -> str:
    """The format of a figure file, from its suffix (``plan.PNG``: ``png``); :class:`ConfigError`
    naming the suffixes of :data:`FIGURE_FORMATS` otherwise (matplotlib would only refuse it
    once the figure is drawn, after the run), led by ``option`` (``--png``) when given."""
    name = str(path)
    fmt = PurePath(name).suffix.lower().lstrip(".")
    if fmt not in FIGURE_FORMATS:
        rule = f"a figure's file name ends in {', '.join('.' + f for f in FIGURE_FORMATS)}"
        raise ConfigError(f"{option} {name!r}: {rule}" if option else f"{rule}; got {name!r}")
    return fmt
