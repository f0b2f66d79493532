"""MkDocs hook: the import name's layout for mkdocstrings' static analysis.

pyproject.toml's ``[tool.setuptools.package-dir]`` maps root folders into ``atm4d``
(``common/`` is ``atm4d.common``, ...). Griffe reads source folders as they lie, so before the
build this lays that mapping out under ``build/api/`` as symbolic links, and mkdocs.yml points
the python handler's ``paths`` there. Nothing is imported.
"""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LAYOUT = ROOT / "build" / "api"


def _link_package(name: str, source: Path, package_dir: dict[str, str]) -> None:
    """Link every entry of ``source`` under ``LAYOUT/<name as a path>``, except mapped subpackages."""
    target = LAYOUT.joinpath(*name.split("."))
    target.mkdir(parents=True, exist_ok=True)
    mapped = {key.rsplit(".", 1)[1] for key in package_dir if key.startswith(name + ".") and key.count(".") == name.count(".") + 1}
    for entry in source.iterdir():
        if entry.name in mapped or entry.name == "__pycache__":
            continue
        (target / entry.name).symlink_to(entry)


def on_startup(command, dirty, **kwargs):  # noqa: ARG001 - the MkDocs hook signature
    """Lay the layout out before any plugin's config event, so it exists when mkdocstrings reads its paths."""
    package_dir = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    shutil.rmtree(LAYOUT, ignore_errors=True)
    for name in sorted(package_dir, key=lambda n: n.count(".")):
        _link_package(name, ROOT / package_dir[name], package_dir)
