"""The solver adapter's base settings: what every SCIP model of the project is solved with."""

from __future__ import annotations

from atm4d.common.planning import solver

#: MUMPS's orderings (Ipopt's ``mumps_pivot_order``) that never call METIS: AMD, AMF, SCOTCH,
#: PORD, QAMD (5 is METIS, 7 MUMPS's automatic choice, which takes METIS on large matrices)
NOT_METIS = {0, 2, 3, 4, 6}


def _ipopt_options() -> dict[str, str]:
    lines = solver.IPOPT_OPTIONS.read_text().splitlines()
    return dict(line.split(None, 1) for line in (s.strip() for s in lines) if line and not line.startswith("#"))


def test_every_model_hands_ipopt_the_packaged_options_that_order_without_metis():
    model = solver.new_model("settings")
    assert model.getParam("nlpi/ipopt/optfile") == str(solver.IPOPT_OPTIONS)
    assert int(_ipopt_options()["mumps_pivot_order"]) in NOT_METIS


def test_ipopt_accepts_the_options_file_in_a_solve_that_runs_it():
    # a small nonconvex MINLP whose NLP heuristics run Ipopt: an option Ipopt refuses would
    # make SCIP fail the solve instead of proving the optimum
    model = solver.new_model("nlp")
    x = model.addVar(lb=-10, ub=10)
    y = model.addVar(lb=-10, ub=10)
    z = model.addVar(vtype="I", lb=0, ub=5)
    model.addCons(x * x + y * y <= 4 + z)
    model.addCons(x * y >= 0.5)
    model.setObjective(x + y + z)
    res = solver.solve(model, [[x, y, z]], solver.Budget.seconds(20.0))
    assert res.status is solver.SolveStatus.OPTIMAL, res.message
    assert abs(res.objective + 2 * 2 ** 0.5) < 1e-4
