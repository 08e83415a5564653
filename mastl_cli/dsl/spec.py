"""A checked spec: names resolved, constants folded, bounds whole plan steps.

This is what every later layer consumes (the STL compiler, the MILP encoder, the CLI's printer).
Formula nodes are frozen dataclasses; their spans (ignored by ==) point back into the file.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from mastl_cli.errors import Span, SpecTeamError

_NOWHERE = Span(0, 0, 0, 0, 0, 0)


# Regions: the sets that in(R) asks an agent to be inside.
@dataclass(frozen=True)
class Box:
    """Axis-aligned rectangle; robustness = min over axes of size/2 - |p - center|."""

    name: str
    center: tuple[float, float]
    size: tuple[float, float]


@dataclass(frozen=True)
class Ball:
    """Euclidean disc; robustness = radius - ||p - center||_2."""

    name: str
    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class Diamond:
    """L1 ball; robustness = radius - ||p - center||_1."""

    name: str
    center: tuple[float, float]
    radius: float


Region = Box | Ball | Diamond


@dataclass(frozen=True)
class LinearTerm:
    """coeff_x * x + coeff_y * y + offset, over the agent's position signals."""

    coeff_x: float = 0.0
    coeff_y: float = 0.0
    offset: float = 0.0

    @property
    def is_constant(self) -> bool:
        return self.coeff_x == 0.0 and self.coeff_y == 0.0

    def __add__(self, other: LinearTerm) -> LinearTerm:
        return LinearTerm(self.coeff_x + other.coeff_x, self.coeff_y + other.coeff_y,
                          self.offset + other.offset)

    def scaled(self, factor: float) -> LinearTerm:
        return LinearTerm(self.coeff_x * factor, self.coeff_y * factor, self.offset * factor)


# Formulas.
@dataclass(frozen=True)
class Formula:
    pass


