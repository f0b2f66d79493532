"""The reference pages generated at build time (docs/_hooks/reference.py) and the hand-written
scenario file format page: each names everything it documents, so neither can silently go stale."""

from __future__ import annotations

import dataclasses
import importlib.util
import re
from pathlib import Path

import pytest

from atm4d.cli import COMMANDS, main
from atm4d.common.params import SECTIONS, field_doc
from atm4d.common.wire.faults import FAULT_KEYS
from atm4d.scenarios.loader import (GENERATOR_KEYS, OBSTACLE_KEYS, TOP_KEYS, TRAFFIC_KEYS, UAV_KEYS, ZONE_KEYS,
                                    list_scenarios)

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.fixture(scope="module")
def reference():
    spec = importlib.util.spec_from_file_location("docs_reference_hook", DOCS / "_hooks" / "reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_page_has_a_section_per_sub_command(reference):
    page = reference.cli_page()
    headings = re.findall(r"^## (\S+)$", page, flags=re.M)
    assert headings == list(COMMANDS)


def test_cli_page_shows_what_help_prints(reference, capsys, monkeypatch):
    # argparse wraps to the terminal's width less 2: the page's width, as a terminal
    monkeypatch.setenv("COLUMNS", str(reference.HELP_WIDTH + 2))
    page = reference.cli_page()
    for name in COMMANDS:
        assert main([name, "--help"]) == 0
        printed = capsys.readouterr().out
        assert printed == reference.command_help(name), name
        assert printed.rstrip() in page, name


def test_parameters_page_names_every_field_with_unit_default_and_meaning(reference):
    page = reference.parameters_page()
    for section, cls in SECTIONS.items():
        assert f"## {section}\n" in page
        for f in dataclasses.fields(cls):
            doc = field_doc(f)
            assert doc.meaning.strip(), f"{section}.{f.name} has no meaning"
            row = next((line for line in page.splitlines() if line.startswith(f"| `{section}.{f.name}` |")), None)
            assert row is not None, f"{section}.{f.name} missing"
            assert f"`{reference._toml(f.default)}`" in row
            for choice in doc.choices:
                assert f"`{choice}`" in row


def test_a_choice_field_documents_its_default_first():
    for cls in SECTIONS.values():
        for f in dataclasses.fields(cls):
            doc = field_doc(f)
            if doc.choices:
                assert doc.choices[0] == f.default, f.name


def test_scenarios_page_names_every_packaged_scenario(reference):
    page = reference.scenarios_page()
    for name in list_scenarios():
        assert f"| `{name}` |" in page


def test_scenario_format_page_names_every_key():
    page = (DOCS / "scenario-format.md").read_text(encoding="utf-8")
    obstacle_keys = frozenset().union(*OBSTACLE_KEYS.values())
    for key in sorted(TOP_KEYS | UAV_KEYS | GENERATOR_KEYS | TRAFFIC_KEYS | FAULT_KEYS | obstacle_keys | ZONE_KEYS):
        assert f"`{key}`" in page, key


def test_the_pages_are_in_the_site(reference):
    config = (DOCS.parent / "mkdocs.yml").read_text(encoding="utf-8")
    assert "docs/_hooks/reference.py" in config
    for path in reference.PAGES:
        assert re.search(rf":\s+{re.escape(path)}\s*$", config, flags=re.M), path
