"""The one list of choices and the error codes: every layer agrees with them."""

from __future__ import annotations

import pytest

from atm4d.common import choices
from atm4d.common.choices import PROTOCOL_CODES, PlanChoice
from atm4d.common.errors import ConfigError, ProtocolError
from atm4d.common.outputs import planfile
from atm4d.common.planning import polyhedra
from atm4d.common.wire import protocol as P


def test_a_plan_choice_is_checked_when_made_and_resolves_its_formulation_once():
    """Every formulation name has its options (named as it is); the default choice is each
    kind's default; a name of no choice is refused on construction, naming the kind."""
    assert tuple(choices.FORMULATION_OPTIONS) == choices.FORMULATIONS
    for name in choices.FORMULATIONS:
        choice = PlanChoice(formulation=name)
        assert choice.options is choices.FORMULATION_OPTIONS[name] and choice.options.name == name
    default = PlanChoice()
    assert (default.variant, default.polyhedron, default.formulation) == tuple(
        choices.default(k) for k in ("variant", "polyhedron", "formulation"))
    assert PlanChoice("bound", "cube") == PlanChoice("bound", "cube", choices.default("formulation"))
    for kind in ("variant", "polyhedron", "formulation"):
        with pytest.raises(ConfigError, match=f"^{kind} must be one of"):
            PlanChoice(**{kind: "nope"})


def test_every_choice_has_a_description_and_a_default_first():
    for kind in ("mode", "order", "variant", "polyhedron", "formulation", "on_deadline", "figure_format"):
        assert set(choices.DESCRIPTIONS[kind]) == set(choices.names(kind))
        assert choices.default(kind) == choices.names(kind)[0]
        assert choices.check(kind, choices.default(kind)) == choices.default(kind)
        with pytest.raises(ConfigError, match=kind):
            choices.check(kind, "no-such-name")
        text = choices.help_text(kind)
        assert all(n in text for n in choices.names(kind)) and "default" in text


def test_a_figure_name_is_checked_by_its_suffix_before_any_work(tmp_path):
    """Every figure format is one matplotlib writes; a name with another suffix (or none) is
    refused by the output check with the option's name, before a command runs."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from atm4d.common.process.outpaths import check_outputs

    assert set(choices.FIGURE_FORMATS) <= set(FigureCanvasAgg(Figure()).get_supported_filetypes())
    assert choices.figure_format("out/plan.PNG") == "png" and choices.figure_format("a.b.svg") == "svg"
    for bad in ("plan.txt", "plan", "figs.png/plan", ".png/"):
        with pytest.raises(ConfigError, match="ends in .png, .pdf, .svg"):
            choices.figure_format(bad)
    check_outputs(files=[("--json", tmp_path / "r.json")], figures=[("--png", tmp_path / "r.png"), ("--x", None)])
    with pytest.raises(ConfigError, match=r"^--png '.*r\.json': a figure's file name ends in"):
        check_outputs(figures=[("--png", tmp_path / "r.json")])
    with pytest.raises(ConfigError, match="name the same file"):
        check_outputs(files=[("--out", tmp_path / "r.png")], figures=[("--png", tmp_path / "r.png")])
    with pytest.raises(ConfigError, match="does not exist"):
        check_outputs(figures=[("--png", tmp_path / "no" / "r.png")])


def test_polyhedra_are_built_for_every_name():
    for name in choices.POLYHEDRA:
        for kind in ("circumscribed", "inscribed"):
            assert polyhedra.polyhedron(name, kind).normals.shape[1] == 3


def test_a_plan_file_of_every_formulation_reads_back(tmp_path):
    """The plan file accepts every formulation the planner runs (it accepted two of four)."""
    from atm4d.common.params import Params
    from atm4d.common.types import RunResult

    for name in choices.FORMULATIONS:
        run = RunResult(params=Params(), mode="distributed", order=(), outcomes=(),
                        choice=PlanChoice(formulation=name))
        path = tmp_path / f"{name}.json"
        planfile.write_plan_file(run, path)
        assert planfile.read_plan_file(path).choice == PlanChoice(formulation=name)


def test_refusals_are_classed_by_code_not_by_text():
    assert P.classify_rejection(ProtocolError("any words at all", code="too_large")) == "too_large"
    assert P.classify_rejection(ProtocolError("exceeds the cap", code="bad_id")) == "bad_id"
    assert P.classify_rejection(ProtocolError("unknown code", code="no-such-code")) == "bad_field"
    assert P.classify_rejection(ValueError("missing field x")) == "bad_field"
    assert P.classify_rejection("a plain string") == "bad_field"


@pytest.mark.parametrize("payload,code", [
    (b"", "empty"),
    (b"\xc1", "undecodable"),
    (b"\x01", "not_a_map"),
    (P.MAX_PAYLOAD_BYTES * b"\x00" + b"\x00", "too_large"),
])
def test_the_codec_raises_with_codes(payload, code):
    with pytest.raises(ProtocolError) as err:
        P.decode(payload)
    assert err.value.code == code and P.classify_rejection(err.value) == code
    assert code in PROTOCOL_CODES
