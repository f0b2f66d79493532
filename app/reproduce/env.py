"""The versions, machine and code version that produced a record (informational, not part of
any key)."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any

_ENV: dict[str, Any] | None = None


def env_info() -> dict[str, Any]:
    """Versions and machine of this process (stored in every record, not part of the key)."""
    global _ENV
    if _ENV is None:
        info: dict[str, Any] = {"python": platform.python_version(), "host": platform.node(),
                                "cpus": os.cpu_count()}
        try:
            import pyscipopt  # lazy: SCIP is slow to load; this runs once per process

            info["pyscipopt"] = getattr(pyscipopt, "__version__", "?")
            info["scip"] = str(pyscipopt.Model().version())
        except Exception:  # pragma: no cover - informational only
            pass
        try:
            info["git"] = git_version()
        except Exception:  # pragma: no cover - informational only
            info["git"] = None
        _ENV = info
    return dict(_ENV)


def git_version(src: str | Path | None = None) -> str | None:
    """The commit of the git checkout this package's source folder lies in, or None.

    ``"<short hash>"``, with ``-dirty`` when ``common/`` or ``scenarios/`` differ from it. None
    unless the folder (``src``, default this file's) is inside a git work tree and not ignored
    there: an installed copy in site-packages is no checkout, and a virtualenv inside some project
    is that project's ignored folder, not the source of this code.
    """
    folder = Path(src) if src is not None else Path(__file__).resolve().parent

    def git(*args: str, cwd: str | Path = folder) -> subprocess.CompletedProcess:
        return subprocess.run(["git", "-C", str(cwd), *args], capture_output=True, text=True, timeout=5)

    top = git("rev-parse", "--show-toplevel")
    if top.returncode != 0 or not top.stdout.strip():
        return None  # not inside a work tree (or no git at all)
    if git("check-ignore", "-q", ".").returncode != 1:  # 0 = ignored; 1 = not ignored
        return None
    head = git("rev-parse", "--short", "HEAD").stdout.strip()
    if not head:
        return None
    dirty = git("diff", "--quiet", "HEAD", "--", "common", "scenarios", cwd=top.stdout.strip()).returncode == 1
    return head + ("-dirty" if dirty else "")
