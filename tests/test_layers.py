"""The architecture, checked: one import name, layers without cycles (import-linter), small files,
the processes' public surfaces, the NM's state declared.

The source is laid out as it is installed (``[tool.setuptools.package-dir]`` maps ``common/``
to ``atm4d.common`` and so on) in a temporary folder, with ``benchmarks/`` beside it as it is
run from the checkout, because import-linter and grimp find a package's modules by walking its
folder, and the editable install spreads ``atm4d`` over several root folders. The contracts
themselves are in ``pyproject.toml``.
"""

from __future__ import annotations

import ast
import importlib
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]
#: the top-level packages the contracts cover: atm4d, and those run from the checkout beside it
ROOT_PACKAGES: list[str] = PYPROJECT["tool"]["importlinter"]["root_packages"]
BESIDE = [p for p in ROOT_PACKAGES if p != "atm4d"]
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
    """The package tree as ``pip install .`` lays it out, and ``benchmarks/`` beside it (Python
    files only)."""
    root = tmp_path_factory.mktemp("layout")
    for package in SETUPTOOLS["packages"]:
        dst = root / Path(*package.split("."))
        dst.mkdir(parents=True, exist_ok=True)
        for src in _source_dir(package).glob("*.py"):
            shutil.copy2(src, dst / src.name)
    for package in BESIDE:
        (root / package).mkdir()
        for src in (ROOT / package).glob("*.py"):
            shutil.copy2(src, root / package / src.name)
    return root


def test_every_package_folder_is_listed_and_only_atm4d_is_top_level():
    listed = set(SETUPTOOLS["packages"])
    assert {p.split(".")[0] for p in listed} == {"atm4d"}
    missing = _packages_on_disk() - listed
    assert not missing, f"add to [tool.setuptools] packages: {sorted(missing)}"
    assert PYPROJECT["project"]["scripts"]["atm4d"].startswith("atm4d.")


@pytest.mark.slow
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
g = grimp.build_graph(*sys.argv[1:], cache_dir=None)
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


