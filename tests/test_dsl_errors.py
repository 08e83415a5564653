"""Golden error messages for malformed specs, and a fuzz test that only MastlError escapes."""

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mastl_cli.dsl import parse_spec
from mastl_cli.errors import MastlError, SpecError

HEADER = "plan length = 10, interval = 5\nregion A = box(center=(0, 0), size=1)\n"

GOLDEN = {
    "missing_bound": (
        HEADER + 'spec = eventually[0] in(A)\n',
        "task.stl:3:20: unexpected ']'\n    spec = eventually[0] in(A)\n                       ^\na time interval needs two bounds, like [0, 5]",
    ),
    "unclosed_interval": (
        HEADER + 'spec = eventually[0, 1 in(A)\n',
        "task.stl:3:24: unexpected 'in'\n    spec = eventually[0, 1 in(A)\n                           ^^\nexpected one of: ']', an operator",
    ),
    "chained_comparison": (
        HEADER + 'spec = 0 <= x <= 1\n',
        "task.stl:3:15: unexpected '<='\n    spec = 0 <= x <= 1\n                  ^^\ncomparisons do not chain; write 0 <= x and x <= 1",
    ),
    "equality": (
        HEADER + 'spec = x == 1\n',
        "task.stl:3:10: unexpected '='\n    spec = x == 1\n             ^\nthere is no '==' predicate; use >=, <=, > or <",
    ),
    "c_style_and": (
        HEADER + 'spec = in(A) && in(A)\n',
        "task.stl:3:14: unexpected character '&'\n    spec = in(A) && in(A)\n                 ^\nwrite logic with the words and, or, not",
    ),
    "unclosed_paren": (
        HEADER + 'spec = (in(A) and x >= 1\n',
        "task.stl:3:25: unexpected end of the file\n    spec = (in(A) and x >= 1\n                            ^\nexpected one of: ',', ')'",
    ),
    "empty_spec": (
        HEADER + 'spec =\n',
        'task.stl:3:7: unexpected end of the file\n    spec =\n          ^\nexpected an expression',
    ),
    "unknown_region": (
        HEADER + 'spec = eventually[0, 5] in(B)\n',
        "task.stl:3:28: unknown region 'B'\n    spec = eventually[0, 5] in(B)\n                               ^\nknown: A",
    ),
    "typo_constant": (
        'const T = 10\nplan length = T, interval = 5\nregion A = box(center=(0, 0), size=1)\nspec = eventually[0, TT] in(A)\n',
        "task.stl:4:22: unknown name 'TT'\n    spec = eventually[0, TT] in(A)\n                         ^^\ndid you mean 'T'?",
    ),
    "reversed_interval": (
        HEADER + 'spec = always[5, 2] in(A)\n',
        'task.stl:3:14: empty interval: lower bound 5 is above upper bound 2\n    spec = always[5, 2] in(A)\n                 ^^^^^^',
    ),
    "fractional_bound": (
        'const T = 10\nplan length = T, interval = 5\nregion A = box(center=(0, 0), size=1)\nspec = eventually[0, T/3] in(A)\n',
        'task.stl:4:22: an upper bound must be a whole number of plan steps, not 3.33333\n    spec = eventually[0, T/3] in(A)\n                         ^^^',
    ),
    "nonlinear": (
        HEADER + 'spec = x * y >= 1\n',
        'task.stl:3:8: a product of signals is not linear\n    spec = x * y >= 1\n           ^^^^^\ncomparisons must be linear in x and y, like x - 2*y >= 1.5',
    ),
    "region_as_formula": (
        HEADER + 'spec = eventually[0, 5] A\n',
        "task.stl:3:25: 'A' is a region, not a formula\n    spec = eventually[0, 5] A\n                            ^\nwrite in(A) for 'inside region A'",
    ),
    "missing_plan": (
        'region A = box(center=(0, 0), size=1)\nspec = in(A)\n',
        "task.stl:1:1: the file has no 'plan' line\n    region A = box(center=(0, 0), size=1)\n    ^\nadd one, like: plan length = 15, interval = 20",
    ),
    "missing_spec": (
        HEADER + '',
        "task.stl:1:1: the file has no 'spec = ...' line\n    plan length = 10, interval = 5\n    ^\nadd one, like: spec = eventually[0, 5] in(A)",
    ),
    "unknown_shape": (
        'plan length = 10, interval = 5\nregion A = square(center=(0, 0), size=1)\nspec = in(A)\n',
        "task.stl:2:12: unknown shape 'square'\n    region A = square(center=(0, 0), size=1)\n               ^^^^^^\nchoose one of: box, ball, diamond",
    ),
    "missing_radius": (
        'plan length = 10, interval = 5\nregion A = ball(center=(0, 0))\nspec = in(A)\n',
        "task.stl:2:1: ball() needs the argument 'radius'\n    region A = ball(center=(0, 0))\n    ^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^\nfor example ball(center=(0, 0), radius=1)",
    ),
    "bad_plan_setting": (
        'plan length = 10, step = 5\nregion A = box(center=(0, 0), size=1)\nspec = in(A)\n',
        "task.stl:1:19: unknown plan setting 'step'\n    plan length = 10, step = 5\n                      ^^^^^^^^\nplan settings are: length, interval",
    ),
    "chained_until": (
        HEADER + 'spec = in(A) until[0, 1] in(A) until[0, 1] in(A)\n',
        "task.stl:3:32: unexpected 'until'\n    spec = in(A) until[0, 1] in(A) until[0, 1] in(A)\n                                   ^^^^^\n'until' does not chain; add parentheses, e.g. (a until[0, 1] b) until[0, 1] c",
    ),
    "duplicate_name": (
        HEADER + 'region A = ball(center=(1, 1), radius=1)\nspec = in(A)\n',
        "task.stl:3:1: 'A' is already defined on line 2\n    region A = ball(center=(1, 1), radius=1)\n    ^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^^",
    ),
    "use_before_define": (
        'plan length = T, interval = 5\nconst T = 10\nregion A = box(center=(0, 0), size=1)\nspec = in(A)\n',
        "task.stl:1:15: 'T' is used before it is defined\n    plan length = T, interval = 5\n                  ^\nmove its definition above this line",
    ),
    "division_by_zero": (
        'const T = 10 / (5 - 5)\nplan length = 10, interval = 5\nregion A = box(center=(0, 0), size=1)\nspec = in(A)\n',
        'task.stl:1:11: division by zero\n    const T = 10 / (5 - 5)\n              ^^^^^^^^^^^',
    ),
    "formula_in_arithmetic": (
        HEADER + 'spec = in(A) + 1 >= 0\n',
        'task.stl:3:8: expected a number or a signal here, not a formula\n    spec = in(A) + 1 >= 0\n           ^^^^^',
    ),
    "number_as_formula": (
        HEADER + 'spec = eventually[0, 3] 5\n',
        'task.stl:3:25: expected a formula here, not a number\n    spec = eventually[0, 3] 5\n                            ^\ncompare it, like x >= 1, or use in(REGION)',
    ),
    "bad_character": (
        HEADER + 'spec = in(A) @ 2\n',
        "task.stl:3:14: unexpected character '@'\n    spec = in(A) @ 2\n                 ^",
    ),
    # named specs (one per sub-team): either one unnamed spec or named ones, each name once
    "unnamed_after_named": (
        HEADER + 'spec a = eventually in(A)\nspec = always in(A)\n',
        "task.stl:4:1: an unnamed 'spec =' in a file with named specs (the first on line 3)\n    spec = always in(A)\n    ^^^^^^^^^^^^^^^^^^^\na file holds one unnamed spec or named ones: name this one, like spec crew_a = ...",
    ),
    "named_after_unnamed": (
        HEADER + 'spec = eventually in(A)\nspec b = always in(A)\n',
        "task.stl:4:6: a named spec in a file whose unnamed 'spec =' is on line 3\n    spec b = always in(A)\n         ^\na file holds one unnamed spec or named ones: name that one too, like spec crew_a = ...",
    ),
    "duplicate_spec_name": (
        HEADER + 'spec a = eventually in(A)\nspec a = always in(A)\n',
        "task.stl:4:6: spec 'a' is already defined on line 3\n    spec a = always in(A)\n         ^",
    ),
    "spec_used_as_formula": (
        HEADER + 'spec a = eventually in(A)\nspec b = not a\n',
        "task.stl:4:14: 'a' is a named spec, not a formula\n    spec b = not a\n                 ^\nto share a formula between specs, define it with let",
    ),
    "reserved_spec_name": (
        HEADER + 'spec x = eventually in(A)\n',
        "task.stl:3:6: 'x' is reserved\n    spec x = eventually in(A)\n         ^\nx and y are the agent's position",
    ),
}


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden_error_message(name):
    text, expected = GOLDEN[name]
    with pytest.raises(SpecError) as caught:
        parse_spec(text, "task.stl")
    assert str(caught.value) == expected


