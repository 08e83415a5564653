"""The spec language: the shipped specs, precedence, constant folding, printing."""

import json
from pathlib import Path

import pytest

from mastl_cli.dsl import load_spec, parse_spec
from mastl_cli.dsl import spec as s
from mastl_cli.dsl.serialize import spec_to_dict
from mastl_cli.errors import InputFileError, SpecTeamError

SPECS = Path(__file__).resolve().parent.parent / "specs"
HEADER = ("plan length = 10, interval = 5\nregion A = box(center=(0, 0), size=1)\n"
          "region B = ball(center=(2, 2), radius=0.5)\n")


def formula(text: str) -> s.Formula:
    return parse_spec(HEADER + "spec = " + text + "\n").formula


def test_shipped_specs_have_the_papers_plan_settings():
    expected = {"seq": (15, 20), "cover": (15, 20), "loop": (30, 20), "signal": (30, 20),
                "branch": (20, 10)}
    for name, (length, interval) in expected.items():
        spec = load_spec(SPECS / f"{name}.stl")
        assert (spec.plan.length, spec.plan.interval) == (length, interval), name
        assert [r.name for r in spec.regions] == ["A", "B", "C", "D"]
        assert spec.regions[1] == s.Box("B", (2.0, 2.0), (1.0, 1.0))
        assert spec.horizon == length
        assert spec.warnings == ()


def test_seq_folds_its_bounds():
    spec = load_spec(SPECS / "seq.stl")
    assert isinstance(spec.formula, s.And)
    bounds = [(op.lower, op.upper, op.operand.region.name) for op in spec.formula.operands]
    assert bounds == [(0, 5, "A"), (5, 10, "B"), (10, 15, "C")]


def test_signal_is_the_codes_formula():
    f = load_spec(SPECS / "signal.stl").formula
    assert isinstance(f, s.And) and len(f.operands) == 2
    until, final = f.operands
    assert isinstance(until, s.Until) and (until.lower, until.upper) == (0, 1)
    assert isinstance(until.left, s.Always) and (until.left.lower, until.left.upper) == (0, 14)
    assert isinstance(final, s.Eventually) and (final.lower, final.upper) == (28, 30)
    windows = [(op.lower, op.upper) for op in until.right.operands]
    assert windows == [(0, 14)] * 3 + [(14, 28)] * 3 + [(21, 28)]


def test_precedence_tightest_first():
    # not and prefix temporal operators, then until, then and, then or, then ->
    f = formula("not in(A) and in(B) or in(A) until[0, 2] in(B) -> in(A) -> in(B)")
    assert isinstance(f, s.Implies) and isinstance(f.right, s.Implies)  # right-associative
    assert isinstance(f.left, s.Or)
    conj, until = f.left.operands
    assert isinstance(conj, s.And) and isinstance(conj.operands[0], s.Not)
    assert isinstance(until, s.Until)
    g = formula("eventually[0, 3] in(A) until[1, 2] always in(B)")
    assert isinstance(g, s.Until) and isinstance(g.left, s.Eventually)
    assert isinstance(g.right, s.Always) and g.right.upper is None
    assert isinstance(formula("not x >= 1"), s.Not)


def test_and_or_chains_are_flat():
    f = formula("in(A) and (in(B) and x >= 0) and y < 1")
    assert isinstance(f, s.And) and len(f.operands) == 4


def test_comparisons_are_linear_and_oriented():
    f = formula("x - 2*y >= 1.5")
    assert f.margin == s.LinearTerm(1.0, -2.0, -1.5)
    g = formula("2*(x + 1) / 4 < y - 3")
    assert g.margin == s.LinearTerm(-0.5, 1.0, -3.5)
    assert formula("x > 1").margin == formula("x >= 1").margin


def test_bounds_regions_and_open_intervals():
    f = formula("eventually[2, inf] in(A) and always in(B) and in(A) until in(B)")
    ev, al, un = f.operands
    assert (ev.lower, ev.upper) == (2, None)
    assert (al.lower, al.upper) == (0, None)
    assert (un.lower, un.upper) == (0, None)
    spec = parse_spec("plan length = 3, interval = 1\n"
                      "region R = box(center=(1, 2), size=(0.5, 2))\n"
                      "region D = diamond(center=(-1, 0), radius=2 * 0.25)\nspec = in(R) or in(D)")
    assert spec.regions == (s.Box("R", (1.0, 2.0), (0.5, 2.0)), s.Diamond("D", (-1.0, 0.0), 0.5))


def test_horizon_and_cut_off_warning():
    spec = parse_spec("plan length = 3, interval = 1\nspec = always[0, 2] eventually[1, 4] x >= 0")
    assert spec.horizon == 6
    assert len(spec.warnings) == 1 and "reads 6 steps ahead" in spec.warnings[0]
    assert parse_spec("plan length = 3, interval = 1\nspec = eventually x >= 0").horizon is None