@pytest.mark.slow
def test_no_import_cycles_counting_imports_inside_functions(installed_layout):
    """No two modules import each other, directly or through others, anywhere in their code."""
    proc = subprocess.run([sys.executable, "-c", _CYCLES, *ROOT_PACKAGES], cwd=installed_layout,
                          capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(installed_layout), "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    n_modules = int(proc.stdout.split()[0])
    assert n_modules > 40, proc.stdout  # the whole package was seen
    cycles = [line for line in proc.stdout.splitlines() if line.startswith("CYCLE")]
    assert not cycles, "\n".join(cycles)


@pytest.mark.slow
def test_a_cycle_would_be_found(tmp_path):
    """The cycle check itself: two modules that import each other inside functions are caught."""
    pkg = tmp_path / "atm4d"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from atm4d import b\n")
    (pkg / "b.py").write_text("def g():\n    import atm4d.a\n")
    proc = subprocess.run([sys.executable, "-c", _CYCLES, "atm4d"], cwd=tmp_path, capture_output=True, text=True,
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


# --------------------------------------------------------------------------- the processes' public surface

#: the process packages: the application and the benchmarks reach them only through their surface
PROCESS_PACKAGES = ("atm4d.nm", "atm4d.uav_agent")


def _private_process_imports(source: str, public: dict[str, set[str]]) -> list[str]:
    """The imports in ``source`` (anywhere, also inside functions) that reach past a process
    package's public surface. Public means: ``from <package> import NAME`` with NAME in the
    package's ``__all__``. Anything else -- one of its modules (``from atm4d.nm.journal import
    ...``, ``import atm4d.nm.flags``), a name ``__all__`` does not list, the package as an
    object (``import atm4d.nm``, ``from atm4d import nm``) -- is private."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [f"import {a.name}" for a in node.names
                      if any(a.name == p or a.name.startswith(p + ".") for p in public)]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            mod = node.module
            for a in node.names:
                full = f"{mod}.{a.name}"
                if mod in public and a.name not in public[mod]:
                    found.append(f"from {mod} import {a.name} (not in its __all__)")
                elif full in public or any(mod.startswith(p + ".") for p in public):
                    found.append(f"from {mod} import {a.name}")
    return found


def _process_surfaces() -> dict[str, set[str]]:
    return {p: set(importlib.import_module(p).__all__) for p in PROCESS_PACKAGES}


def test_the_application_and_the_benchmarks_use_only_the_processes_public_names():
    """The application (the folder mapped to ``atm4d``) and benchmarks/ import of atm4d.nm and atm4d.uav_agent only
    the names their ``__all__`` lists; the CLI runs each process by its entry point
    ``<package>.main.run`` (a command, named in its table, not imported)."""
    from atm4d.cli import COMMANDS

    public = _process_surfaces()
    sources = sorted((ROOT / PYPROJECT["tool"]["setuptools"]["package-dir"]["atm4d"]).rglob("*.py")) + [f for p in BESIDE for f in sorted((ROOT / p).glob("*.py"))]
    private = [f"{src.relative_to(ROOT)}: {imp}" for src in sources
               for imp in _private_process_imports(src.read_text(), public)]
    assert not private, "\n".join(private)
    for module, func in COMMANDS.values():
        if any(module == p or module.startswith(p + ".") for p in public):
            assert (module.rsplit(".", 1)[0] in public and module.endswith(".main") and func == "run"), module


def test_every_public_name_of_a_process_exists():
    """Each ``__all__`` name is there (a package cannot promise what it does not have)."""
    for package, names in _process_surfaces().items():
        module = importlib.import_module(package)
        assert names and all(hasattr(module, n) for n in names), package


def test_the_surface_check_sees_private_imports():
    """The check above: every form of reaching past ``__all__`` is seen, the public form is not."""
    public = {"atm4d.nm": {"read_journal"}}
    source = ("from atm4d.nm import read_journal\n"
              "def f():\n    from atm4d.nm.journal import read_journal\n"
              "import atm4d.nm.flags\nimport atm4d.nm\nfrom atm4d import nm\nfrom atm4d.nm import Journal\n")
    assert sorted(_private_process_imports(source, public)) == sorted([
        "from atm4d.nm.journal import read_journal", "import atm4d.nm.flags", "import atm4d.nm",
        "from atm4d import nm", "from atm4d.nm import Journal (not in its __all__)"])


# --------------------------------------------------------------------------- the NM's state and its context

NM_HELPERS = ("scheduling", "submissions", "live", "replan", "centralized", "recovery")


def _context_members() -> set[str]:
    """The attributes and methods :class:`atm4d.nm.state.NmContext` declares."""
    from atm4d.nm.state import NmContext

    methods = {n for n, v in vars(NmContext).items() if callable(v) and not n.startswith("_")}
    return set(NmContext.__annotations__) | methods


def _core_uses(source: str) -> dict[str, set[str]]:
    """Per function taking a ``core`` parameter: its annotation (``<none>`` if it has none) ->
    the attributes the function reads or sets on it."""
    import ast

    uses: dict[str, set[str]] = {}
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        arg = next((a for a in fn.args.args + fn.args.kwonlyargs if a.arg == "core"), None)
        if arg is None:
            continue
        kind = ast.unparse(arg.annotation) if arg.annotation is not None else "<none>"
        attrs = uses.setdefault(kind, set())
        attrs |= {n.attr for n in ast.walk(fn) if isinstance(n, ast.Attribute)
                  and isinstance(n.value, ast.Name) and n.value.id == "core"}
    return uses


def test_the_nm_helpers_use_the_core_only_through_its_context():
    """Every helper function takes the core as an ``NmContext`` and uses only what it declares
    (no private name of the core, no attribute the core does not declare)."""
    members = _context_members()
    for name in NM_HELPERS:
        uses = _core_uses((ROOT / "nm" / f"{name}.py").read_text())
        assert set(uses) <= {"NmContext"}, f"nm/{name}.py: core annotated {sorted(set(uses) - {'NmContext'})}"
        unknown = uses.get("NmContext", set()) - members
        assert not unknown, f"nm/{name}.py uses {sorted(unknown)} of the core, not declared by NmContext"


def test_the_context_check_sees_a_private_name():
    """The check above: a private name, or a core typed Any, is seen."""
    uses = _core_uses("def f(core: NmContext):\n    core._refuse('a')\n    core.queue = []\n"
                      "def g(core: Any):\n    return core.turn\n")
    assert uses == {"NmContext": {"_refuse", "queue"}, "Any": {"turn"}}
    assert "_refuse" not in _context_members()


def test_nmcore_declares_its_state_in_init_and_has_every_context_member():
    """``NmCore.__init__`` declares every attribute its methods set, and the core has every
    member of NmContext (an attribute declared in ``__init__``, or a method)."""
    import ast

    tree = ast.parse((ROOT / "nm" / "core.py").read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "NmCore")
    methods = {f.name: f for f in cls.body if isinstance(f, ast.FunctionDef)}

    def set_on_self(fn: ast.FunctionDef) -> set[str]:
        targets = [t for n in ast.walk(fn) if isinstance(n, (ast.Assign, ast.AugAssign, ast.AnnAssign))
                   for t in (n.targets if isinstance(n, ast.Assign) else [n.target])]
        return {t.attr for t in targets if isinstance(t, ast.Attribute)
                and isinstance(t.value, ast.Name) and t.value.id == "self"}

    declared = set_on_self(methods["__init__"])
    for name, fn in methods.items():
        assert not set_on_self(fn) - declared, f"NmCore.{name} sets {sorted(set_on_self(fn) - declared)}"
    missing = _context_members() - declared - set(methods)
    assert not missing, f"NmCore lacks {sorted(missing)} of NmContext"


def test_no_root_folder_hides_the_installed_package():
    """A script run from the repository root has the root first on its import path: a root folder
    named like an installed top-level package would be imported instead of it (and without the
    folder mapping, ``atm4d.common`` would not exist)."""
    mapping = PYPROJECT["tool"]["setuptools"]["package-dir"]
    installed_top = {name.split(".")[0] for name in mapping}
    shadows = sorted(n for n in installed_top if (ROOT / n).exists() and mapping.get(n) != n)
    same = sorted(n for n in installed_top if mapping.get(n) == n)
    assert not shadows and not same, (shadows, same)
