"""The MILP baseline (STLPY, Kurtz & Lin) on HiGHS through scipy.optimize.milp.

One mixed-integer program per agent plans waypoints w_0..w_T for the spec from that agent's
own start, as the paper's STLPY baseline did (its code solved it with Gurobi).

Dynamics: w_0 = start + u_0 and w_t = w_{t-1} + u_t, with |u_t| <= max_step per axis. The spec
is applied to w_0..w_T (spec time t = waypoint t, as for the learned planners); STLPY itself
applies it to the trajectory from the start state on, so its time 0 is our start, not w_0.

Encoding (STLPY's GurobiMICPSolver, robustness maximised with one variable rho): robustness
is a tree of min and max over functions linear in the waypoints. `not` is pushed down to the
predicates (positive normal form: not min = max of negations, `a -> b` = max(-a, b), and
eventually / always / until are unrolled into max / min over their windows first), so every
predicate instance at every time step the formula reads is linear in one waypoint:
  - a box: min over its 4 half-planes of (half side - distance along that axis);
  - a diamond: min over the 4 sign patterns of radius - (+-dx +- dy) (exactly radius - |d|_1);
  - a comparison: its margin, already linear.
A ball's radius - |d|_2 is not linear, so it is refused (MilpUnsupported).
Every node of the tree gets a satisfaction variable z, meaning "this node's robustness is at
least rho": a min node has z <= z_child for each child, a max node z <= sum of z_child, the
root z = 1. Linear leaves carry the big-M rows leaf(w_t) >= rho - M (1 - z): a predicate
instance inside a min node shares that node's z (binary then: a box at one time step is one
binary with four rows), one inside a max node (a negated box, say) gets its own binary z.
Other z stay continuous in [0, 1]: a positive z forces some child to be positive, down to
binaries that must then be 1, so rho is at most the robustness and at best equal to it.
Identical subformulas at the same time step share their variables. The objective is
-rho + control_weight * sum_t |u_t|_1, with rho >= rho_min + margin. Quadratic costs are not
MILP (the paper's code used sum u'u with Gurobi); the L1 cost keeps the plan from wandering.

The margin is what makes the followed plan satisfy the spec: robustness is signed by polarity,
so rho >= margin on the spec's own regions puts a waypoint at least the margin inside a
region the formula must be in, at least the margin outside one it must avoid, and past a
linear predicate's line by the margin on the side the formula needs. (The paper's code shrank
every region instead, avoided ones too, which plans through the real obstacle.)

Windows are cut at the end of the plan as in mastl_cli.stl (rtamt's discrete-time semantics).
An empty window, `true` and `false` make a robustness +inf or -inf; these never depend on the
trajectory, so they are folded away while the tree is built (+inf is dropped from a min and
wins a max, -inf the other way round) and no big constant stands in for them. A formula that
folds to -inf is infeasible, one that folds to +inf holds for every plan.

Big-M: every start lies in the area [0, area_size]^2, so w_t lies in the area grown by
max_step * (t + 1) on every side (at most area_size + 2 max_step (T + 1) wide). Interval
arithmetic over these boxes bounds every leaf below, L, and the root above, U (the largest
rho could be); leaf(w) >= rho - M (1 - z) uses M = U - L, the smallest M that leaves the row
inactive whenever z = 0. `MilpEncoding.big_m` is the largest.

The program is built once per spec and config; only the two rows that pin w_0 - u_0 to the
start change between agents.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import csr_array

from mastl_cli.dsl import spec as s
from mastl_cli.errors import MastlError

# Solver statuses reported per agent.
OPTIMAL = "optimal"
FEASIBLE_AT_LIMIT = "feasible at limit"
INFEASIBLE = "infeasible"
NO_SOLUTION_AT_LIMIT = "no solution at limit"

# A solution whose rho is further than this from the tree's value at its own waypoints is
# polished (see _polish); far below the 1e-6 that tests ask for, above HiGHS's LP tolerances.
_CONSISTENT = 1e-8
_POLISH_ROUNDS = 5

# The thread count HiGHS's process-wide thread pool was started with (None: not yet).
_pool_threads: int | None = None


class MilpError(MastlError):
    """The MILP planner cannot plan this spec from this start."""


class MilpUnsupported(MilpError):
    """The spec uses a construct that has no linear encoding."""


@dataclass(frozen=True)
class MilpConfig:
    """Settings of the MILP planner.

    max_step: bound on |u_t| per axis (20, as in the paper's code).
    rho_min: the least robustness a plan must have (0.1, as in the paper's code).
    control_weight: w in -rho + w * sum_t |u_t|_1. Small, so that rho comes first: moving
        every waypoint by d per axis changes the cost by at most 4 (T + 1) d w, less than d
        while w < 1 / (4 (T + 1)) (0.008 for T = 30), so where moving waypoints d towards
        the goals' centres gains d of robustness (boxes and diamonds) no plan gives up
        robustness for a cheaper path.
    margin: the robustness a plan must have beyond rho_min on the spec's own regions, so that
        agents, which only track the waypoints, still satisfy the spec. Robustness carries
        the polarity: a region the formula must be in is entered by at least the margin, one
        it must stay out of is kept at least the margin away, and a linear predicate holds by
        the margin in whichever direction the formula needs. None: derived from region_scale.
    region_scale: with margin None, plan as if the smallest region were scaled by this
        (centre kept): the margin is (1 - region_scale) times its half side (or radius). The
        paper's code plans with its unit boxes at 0.3 of their size: margin 0.35.
    time_limit_s: HiGHS's time limit for one agent's MILP.
    threads: HiGHS's thread count. HiGHS sizes one thread pool per process, at its first
        solve, and refuses a later solve that asks for another size: so does solve_agent.
    area_size: starts lie in [0, area_size]^2; the big-M constants are derived from it.
    max_rows: refuse (MilpTooLarge) a program estimated above this many constraint rows
        (milp_size) before building it: building and solving it would take minutes to hours.
    """

    max_step: float = 20.0
    rho_min: float = 0.1
    control_weight: float = 1e-3
    margin: float | None = None
    region_scale: float = 0.3
    time_limit_s: float = 10.0
    threads: int = 1
    area_size: float = 4.0
    max_rows: int = 200_000

    def same_program(self, other: MilpConfig) -> bool:
        """Whether both configs build the same MILP (they may differ in solver settings)."""
        solver_only = {"time_limit_s": 0.0, "threads": 1}
        return dataclasses.replace(self, **solver_only) == dataclasses.replace(other,
                                                                               **solver_only)


def planning_margin(spec: s.Spec, config: MilpConfig) -> float:
    """The robustness beyond rho_min that the plan must have on the spec's regions."""
    if config.margin is not None:
        return config.margin
    extents = [min(r.size) / 2 if isinstance(r, s.Box) else r.radius for r in spec.regions]
    return (1.0 - config.region_scale) * min(extents) if extents else 0.0


class MilpTooLarge(MilpError):
    """The program would be too large to build and solve in reasonable time."""


@dataclass(frozen=True)
class MilpSize:
    """An upper estimate of a spec's program, found without building it (milp_size)."""

    rows: int
    binaries: int


def milp_size(spec: s.Spec) -> MilpSize:
    """Rows and binaries of the spec's program, from the times each subformula is read.

    The program has a row per (min node, child), flattened: a min node absorbs the children
    of the min nodes below it, so a reference to a subformula costs up to the number of leaf
    pieces reachable from it through min nodes (_min_closure), and a row for each max node.
    Summing that over every reference at every time the parent is read, with shared
    subformulas counted at each reference and windows uncut, bounds the program from above
    at O(formula size x T) cost: a plan length of 10^5 is refused in milliseconds where
    building its program would take minutes. Binaries: at most one per node and read time,
    and one per leaf piece.
    """
    n = spec.plan.length + 1
    rows = binaries = 0
    closure = lambda f, negated: _min_closure(f, negated, n)

    def spans(times, lower: int, upper: int | None):
        starts = times + lower
        ends = np.full_like(times, n - 1) if upper is None else np.minimum(times + upper, n - 1)
        keep = starts <= ends
        return starts[keep], ends[keep]

    def union(starts, ends):
        cover = np.zeros(n + 1, np.int64)
        np.add.at(cover, starts, 1)
        np.add.at(cover, ends + 1, -1)
        return np.flatnonzero(np.cumsum(cover)[:n] > 0)

    def visit(f: s.Formula, times, negated: bool) -> None:
        nonlocal rows, binaries
        if times.size == 0:
            return
        binaries += times.size
        match f:
            case s.InRegion() | s.Comparison():
                # in a max node a leaf is a child of its own: a row each, and the max node
                # over a negated region's 4 pieces
                binaries += 4 * times.size
                rows += (5 if negated and isinstance(f, s.InRegion) else 1) * times.size
            case s.Not(operand=operand):
                visit(operand, times, not negated)
            case s.And(operands=children) | s.Or(operands=children):
                rows += times.size * (1 + sum(closure(c, negated) for c in children))
                for child in children:
                    visit(child, times, negated)
            case s.Implies(left=left, right=right):
                rows += times.size * (1 + closure(left, not negated) + closure(right, negated))
                visit(left, times, not negated)
                visit(right, times, negated)
            case s.Eventually(lower=lower, upper=upper, operand=operand) | \
                    s.Always(lower=lower, upper=upper, operand=operand):
                starts, ends = spans(times, lower, upper)
                rows += times.size + int(np.sum(ends - starts + 1)) * closure(operand, negated)
                visit(operand, union(starts, ends), negated)
            case s.Until(lower=lower, upper=upper, left=left, right=right):
                starts, ends = spans(times, lower, upper)
                # at t, for each u in [t + lower, last]: a node over right at u and left on
                # [t, u), so sum over k = u - t in [lower, last - t] of 1 + right + k left
                first, last = float(lower), (ends - starts + lower).astype(np.float64)
                count = last - first + 1
                steps = (last * (last + 1) - first * (first - 1)) / 2
                rows += times.size + int(np.sum(
                    count * (1 + closure(right, negated)) + steps * closure(left, negated)))
                binaries += int(np.sum(count))
                visit(right, union(starts, ends), negated)
                begins = starts - lower
                held = begins <= ends - 1
                visit(left, union(begins[held], ends[held] - 1), negated)

    visit(spec.formula, np.zeros(1, np.int64), False)
    root = 1 + closure(spec.formula, False)
    return MilpSize(rows + root + 2 * n, binaries)  # + the root and the dynamics


def _min_closure(f: s.Formula, negated: bool, n: int) -> int:
    """How many children a min node gains from one reference to f (read with `negated`), its
    min nodes flattened into it; a max node (or leaf) is one child. Windows at most n long."""
    closure = lambda g, neg: _min_closure(g, neg, n)
    width = lambda lower, upper: n if upper is None else min(upper - lower + 1, n)
    match f:
        case s.InRegion():
            return 1 if negated else 4  # a negated region is a max over its pieces
        case s.Not(operand=operand):
            return closure(operand, not negated)
        case s.And(operands=children) if not negated:
            return sum(closure(c, negated) for c in children)
        case s.Or(operands=children) if negated:
            return sum(closure(c, negated) for c in children)
        case s.Implies(left=left, right=right) if negated:
            return closure(left, False) + closure(right, True)
        case s.Always(lower=lower, upper=upper, operand=operand) if not negated:
            return width(lower, upper) * closure(operand, negated)
        case s.Eventually(lower=lower, upper=upper, operand=operand) if negated:
            return width(lower, upper) * closure(operand, negated)
        case s.Until(lower=lower, upper=upper) if negated:
            return width(lower, upper)
    return 1  # a max node, a comparison or a constant


def first_region(formula: s.Formula) -> s.Region | None:
    """The first region `in(...)` names, reading the formula left to right."""
    match formula:
        case s.InRegion(region=region):
            return region
        case s.Not(operand=operand) | s.Eventually(operand=operand) | s.Always(operand=operand):
            return first_region(operand)
        case s.And(operands=operands) | s.Or(operands=operands):
            for op in operands:
                found = first_region(op)
                if found is not None:
                    return found
            return None
        case s.Implies(left=left, right=right) | s.Until(left=left, right=right):
            found = first_region(left)
            return found if found is not None else first_region(right)
    return None


# ---------------------------------------------------------------------------------------------
# The robustness tree: min / max over linear functions of single waypoints.
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _Leaf:
    """coeff_x * x_t + coeff_y * y_t + offset at waypoint `time`."""

    coeff_x: float
    coeff_y: float
    offset: float
    time: int


@dataclass(frozen=True, eq=False)
class _Node:
    is_max: bool
    children: tuple  # of _Leaf and _Node, at least two


class _TreeBuilder:
    """Unrolls a formula into the robustness tree at t = 0, with `not` pushed to the leaves.

    Terms are _Leaf, _Node, or the floats +inf / -inf. Equal leaves and nodes are built once
    (interned), so a subformula read at the same time by several parents gets one variable.
    """

    def __init__(self, length: int):
        self.length = length  # waypoints 0..length-1
        self._terms: dict = {}
        self._interned: dict = {}

    def term(self, formula: s.Formula, t: int, negated: bool):
        key = (id(formula), t, negated)
        if key not in self._terms:
            self._terms[key] = self._build(formula, t, negated)
        return self._terms[key]

    def _window(self, t: int, lower: int, upper: int | None) -> range:
        last = self.length - 1 if upper is None else min(t + upper, self.length - 1)
        return range(t + lower, last + 1)

    def _build(self, f: s.Formula, t: int, neg: bool):
        sub = self.term
        match f:
            case s.Constant(value=value):
                return -math.inf if value == neg else math.inf
            case s.InRegion(region=region):
                sign = -1.0 if neg else 1.0
                return self.combine(neg, [self.leaf(sign * ax, sign * ay, sign * c, t)
                                          for ax, ay, c in _region_pieces(region)])
            case s.Comparison():
                m = f.margin
                sign = -1.0 if neg else 1.0
                return self.leaf(sign * m.coeff_x, sign * m.coeff_y, sign * m.offset, t)
            case s.Not(operand=operand):
                return sub(operand, t, not neg)
            case s.And(operands=operands):
                return self.combine(neg, [sub(op, t, neg) for op in operands])
            case s.Or(operands=operands):
                return self.combine(not neg, [sub(op, t, neg) for op in operands])
            case s.Implies(left=left, right=right):
                return self.combine(not neg, [sub(left, t, not neg), sub(right, t, neg)])
            case s.Eventually(lower=lower, upper=upper, operand=operand):
                return self.combine(not neg, [sub(operand, u, neg)
                                              for u in self._window(t, lower, upper)])
            case s.Always(lower=lower, upper=upper, operand=operand):
                return self.combine(neg, [sub(operand, u, neg)
                                          for u in self._window(t, lower, upper)])
            case s.Until(lower=lower, upper=upper, left=left, right=right):
                # max over t' in the window of min(right(t'), left on [t, t'))
                return self.combine(not neg, [
                    self.combine(neg, [sub(right, u, neg)] + [sub(left, v, neg)
                                                             for v in range(t, u)])
                    for u in self._window(t, lower, upper)])
        raise TypeError(f"not a formula: {f!r}")

    def leaf(self, coeff_x: float, coeff_y: float, offset: float, t: int) -> _Leaf:
        key = ("leaf", coeff_x + 0.0, coeff_y + 0.0, offset + 0.0, t)  # + 0.0: -0.0 is 0.0
        if key not in self._interned:
            self._interned[key] = _Leaf(coeff_x, coeff_y, offset, t)
        return self._interned[key]

    def combine(self, is_max: bool, terms: list):
        """max (or min) of terms: nested same-kind nodes merged, infinities folded."""
        wins = math.inf if is_max else -math.inf
        children: dict[int, object] = {}
        for term in terms:
            if isinstance(term, float):
                if term == wins:
                    return wins
                continue  # the identity of this reduction
            parts = term.children if isinstance(term, _Node) and term.is_max == is_max \
                else (term,)
            for part in parts:
                children.setdefault(id(part), part)
        if not children:
            return -wins
        if len(children) == 1:
            return next(iter(children.values()))
        key = ("node", is_max, tuple(children))
        if key not in self._interned:
            self._interned[key] = _Node(is_max, tuple(children.values()))
        return self._interned[key]


def _region_pieces(region: s.Region) -> list[tuple[float, float, float]]:
    """(coeff_x, coeff_y, offset) of linear functions whose min is the region's robustness."""
    cx, cy = region.center
    match region:
        case s.Box(size=(width, height)):
            hx, hy = width / 2, height / 2
            # hx - |x - cx| = min(hx - (x - cx), hx + (x - cx)); the same for y
            return [(-1.0, 0.0, hx + cx), (1.0, 0.0, hx - cx),
                    (0.0, -1.0, hy + cy), (0.0, 1.0, hy - cy)]
        case s.Diamond(radius=radius):
            # r - |dx| - |dy| = min over signs (sx, sy) of r - sx dx - sy dy
            return [(-sx, -sy, radius + sx * cx + sy * cy)
                    for sx in (1.0, -1.0) for sy in (1.0, -1.0)]
        case s.Ball(name=name):
            raise MilpUnsupported(
                f"the MILP planner cannot encode ball regions (L2 distance is not linear), "
                f"and region {name} is a ball; use a box or a diamond")
    raise TypeError(f"not a region: {region!r}")


# ---------------------------------------------------------------------------------------------
# The program
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MilpEncoding:
    """One spec's MILP for a config; solve it from any start in its start box with solve_agent.

    Columns: waypoints (x_t, y_t) at 2t, 2t+1; then u+ and u- (u = u+ - u-, each in
    [0, max_step]); then rho; then one satisfaction variable z per tree node (binary where
    the node has a leaf child, continuous in [0, 1] otherwise; the root's fixed to 1); then one
    binary per leaf that is a child of a max node. Rows 0 and 1 pin w_0 - u_0 to the start.
    `constant_robustness` is +inf or -inf where the formula folds to a constant (no program
    is solved then) and None otherwise.
    """

    spec: s.Spec
    margin: float  # planning_margin: rho >= rho_min + margin
    config: MilpConfig
    start_low: np.ndarray  # [2]: the box the starts lie in
    start_high: np.ndarray
    constant_robustness: float | None
    cost: np.ndarray
    matrix: csr_array
    row_lower: np.ndarray
    row_upper: np.ndarray
    column_lower: np.ndarray
    column_upper: np.ndarray
    integrality: np.ndarray
    rho_column: int
    big_m: float
    # for _polish: leaves as arrays, nodes children first (the root last), what each binary
    # stands for
    leaf_coefficients: np.ndarray  # [leaves, 3]: coeff_x, coeff_y, offset
    leaf_times: np.ndarray  # [leaves]
    nodes: tuple  # (is_max, child refs) per node; a ref is ("leaf" | "node", index)
    binary_columns: np.ndarray  # [binaries]
    binary_refs: tuple  # the ref each binary column is the satisfaction of

    @property
    def n_waypoints(self) -> int:
        return self.spec.plan.length + 1

    @property
    def n_binaries(self) -> int:
        return len(self.binary_columns)


class _Rows:
    """A sparse constraint matrix built row by row."""

    def __init__(self):
        self.rows, self.cols, self.vals, self.lower, self.upper = [], [], [], [], []

    def add(self, entries: list[tuple[int, float]], lower: float, upper: float) -> None:
        row = len(self.lower)
        for col, val in entries:
            self.rows.append(row)
            self.cols.append(col)
            self.vals.append(val)
        self.lower.append(lower)
        self.upper.append(upper)

    def matrix(self, n_columns: int) -> csr_array:
        return csr_array((np.array(self.vals, float), (np.array(self.rows, int),
                                                       np.array(self.cols, int))),
                         shape=(len(self.lower), n_columns))


def encode_spec(spec: s.Spec, config: MilpConfig = MilpConfig(),
                start_box: tuple | None = None) -> MilpEncoding:
    """The spec's MILP, rho >= rho_min + planning_margin on the spec's own regions;
    MilpUnsupported for balls, MilpTooLarge above config.max_rows (milp_size).

    start_box ((x_min, y_min), (x_max, y_max)) holds every start it will be solved from; by
    default the area [0, area_size]^2. The big-M constants are derived from it.
    """
    if start_box is None:
        start_box = ((0.0, 0.0), (config.area_size, config.area_size))
    start_low, start_high = (np.asarray(corner, dtype=float).reshape(2) for corner in start_box)
    size = milp_size(spec)
    if size.rows > config.max_rows:
        raise MilpTooLarge(
            f"the MILP for {spec.filename} would have about {size.rows:,} rows and "
            f"{size.binaries:,} binaries, above the limit of {config.max_rows:,} rows; shorten "
            f"the plan (plan length T = {spec.plan.length}) or raise the limit (--max-rows)")
    margin = planning_margin(spec, config)
    n = spec.plan.length + 1
    root = _TreeBuilder(n).term(spec.formula, 0, False)
    constant = root if isinstance(root, float) else None
    if constant is None:
        root = _Node(False, (root,))  # the root min node, satisfied (z = 1) with margin rho

    # the tree, children first, with every leaf once
    leaves: dict[int, int] = {}
    leaf_list: list[_Leaf] = []
    node_index: dict[int, int] = {}
    node_list: list[_Node] = []

    def visit(term) -> None:
        if isinstance(term, _Leaf):
            if id(term) not in leaves:
                leaves[id(term)] = len(leaf_list)
                leaf_list.append(term)
        elif id(term) not in node_index:
            for child in term.children:
                visit(child)
            node_index[id(term)] = len(node_list)
            node_list.append(term)

    if constant is None:
        visit(root)

    def ref(term) -> tuple[str, int]:
        return ("leaf", leaves[id(term)]) if isinstance(term, _Leaf) \
            else ("node", node_index[id(term)])

    # interval bounds: w_t lies in the start box grown by max_step * (t + 1)
    reach = config.max_step * (np.arange(n) + 1.0)[:, None]
    low, high = start_low - reach, start_high + reach  # [n, 2]
    leaf_lower, leaf_upper = [], []
    for leaf in leaf_list:
        coeffs = np.array([leaf.coeff_x, leaf.coeff_y])
        middle = leaf.offset + coeffs @ (high[leaf.time] + low[leaf.time]) / 2
        spread = np.abs(coeffs) @ (high[leaf.time] - low[leaf.time]) / 2
        leaf_lower.append(float(middle - spread))
        leaf_upper.append(float(middle + spread))
    node_upper: list[float] = []
    for node in node_list:
        child_upper = [leaf_upper[i] if kind == "leaf" else node_upper[i]
                       for kind, i in map(ref, node.children)]
        node_upper.append(max(child_upper) if node.is_max else min(child_upper))
    rho_upper = node_upper[-1] if node_list else 0.0

    # columns
    waypoint_columns = 2 * n
    u_plus, u_minus = waypoint_columns, 2 * waypoint_columns
    rho_column = 3 * waypoint_columns
    first_node = rho_column + 1
    node_is_binary = [any(isinstance(c, _Leaf) for c in node.children) for node in node_list]
    max_leaves = sorted({leaves[id(c)] for node in node_list if node.is_max
                         for c in node.children if isinstance(c, _Leaf)})
    first_leaf_binary = first_node + len(node_list)
    leaf_binary_column = {leaf: first_leaf_binary + k for k, leaf in enumerate(max_leaves)}
    n_columns = first_leaf_binary + len(max_leaves)
    column_lower = np.concatenate([low.ravel(), np.zeros(4 * n), [config.rho_min + margin],
                                   np.zeros(n_columns - first_node)])
    column_upper = np.concatenate([high.ravel(), np.full(4 * n, config.max_step), [rho_upper],
                                   np.ones(n_columns - first_node)])
    if node_list:
        column_lower[first_node + len(node_list) - 1] = 1.0  # the root holds
    integrality = np.zeros(n_columns, dtype=np.uint8)
    integrality[first_node:first_leaf_binary][node_is_binary] = 1
    integrality[first_leaf_binary:] = 1

    rows = _Rows()
    # dynamics: w_t - w_{t-1} - u+_t + u-_t = 0, w_{-1} being the start (rows 0 and 1)
    for t in range(n):
        for axis in range(2):
            entries = [(2 * t + axis, 1.0), (u_plus + 2 * t + axis, -1.0),
                       (u_minus + 2 * t + axis, 1.0)]
            if t > 0:
                entries.append((2 * (t - 1) + axis, -1.0))
            rows.add(entries, 0.0, 0.0)

    big_m = 0.0

    def leaf_holds(index: int, z_column: int) -> None:
        """z = 1 forces leaf >= rho: leaf - rho - M z >= -M, with M = max rho - min leaf."""
        nonlocal big_m
        leaf = leaf_list[index]
        m = max(rho_upper - leaf_lower[index], 0.0)
        big_m = max(big_m, m)
        entries = [(2 * leaf.time + axis, coeff)
                   for axis, coeff in enumerate((leaf.coeff_x, leaf.coeff_y)) if coeff != 0.0]
        rows.add(entries + [(rho_column, -1.0), (z_column, -m)], -m - leaf.offset, math.inf)

    for index in max_leaves:
        leaf_holds(index, leaf_binary_column[index])
    for index, node in enumerate(node_list):
        z = first_node + index
        if node.is_max:  # z <= sum of the children's z
            rows.add([(z, 1.0)] + [(first_node + i if kind == "node" else leaf_binary_column[i],
                                    -1.0) for kind, i in map(ref, node.children)],
                     -math.inf, 0.0)
            continue
        for kind, i in map(ref, node.children):  # z <= every child's z
            if kind == "leaf":
                leaf_holds(i, z)
            else:
                rows.add([(z, 1.0), (first_node + i, -1.0)], -math.inf, 0.0)

    cost = np.zeros(n_columns)
    cost[u_plus:rho_column] = config.control_weight
    cost[rho_column] = -1.0
    binary_columns = np.flatnonzero(integrality)
    binary_refs = tuple(("node", int(c - first_node)) if c < first_leaf_binary
                        else ("leaf", max_leaves[c - first_leaf_binary]) for c in binary_columns)
    return MilpEncoding(
        spec=spec, margin=margin, config=config, start_low=start_low, start_high=start_high,
        constant_robustness=constant, cost=cost, matrix=rows.matrix(n_columns),
        row_lower=np.array(rows.lower), row_upper=np.array(rows.upper),
        column_lower=column_lower, column_upper=column_upper, integrality=integrality,
        rho_column=rho_column, big_m=big_m,
        leaf_coefficients=np.array([(lf.coeff_x, lf.coeff_y, lf.offset) for lf in leaf_list],
                                   float).reshape(-1, 3),
        leaf_times=np.array([lf.time for lf in leaf_list], int),
        nodes=tuple((node.is_max, tuple(map(ref, node.children))) for node in node_list),
        binary_columns=binary_columns, binary_refs=binary_refs)


# ---------------------------------------------------------------------------------------------
# Solving
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class AgentSolution:
    """One agent's plan. Without a solution (infeasible, or none found in the time limit) the
    waypoints are the start repeated and rho is -inf."""

    waypoints: np.ndarray  # [T+1, 2]
    status: str  # OPTIMAL, FEASIBLE_AT_LIMIT, INFEASIBLE or NO_SOLUTION_AT_LIMIT
    rho: float
    solve_time_s: float


def _tree_values(encoding: MilpEncoding, waypoints: np.ndarray):
    """(leaf values, node values) at these waypoints: the tree's exact robustness is the last
    node value."""
    at = waypoints[encoding.leaf_times]
    coefficients = encoding.leaf_coefficients
    leaf_values = coefficients[:, 0] * at[:, 0] + coefficients[:, 1] * at[:, 1] \
        + coefficients[:, 2]
    node_values: list[float] = []
    for is_max, refs in encoding.nodes:
        children = [leaf_values[i] if kind == "leaf" else node_values[i] for kind, i in refs]
        node_values.append(max(children) if is_max else min(children))
    return leaf_values, node_values


def _run_highs(encoding: MilpEncoding, config: MilpConfig, row_lower, row_upper,
               column_lower, column_upper, integrality):
    global _pool_threads
    if _pool_threads is None:
        _pool_threads = config.threads
    elif config.threads != _pool_threads:
        raise MilpError(f"HiGHS already runs with {_pool_threads} thread(s) in this process and "
                        f"cannot switch to {config.threads}; plan with threads={_pool_threads} "
                        f"or in a new process")
    options = {"time_limit": config.time_limit_s, "presolve": True,
               "threads": config.threads}
    with warnings.catch_warnings():
        # scipy knows no "threads" option and passes it on to HiGHS verbatim, with a warning
        warnings.filterwarnings("ignore", message="Unrecognized options", category=RuntimeWarning)
        return milp(encoding.cost, integrality=integrality,
                    bounds=Bounds(column_lower, column_upper),
                    constraints=LinearConstraint(encoding.matrix, row_lower, row_upper),
                    options=options)


def _polish(encoding: MilpEncoding, config: MilpConfig, row_lower, row_upper,
            x: np.ndarray) -> np.ndarray:
    """A solution whose rho is the exact robustness of its own waypoints.

    A MILP solution may keep rho a little below the robustness R of its waypoints (within the
    MIP gap) or a little above it (a binary off 0 or 1 by the integrality tolerance, times M).
    Fixing every binary to "its subformula's value >= R" at these waypoints and solving the
    remaining LP gives waypoints whose rho is at least R and never above their own
    robustness; repeat until rho is their robustness (once, nearly always).
    """
    n = encoding.n_waypoints
    for _ in range(_POLISH_ROUNDS):
        leaf_values, node_values = _tree_values(encoding, x[:2 * n].reshape(n, 2))
        robustness = node_values[-1]
        if abs(robustness - x[encoding.rho_column]) <= _CONSISTENT:
            break
        holds = np.array([(leaf_values[i] if kind == "leaf" else node_values[i]) >= robustness
                          for kind, i in encoding.binary_refs], dtype=float)
        lower, upper = encoding.column_lower.copy(), encoding.column_upper.copy()
        lower[encoding.binary_columns] = upper[encoding.binary_columns] = holds
        result = _run_highs(encoding, config, row_lower, row_upper, lower, upper,
                            np.zeros_like(encoding.integrality))
        if result.status != 0:
            break  # keep the MILP's own solution: feasible, only less exact
        x = result.x
    return x


def solve_agent(problem: MilpEncoding | s.Spec, start_xy, config: MilpConfig | None = None
                ) -> AgentSolution:
    """Plan one agent from start_xy ([2], inside the encoding's start box).

    problem is a spec (encoded here with config, outside solve_time_s) or an encode_spec
    result, which is reused as it is: config may then change only time_limit_s and threads.
    """
    if isinstance(problem, MilpEncoding):
        encoding = problem
        config = encoding.config if config is None else config
        if not config.same_program(encoding.config):
            raise ValueError("this encoding was built for another MilpConfig; encode the spec "
                             "with this one (only time_limit_s and threads may differ)")
    else:
        config = MilpConfig() if config is None else config
        encoding = encode_spec(problem, config)
    start = np.asarray(start_xy, dtype=float).reshape(2)
    if not np.all((start >= encoding.start_low) & (start <= encoding.start_high)):
        raise MilpError(f"start ({start[0]:g}, {start[1]:g}) lies outside the area "
                        f"[{encoding.start_low[0]:g}, {encoding.start_high[0]:g}] x "
                        f"[{encoding.start_low[1]:g}, {encoding.start_high[1]:g}] that the "
                        f"MILP's big-M constants were derived for; raise MilpConfig.area_size")
    n = encoding.n_waypoints
    began = time.perf_counter()
    if encoding.constant_robustness is not None:
        # every plan has this robustness: the cheapest one stays put
        feasible = encoding.constant_robustness >= config.rho_min + encoding.margin
        return AgentSolution(np.tile(start, (n, 1)), OPTIMAL if feasible else INFEASIBLE,
                             encoding.constant_robustness, time.perf_counter() - began)
    row_lower, row_upper = encoding.row_lower.copy(), encoding.row_upper.copy()
    row_lower[:2] = row_upper[:2] = start
    result = _run_highs(encoding, config, row_lower, row_upper, encoding.column_lower,
                        encoding.column_upper, encoding.integrality)
    if result.status not in (0, 1, 2):  # 0 optimal, 1 a limit reached, 2 infeasible
        raise MilpError(f"HiGHS failed on the MILP: {result.message.strip()}")
    if result.status == 2 or result.x is None:
        status = INFEASIBLE if result.status == 2 else NO_SOLUTION_AT_LIMIT
        return AgentSolution(np.tile(start, (n, 1)), status, -math.inf,
                             time.perf_counter() - began)
    x = _polish(encoding, config, row_lower, row_upper, result.x)
    status = OPTIMAL if result.status == 0 else FEASIBLE_AT_LIMIT
    return AgentSolution(x[:2 * n].reshape(n, 2).copy(), status, float(x[encoding.rho_column]),
                         time.perf_counter() - began)


# ---------------------------------------------------------------------------------------------
# Plans for a team
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class MilpPlan:
    """Waypoints for every agent and how the solves went.

    solve_times_s has one entry per MILP solved (one per agent for plan_milp, a single one
    for plan_milp_shared); planning_time_s is their sum: each solve cold, once, as the paper
    timed STLPY. encode_time_s, building the program once for the spec, is not part of it.
    """

    waypoints: np.ndarray  # [N, T+1, 2]
    status: tuple[str, ...]  # per agent
    rho: tuple[float, ...]  # per agent: its plan's robustness on the spec's regions
    solve_times_s: tuple[float, ...]
    planning_time_s: float
    encode_time_s: float


def _encode_timed(spec: s.Spec, config: MilpConfig, start_box=None
                  ) -> tuple[MilpEncoding, float]:
    began = time.perf_counter()
    encoding = encode_spec(spec, config, start_box)
    return encoding, time.perf_counter() - began


def plan_milp(spec: s.Spec, starts, config: MilpConfig = MilpConfig()) -> MilpPlan:
    """STLPY: one MILP per agent, each from its own start (starts [N, 2])."""
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    encoding, encode_time = _encode_timed(spec, config)
    solutions = [solve_agent(encoding, start, config) for start in starts]
    times = tuple(sol.solve_time_s for sol in solutions)
    return MilpPlan(np.stack([sol.waypoints for sol in solutions]),
                    tuple(sol.status for sol in solutions), tuple(sol.rho for sol in solutions),
                    times, float(sum(times)), encode_time)


def plan_milp_shared(spec: s.Spec, n_agents: int, config: MilpConfig = MilpConfig()) -> MilpPlan:
    """STLPY(S): one MILP from the centre of the first region the formula names (reading it
    left to right; the centre of the area where it names none), its waypoints given to every
    agent, as the paper's code does; the big-M constants are derived for that one start."""
    region = first_region(spec.formula)
    half = config.area_size / 2
    start = np.asarray(region.center if region is not None else (half, half), dtype=float)
    encoding, encode_time = _encode_timed(spec, config, (start, start))
    solution = solve_agent(encoding, start, config)
    return MilpPlan(np.repeat(solution.waypoints[None], n_agents, axis=0),
                    (solution.status,) * n_agents, (solution.rho,) * n_agents,
                    (solution.solve_time_s,), solution.solve_time_s, encode_time)


def plan_milp_team(spec: s.Spec, starts, agent_specs: tuple[str, ...], shared: bool = False,
                   config: MilpConfig = MilpConfig()) -> MilpPlan:
    """For a file with named specs: each agent for its own (agent_specs [N]), one MILP per
    agent from its start (plan_milp), or with `shared` one plan per named spec for all of
    its agents (plan_milp_shared)."""
    starts = np.asarray(starts, dtype=float).reshape(-1, 2)
    names = np.asarray(agent_specs)
    waypoints = np.zeros((len(names), spec.plan.length + 1, 2))
    status, rho = [""] * len(names), [0.0] * len(names)
    solve_times, encode_time = [], 0.0
    for name in dict.fromkeys(agent_specs):
        agents = np.flatnonzero(names == name)
        member = spec.member(name)
        part = plan_milp_shared(member, agents.size, config) if shared else plan_milp(
            member, starts[agents], config)
        waypoints[agents] = part.waypoints
        for slot, agent in enumerate(agents):
            status[agent], rho[agent] = part.status[slot], part.rho[slot]
        solve_times.extend(part.solve_times_s)
        encode_time += part.encode_time_s
    return MilpPlan(waypoints, tuple(status), tuple(rho), tuple(solve_times),
                    float(sum(solve_times)), encode_time)