@pytest.mark.parametrize("name", ["seq", "cover", "loop", "branch", "signal"])
def test_printed_formula_parses_back_to_itself(name):
    spec = load_spec(SPECS / f"{name}.stl")
    regions = "\n".join(f"region {r.name} = {s.format_region(r)}" for r in spec.regions)
    again = parse_spec(f"plan length = {spec.plan.length}, interval = {spec.plan.interval}\n"
                       f"{regions}\nspec = {s.format_formula(spec.formula)}\n")
    assert again.formula == spec.formula
    assert again.regions == spec.regions


def test_printing_keeps_needed_parentheses():
    for text in ["(in(A) or in(B)) and x >= 1", "not (in(A) and in(B))",
                 "(in(A) -> in(B)) -> in(A)", "(in(A) until[0, 1] in(B)) until[0, 1] in(A)",
                 "eventually[0, 3] (in(A) until[0, 1] in(B))", "x - 2*y + 0.5 <= -1"]:
        f = formula(text)
        assert formula(s.format_formula(f)) == f, text


def test_json_form_is_plain_data():
    data = spec_to_dict(load_spec(SPECS / "branch.stl"))
    json.dumps(data, allow_nan=False)
    assert data["plan"] == {"length": 20, "interval": 10, "waypoints": 21}
    assert data["formula"]["op"] == "or"
    first = data["formula"]["operands"][0]["operands"][0]
    assert first["op"] == "eventually" and first["interval"] == [0, 20]
    assert first["operand"] == {"op": "in", "region": "A", "span": first["operand"]["span"]}
    assert data["regions"][0] == {"name": "A", "center": [0.0, 0.0], "shape": "box",
                                  "size": [1.0, 1.0]}


def test_spec_hash_is_of_the_text(tmp_path):
    a = load_spec(SPECS / "seq.stl")
    copy = tmp_path / "seq.stl"
    copy.write_text((SPECS / "seq.stl").read_text() + "# edited\n")
    assert load_spec(copy).sha256 != a.sha256
    assert len(a.sha256) == 64


def test_missing_file_is_one_sentence(tmp_path):
    with pytest.raises(InputFileError, match="does not exist"):
        load_spec(tmp_path / "nope.stl")
    with pytest.raises(InputFileError, match="is a directory"):
        load_spec(tmp_path)


def test_named_specs_keep_file_order_and_each_is_a_spec_of_its_own():
    team = load_spec(SPECS / "crews.stl")
    assert team.is_team and team.names == ("shuttle", "survey")
    assert [s.format_formula(f) for f in team.formulas] == [
        "always[0, 9] (eventually[0, 7] in(A) and eventually[0, 7] in(B))",
        "eventually[0, 8] in(C) and eventually[8, 12] always[0, 4] in(D)"]
    survey = team.member("survey")
    assert not survey.is_team and survey.formula == team.formulas[1]
    assert (survey.sha256, survey.regions, survey.plan) == (team.sha256, team.regions, team.plan)
    assert team.horizon == max(s.horizon(f) for f in team.formulas) == 16
    with pytest.raises(SpecTeamError, match=r"holds named specs \(shuttle, survey\)"):
        team.formula  # noqa: B018 (the property is what is tested)
    with pytest.raises(SpecTeamError, match="no spec named 'shutle'.*shuttle, survey"):
        team.member("shutle")
    # a name is the spec's own: regions, constants and lets keep their namespace
    both = parse_spec(HEADER + "let A2 = eventually in(A)\nspec A = A2\nspec B = always in(B)\n")
    assert both.names == ("A", "B") and both.member("A").formula == formula("eventually in(A)")
    single = load_spec(SPECS / "seq.stl")
    assert single.names == () and single.formulas == (single.formula,)


def test_named_specs_in_json_each_with_its_horizon():
    data = spec_to_dict(parse_spec(HEADER + "spec a = eventually[0, 3] in(A)\n"
                                            "spec b = always[2, 4] eventually[0, 1] in(B)\n"))
    assert "formula" not in data and data["horizon"] == 5
    assert [(d["name"], d["horizon"], d["formula_text"]) for d in data["specs"]] == [
        ("a", 3, "eventually[0, 3] in(A)"), ("b", 5, "always[2, 4] eventually[0, 1] in(B)")]
    json.dumps(data)


def test_a_named_spec_reading_past_the_plan_is_warned_by_name():
    team = parse_spec(HEADER + "spec a = eventually[0, 3] in(A)\nspec b = always[0, 12] in(B)\n",
                      "team.stl")
    assert team.warnings == ("team.stl: spec 'b' reads 12 steps ahead but the plan has 10; "
                             "windows past waypoint 10 are cut off",)
