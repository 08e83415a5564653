"""The syntax tree of a .stl file, exactly as written (before names and constants are resolved).

Every node is frozen and carries the Span of its text, so that the semantic pass can point at
the offending part of a line.
"""

from __future__ import annotations

from dataclasses import dataclass

from mastl_cli.errors import Span


@dataclass(frozen=True)
class Node:
    span: Span


# Expressions: formulas and arithmetic share one tree; check.py tells them apart.
@dataclass(frozen=True)
class Number(Node):
    value: float


@dataclass(frozen=True)
class Name(Node):
    name: str


@dataclass(frozen=True)
class Bool(Node):
    value: bool


@dataclass(frozen=True)
class Inside(Node):
    region: str
    region_span: Span


@dataclass(frozen=True)
class Pair(Node):
    first: Node
    second: Node


@dataclass(frozen=True)
class Arith(Node):
    op: str  # one of + - * /
    left: Node
    right: Node


@dataclass(frozen=True)
class Negate(Node):
    operand: Node


@dataclass(frozen=True)
class Compare(Node):
    op: str  # one of >= > <= <
    left: Node
    right: Node


@dataclass(frozen=True)
class Not(Node):
    operand: Node


@dataclass(frozen=True)
class Logic(Node):
    op: str  # "and", "or" or "->"
    left: Node
    right: Node


@dataclass(frozen=True)
class Interval(Node):
    lower: Node
    upper: Node


@dataclass(frozen=True)
class Temporal(Node):
    op: str  # "eventually" or "always"
    interval: Interval | None  # None: up to the end of the trace
    operand: Node


@dataclass(frozen=True)
class Until(Node):
    interval: Interval | None
    left: Node
    right: Node


# Statements.
@dataclass(frozen=True)
class ConstDef(Node):
    name: str
    value: Node


@dataclass(frozen=True)
class LetDef(Node):
    name: str
    value: Node


@dataclass(frozen=True)
class Setting(Node):
    name: str
    value: Node


@dataclass(frozen=True)
class PlanDef(Node):
    settings: tuple[Setting, ...]


@dataclass(frozen=True)
class Argument(Node):
    name: str
    value: Node


@dataclass(frozen=True)
class RegionDef(Node):
    name: str
    shape: str
    shape_span: Span
    arguments: tuple[Argument, ...]


@dataclass(frozen=True)
class SpecDef(Node):
    formula: Node
    name: str | None = None  # `spec NAME = ...`; None for the unnamed `spec = ...`
    name_span: Span | None = None


@dataclass(frozen=True)
class File(Node):
    statements: tuple[Node, ...]