@dataclass(frozen=True)
class Constant(Formula):
    value: bool
    span: Span = field(default=_NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class InRegion(Formula):
    region: Region
    span: Span = field(default=_NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class Comparison(Formula):
    """left op right; robustness left - right for > and >=, right - left for < and <=."""

    left: LinearTerm
    op: str
    right: LinearTerm
    span: Span = field(default=_NOWHERE, compare=False, repr=False)

    @property
    def margin(self) -> LinearTerm:
        """The linear term whose value is this predicate's robustness."""
        difference = self.left + self.right.scaled(-1.0)
        return difference if self.op in (">", ">=") else difference.scaled(-1.0)


@dataclass(frozen=True)
class Not(Formula):
    operand: Formula
    span: Span = field(default=_NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class And(Formula):
    operands: tuple[Formula, ...]
    span: Span = field(default=_NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class Or(Formula):
    operands: tuple[Formula, ...]
    span: Span = field(default=_NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class Implies(Formula):
    left: Formula
    right: Formula
    span: Span = field(default=_NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class Eventually(Formula):
    """Max over the window [t + lower, t + upper] (upper None: to the end of the trace)."""

    lower: int
    upper: int | None
    operand: Formula
    span: Span = field(default=_NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class Always(Formula):
    lower: int
    upper: int | None
    operand: Formula
    span: Span = field(default=_NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class Until(Formula):
    """left until[lower, upper] right: right holds at some t' in the window, left on [t, t')."""

    lower: int
    upper: int | None
    left: Formula
    right: Formula
    span: Span = field(default=_NOWHERE, compare=False, repr=False)


@dataclass(frozen=True)
class PlanSettings:
    """`plan length = T, interval = k`: waypoints 0..T, k env steps between waypoints."""

    length: int
    interval: int


@dataclass(frozen=True)
class Spec:
    """A checked file. Its formulas: the one of `spec = ...`, which every agent plans for, or
    one per `spec NAME = ...` in file order (`names`), each for a sub-team of the agents."""

    formulas: tuple[Formula, ...]
    plan: PlanSettings
    regions: tuple[Region, ...]
    constants: tuple[tuple[str, float], ...]
    source: str = field(repr=False)
    filename: str
    sha256: str
    warnings: tuple[str, ...] = ()
    names: tuple[str, ...] = ()  # the named specs' names; () for the unnamed spec
    member_name: str | None = None  # set by member(): the named spec this one is of its file

    @property
    def is_team(self) -> bool:
        """Whether the file holds named specs (one per sub-team) rather than one spec."""
        return bool(self.names)

    @property
    def formula(self) -> Formula:
        """The formula every agent plans for (a file with named specs has none: see member)."""
        if self.is_team:
            raise SpecTeamError(
                f"{self.filename} holds named specs ({', '.join(self.names)}), one per "
                "sub-team; name one (--spec-name) or give the team's composition (--team)")
        return self.formulas[0]

    def member(self, name: str) -> Spec:
        """The named spec `name` of a team file as a spec of its own (same plan, regions,
        constants and text, so the same sha256)."""
        if name not in self.names:
            known = ", ".join(self.names) if self.names else "none: it has one unnamed spec"
            raise SpecTeamError(f"{self.filename} has no spec named '{name}' (its named "
                                f"specs: {known})")
        return dataclasses.replace(self, formulas=(self.formulas[self.names.index(name)],),
                                   names=(), member_name=name)

    @property
    def horizon(self) -> int | None:
        """Steps of trace the formulas read beyond t, the most of any (None: unbounded)."""
        parts = [horizon(formula) for formula in self.formulas]
        return None if None in parts else max(parts)


def horizon(formula: Formula) -> int | None:
    match formula:
        case Constant() | InRegion() | Comparison():
            return 0
        case Not(operand=operand):
            return horizon(operand)
        case And(operands=operands) | Or(operands=operands):
            parts = [horizon(op) for op in operands]
            return None if None in parts else max(parts)
        case Implies(left=left, right=right):
            parts = [horizon(left), horizon(right)]
            return None if None in parts else max(parts)
        case Eventually(upper=upper, operand=operand) | Always(upper=upper, operand=operand):
            inner = horizon(operand)
            return None if upper is None or inner is None else upper + inner
        case Until(upper=upper, left=left, right=right):
            parts = [horizon(left), horizon(right)]
            return None if upper is None or None in parts else upper + max(parts)
    raise TypeError(f"not a formula: {formula!r}")


def format_number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() and abs(value) < 1e15 else repr(value)


def format_linear(term: LinearTerm) -> str:
    parts: list[str] = []
    for coeff, signal in ((term.coeff_x, "x"), (term.coeff_y, "y")):
        if coeff == 0.0:
            continue
        magnitude = "" if abs(coeff) == 1.0 else f"{format_number(abs(coeff))}*"
        sign = "-" if coeff < 0 else "+"
        parts.append(f"{sign} {magnitude}{signal}" if parts else
                     f"{'-' if coeff < 0 else ''}{magnitude}{signal}")
    if term.offset != 0.0 or not parts:
        if parts:
            parts.append(f"{'-' if term.offset < 0 else '+'} {format_number(abs(term.offset))}")
        else:
            parts.append(format_number(term.offset))
    return " ".join(parts)


def _interval(lower: int, upper: int | None) -> str:
    return "" if lower == 0 and upper is None else f"[{lower}, {'inf' if upper is None else upper}]"


# Binding strength for printing with as few parentheses as the grammar allows.
_IMPLIES, _OR, _AND, _UNTIL, _PREFIX, _ATOM = range(6)


def _level(formula: Formula) -> int:
    match formula:
        case Implies():
            return _IMPLIES
        case Or():
            return _OR
        case And():
            return _AND
        case Until():
            return _UNTIL
        case Not() | Eventually() | Always():
            return _PREFIX
    return _ATOM


def format_formula(formula: Formula, minimum: int = _IMPLIES) -> str:
    """The formula as spec text, constants folded; parses back to the same formula."""
    text = _format(formula)
    return f"({text})" if _level(formula) < minimum else text


def _format(formula: Formula) -> str:
    match formula:
        case Constant(value=value):
            return "true" if value else "false"
        case InRegion(region=region):
            return f"in({region.name})"
        case Comparison(left=left, op=op, right=right):
            return f"{format_linear(left)} {op} {format_linear(right)}"
        case Not(operand=operand):
            return f"not {format_formula(operand, _PREFIX)}"
        case And(operands=operands):
            return " and ".join(format_formula(op, _AND + 1) for op in operands)
        case Or(operands=operands):
            return " or ".join(format_formula(op, _OR + 1) for op in operands)
        case Implies(left=left, right=right):
            return f"{format_formula(left, _OR)} -> {format_formula(right, _IMPLIES)}"
        case Eventually(lower=lower, upper=upper, operand=operand):
            return f"eventually{_interval(lower, upper)} {format_formula(operand, _PREFIX)}"
        case Always(lower=lower, upper=upper, operand=operand):
            return f"always{_interval(lower, upper)} {format_formula(operand, _PREFIX)}"
        case Until(lower=lower, upper=upper, left=left, right=right):
            return (f"{format_formula(left, _PREFIX)} until{_interval(lower, upper)} "
                    f"{format_formula(right, _PREFIX)}")
    raise TypeError(f"not a formula: {formula!r}")


def format_region(region: Region) -> str:
    cx, cy = (format_number(v) for v in region.center)
    match region:
        case Box(size=(width, height)):
            size = format_number(width) if width == height else \
                f"({format_number(width)}, {format_number(height)})"
            return f"box(center=({cx}, {cy}), size={size})"
        case Ball(radius=radius):
            return f"ball(center=({cx}, {cy}), radius={format_number(radius)})"
        case Diamond(radius=radius):
            return f"diamond(center=({cx}, {cy}), radius={format_number(radius)})"
    raise TypeError(f"not a region: {region!r}")
