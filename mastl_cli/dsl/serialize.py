"""A checked spec as plain JSON-ready data (what `mastl compile --json` prints)."""

from __future__ import annotations

import math

from mastl_cli.dsl import spec as s
from mastl_cli.errors import Span


def json_number(value: float) -> float | str:
    """JSON has no infinity: write it as the string "inf" or "-inf"."""
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def _span(span: Span) -> dict:
    return {"line": span.line, "column": span.column, "end_line": span.end_line,
            "end_column": span.end_column}


def _linear(term: s.LinearTerm) -> dict:
    return {"x": term.coeff_x, "y": term.coeff_y, "constant": term.offset}


def region_to_dict(region: s.Region) -> dict:
    data = {"name": region.name, "center": list(region.center)}
    match region:
        case s.Box(size=size):
            data.update(shape="box", size=list(size))
        case s.Ball(radius=radius):
            data.update(shape="ball", radius=radius)
        case s.Diamond(radius=radius):
            data.update(shape="diamond", radius=radius)
    return data


def _interval(lower: int, upper: int | None) -> list:
    return [lower, "inf" if upper is None else upper]


def formula_to_dict(formula: s.Formula) -> dict:
    match formula:
        case s.Constant(value=value):
            data = {"op": "true" if value else "false"}
        case s.InRegion(region=region):
            data = {"op": "in", "region": region.name}
        case s.Comparison(left=left, op=op, right=right):
            data = {"op": op, "left": _linear(left), "right": _linear(right)}
        case s.Not(operand=operand):
            data = {"op": "not", "operand": formula_to_dict(operand)}
        case s.And(operands=operands) | s.Or(operands=operands):
            data = {"op": "and" if isinstance(formula, s.And) else "or",
                    "operands": [formula_to_dict(op) for op in operands]}
        case s.Implies(left=left, right=right):
            data = {"op": "->", "left": formula_to_dict(left), "right": formula_to_dict(right)}
        case s.Eventually(lower=lower, upper=upper, operand=operand) | \
                s.Always(lower=lower, upper=upper, operand=operand):
            data = {"op": "eventually" if isinstance(formula, s.Eventually) else "always",
                    "interval": _interval(lower, upper), "operand": formula_to_dict(operand)}
        case s.Until(lower=lower, upper=upper, left=left, right=right):
            data = {"op": "until", "interval": _interval(lower, upper),
                    "left": formula_to_dict(left), "right": formula_to_dict(right)}
        case _:
            raise TypeError(f"not a formula: {formula!r}")
    data["span"] = _span(formula.span)
    return data


def _horizon(value: int | None) -> int | str:
    return "inf" if value is None else value


def spec_to_dict(spec: s.Spec) -> dict:
    """The file as JSON-ready data: `formula_text` and `formula` for its unnamed spec, or
    `specs` (name, horizon, formula_text, formula; file order) for its named ones."""
    data = {
        "file": spec.filename,
        "sha256": spec.sha256,
        "plan": {"length": spec.plan.length, "interval": spec.plan.interval,
                 "waypoints": spec.plan.length + 1},
        "horizon": _horizon(spec.horizon),
        "constants": dict(spec.constants),
        "regions": [region_to_dict(region) for region in spec.regions],
    }
    if spec.is_team:
        data["specs"] = [{"name": name, "horizon": _horizon(s.horizon(formula)),
                          "formula_text": s.format_formula(formula),
                          "formula": formula_to_dict(formula)}
                         for name, formula in zip(spec.names, spec.formulas)]
    else:
        data["formula_text"] = s.format_formula(spec.formula)
        data["formula"] = formula_to_dict(spec.formula)
    data["warnings"] = list(spec.warnings)
    return data
