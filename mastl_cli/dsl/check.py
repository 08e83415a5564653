"""The semantic pass: syntax tree -> checked Spec (mastl_cli.dsl.spec).

Resolves names (constants, `let` formulas, regions, the signals x and y), folds constant
arithmetic, keeps comparisons linear in x and y, and checks bounds and plan settings. Every
error points at the part of the file it is about.
"""

from __future__ import annotations

import difflib
import hashlib
import math
from dataclasses import dataclass

from mastl_cli.dsl import ast
from mastl_cli.dsl import spec as s
from mastl_cli.dsl.team import WHOLE_TEAM
from mastl_cli.errors import Span, SpecSemanticError

SIGNALS = {"x": s.LinearTerm(coeff_x=1.0), "y": s.LinearTerm(coeff_y=1.0)}
UNBOUNDED = "inf"  # the name that stands for an open upper bound, as in eventually[3, inf]
MAX_DEPTH = 100
_PLAN_SETTINGS = ("length", "interval")
_REGION_ARGUMENTS = {"box": ("center", "size"), "ball": ("center", "radius"),
                     "diamond": ("center", "radius")}


@dataclass(frozen=True)
class _Scope:
    constants: dict[str, float]
    lets: dict[str, s.Formula]
    regions: dict[str, s.Region]
    defined_later: dict[str, Span]
    specs: dict[str, Span]  # named specs defined so far