def test_every_labelled_example_is_an_error_that_gets_its_label():
    from mastl_cli.dsl.parser import _LABELLED_EXAMPLES

    for label, examples in _LABELLED_EXAMPLES.items():
        for example in examples:
            with pytest.raises(SpecError) as caught:
                parse_spec(example, "x.stl")
            assert caught.value.hint == label, example


def test_labels_claim_parser_states_no_other_error_reaches():
    """A label keyed on a generic state would mislabel unrelated errors: keep them apart."""
    import lark

    from mastl_cli.dsl.parser import _LABELLED_EXAMPLES, _error_key, _parser

    owners = {}
    for label, examples in _LABELLED_EXAMPLES.items():
        for example in examples:
            with pytest.raises(lark.exceptions.UnexpectedInput) as caught:
                _parser().parse(example)
            owners.setdefault(_error_key(caught.value), set()).add(label)
    assert all(len(labels) == 1 for labels in owners.values())
    for text in [HEADER + "spec = eventually[0, 1 x >= 0", HEADER + "spec = in(A) in(A)",
                 HEADER + "spec = 1 2", "plan length = 1 interval = 2"]:
        with pytest.raises(SpecError) as caught:
            parse_spec(text, "t.stl")
        assert caught.value.hint.startswith("expected"), text


