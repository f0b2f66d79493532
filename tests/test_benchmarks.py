"""The planner benchmark (benchmarks/planner.py): what it prints and writes is what it measured.

One seed of the Table-2 workload, the fast path against the real-time one side by side: every
decided solve agrees, the rows count the solves and the plans, and the JSON keeps each solve.
"""

from __future__ import annotations

import json

from benchmarks.planner import main


def test_one_seed_side_by_side_agrees_and_keeps_every_solve(tmp_path, capsys):
    out = tmp_path / "b.json"
    rc = main(["--workload", "table2", "--seeds", "1", "--compare", "fast,realtime", "--reading", "baseline",
               "--time-limit", "30", "--json", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "objective agreement: 8/8 decided solves equal" in printed and "admitted" in printed
    data = json.loads(out.read_text())
    t2 = data["table2"]
    assert t2["compared"] == t2["equal"] == 8 and t2["differ"] == []
    for form in ("fast", "realtime"):
        row, solves = t2["rows"][form], t2["solves"][form]
        assert row["solves"] == len(solves) == 8
        plans = sum(s["status"] in ("optimal", "feasible") for s in solves)
        assert row["mean_admitted"] == plans  # one seed: plans of its one sequence
        assert row["infeasible"] == sum(s["status"] == "infeasible" for s in solves)
        assert abs(row["total_s"] - sum(s["wall_s"] for s in solves)) < 1e-2
    # the two formulations faced the same instances and gave the same answers
    assert [s["objective"] for s in t2["solves"]["fast"]] == [s["objective"] for s in t2["solves"]["realtime"]]
