"""Output paths checked before any work starts: the one rule for every option that writes.

A command that writes (``--out``, ``--record``, ``--png``, ``--out-png``, ``--json``,
``--summary-json``, ``--workdir``, ``--docs`` ...) checks each of its paths with
:func:`check_output_file` / :func:`check_output_dir` before it loads, plans or starts any
process, so a typo costs a one-line error (exit 2) instead of the whole run. A folder counts as
writable only if a file can really be made in it (a probe, made and removed). Folders are never
created silently: the folder a file goes into must exist; a directory option may name a new
directory, but only inside a folder that exists.

Standard library only, and :mod:`atm4d.common.choices` (``atm4d.cli`` imports this before anything
heavy).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable

from atm4d.common.choices import figure_format
from atm4d.common.errors import ConfigError


def _can_create_in(folder: Path) -> bool:
    """Whether a file can really be made in ``folder`` (made and removed at once): ``os.access``
    alone says yes where the filesystem still refuses (``/proc``, a read-only mount, as root)."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".atm4d-probe-", dir=folder)
    except OSError:
        return False
    os.close(fd)
    os.unlink(probe)
    return True


def _writable_folder(folder: Path, option: str, target: str) -> None:
    if not folder.exists():
        raise ConfigError(f"{option} {target}: the folder {str(folder)!r} does not exist (create it first)")
    if not folder.is_dir():
        raise ConfigError(f"{option} {target}: {str(folder)!r} is not a folder")
    if not (os.access(folder, os.W_OK | os.X_OK) and _can_create_in(folder)):
        raise ConfigError(f"{option} {target}: the folder {str(folder)!r} is not writable")


def check_output_file(path: str | os.PathLike | None, option: str) -> Path | None:
    """ConfigError unless ``path`` (None: not given) can be written as a file.

    Parameters
    ----------
    path : path or None
        The value of the option.
    option : str
        The option's name as the user typed it (``--out``), for the message.

    Returns
    -------
    Path or None
        ``path`` as a Path (None if not given).
    """
    if path is None:
        return None
    p = Path(path)
    target = repr(str(path))
    if str(path) == "" or p.name in ("", ".", ".."):
        raise ConfigError(f"{option} {target}: not a file name")
    if p.is_dir():
        raise ConfigError(f"{option} {target}: is a folder, not a file")
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"{option} {target}: the file exists and is not writable")
    _writable_folder(p.parent if str(p.parent) else Path("."), option, target)
    return p


def check_output_dir(path: str | os.PathLike | None, option: str) -> Path | None:
    """ConfigError unless ``path`` (None: not given) is a writable folder or can be made as one
    inside an existing folder (its parents are never created)."""
    if path is None:
        return None
    p = Path(path)
    target = repr(str(path))
    if str(path) == "":
        raise ConfigError(f"{option} {target}: not a folder name")
    if p.exists():
        if not p.is_dir():
            raise ConfigError(f"{option} {target}: is a file, not a folder")
        if not (os.access(p, os.W_OK | os.X_OK) and _can_create_in(p)):
            raise ConfigError(f"{option} {target}: the folder is not writable")
        return p
    _writable_folder(p.absolute().parent, option, target)
    return p


def check_outputs(files: Iterable[tuple[str, object]] = (), dirs: Iterable[tuple[str, object]] = (),
                  figures: Iterable[tuple[str, object]] = ()) -> None:
    """:func:`check_output_file` for each ``(option, value)`` of ``files`` and ``figures`` (whose
    names must also end in a suffix of :data:`atm4d.common.choices.FIGURE_FORMATS`),
    :func:`check_output_dir` for each of ``dirs``; also refuses two options naming the same file."""
    figures = list(figures)
    for option, value in figures:
        if value is not None:
            figure_format(str(value), option)
    seen: dict[Path, str] = {}
    for option, value in [*files, *figures]:
        p = check_output_file(value, option)  # type: ignore[arg-type]
        if p is None:
            continue
        key = p.absolute()
        if key in seen:
            raise ConfigError(f"{option} and {seen[key]} name the same file {str(value)!r}")
        seen[key] = option
    for option, value in dirs:
        check_output_dir(value, option)  # type: ignore[arg-type]