class _Checker:
    def __init__(self, source: str, filename: str):
        self.source = source
        self.filename = filename

    def error(self, message: str, span: Span, hint: str = "") -> SpecSemanticError:
        return SpecSemanticError(message, span, self.filename, self.source, hint)

    # values: a float (constant), a LinearTerm (mentions x or y), or a Formula
    def value(self, node: ast.Node, scope: _Scope, depth: int = 0):
        if depth > MAX_DEPTH:
            raise self.error(f"expression nested more than {MAX_DEPTH} deep", node.span)
        deeper = depth + 1
        match node:
            case ast.Number(value=value):
                if not math.isfinite(value):
                    raise self.error("number too large", node.span)
                return value
            case ast.Name():
                return self.name(node, scope)
            case ast.Bool(value=value):
                return s.Constant(value, node.span)
            case ast.Inside(region=region):
                if region not in scope.regions:
                    raise self.unknown(region, node.region_span, scope, "region",
                                       list(scope.regions))
                return s.InRegion(scope.regions[region], node.span)
            case ast.Pair():
                raise self.error("a pair (a, b) is only allowed as a region's center or size",
                                 node.span)
            case ast.Negate(operand=operand):
                inner = self.arithmetic(operand, scope, deeper)
                return -inner if isinstance(inner, float) else inner.scaled(-1.0)
            case ast.Arith(op=op, left=left, right=right):
                return self.combine(node, op, self.arithmetic(left, scope, deeper),
                                    self.arithmetic(right, scope, deeper))
            case ast.Compare(op=op, left=left, right=right):
                lhs, rhs = (self.as_linear(self.arithmetic(side, scope, deeper))
                            for side in (left, right))
                return s.Comparison(lhs, op, rhs, node.span)
            case ast.Not(operand=operand):
                return s.Not(self.formula(operand, scope, deeper), node.span)
            case ast.Logic(op="->", left=left, right=right):
                return s.Implies(self.formula(left, scope, deeper),
                                 self.formula(right, scope, deeper), node.span)
            case ast.Logic(op=op, left=left, right=right):
                kind = s.And if op == "and" else s.Or
                operands = []
                for side in (left, right):
                    part = self.formula(side, scope, deeper)
                    # a and b and c is one n-ary node: smooth robustness weighs all three alike
                    operands.extend(part.operands if isinstance(part, kind) else (part,))
                return kind(tuple(operands), node.span)
            case ast.Temporal(op=op, interval=interval, operand=operand):
                lower, upper = self.bounds(interval, scope)
                kind = s.Eventually if op == "eventually" else s.Always
                return kind(lower, upper, self.formula(operand, scope, deeper), node.span)
            case ast.Until(interval=interval, left=left, right=right):
                lower, upper = self.bounds(interval, scope)
                return s.Until(lower, upper, self.formula(left, scope, deeper),
                               self.formula(right, scope, deeper), node.span)
        raise self.error("this is not an expression", node.span)

    def name(self, node: ast.Name, scope: _Scope):
        name = node.name
        if name in SIGNALS:
            return SIGNALS[name]
        if name in scope.constants:
            return scope.constants[name]
        if name in scope.lets:
            return scope.lets[name]
        if name in scope.regions:
            raise self.error(f"'{name}' is a region, not a formula", node.span,
                             f"write in({name}) for 'inside region {name}'")
        if name in scope.defined_later:
            raise self.error(f"'{name}' is used before it is defined", node.span,
                             "move its definition above this line")
        if name == UNBOUNDED:
            raise self.error("'inf' may only be the upper bound of a time interval", node.span)
        if name in scope.specs:
            raise self.error(f"'{name}' is a named spec, not a formula", node.span,
                             "to share a formula between specs, define it with let")
        known = [*scope.constants, *scope.lets, *scope.regions, *SIGNALS]
        raise self.unknown(name, node.span, scope, "name", known)

    def unknown(self, name: str, span: Span, scope: _Scope, kind: str, known) -> Exception:
        if kind == "region" and name in scope.defined_later:
            return self.error(f"region '{name}' is used before it is defined", span,
                              "move its definition above this line")
        close = difflib.get_close_matches(name, known, n=1)
        hint = f"did you mean '{close[0]}'?" if close else (
            f"known: {', '.join(sorted(known))}" if known else "")
        return self.error(f"unknown {kind} '{name}'", span, hint)

    def combine(self, node: ast.Arith, op: str, left, right):
        if op in "+-":
            if op == "-":
                right = -right if isinstance(right, float) else right.scaled(-1.0)
            if isinstance(left, float) and isinstance(right, float):
                return left + right
            return self.as_linear(left) + self.as_linear(right)
        if op == "*":
            if isinstance(left, float) and isinstance(right, float):
                return self.finite(left * right, node)
            if isinstance(left, float) or isinstance(right, float):
                factor, term = (left, right) if isinstance(left, float) else (right, left)
                return term.scaled(factor)
            raise self.error("a product of signals is not linear", node.span,
                             "comparisons must be linear in x and y, like x - 2*y >= 1.5")
        if not isinstance(right, float):
            raise self.error("dividing by a signal is not linear", node.span,
                             "comparisons must be linear in x and y, like x - 2*y >= 1.5")
        if right == 0.0:
            raise self.error("division by zero", node.span)
        return self.finite(left / right, node) if isinstance(left, float) else \
            left.scaled(1.0 / right)

    def finite(self, value: float, node: ast.Node) -> float:
        if not math.isfinite(value):
            raise self.error("number too large", node.span)
        return value

    @staticmethod
    def as_linear(value) -> s.LinearTerm:
        return s.LinearTerm(offset=value) if isinstance(value, float) else value

    def arithmetic(self, node: ast.Node, scope: _Scope, depth: int):
        value = self.value(node, scope, depth)
        if isinstance(value, s.Formula):
            raise self.error("expected a number or a signal here, not a formula", node.span)
        return value

    def formula(self, node: ast.Node, scope: _Scope, depth: int = 0) -> s.Formula:
        value = self.value(node, scope, depth)
        if not isinstance(value, s.Formula):
            raise self.error("expected a formula here, not a number", node.span,
                             "compare it, like x >= 1, or use in(REGION)")
        return value

    def constant(self, node: ast.Node, scope: _Scope) -> float:
        value = self.value(node, scope)
        if not isinstance(value, float):
            raise self.error("expected a constant number here", node.span,
                             "only numbers and constants may appear here, not x, y or formulas")
        return value

    def whole(self, node: ast.Node, scope: _Scope, what: str, minimum: int) -> int:
        value = self.constant(node, scope)
        rounded = round(value)
        if abs(value - rounded) > 1e-9 * max(1.0, abs(value)):
            raise self.error(f"{what} must be a whole number of plan steps, not "
                             f"{value:.6g}", node.span)
        if rounded < minimum:
            raise self.error(f"{what} must be at least {minimum}, not {rounded}", node.span)
        return int(rounded)

    def bounds(self, interval: ast.Interval | None, scope: _Scope) -> tuple[int, int | None]:
        if interval is None:
            return 0, None
        lower = self.whole(interval.lower, scope, "a lower bound", 0)
        if isinstance(interval.upper, ast.Name) and interval.upper.name == UNBOUNDED:
            return lower, None
        upper = self.whole(interval.upper, scope, "an upper bound", 0)
        if lower > upper:
            raise self.error(f"empty interval: lower bound {lower} is above upper bound {upper}",
                             interval.span)
        return lower, upper

    def region(self, node: ast.RegionDef, scope: _Scope) -> s.Region:
        if node.shape not in _REGION_ARGUMENTS:
            raise self.error(f"unknown shape '{node.shape}'", node.shape_span,
                             "choose one of: box, ball, diamond")
        allowed = _REGION_ARGUMENTS[node.shape]
        given: dict[str, ast.Argument] = {}
        for argument in node.arguments:
            if argument.name not in allowed:
                raise self.error(f"{node.shape}() takes no argument '{argument.name}'",
                                 argument.span, f"it takes: {', '.join(allowed)}")
            if argument.name in given:
                raise self.error(f"argument '{argument.name}' given twice", argument.span)
            given[argument.name] = argument
        for name in allowed:
            if name not in given:
                raise self.error(f"{node.shape}() needs the argument '{name}'", node.span,
                                 f"for example {node.shape}(center=(0, 0), "
                                 f"{'size' if node.shape == 'box' else 'radius'}=1)")
        center = self.pair(given["center"].value, scope, "center")
        if node.shape == "box":
            value = given["size"].value
            size = self.pair(value, scope, "size") if isinstance(value, ast.Pair) else \
                (self.constant(value, scope),) * 2
            if min(size) <= 0:
                raise self.error("a box's size must be positive", value.span)
            return s.Box(node.name, center, size)
        radius_node = given["radius"].value
        radius = self.constant(radius_node, scope)
        if radius <= 0:
            raise self.error("a radius must be positive", radius_node.span)
        kind = s.Ball if node.shape == "ball" else s.Diamond
        return kind(node.name, center, radius)

    def pair(self, node: ast.Node, scope: _Scope, what: str) -> tuple[float, float]:
        if not isinstance(node, ast.Pair):
            raise self.error(f"{what} must be a pair like (0, 0)", node.span)
        return self.constant(node.first, scope), self.constant(node.second, scope)

    def plan(self, node: ast.PlanDef, scope: _Scope) -> s.PlanSettings:
        values: dict[str, int] = {}
        for setting in node.settings:
            if setting.name not in _PLAN_SETTINGS:
                raise self.error(f"unknown plan setting '{setting.name}'", setting.span,
                                 f"plan settings are: {', '.join(_PLAN_SETTINGS)}")
            if setting.name in values:
                raise self.error(f"plan setting '{setting.name}' given twice", setting.span)
            values[setting.name] = self.whole(setting.value, scope, f"plan {setting.name}", 1)
        for name in _PLAN_SETTINGS:
            if name not in values:
                raise self.error(f"the plan needs '{name}'", node.span,
                                 "write: plan length = 15, interval = 20")
        return s.PlanSettings(values["length"], values["interval"])

    def file(self, tree: ast.File) -> s.Spec:
        later = {}
        for statement in tree.statements:
            if isinstance(statement, (ast.ConstDef, ast.LetDef, ast.RegionDef)):
                later.setdefault(statement.name, statement.span)
        scope = _Scope({}, {}, {}, later, {})
        plan = None
        specs: dict[str | None, tuple[s.Formula, Span]] = {}  # name (None: unnamed) -> formula
        first_definition: dict[str, Span] = {}
        for statement in tree.statements:
            if isinstance(statement, (ast.ConstDef, ast.LetDef, ast.RegionDef)):
                name = statement.name
                if name in SIGNALS or name == UNBOUNDED:
                    raise self.error(f"'{name}' is reserved", statement.span,
                                     "x and y are the agent's position; inf is an open bound")
                if name in first_definition:
                    line = first_definition[name].line
                    raise self.error(f"'{name}' is already defined on line {line}",
                                     statement.span)
                first_definition[name] = statement.span
                del scope.defined_later[name]
            match statement:
                case ast.ConstDef(name=name, value=value):
                    scope.constants[name] = self.constant(value, scope)
                case ast.LetDef(name=name, value=value):
                    scope.lets[name] = self.formula(value, scope)
                case ast.RegionDef(name=name):
                    scope.regions[name] = self.region(statement, scope)
                case ast.PlanDef():
                    if plan is not None:
                        raise self.error("the plan is set twice", statement.span)
                    plan = self.plan(statement, scope)
                case ast.SpecDef():
                    self.spec_statement(statement, scope, specs)
        end = tree.span
        if not specs:
            raise self.error("the file has no 'spec = ...' line", end,
                             "add one, like: spec = eventually[0, 5] in(A)")
        if plan is None:
            raise self.error("the file has no 'plan' line", end,
                             "add one, like: plan length = 15, interval = 20")
        names = tuple(name for name in specs if name is not None)
        formulas = tuple(formula for formula, _ in specs.values())
        warnings = []
        for name, formula in zip(names or (None,), formulas):
            reach = s.horizon(formula)
            if reach is not None and reach > plan.length:
                which = "the formula" if name is None else f"spec '{name}'"
                warnings.append(f"{self.filename}: {which} reads {reach} steps ahead but the "
                                f"plan has {plan.length}; windows past waypoint {plan.length} "
                                "are cut off")
        return s.Spec(formulas=formulas, plan=plan, regions=tuple(scope.regions.values()),
                      constants=tuple(scope.constants.items()), source=self.source,
                      filename=self.filename,
                      sha256=hashlib.sha256(self.source.encode()).hexdigest(),
                      warnings=tuple(warnings), names=names)

    def spec_statement(self, statement: ast.SpecDef, scope: _Scope,
                       specs: dict[str | None, tuple[s.Formula, Span]]) -> None:
        """Adds `spec = F` or `spec NAME = F` to `specs`: one unnamed spec, or named ones."""
        name = statement.name
        where = statement.span if name is None else statement.name_span
        if name is None and None in specs:
            raise self.error("'spec =' appears twice", statement.span,
                             "combine the formulas with and")
        if name is None and specs:
            line = next(iter(specs.values()))[1].line
            raise self.error(f"an unnamed 'spec =' in a file with named specs (the first on "
                             f"line {line})", statement.span,
                             "a file holds one unnamed spec or named ones: name this one, "
                             "like spec crew_a = ...")
        if name is not None and None in specs:
            line = specs[None][1].line
            raise self.error(f"a named spec in a file whose unnamed 'spec =' is on line "
                             f"{line}", where,
                             "a file holds one unnamed spec or named ones: name that one "
                             "too, like spec crew_a = ...")
        if name is not None and name in specs:
            raise self.error(f"spec '{name}' is already defined on line {specs[name][1].line}",
                             where)
        if name is not None and name in SIGNALS:
            raise self.error(f"'{name}' is reserved", where,
                             "x and y are the agent's position")
        if name == WHOLE_TEAM:
            raise self.error(f"'{name}' is reserved", where,
                             "results call the whole team 'all'; choose another name")
        formula = self.formula(statement.formula, scope)
        specs[name] = (formula, statement.span)
        if name is not None:
            scope.specs[name] = statement.span


def check(tree: ast.File, source: str, filename: str = "<spec>") -> s.Spec:
    """Resolves and checks a parsed file; raises SpecSemanticError at the offending span."""
    try:
        return _Checker(source, filename).file(tree)
    except RecursionError:
        raise SpecSemanticError("the file is nested too deeply to check", tree.span, filename,
                                source) from None
