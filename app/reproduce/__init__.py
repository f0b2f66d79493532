"""``atm4d reproduce``: Section 6 of Vitale et al. (JIRS 2022) as resumable commands.

::

    atm4d reproduce EXPERIMENT [--sims N] [--seed S] [--time-limit SEC] [--jobs J] [--out DIR]
                               [--uavs K] [--approaches DD,CD,DB,CB|DO] [--readings R1,R2,...]
                               [--fig6-readings R@N,...] [--mc-runs N] [--formulation NAME]
                               [--set SECTION.FIELD=VALUE ...]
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
    started from the previous joint plans. A solve stopped at its limit (of work, or of time
    under ``--time-limit``) without a plan is a failure, counted separately. CDF table and plot, means with bootstrap CIs.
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
    Writes ``reproduction.md`` (and ``figures/repro_*.png``) into the ``--docs`` directory (default
    ``./docs`` of the current directory) from the summaries in DIR.

Storage
-------
Every simulation is a pure function of its *spec* (kind, scenario, seed, the full effective
parameter set, approach, ...): the default work budget bounds solves by SCIP's LP iterations
and nodes, the same on any machine; ``--time-limit SEC`` bounds them by the wall clock instead
(the time budget), and then results depend on the machine's speed. Its record ``DIR/<experiment>/<key>.json`` (``key`` = first 16 hex digits of the
SHA-256 of the canonical JSON of the spec and :data:`SCHEMA`) is written atomically when it
finishes; a rerun skips every key found in any ``DIR/*/`` (so ``sensitivity``'s baseline reuses
``table2``'s and ``toy``'s records). Each experiment writes ``DIR/<experiment>/summary.json``,
CSV tables and ``figures/*.png``.

Exit codes: 0 success; 1 a simulation crashed or an admitted Dodecahedron plan failed the
independent validator (both reported loudly); 2 bad input.

Modules (each one idea; a module imports only those above it in this list, never the package):
:mod:`~atm4d.reproduce.paper` (the paper's numbers, constants), :mod:`~atm4d.reproduce.formatting`,
:mod:`~atm4d.reproduce.store` (keys, records), :mod:`~atm4d.reproduce.env`,
:mod:`~atm4d.reproduce.stats`, :mod:`~atm4d.reproduce.readings`,
:mod:`~atm4d.reproduce.simulations`, :mod:`~atm4d.reproduce.runner`,
:mod:`~atm4d.reproduce.config`, :mod:`~atm4d.reproduce.tasks`,
:mod:`~atm4d.reproduce.summaries`, :mod:`~atm4d.reproduce.figures`,
:mod:`~atm4d.reproduce.report_sections`, :mod:`~atm4d.reproduce.report_notes`,
:mod:`~atm4d.reproduce.report`, :mod:`~atm4d.reproduce.experiments`,
:mod:`~atm4d.reproduce.command` (:func:`run`, the CLI handler).
"""

from __future__ import annotations

from atm4d.reproduce.command import run
from atm4d.reproduce.config import Config, config_from_args
from atm4d.reproduce.experiments import exp_sensitivity
from atm4d.reproduce.readings import effective_params, parse_reading
from atm4d.reproduce.report import _command_line
from atm4d.reproduce.report_notes import _reach_text
from atm4d.reproduce.simulations import SIMULATIONS, SimContext
from atm4d.reproduce.stats import bootstrap_ci, cluster_bootstrap_ci, empirical_cdf, pdf_peaks
from atm4d.reproduce.store import SCHEMA, Store, Task, _write_json, spec_key
from atm4d.reproduce.tasks import _toy_task_list, toy_tasks

# ``run`` is what ``atm4d.cli`` calls; the others are the names tests/test_reproduce.py uses.
__all__ = [
    "run",
    "Config", "config_from_args", "exp_sensitivity", "effective_params", "parse_reading", "SIMULATIONS",
    "SimContext", "bootstrap_ci", "cluster_bootstrap_ci", "empirical_cdf", "pdf_peaks", "SCHEMA", "Store",
    "Task", "_write_json", "spec_key", "_command_line", "_reach_text", "_toy_task_list", "toy_tasks",
]
