"""The architecture, checked: one import name, layers without cycles (import-linter), small files.

The source is laid out as it is installed (``[tool.setuptools.package-dir]`` maps ``common/``
to ``atm4d.common`` and so on) in a temporary folder, because import-linter and grimp find a
package's modules by walking its folder, and the editable install spreads ``atm4d`` over
several root folders. The contracts themselves are in ``pyproject.toml``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]
MAX_LINES = 800


def _source_dir(package: str) -> Path:
    """The folder a package comes from, by the longest package-dir prefix that maps it."""
    mapping: dict[str, str] = SETUPTOOLS.get("package-dir", {})
    parts = package.split(".")
    for n in range(len(parts), 0, -1):
        prefix = ".".join(parts[:n])
        if prefix in mapping:
            return ROOT / mapping[prefix] / Path(*parts[n:])
    return ROOT / Path(*parts)


def _packages_on_disk() -> set[str]:
    found = set()
    for package in SETUPTOOLS["packages"]:
        base = _source_dir(package)
        for init in base.rglob("__init__.py"):
            rel = init.parent.relative_to(base)
            found.add(".".join([package, *rel.parts]))
    return found


@pytest.fixture(scope="module")
def installed_layout(tmp_path_factory) -> Path:
    """The package tree as ``pip install .`` lays it out (Python files only)."""
    root = tmp_path_factory.mktemp("layout")
    for package in SETUPTOOLS["packages"]:
        dst = root / Path(*package.split("."))
        dst.mkdir(parents=True, exist_ok=True)
        for src in _source_dir(package).glob("*.py"):
            shutil.copy2(src, dst / src.name)
    return root


def test_every_package_folder_is_listed_and_only_atm4d_is_top_level():
    listed = set(SETUPTOOLS["packages"])
    assert {p.split(".")[0] for p in listed} == {"atm4d"}
    missing = _packages_on_disk() - listed
    assert not missing, f"add to [tool.setuptools] packages: {sorted(missing)}"
    assert PYPROJECT["project"]["scripts"]["atm4d"].startswith("atm4d.")


def test_import_contracts_hold(installed_layout):
    """``lint-imports`` with the contracts of pyproject.toml (layers, independence, forbidden)."""
    exe = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(exe), str(ROOT / "pyproject.toml"), "--no-cache"],
                          cwd=installed_layout, capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(installed_layout), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 broken" in proc.stdout and "BROKEN" not in proc.stdout, proc.stdout


_CYCLES = r"""
import sys, grimp
g = grimp.build_graph("atm4d", cache_dir=None)
mods = sorted(g.modules)
edges = {m: sorted(g.find_modules_directly_imported_by(m)) for m in mods}
index, low, stack, on, sccs, n = {}, {}, [], set(), [], [0]
sys.setrecursionlimit(10000)
def visit(v):
    index[v] = low[v] = n[0]; n[0] += 1; stack.append(v); on.add(v)
    for w in edges[v]:
        if w not in index:
            visit(w); low[v] = min(low[v], low[w])
        elif w in on:
            low[v] = min(low[v], index[w])
    if low[v] == index[v]:
        comp = []
        while True:
            w = stack.pop(); on.discard(w); comp.append(w)
            if w == v: break
        if len(comp) > 1: sccs.append(sorted(comp))
for m in mods:
    if m not in index: visit(m)
print(len(mods), "modules")
for c in sccs: print("CYCLE", " <-> ".join(c))
"""


def test_no_import_cycles_counting_imports_inside_functions(installed_layout):
    """No two modules import each other, directly or through others, anywhere in their code."""
    proc = subprocess.run([sys.executable, "-c", _CYCLES], cwd=installed_layout, capture_output=True,
                          text=True, timeout=300, env={"PYTHONPATH": str(installed_layout), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    n_modules = int(proc.stdout.split()[0])
    assert n_modules > 40, proc.stdout  # the whole package was seen
    cycles = [line for line in proc.stdout.splitlines() if line.startswith("CYCLE")]
    assert not cycles, "\n".join(cycles)


def test_a_cycle_would_be_found(tmp_path):
    """The cycle check itself: two modules that import each other inside functions are caught."""
    pkg = tmp_path / "atm4d"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from atm4d import b\n")
    (pkg / "b.py").write_text("def g():\n    import atm4d.a\n")
    proc = subprocess.run([sys.executable, "-c", _CYCLES], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, env={"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"})
    assert "CYCLE atm4d.a <-> atm4d.b" in proc.stdout, proc.stdout + proc.stderr


def test_no_module_is_over_the_size_limit():
    """A file holds one idea: none of the installed modules is over ~800 lines."""
    too_long = []
    for package in SETUPTOOLS["packages"]:
        for src in _source_dir(package).glob("*.py"):
            n = len(src.read_text().splitlines())
            if n > MAX_LINES:
                too_long.append(f"{src.relative_to(ROOT)}: {n} lines")
    assert not too_long, too_long


def _listed_in_architecture() -> set[str]:
    """The file paths of the layout block of docs/architecture.md (first word of each line)."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    block = text.split("## Layout", 1)[1].split("```", 2)[1]
    return {line.split()[0] for line in block.splitlines() if line.strip()}


def test_architecture_lists_every_module_and_nothing_else():
    """docs/architecture.md's layout has one line per module of the tree, no more, no less."""
    on_disk = set()
    for package in SETUPTOOLS["packages"]:
        for src in _source_dir(package).glob("*.py"):
            on_disk.add(str(src.relative_to(ROOT)))
    on_disk |= {str(p.relative_to(ROOT)) for p in (ROOT / "benchmarks").glob("*.py")}
    listed = _listed_in_architecture()
    assert not on_disk - listed, f"add to docs/architecture.md: {sorted(on_disk - listed)}"
    assert not listed - on_disk, f"no such file (remove from docs/architecture.md): {sorted(listed - on_disk)}"
