"""The scripts of examples/, each run as a user runs it (``python examples/NAME.py --quick``),
from a folder of its own: it ends with 0 and writes what its docstring says."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

#: script -> the files it writes
RUNS = {
    "delays.py": ["delays.png", "delays.csv"],
    "open_vs_closed.py": ["open_vs_closed.png", "open_vs_closed.csv"],
    "traffic_rates.py": ["traffic_rates.csv"],
    "read_outputs.py": ["plans.json", "plans.rrd"],
    "own_scenario.py": ["own_plans.json"],
}


def test_every_example_is_run_here_and_says_what_it_shows():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(RUNS)
    for name in RUNS:
        doc = ast.get_docstring(ast.parse((EXAMPLES / name).read_text()))
        assert doc and f"python examples/{name} --quick" in doc, name


@pytest.mark.slow  # each runs as a process of its own
@pytest.mark.parametrize("name", list(RUNS))
def test_example_runs_at_its_small_size(name, tmp_path):
    # from a folder of its own, so that what it writes lands there and not in the checkout
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), "--quick"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-3000:])
    for out in RUNS[name]:
        assert (tmp_path / out).stat().st_size > 0, out
    assert "problems" not in proc.stdout, proc.stdout
