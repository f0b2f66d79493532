"""MkDocs hook: the reference pages generated from the code at build time, so they cannot go stale.

* ``cli.md``: every sub-command of ``atm4d`` with its options, as its ``--help`` prints them
  (the parsers are built from :data:`atm4d.cli.ARGUMENTS`, which imports only argparse code);
* ``parameters.md``: every field of every section of :class:`atm4d.common.params.Params`, with
  its unit, default and meaning (the :class:`~atm4d.common.params.FieldDoc` in its metadata);
* ``scenarios.md``: every packaged scenario, its file and its description.

The pages exist only in the build (MkDocs' generated files); ``tests/test_docs_reference.py``
checks that they name every sub-command, every parameter field and every scenario.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

#: the width the help text is wrapped to on the page
HELP_WIDTH = 100


def command_help(name: str) -> str:
    """``atm4d NAME --help`` as printed in a terminal ``HELP_WIDTH + 2`` columns wide."""
    from atm4d.cli import ARGUMENTS

    help_text, add_args = ARGUMENTS[name]
    parser = argparse.ArgumentParser(prog=f"atm4d {name}", description=help_text,
                                     formatter_class=lambda prog: argparse.HelpFormatter(prog, width=HELP_WIDTH))
    add_args(parser)
    return parser.format_help()


def cli_page() -> str:
    """The markdown of the command-line reference."""
    from atm4d.cli import ARGUMENTS, COMMANDS

    lines = ["# Command line", "",
             "Every sub-command of `atm4d` and its options, generated from the command's own argument parser "
             "when this site is built: each block is what `atm4d COMMAND --help` prints. "
             "`atm4d --version` prints the installed version.", "",
             "Exit codes: 0 success, 1 a check failed (a violation, a collision, a failed process or "
             "invariant), 2 bad input (refused before any work, with a one-line message), 130 interrupted.", "",
             "| command | what it does |", "|---|---|"]
    lines += [f"| [`{name}`](#{name}) | {_cell(ARGUMENTS[name][0])} |" for name in COMMANDS]
    lines.append("")
    for name in COMMANDS:
        lines += [f"## {name}", "", "```text", command_help(name).rstrip(), "```", ""]
    return "\n".join(lines)


def parameters_page() -> str:
    """The markdown of the parameter reference."""
    from atm4d.common.params import SECTIONS, field_doc

    lines = ["# Parameters", "",
             "Every parameter of a planning run, generated from the dataclasses of `atm4d.common.params` when this "
             "site is built. A scenario file sets them in its tables (`[vehicle]`, `mass_kg = 2.5`, see the "
             "[scenario file format](scenario-format.md)); every command that takes a scenario overrides them with "
             "`--set section.field=value` (`--set planning.time_limit_s=10`). Units are part of every name; "
             "a choice lists its values, the first is the default.", ""]
    for section, cls in SECTIONS.items():
        lines += [f"## {section}", "", _first_paragraph(cls.__doc__), "",
                  "| field | unit | default | meaning |", "|---|---|---|---|"]
        for f in dataclasses.fields(cls):
            doc = field_doc(f)
            meaning = doc.meaning + (" (" + ", ".join(f"`{c}`" for c in doc.choices) + ")" if doc.choices else "")
            lines.append(f"| `{section}.{f.name}` | {_cell(doc.unit) or '-'} | `{_toml(f.default)}` | "
                         f"{_cell(meaning)} |")
        lines.append("")
    return "\n".join(lines)


def scenarios_page() -> str:
    """The markdown of the list of packaged scenarios."""
    from atm4d.scenarios.loader import list_scenarios, load_scenario

    lines = ["# Packaged scenarios", "",
             "The scenarios that ship with atm4d (`atm4d scenarios` lists them with their files), generated when "
             "this site is built. Run one by name (`atm4d plan toy_6_2`); copy its file to start your own "
             "([scenario file format](scenario-format.md)).", "",
             "| scenario | UAVs | l [m] | T [steps] | description |", "|---|---|---|---|---|"]
    for name in list_scenarios():
        sc = load_scenario(name)
        p = sc.params
        lines.append(f"| `{name}` | {len(sc.requests)} | {p.airspace.edge_m:g} | {p.planning.horizon_steps} | "
                     f"{_cell(sc.description)} |")
    lines.append("")
    return "\n".join(lines)


#: page path -> the function writing it
PAGES = {"cli.md": cli_page, "parameters.md": parameters_page, "scenarios.md": scenarios_page}


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return " ".join(text.split()).replace("|", "\\|")


def _first_paragraph(doc: str | None) -> str:
    return " ".join((doc or "").strip().split("\n\n")[0].split())


def _toml(value: Any) -> str:
    """A default as it is written in a scenario file (``--set`` takes the same syntax)."""
    if value is None:
        return "(none)"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def on_files(files, config, **kwargs):  # noqa: ARG001 - the MkDocs hook signature
    """Add the generated pages to the site's files, before the navigation is built from them."""
    from mkdocs.structure.files import File

    for path, page in PAGES.items():
        files.append(File.generated(config, path, content=page()))
    return files
