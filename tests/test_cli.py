"""`mastl` through typer's CliRunner: output, JSON, exit codes, no tracebacks."""

import json
from pathlib import Path

import pytest

from mastl_cli import __version__
from tests.conftest import invoke

SPECS = Path(__file__).resolve().parent.parent / "specs"
def test_version_and_help():
    result = invoke("--version")
    assert result.exit_code == 0 and result.stdout.strip() == f"mastl {__version__}"
    for flag in ("-h", "--help"):
        result = invoke(flag)
        assert result.exit_code == 0 and "compile" in result.stdout
        assert invoke("compile", flag).exit_code == 0


def test_compile_prints_folded_formula_regions_and_plan():
    result = invoke("compile", SPECS / "seq.stl")
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "eventually[0, 5] in(A) and eventually[5, 10] in(B) and eventually[10, 15] in(C)" in out
    assert "length 15 (16 waypoints 0..15), interval 20" in out
    assert "horizon: 15" in out
    assert "box(center=(2, 2), size=1)" in out


def test_compile_json_is_the_ast():
    result = invoke("compile", SPECS / "cover.stl", "--json")
    assert result.exit_code == 0
    data = json.loads(result.stdout)
    assert data["formula"]["op"] == "and" and len(data["formula"]["operands"]) == 3
    assert data["plan"]["length"] == 15 and data["horizon"] == 15


def _trace(tmp_path, rows, header="x,y"):
    path = tmp_path / "trace.csv"
    path.write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return path


@pytest.mark.slow
def test_compile_trace_robustness_exact_and_smooth(tmp_path):
    # in A at 0..5, in B at 5..10, in C at 10..15: all three eventually's hold
    rows = [(0.1, 0.0)] * 5 + [(2.0, 2.2)] * 5 + [(2.0, 0.0)] * 6
    path = _trace(tmp_path, rows)
    result = invoke("compile", SPECS / "seq.stl", "--trace", path, "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    # min over A (0.5 - 0.1), B (0.5 - 0.2), C (0.5): 0.3
    assert data["robustness"] == pytest.approx(0.3, abs=1e-12)
    assert data["satisfied"] is True and data["mode"] == "exact"
    smooth = json.loads(invoke("compile", SPECS / "seq.stl", "--trace", path, "--json",
                               "--smooth", "1000").stdout)
    assert smooth["robustness"] == pytest.approx(0.3, abs=0.02)
    text = invoke("compile", SPECS / "seq.stl", "--trace", path)
    assert "robustness at t=0 (exact): 0.3" in text.stdout and "satisfied" in text.stdout


def test_infinite_robustness_is_a_string_in_json(tmp_path):
    spec = tmp_path / "late.stl"
    spec.write_text("plan length = 5, interval = 1\nspec = eventually[3, 5] x >= 0\n")
    result = invoke("compile", spec, "--trace", _trace(tmp_path, [(0, 0), (1, 1)]), "--json")
    assert result.exit_code == 0
    assert json.loads(result.stdout)["robustness"] == "-inf"
    assert "2 rows" in result.stderr


@pytest.mark.parametrize("make_args, message", [
    (lambda d: ["compile", d / "missing.stl"], "does not exist"),
    (lambda d: ["compile", SPECS / "seq.stl", "--trace", d / "none.csv"], "does not exist"),
    (lambda d: ["compile", SPECS / "seq.stl", "--trace", _trace(d, [(0, 0)], "a,b")],
     "has no column x, y"),
    (lambda d: ["compile", SPECS / "seq.stl", "--trace", _trace(d, [("zero", 0)])],
     "not a number"),
    (lambda d: ["compile", SPECS / "seq.stl", "--smooth", "-1"], "above 0"),
    (lambda d: ["compile", SPECS / "seq.stl", "--operator", "max"], "unknown --operator"),
])
def test_bad_input_is_one_sentence_exit_2(tmp_path, make_args, message):
    result = invoke(*make_args(tmp_path))
    assert result.exit_code == 2
    assert message in result.stderr
    assert result.stderr.startswith("mastl: error: ")
    assert "Traceback" not in result.output and result.stdout == ""


def test_malformed_spec_is_located_with_caret(tmp_path):
    spec = tmp_path / "bad.stl"
    spec.write_text("plan length = 5, interval = 1\nspec = eventually[0, 1 x >= 0\n")
    result = invoke("compile", spec)
    assert result.exit_code == 2
    assert result.stderr.startswith(f"{spec}:2:24: unexpected name 'x'")
    lines = result.stderr.splitlines()
    assert lines[1] == "    spec = eventually[0, 1 x >= 0"
    assert lines[2] == "    " + " " * 23 + "^"
    assert "expected" in lines[3]


def test_compile_lists_named_specs_and_scores_a_trace_on_the_one_named(tmp_path):
    listed = invoke("compile", SPECS / "crews.stl")
    assert listed.exit_code == 0, listed.output
    assert "spec shuttle: always[0, 9]" in listed.stdout
    assert "spec survey: eventually[0, 8] in(C)" in listed.stdout
    assert listed.stdout.count("(horizon 16 plan steps)") == 2
    # at C's centre for waypoints 0..8, then at D's for 9..16: the survey crew's task
    path = _trace(tmp_path, [(2.0, 0.0)] * 9 + [(0.0, 2.0)] * 8)
    unnamed = invoke("compile", SPECS / "crews.stl", "--trace", path)
    assert unnamed.exit_code == 2 and "--spec-name" in unnamed.stderr
    assert "Traceback" not in unnamed.output
    survey = json.loads(invoke("compile", SPECS / "crews.stl", "--trace", path, "--json",
                               "--spec-name", "survey").stdout)
    assert survey["robustness"] == pytest.approx(0.5) and survey["spec_name"] == "survey"
    shuttle = json.loads(invoke("compile", SPECS / "crews.stl", "--trace", path, "--json",
                                "--spec-name", "shuttle").stdout)
    assert shuttle["satisfied"] is False
    wrong = invoke("compile", SPECS / "crews.stl", "--trace", path, "--spec-name", "crew")
    assert wrong.exit_code == 2 and "no spec named 'crew'" in wrong.stderr