def test_error_location_points_at_the_offending_text():
    text = HEADER + "spec = eventually[0, 5] in(Q)\n"
    with pytest.raises(SpecError) as caught:
        parse_spec(text, "task.stl")
    span = caught.value.span
    assert text[span.start:span.end] == "Q"
    assert (span.line, span.column) == (3, 28)


_TOKENS = ["spec", "=", "plan", "length", "interval", "region", "const", "let", "A", "T",
           "x", "y", "inf", "box", "ball", "diamond", "center", "size", "radius", "in", "(",
           ")", "[", "]", ",", "and", "or", "not", "->", "until", "eventually", "always",
           "true", "false", ">=", "<", "+", "-", "*", "/", "0", "1", "2.5", "1e999", "\n",
           "#", "@", "=="]

_SETTINGS = settings(max_examples=300, deadline=None,
                     suppress_health_check=[HealthCheck.too_slow])


def _only_mastl_errors(text: str) -> None:
    try:
        parse_spec(text, "fuzz.stl")
    except MastlError as error:
        assert str(error)


@_SETTINGS
@given(st.text(max_size=200))
def test_fuzz_arbitrary_text_raises_only_mastl_errors(text):
    _only_mastl_errors(text)


@_SETTINGS
@given(st.lists(st.sampled_from(_TOKENS), max_size=40))
def test_fuzz_token_soup_raises_only_mastl_errors(tokens):
    _only_mastl_errors(" ".join(tokens))


@_SETTINGS
@given(st.lists(st.sampled_from(_TOKENS), max_size=25))
def test_fuzz_after_valid_header_raises_only_mastl_errors(tokens):
    _only_mastl_errors(HEADER + "spec = " + " ".join(tokens))


@pytest.mark.parametrize("text", [
    "spec = " + "(" * 5000 + "true" + ")" * 5000,
    "spec = " + "not " * 5000 + "true",
    "spec = " + "- " * 5000 + "1 >= x",
    "spec = " + " and ".join(["true"] * 3000),
    "spec = " + "(" * 5000,
])
def test_deep_nesting_parses_or_is_a_clear_error(text):
    _only_mastl_errors(HEADER + text)


def test_nesting_beyond_the_limit_names_the_limit():
    with pytest.raises(MastlError, match="nested more than 100 deep"):
        parse_spec(HEADER + "spec = " + "not " * 500 + "true", "deep.stl")
