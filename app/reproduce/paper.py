"""The paper's numbers and the experiments' constants: what is compared against, and the
defaults."""

from __future__ import annotations

from pathlib import Path
from typing import Any

EXPERIMENTS = ("toy", "table2", "fig5", "fig6", "sensitivity", "report")

#: approach code -> (mode, variant, label)
APPROACHES: dict[str, tuple[str, str, str]] = {
    "DD": ("distributed", "dodecahedron", "Distributed Dodecahedron"),
    "CD": ("centralized", "dodecahedron", "Centralized Dodecahedron"),
    "DB": ("distributed", "bound", "Distributed Bound"),
    "CB": ("centralized", "bound", "Centralized Bound"),
    # beyond the paper (opt-in, never in the default --approaches): the exact sphere, each UAV
    # against the committed plans of the earlier ones (SCIP's spatial branch-and-bound)
    "DO": ("distributed", "optimum", "Distributed Optimum"),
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
DEFAULT_MC_RUNS = 100_000
TOY_SCENARIO = "toy_6_2"
TABLE2_SCENARIO = "paper_6_1"
FIG6_SCENARIOS = ("large_6_3_l70", "large_6_3_l100")
DEFAULT_FIG6_READING_SIMS = 3  # fig6 under a sensitivity reading: few, each simulation at l = 70 m is long
SENSITIVITY_APPROACHES = ("DD", "CD", "DO")
DEFAULT_READINGS = (
    "baseline", "std", "until_arrival", "du_large",
    "std+until_arrival", "du_large+std", "du_large+until_arrival", "du_large+std+until_arrival",
    "sigma_x0.5", "sigma_x2", "sigma_x4",
)
N_BOOT = 10_000
DEFAULT_OUT = "runs/reproduce"  # the data directory without --out (created under the current directory)
DEFAULT_DOCS = Path("docs")  # where ``report`` writes reproduction.md and figures/ without --docs
