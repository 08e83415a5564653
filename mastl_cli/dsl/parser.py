"""Text -> syntax tree (mastl_cli.dsl.ast), with located, labelled syntax errors.

The AST is built by lark's LALR parser calling the transformer as it reduces, so nesting depth
never meets Python's recursion limit here. All tokens are kept so that every node's span covers
its keywords too (a span is the union of its children's).
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

import lark
from lark import Lark, Token, Transformer

from mastl_cli.dsl import ast
from mastl_cli.errors import Span, SpecSyntaxError

_PUNCTUATION = {"(", ")", "[", "]", ",", "=", "+", "-", "*", "/", "->"}
_KEYWORDS = {"and", "or", "not", "eventually", "always", "until", "in", "true", "false",
             "const", "let", "plan", "region", "spec"}


def _token_span(token: Token) -> Span:
    return Span(token.line, token.column, token.end_line, token.end_column,
                token.start_pos, token.end_pos)


def _span_of(item) -> Span:
    return _token_span(item) if isinstance(item, Token) else item.span


def _union(items) -> Span:
    spans = [_span_of(item) for item in items if item is not None]
    first = min(spans, key=lambda s: s.start)
    last = max(spans, key=lambda s: s.end)
    return Span(first.line, first.column, last.end_line, last.end_column, first.start, last.end)


def _meaningful(children):
    """Drops keyword and punctuation tokens, keeps nodes, names, numbers and comparators."""
    return [c for c in children
            if not (isinstance(c, Token) and (c.type not in ("NAME", "NUMBER", "COMPARATOR")))
            and c is not None]


class _ToAst(Transformer):
    """Builds ast nodes; called by the LALR parser at each reduction."""

    # expressions
    def number(self, children):
        (token,) = children
        return ast.Number(_token_span(token), float(token))

    def name(self, children):
        (token,) = children
        return ast.Name(_token_span(token), str(token))

    def true_const(self, children):
        return ast.Bool(_union(children), True)

    def false_const(self, children):
        return ast.Bool(_union(children), False)

    def inside(self, children):
        (region,) = _meaningful(children)
        return ast.Inside(_union(children), str(region), _token_span(region))

    def paren(self, children):
        (inner,) = _meaningful(children)
        return inner

    def pair(self, children):
        first, second = _meaningful(children)
        return ast.Pair(_union(children), first, second)

    def _arith(op):
        def build(self, children):
            left, right = _meaningful(children)
            return ast.Arith(_union(children), op, left, right)
        return build

    add, sub, mul, div = _arith("+"), _arith("-"), _arith("*"), _arith("/")

    def neg(self, children):
        (operand,) = _meaningful(children)
        return ast.Negate(_union(children), operand)

    def compare(self, children):
        left, op, right = _meaningful(children)
        return ast.Compare(_union(children), str(op), left, right)

    def not_op(self, children):
        (operand,) = _meaningful(children)
        return ast.Not(_union(children), operand)

    def _logic(op):
        def build(self, children):
            left, right = _meaningful(children)
            return ast.Logic(_union(children), op, left, right)
        return build

    and_op, or_op, implies_op = _logic("and"), _logic("or"), _logic("->")

    def interval(self, children):
        lower, upper = _meaningful(children)
        return ast.Interval(_union(children), lower, upper)

    def _temporal(op):
        def build(self, children):
            parts = _meaningful(children)
            interval = parts[0] if len(parts) == 2 else None
            return ast.Temporal(_union(children), op, interval, parts[-1])
        return build

    eventually_op, always_op = _temporal("eventually"), _temporal("always")

    def until_op(self, children):
        parts = _meaningful(children)
        interval = parts[1] if len(parts) == 3 else None
        return ast.Until(_union(children), interval, parts[0], parts[-1])

    # statements
    def const_def(self, children):
        name, value = _meaningful(children)
        return ast.ConstDef(_union(children), str(name), value)

    def let_def(self, children):
        name, value = _meaningful(children)
        return ast.LetDef(_union(children), str(name), value)

    def setting(self, children):
        name, value = _meaningful(children)
        return ast.Setting(_union(children), str(name), value)

    def plan_def(self, children):
        return ast.PlanDef(_union(children), tuple(_meaningful(children)))

    def argument(self, children):
        name, value = _meaningful(children)
        return ast.Argument(_union(children), str(name), value)

    def region_def(self, children):
        name, shape, *arguments = _meaningful(children)
        return ast.RegionDef(_union(children), str(name), str(shape), _token_span(shape),
                             tuple(arguments))

    def spec_def(self, children):
        *name, formula = _meaningful(children)
        if name:
            return ast.SpecDef(_union(children), formula, str(name[0]), _token_span(name[0]))
        return ast.SpecDef(_union(children), formula)

    def start(self, children):
        if not children:
            return ast.File(Span(1, 1, 1, 1, 0, 0), ())
        return ast.File(_union(children), tuple(children))


@lru_cache(maxsize=1)
def _parser() -> Lark:
    grammar = resources.files("mastl_cli.dsl").joinpath("grammar.lark").read_text()
    return Lark(grammar, parser="lalr", transformer=_ToAst(), keep_all_tokens=True,
                maybe_placeholders=False)


# Common mistakes, each shown by examples that end in the offending token. A real error gets
# the label of the example that fails in the same parser state on the same kind of token.
_LABELLED_EXAMPLES = {
    "a time interval needs two bounds, like [0, 5]": [
        "spec = eventually[0] in(A)",
        "spec = in(A) until[0] in(B)",
    ],
    "comparisons do not chain; write 0 <= x and x <= 1": [
        "spec = 0 <= x <= 1",
        "spec = x >= 0 >= y",
    ],
    "'until' does not chain; add parentheses, e.g. (a until[0, 1] b) until[0, 1] c": [
        "spec = in(A) until[0, 1] in(B) until[0, 1] in(C)",
        "spec = in(A) until in(B) until in(C)",
    ],
    "there is no '==' predicate; use >=, <=, > or <": [
        "spec = x == 1",
        "spec = x = 1",
    ],
    "in(...) takes the name of a region, like in(A)": [
        "spec = in((0, 0))",
        "spec = in(1)",
        "spec = in(x + 1)",
    ],
    "a region is a shape call, like box(center=(0, 0), size=1)": [
        "region A = (0, 0)",
        "region A = 1",
        "region A = box",
        "region A box(center=(0,0), size=1)",
    ],
    "plan settings are written name = value, like: plan length = 15, interval = 20": [
        "plan 15",
        "plan length 15",
    ],
}

def _error_key(error: lark.exceptions.UnexpectedInput):
    """Where the parser stood (top LALR state; the stack below varies with what came before)."""
    token = getattr(error, "token", None)
    state = getattr(error, "state", None)
    position = getattr(state, "position", None)
    return position, token.type if token is not None else "$END"


@lru_cache(maxsize=1)
def _label_table() -> dict:
    table = {}
    for label, examples in _LABELLED_EXAMPLES.items():
        for example in examples:
            try:
                _parser().parse(example)
            except lark.exceptions.UnexpectedInput as error:
                table.setdefault(_error_key(error), label)
    return table


_TOKEN_WORDS = {"NAME": "a name", "NUMBER": "a number",
                "COMPARATOR": "a comparison (>=, <=, >, <)", "$END": "the end of the file"}
_EXPRESSION_STARTS = {"NAME", "NUMBER", "LPAR", "TRUE", "FALSE", "IN", "NOT", "EVENTUALLY",
                      "ALWAYS", "MINUS"}
_STATEMENT_STARTS = {"CONST", "LET", "PLAN", "REGION", "SPEC"}


@lru_cache(maxsize=1)
def _operator_terminals() -> frozenset[str]:
    """Terminal names of the binary operators (lark names '->' itself)."""
    operators = {"and", "or", "until", "->", "+", "-", "*", "/"}
    names = {t.name for t in _parser().terminals
             if t.pattern.type == "str" and t.pattern.value in operators}
    return frozenset(names | {"COMPARATOR"})


def _describe_expected(expected: set[str]) -> str:
    parser = _parser()
    words = []
    names = set(expected)
    if _EXPRESSION_STARTS <= names:
        names -= _EXPRESSION_STARTS
        words.append("an expression")
    if names & {"RPAR", "RSQB", "COMMA"}:
        # inside brackets a new statement cannot start; LALR's merged lookaheads still list it
        names -= _STATEMENT_STARTS | {"$END"}
    if _STATEMENT_STARTS <= names:
        names -= _STATEMENT_STARTS
        words.append("a statement (const, let, plan, region or spec)")
    operators = names & _operator_terminals()
    if len(operators) >= 3:
        names -= operators
    for name in sorted(names, key=lambda n: (n not in ("RPAR", "RSQB", "COMMA"), n)):
        if name in _TOKEN_WORDS:
            words.append(_TOKEN_WORDS[name])
            continue
        try:
            pattern = parser.get_terminal(name).pattern
        except KeyError:
            words.append(name)
            continue
        words.append(f"'{pattern.value}'" if pattern.type == "str" else name.lower())
    if len(operators) >= 3:
        words.append("an operator")
    if not words:
        return ""
    if len(words) == 1:
        return f"expected {words[0]}"
    return "expected one of: " + ", ".join(words)


def _describe_token(token: Token) -> str:
    if token.type == "$END":
        return "the end of the file"
    if token.type == "NAME":
        return f"name '{token}'"
    if token.type == "NUMBER":
        return f"number {token}"
    return f"'{token}'"


def _end_span(text: str) -> Span:
    """Just after the last thing written (trailing blank lines and comments would hide it)."""
    end = len(text.rstrip())
    line = text.count("\n", 0, end) + 1
    column = end - (text.rfind("\n", 0, end) + 1) + 1
    return Span(line, column, line, column, end, end)


def parse(text: str, filename: str = "<spec>") -> ast.File:
    """Parses the text of a .stl file; raises SpecSyntaxError with location and expectations."""
    try:
        return _parser().parse(text)
    except lark.exceptions.UnexpectedCharacters as error:
        span = Span(error.line, error.column, error.line, error.column + 1, error.pos_in_stream,
                    error.pos_in_stream + 1)
        char = text[error.pos_in_stream] if error.pos_in_stream < len(text) else ""
        hint = ""
        if char in "&|!":
            hint = "write logic with the words and, or, not"

        raise SpecSyntaxError(f"unexpected character {char!r}", span, filename, text,
                              hint) from None
    except lark.exceptions.UnexpectedInput as error:
        token = getattr(error, "token", None)
        at_end = token is None or token.type == "$END"
        span = _end_span(text) if at_end else _token_span(token)
        label = _label_table().get(_error_key(error))
        message = f"unexpected {_describe_token(token) if token is not None else 'end of file'}"
        if at_end:
            message = "unexpected end of the file"
        # accepts: what the parser really takes here; expected: LALR's merged lookaheads
        possible = getattr(error, "accepts", None) or getattr(error, "expected", ())
        hint = label or _describe_expected(set(possible))
        raise SpecSyntaxError(message, span, filename, text, hint) from None
    except lark.exceptions.VisitError as error:  # only a bug in _ToAst can get here
        raise error.orig_exc from None
