"""The one list of the names of every choice a user, a process or a file can make.

Every layer takes its names from here (the command line's ``choices=``, the NM's configuration
check, the codec, the plan file, the planner), so that a name accepted in one place is never
refused in another. Each tuple lists the default first; :data:`DESCRIPTIONS` says in a few
words what each name means (the command line's help is built from it).

What a plan is made with travels as one value, :class:`PlanChoice` (variant, polyhedron,
formulation), checked when made; each formulation's name is a key of
:data:`FORMULATION_OPTIONS`, plain data the planner reads (:class:`FormulationOptions`), which
a choice resolves once. The codes and statuses the wire protocol names are here too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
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
#: SCIP's emphases for its primal heuristics that a formulation may name (solver.HEURISTIC_EMPHASES)
HEURISTIC_EMPHASES = ("default", "fast", "off")


@dataclass(frozen=True)
class FormulationOptions:
    """How the separation and target constraints are written (same feasible plans either way).

    ``big_m``: ``"global"`` uses one M per family (the literal paper); ``"tight"`` derives each
    row's M from the variable bounds. ``prune``: drop separation rows/binaries that reachability
    proves can never bind. ``face_selection``: ``"relax"`` (b_k relaxes face k, sum b <= n-1, the
    paper) or ``"select"`` (z_k selects face k, sum z = 1). ``free_bound``: fix b_t = 1 before
    each UAV's obstacle-free optimum, and return the obstacle-free plans at once when they
    already keep clear. ``cuts``: SCIP separators on/off. The named ones are
    :data:`FORMULATION_OPTIONS`.
    """

    name: str  # the formulation's name, a key of FORMULATION_OPTIONS
    big_m: str = "global"
    prune: bool = False
    face_selection: str = "relax"
    free_bound: bool = False  # bound arrivals by each UAV's obstacle-free optimum (and screen with it)
    cuts: bool = True  # False: SCIP's cutting-plane separators off (same optimum; they cost more than they save)
    # lazy: one UAV against committed plans by constraint generation -- solve with the
    # separation steps found violated so far (+- lazy_width steps, -1: all steps of that
    # obstacle), re-check the plan, repeat; a relaxation's optimum that keeps clear is optimal
    lazy: bool = False
    lazy_width: int = 2
    lazy_joint: bool = False  # the same for joint (centralized) problems
    # SCIP heuristics switched off (they never change the optimum; multistart alone takes most of
    # a lone UAV's solve)
    heuristics_off: tuple[str, ...] = ()
    # the exact-sphere Optimum of one UAV between the inscribed relaxation and the circumscribed
    # restriction, with a local NLP at the relaxation's arrival (atm4d.common.planning.sandwich)
    sandwich: bool = False
    # the sandwich when the relaxation stops unproven (the call's time is short): a plan from the
    # local NLP at the horizon's end (from the relaxation's incumbent, else from rest), improved
    # by the NLP at that incumbent's arrival and then by the restriction, before nothing
    unproven_nlp: bool = False
    # one UAV against committed plans: no SCIP presolve refutation of the full model (which every
    # feasible request pays for too) but a screen for a target cube held by a committed region at
    # the horizon end (nearly free); constraint generation refutes the other infeasible ones
    screen_first: bool = False
    # centralized: when the warm start's new UAVs find no plan one by one around the hinted
    # plans, the Distributed plans of all requests in order as the incumbent instead
    joint_fallback: bool = False
    # constraint generation: before each round, a plan of Eq. 17 with the face of every separation
    # step where the last relaxed plan keeps clear fixed to the one it satisfies most
    # (probes.fixed_face_plan); the round's incumbent, the answer when it arrives at the proven
    # bound, and the answer (with its gap) when time runs out
    face_probe: bool = False
    # constraint generation, the Dodecahedron: when a round has not finished within
    # single.NLP_PROBE_AFTER_S and no face probe has found a plan, the exact-sphere NLP (spheres
    # scaled up a little, at the horizon's end, from the obstacle-free plan and then from rest)
    # gives the face probe another reference (probes.nlp_face_plan), and the round has its plan
    # as incumbent: a plan with its gap for turns that would end with nothing at a deadline
    nlp_probe: bool = False
    # the NLP probe's round goes on after the probe (solver.resume: SCIP's tree, cuts and
    # incumbent kept) instead of being solved again from the start with the probe's plan
    resume_round: bool = False
    # centralized: plans of the joint problem from Distributed solves -- a relaxation's conflicts
    # repaired, chains of the requests in further orders (atm4d.common.planning.chains) -- as the
    # incumbents of constraint generation, and the answer when they reach a proven lower bound
    order_search: bool = False
    # one UAV with nothing committed: the (cached) obstacle-free optimum is the answer, so an
    # agent that solved it while waiting for its turn (uav_agent.core) answers at once; the
    # same model as the lone MIQCP, so the same plan
    lone_from_bound: bool = False
    # SCIP's heuristic emphasis (HEURISTIC_EMPHASES) for the models of one UAV against
    # committed plans (constraint-generation rounds and face probes): with the face probe giving
    # each round its incumbent, SCIP's own heuristics mostly cost time
    # (docs/decisions/fast-heuristics-single.md)
    single_heuristics: str = "default"
    # the same for the joint constraint-generation rounds that start from a known plan of Eq. 18
    # (the one-by-one plans or the order search's): SCIP only has to prove or improve on it
    joint_heuristics: str = "default"
    # further SCIP parameters for the face probes alone, as (name, value) pairs (realtime: no
    # strong branching, a large share of a one-node probe, while the rounds need it;
    # docs/decisions/probes-without-strong-branching.md)
    probe_settings: tuple[tuple[str, object], ...] = ()
    # separation rows (one UAV against a committed plan, and UAV pairs): the lowest and highest
    # value of each face's n . p_t from the one-axis LP along n (support.face_supports: the ball's projection
    # and the rate limit) where it is tighter than the reach box's, for each row's big-M and
    # for dropping steps and faces, and the reach boxes narrowed by the same LP along the axes
    # (exact: outer bounds of what a plan can reach)
    directional_reach: bool = False
    # further SCIP parameters for the exact-sphere models (the Optimum's proof of the step below
    # its best plan, sandwich.py): realtime strengthens the nonlinear handler's cuts by their
    # efficacy, for fewer LP iterations per proof (docs/decisions/sphere-cuts-efficacy.md)
    sphere_settings: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        if self.big_m not in ("global", "tight"):
            raise ConfigError(f"FormulationOptions.big_m must be 'global' or 'tight', got {self.big_m!r}")
        if self.face_selection not in ("relax", "select"):
            raise ConfigError(f"FormulationOptions.face_selection must be 'relax' or 'select', got {self.face_selection!r}")
        for name in ("single_heuristics", "joint_heuristics"):
            if getattr(self, name) not in HEURISTIC_EMPHASES:
                raise ConfigError(f"FormulationOptions.{name} must be one of {sorted(HEURISTIC_EMPHASES)}, "
                                  f"got {getattr(self, name)!r}")
        if self.lazy_width < -1:
            raise ConfigError(f"FormulationOptions.lazy_width must be >= -1, got {self.lazy_width}")

    def solver_settings(self) -> dict[str, object]:
        """SCIP parameters this formulation adds to the base settings."""
        return {f"heuristics/{h}/freq": -1 for h in self.heuristics_off}


#: the literal Eq. 17/18 with one global big-M
BASELINE = FormulationOptions(name="baseline")
#: the fast path: the levers that keep the optimum exact and shorten the solves (benchmarks.planner
#: compares the formulations)
FAST = FormulationOptions(name="fast", big_m="tight", prune=True, cuts=False, free_bound=True,
                          heuristics_off=("multistart",), lazy=True, lazy_joint=True)
#: the real-time path: the fast path with the levers of the real-time work (benchmarks.planner
#: measures each against "fast"); the default of every command: it admits the most under closed
#: loop within the default work budget (docs/decisions/work-budget.md)
REALTIME = FormulationOptions(name="realtime", big_m="tight", prune=True, cuts=False, free_bound=True,
                              heuristics_off=("multistart",), lazy=True, lazy_joint=True, sandwich=True,
                              unproven_nlp=True, screen_first=True, joint_fallback=True, face_probe=True, nlp_probe=True,
                              order_search=True, lone_from_bound=True, single_heuristics="fast", joint_heuristics="off",
                              resume_round=True,
                              probe_settings=(("branching/relpscost/maxreliable", 0.0),
                                              ("branching/relpscost/minreliable", 0.0)),
                              directional_reach=True,
                              sphere_settings=(("constraints/nonlinear/strongcutefficacy", True),))
#: every formulation by its name, the default first
FORMULATION_OPTIONS: dict[str, FormulationOptions] = {o.name: o for o in (REALTIME, FAST, BASELINE)}
#: how the MIQCP is written (all give the same optimum; ``realtime`` is every command's default)
FORMULATIONS = tuple(FORMULATION_OPTIONS)

#: what bounds each planning call: the solver's work (nodes, LP and IPOPT iterations:
#: deterministic, the same plan on any machine) or the wall clock (the live service's seconds)
BUDGETS = ("work", "time")

#: what the NM does with a UAV that misses its turn's deadline
ON_DEADLINE = ("reject", "requeue")

#: the clock of the live airspace: simulated (lockstep: a step ends when its decisions are in) or
#: the wall clock (a step every dt_s x time_scale wall seconds)
CLOCKS = ("sim", "wall")

#: the file formats of every figure a command writes (``--png``, ``--out-png``), from the file's suffix
FIGURE_FORMATS = ("png", "pdf", "svg")

#: readings of the paper a run's parameters choose (atm4d.common.params), each default first
NOISE_READINGS = ("variance", "std")
SCOPES = ("horizon", "until_arrival", "dwell")
FIRST_CONTROLS = ("free", "rate_from_previous")
ARRIVALS = ("stay", "literal")
UNCERTAINTIES = ("open_loop", "closed_loop")
RATE_LIMITS = ("planned", "applied")
#: the second stage of one UAV's solve (planning.tie_break): which plan among those with the
#: optimal arrival (atm4d.common.planning.tiebreak)
TIE_BREAKS = ("none", "energy", "free")

#: why the NM refused a UAV or a message of it (the ``code`` of a reject message)
#: EUROCAE ED-269's restrictions of a geofence (a scenario's ``[[zone]]`` ``restriction``), and the
#: ones that constrain a plan: a ``REQ_AUTHORISATION`` zone binds every UAV it does not
#: authorise; ``CONDITIONAL`` (advisory here) and ``NO_RESTRICTION`` zones bind none
ZONE_RESTRICTIONS = ("PROHIBITED", "REQ_AUTHORISATION", "CONDITIONAL", "NO_RESTRICTION")
CONSTRAINING_RESTRICTIONS = ("PROHIBITED", "REQ_AUTHORISATION")

REJECT_CODES = (
    "infeasible",  # the solver found no plan (agent-side or centralized)
    "time_limit",  # no plan within the limits of the solve (time, work, or an interrupt)
    "invalid_plan",  # submission failed the NM's checks (shape, start, dynamics, radii, bounds)
    "unsafe",  # submission violates separation against the committed set
    "wrong_id",  # body id differs from the key id, or the UAV has no request
    "out_of_turn",  # submission without a grant, or for another turn
    "deadline",  # the turn's deadline passed
    "agent_lost",  # the agent's liveliness token disappeared
    "duplicate",  # a different request under an id that already has one
    "unsupported",  # a request the NM cannot serve (e.g. earliest_step > 0)
    "bad_request",  # a request with impossible content (out of the airspace, ...)
    "error",  # solver error or internal failure
    "shutdown",  # the NM stopped before deciding
    "conflict",  # a start within d_min of the start of a request that arrived first
    "unregistered",  # the uav id is not in the NM's registry
    "rate_limit",  # over a per-id or the global rate limit (non-final)
    "late",  # live: the departure window passed before a plan could be committed
    "bad_start",  # a request's start that is not where the UAV's own latest telemetry puts it
    "pad_full",  # its vertiport would hold more UAVs than its capacity (atm4d.common.vertiports)
)

#: the phases of a batch NM (the ``phase`` of a status message)
PHASES = ("collecting", "planning", "done")
#: what the live NM says of a UAV's flight (the ``status`` of a conformance message), the first
#: when its telemetry left its plan
CONFORMANCE_STATUSES = ("non_conforming", "replanned", "contingency")

#: why a network message was refused (the ``code`` of a ProtocolError); the classes the counters
#: of every process report (anything else counts as ``bad_field``)
PROTOCOL_CODES = (
    "too_large",  # over a size cap
    "empty",  # no bytes
    "undecodable",  # not msgpack, or not bytes
    "not_a_map",  # the top level is not a map
    "bad_version",  # another protocol version
    "bad_key",  # a key expression this end does not take
    "wrong_type",  # a message type this key does not carry (or an unknown type)
    "missing_field",
    "unknown_field",
    "foreign",  # addressed to another UAV
    "bad_array",  # an array's dtype, shape, size or values
    "bad_id",  # a UAV id that is not valid, or ids that repeat
    "wrong_id",  # a body's uav id that is not the id of the key it came on
    "bad_field",  # any other field out of its range or type
    "unsigned",  # an NM message without a signature (agents take signed NM messages only)
    "bad_signature",  # a signature that does not verify with the NM's public key
    "other_run",  # signed with the NM's key for another run (a reused key: an earlier run's message)
    "replay",  # an NM message not newer than the last one taken on its key, or signed before the agent started
    "unregistered",  # a UAV id the NM's registry does not hold
    "rate_limit",  # over a per-id or the global rate limit
    "overload",  # the NM's bounded input queue was full
    "stale",  # a commit older than the version the agent holds
    "wrong_start",  # a committed plan for this UAV that does not start at its own current state
    "wrong_slot",  # a committed plan for this UAV that departs outside its requested window
)

#: why a UAV was not admitted (atm4d.common.planning.diagnose), in the order they are tried; no default
REASONS = ("start_conflict", "beyond_reach", "blocked", "target_blocked", "no_gap", "no_slot", "pad_full",
           "time_limit", "work_limit", "interrupted", "error")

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
        "fast": "exact levers that keep the optimum and solve faster (constraint generation, reach boxes, tight big-M)",
        "baseline": "the literal Eq. 17/18 with one global big-M",
    },
    "figure_format": {
        "png": "a raster image",
        "pdf": "a vector document",
        "svg": "a vector image for the web",
    },
    "budget": {
        "work": "each solve bounded by SCIP's nodes and LP iterations and IPOPT's iterations: the same "
                "answer on any machine and under any load",
        "time": "each solve bounded by seconds of the wall clock (the live service): the answer depends on "
                "the machine's speed",
    },
    "on_deadline": {
        "reject": "reject the UAV",
        "requeue": "put it back at the end of the queue once",
    },
    # each with what a user can do about it
    "reason": {
        "start_conflict": "starts within d_min of another UAV (fix the scenario)",
        "beyond_reach": "target farther than the UAV can fly within the horizon (longer horizon or nearer target)",
        "blocked": "a static obstacle or an active geofence closes every route (the reason names it: move the "
                   "target, a later departure for a time-windowed zone, or authorise the UAV)",
        "target_blocked": "target cube inside another UAV's safety region to the horizon end (the paper's noise "
                          "reading makes that region large: --set vehicle.noise_reading=std, or --set "
                          "safety.scope=until_arrival, or a bigger airspace)",
        "no_gap": "no route through the committed plans (another --order, or fewer UAVs)",
        "no_slot": "no departure step of its window has a plan (a later latest_step, or a shorter safety.dwell_steps)",
        "pad_full": "its vertiport has no room when it would wait, depart or land (a later window, another pad, "
                    "or a larger capacity)",
        "time_limit": "no plan found within the time limit (--time-limit SEC)",
        "work_limit": "no plan found within the solver's work budget (--set planning.work_lp_iterations=N, "
                      "planning.work_nodes=N) or another of its limits (gap, solutions, memory)",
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
    "budget": BUDGETS,
    "on_deadline": ON_DEADLINE,
    "figure_format": FIGURE_FORMATS,
    "reason": REASONS,
    "clock": CLOCKS,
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


@dataclass(frozen=True)
class PlanChoice:
    """What a plan is made with: the separation ``variant``, the ``polyhedron`` replacing the
    sphere and the ``formulation`` of the MIQCP, checked against the names above when made.
    ``PlanChoice()`` is the default of every command, message and call that plans.

    ``options`` is the formulation's :class:`FormulationOptions`, resolved once here.
    """

    variant: str = VARIANTS[0]
    polyhedron: str = POLYHEDRA[0]
    formulation: str = FORMULATIONS[0]
    options: FormulationOptions = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for kind in ("variant", "polyhedron", "formulation"):
            check(kind, getattr(self, kind))
        object.__setattr__(self, "options", FORMULATION_OPTIONS[self.formulation])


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
