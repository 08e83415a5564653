"""The MILP planner: its rho is the exact robustness of its plans, on the shipped specs, on
random formulas and against stlpy; infeasible specs, unsupported regions, plan shapes."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from mastl_cli.dsl import load_spec, parse_spec
from mastl_cli.dsl import spec as s
from mastl_cli.planning.milp import (
    MilpConfig,
    MilpError,
    MilpUnsupported,
    encode_spec,
    plan_milp,
    plan_milp_shared,
    solve_agent,
)
from mastl_cli.stl import compile_spec
from tests.conftest import PAPER_SPEC_PATHS

SPEC_DIR = Path(__file__).resolve().parent.parent / "specs"
SPECS = PAPER_SPEC_PATHS
# loop and signal (T = 30) rarely prove the cheapest path optimal within seconds; their rho
# is the best possible long before, which is all these tests need (all five specs reach the
# best rho, 0.5, within 1 s from both starts on an idle core; 1.5 s leaves room for a busy CI)
QUICK = MilpConfig(time_limit_s=1.5)
# for tests that assert optimality: HiGHS returns once it has proved it (well within 1.5 s on
# an idle CPU), but the seq solves ran past 1.5 s with the CPU shared with evaluations
PATIENT = MilpConfig(time_limit_s=10.0)
TOLERANCE = 1e-6


def exact_robustness(spec: s.Spec, waypoints) -> float:
    """The plan's robustness on the spec's own regions (mastl_cli.stl, rtamt's semantics)."""
    return float(compile_spec(spec).robustness(np.asarray(waypoints, float)))


def assert_follows_dynamics(solution, start, max_step: float):
    w = solution.waypoints
    steps = np.diff(np.vstack([start, w]), axis=0)
    assert np.abs(steps).max() <= max_step + 1e-7, "a step is longer than max_step"


# ---------------------------------------------------------------------------------------------
# The shipped specs
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def spec_plans():
    """Each shipped spec solved from two seeded starts (shared by the tests below)."""
    cache = {}

    def plans(path):
        if path not in cache:
            spec = load_spec(path)
            encoding = encode_spec(spec, QUICK)  # built once, solved from both starts
            starts = np.random.default_rng(7).uniform(0.0, 4.0, size=(2, 2))
            cache[path] = spec, starts, [solve_agent(encoding, st, QUICK) for st in starts]
        return cache[path]

    return plans


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
@pytest.mark.slow
def test_rho_is_the_exact_robustness_on_every_spec(path, spec_plans, x64):
    spec, starts, solutions = spec_plans(path)
    for start, solution in zip(starts, solutions):
        assert solution.status in ("optimal", "feasible at limit"), solution.status
        assert solution.waypoints.shape == (spec.plan.length + 1, 2)
        assert_follows_dynamics(solution, start, QUICK.max_step)
        exact = exact_robustness(spec, solution.waypoints)
        assert abs(solution.rho - exact) <= TOLERANCE, (solution.rho, exact)
        # region scale 0.3 on unit boxes: a margin of 0.35 beyond rho_min
        assert solution.rho >= QUICK.rho_min + 0.35 - TOLERANCE
        if solution.status == "optimal":
            # every goal is reachable: the best rho is half the side of the unit boxes
            assert solution.rho == pytest.approx(0.5, abs=1e-6)


# ---------------------------------------------------------------------------------------------
# Hand-made cases with a known optimum: dynamics, spec time = waypoint time, windows
# ---------------------------------------------------------------------------------------------
HEADER = ("plan length = 4, interval = 1\n"
          "region A = box(center=(1, 1), size=(1, 0.5))\n"
          "region B = box(center=(3, 3), size=1)\n"
          "region F = box(center=(38, 2), size=2)\n"
          "region D = diamond(center=(2, 1), radius=0.5)\n"
          "region O = ball(center=(2, 2), radius=1)\n")
EXACT = MilpConfig(margin=0.0, rho_min=-1e6, time_limit_s=5.0)


def spec_of(formula: str) -> s.Spec:
    return parse_spec(HEADER + f"spec = {formula}\n")


@pytest.mark.parametrize("formula, start, best", [
    # w_0 is one step (20) from the start, w_2 three steps: x reaches 0.5 + 60
    ("eventually[0, 2] x >= 3", (0.5, 0.5), 57.5),
    ("x >= 3", (0.5, 0.5), 17.5),
    # the far box F (x in [37, 39]) is reachable from x = 0 at waypoint 1 (40 away) only
    ("eventually[1, 1] in(F)", (0.0, 2.0), 1.0),
    ("always in(A)", (2.0, 3.0), 0.25),
    ("eventually[0, 4] in(D)", (4.0, 4.0), 0.5),
    ("in(A) and eventually[2, 3] in(B)", (0.0, 0.0), 0.25),
    # from waypoint 3 the window [3, 5] is cut to [3, 4]: min(-x_3, y_3 - 10, y_4 - 10),
    # with x_3 >= 1 - 80 and y_3 <= 1 + 80
    ("eventually[3, 3] (x <= 0 and always[0, 2] y >= 10)", (1.0, 1.0), 71.0),
    # leave B (|d| - 0.5 along an axis) but stay inside [0, 4]^2: x_0 = 1.25 balances both
    ("not in(B) and always[0, 4] (x <= 4 and x >= 0 and y <= 4 and y >= 0)",
     (3.0, 3.0), 1.25),
])
def test_optimal_rho_on_known_cases(formula, start, best, x64):
    spec = spec_of(formula)
    solution = solve_agent(spec, start, EXACT)
    assert solution.status == "optimal"
    assert_follows_dynamics(solution, start, EXACT.max_step)
    assert solution.rho == pytest.approx(best, abs=1e-6)
    assert solution.rho == pytest.approx(exact_robustness(spec, solution.waypoints),
                                         abs=TOLERANCE)


def test_the_step_bound_binds():
    # F's left edge (x = 37) is 37 away: waypoint 0 reaches x = 20, waypoint 1 x = 40
    spec = spec_of("eventually[0, 0] in(F)")
    assert solve_agent(spec, (0.0, 2.0), EXACT).rho == pytest.approx(20 - 37, abs=1e-6)
    slow = dataclasses.replace(EXACT, max_step=10.0, rho_min=0.0)
    assert solve_agent(spec_of("eventually[0, 2] in(F)"), (0.0, 2.0), slow).status == \
        "infeasible"
    assert solve_agent(spec_of("eventually[0, 3] in(F)"), (0.0, 2.0), slow).status == \
        "optimal"


def test_polish_makes_an_inexact_solution_exact(x64):
    """HiGHS's answers here are exact to 1e-10 already; a solution left inexact by the MIP gap
    (rho below the waypoints' robustness) or by a binary off 0/1 times a large M (rho above)
    is what _polish repairs, so make both by hand."""
    from mastl_cli.planning.milp import _polish, _run_highs

    spec = load_spec(SPEC_DIR / "cover.stl")
    encoding = encode_spec(spec, QUICK)
    start = np.array([3.0, 0.5])
    rows_lower, rows_upper = encoding.row_lower.copy(), encoding.row_upper.copy()
    rows_lower[:2] = rows_upper[:2] = start
    result = _run_highs(encoding, QUICK, rows_lower, rows_upper, encoding.column_lower,
                        encoding.column_upper, encoding.integrality)
    n = encoding.n_waypoints
    for change in (-0.02, +0.02):
        x = result.x.copy()
        x[encoding.rho_column] += change
        polished = _polish(encoding, QUICK, rows_lower, rows_upper, x)
        exact = exact_robustness(spec, polished[:2 * n].reshape(n, 2))
        assert polished[encoding.rho_column] == pytest.approx(exact, abs=1e-9)
        assert polished[encoding.rho_column] == pytest.approx(0.5, abs=1e-6)


# ---------------------------------------------------------------------------------------------
# Margins by polarity: the plan is robust by the margin on the spec's own regions
# ---------------------------------------------------------------------------------------------
AVOID_HEADER = ("plan length = 6, interval = 1\n"
                "region A = box(center=(0.5, 0.5), size=1)\n"
                "region B = box(center=(3.5, 3.5), size=1)\n"
                "region M = box(center=(2, 2), size=2)\n"
                "region K = box(center=(2, 2), size=0.6)\n"
                "region Q = diamond(center=(3, 1), radius=0.8)\n")


@pytest.mark.parametrize("formula", [
    # at t = 3 in M but out of K, which sits inside M: shrinking K as well as M (the old
    # region scaling) planned the waypoint inside the real K
    "eventually[3, 3] (in(M) and not in(K))",
    "eventually[0, 2] in(A) and eventually[4, 6] in(B) and always not in(K)",
    "always not (x + y >= 7) and eventually[0, 6] in(B)",  # a negated linear predicate
    "always (in(M) -> not in(K)) and eventually[2, 4] in(M)",  # `->`: its left is negated
    "(not in(Q)) until[0, 5] in(Q)",
    "not (eventually[0, 6] in(K)) and eventually[0, 6] not (y <= x - 1)",
])
@pytest.mark.parametrize("margin", [0.1, 0.2])
def test_the_plan_is_robust_by_the_margin_on_the_true_regions(formula, margin, x64):
    spec = parse_spec(AVOID_HEADER + f"spec = {formula}\n")
    config = MilpConfig(margin=margin, rho_min=0.0, time_limit_s=5.0)
    for start in ((0.2, 0.3), (3.9, 0.1), (2.1, 1.9)):
        solution = solve_agent(spec, start, config)
        assert solution.status == "optimal", (formula, start)
        exact = exact_robustness(spec, solution.waypoints)
        assert exact >= margin - TOLERANCE, (formula, start, exact)
        assert solution.rho == pytest.approx(exact, abs=TOLERANCE)


def test_a_margin_above_the_best_robustness_is_infeasible(x64):
    spec = parse_spec(AVOID_HEADER + "spec = eventually[3, 3] (in(M) and not in(K))\n")
    # the best: |d| = 0.65 from M's centre, 0.35 inside M and 0.35 outside K
    assert solve_agent(spec, (1.0, 1.0), MilpConfig(margin=0.0, rho_min=-1.0)).rho == \
        pytest.approx(0.35, abs=1e-6)
    assert solve_agent(spec, (1.0, 1.0), MilpConfig(margin=0.34, rho_min=0.0)).status == \
        "optimal"
    assert solve_agent(spec, (1.0, 1.0), MilpConfig(margin=0.36, rho_min=0.0)).status == \
        "infeasible"


def test_the_region_scale_sets_the_margin_from_the_smallest_region():
    from mastl_cli.planning.milp import planning_margin

    spec = parse_spec(AVOID_HEADER + "spec = in(A) and not in(K)\n")
    # K's half side 0.3 is the smallest extent: region scale 0.5 keeps half of it
    assert planning_margin(spec, MilpConfig(region_scale=0.5)) == pytest.approx(0.15)
    assert planning_margin(spec, MilpConfig(region_scale=1.0)) == 0.0
    assert planning_margin(spec, MilpConfig(margin=0.4, region_scale=0.5)) == 0.4
    assert encode_spec(spec, MilpConfig(region_scale=0.5)).margin == pytest.approx(0.15)


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_the_size_estimate_bounds_the_program_from_above(path):
    from mastl_cli.planning.milp import milp_size

    spec = load_spec(path)
    size, encoding = milp_size(spec), encode_spec(spec, QUICK)
    assert encoding.matrix.shape[0] <= size.rows <= 20 * encoding.matrix.shape[0]
    assert int(encoding.integrality.sum()) <= size.binaries


def test_the_size_estimate_bounds_random_programs_from_above():
    from mastl_cli.planning.milp import milp_size

    rng = np.random.default_rng(5)
    for _ in range(40):
        spec = random_spec(rng)
        size, encoding = milp_size(spec), encode_spec(spec, EXACT)
        if encoding.constant_robustness is None:
            assert encoding.matrix.shape[0] <= size.rows, spec.source
            assert int(encoding.integrality.sum()) <= size.binaries, spec.source


def test_a_program_too_large_is_refused_before_it_is_built():
    import time

    from mastl_cli.planning.milp import MilpTooLarge

    text = (SPEC_DIR / "seq.stl").read_text().replace("const T = 15", "const T = 99999")
    spec = parse_spec(text, "long.stl")
    began = time.perf_counter()
    with pytest.raises(MilpTooLarge, match=r"long.stl would have about [\d,]+ rows and "
                                           r"[\d,]+ binaries, above the limit of 200,000 rows"):
        plan_milp(spec, np.zeros((1, 2)), MilpConfig())
    assert time.perf_counter() - began < 2.0
    # a raised limit builds it
    short = parse_spec(text.replace("const T = 99999", "const T = 60"), "short.stl")
    with pytest.raises(MilpTooLarge):
        encode_spec(short, MilpConfig(max_rows=100))
    assert encode_spec(short, MilpConfig(max_rows=10**6)).n_waypoints == 61


# ---------------------------------------------------------------------------------------------
# Infeasible and constant formulas, unsupported regions, starts outside the area
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("formula", [
    "in(A) and in(B)",  # disjoint boxes at the same waypoint
    "always in(F)",  # F is 37 away: waypoint 0 cannot be in it
    "false",
    "eventually[5, 9] in(A)",  # the window lies past the last waypoint: -inf
    "in(A) until[6, 8] in(B)",
])
def test_infeasible_specs_report_infeasible(formula):
    spec = spec_of(formula)
    starts = np.array([[0.0, 0.0], [3.0, 1.0]])
    plan = plan_milp(spec, starts, MilpConfig(region_scale=1.0))
    assert plan.status == ("infeasible", "infeasible")
    assert plan.rho == (-math.inf, -math.inf)
    # documented stand-in: each agent's start, repeated
    np.testing.assert_array_equal(plan.waypoints, np.repeat(starts[:, None], 5, axis=1))


def test_a_formula_that_always_holds_keeps_the_agent_still():
    spec = spec_of("always[6, 7] in(A) or false")  # empty always window: +inf
    solution = solve_agent(spec, (2.0, 2.0), MilpConfig())
    assert solution.status == "optimal" and solution.rho == math.inf
    np.testing.assert_array_equal(solution.waypoints, np.full((5, 2), 2.0))


@pytest.mark.parametrize("formula", ["in(O)", "eventually[0, 3] not (in(A) or in(O))"])
def test_ball_regions_are_refused_by_name(formula):
    with pytest.raises(MilpUnsupported, match=r"cannot encode ball regions .* region O"):
        encode_spec(spec_of(formula))


def test_a_start_outside_the_area_is_refused():
    with pytest.raises(MilpError, match="outside the area"):
        solve_agent(spec_of("in(A)"), (5.0, 1.0), MilpConfig(area_size=4.0))


def test_an_encoding_is_only_solved_with_its_own_program_settings():
    encoding = encode_spec(spec_of("in(A)"), MilpConfig())
    solve_agent(encoding, (1.0, 1.0), MilpConfig(time_limit_s=1.0, threads=1))
    with pytest.raises(ValueError, match="another MilpConfig"):
        solve_agent(encoding, (1.0, 1.0), MilpConfig(max_step=5.0))


def test_a_second_thread_count_in_one_process_is_refused():
    solve_agent(spec_of("in(A)"), (1.0, 1.0), MilpConfig(threads=1))
    with pytest.raises(MilpError, match="cannot switch to 2"):
        solve_agent(spec_of("in(A)"), (1.0, 1.0), MilpConfig(threads=2))


def test_no_solution_within_the_time_limit_is_reported():
    solution = solve_agent(load_spec(SPEC_DIR / "loop.stl"), (3.0, 3.0),
                           MilpConfig(time_limit_s=1e-4))
    assert solution.status == "no solution at limit" and solution.rho == -math.inf
    np.testing.assert_array_equal(solution.waypoints, np.full((31, 2), 3.0))


# ---------------------------------------------------------------------------------------------
# Random formulas over boxes and diamonds
# ---------------------------------------------------------------------------------------------
def random_formula(rng, depth: int, regions: list[str]) -> str:
    if depth == 0 or rng.random() < 0.25:
        roll = rng.random()
        if roll < 0.05:
            return str(rng.choice(["true", "false"]))
        if roll < 0.65:
            return f"in({rng.choice(regions)})"
        a, b = (float(rng.choice([-2.0, -1.0, 0.5, 1.0])) for _ in range(2))
        op = str(rng.choice([">=", ">", "<=", "<"]))
        sign = "-" if b < 0 else "+"
        return f"{a!r}*x {sign} {abs(b)!r}*y {op} {float(rng.integers(-2, 5))!r}"
    kind = str(rng.choice(["not", "and", "or", "implies", "eventually", "always", "until"]))
    sub = lambda: random_formula(rng, depth - 1, regions)
    if kind == "not":
        return f"not ({sub()})"
    if kind in ("and", "or"):
        return f" {kind} ".join(f"({sub()})" for _ in range(int(rng.integers(2, 4))))
    if kind == "implies":
        return f"({sub()}) -> ({sub()})"
    lower = int(rng.choice([0, 0, 1, 2, 6]))  # 6: past the end of every plan here
    upper = "inf" if rng.random() < 0.2 else str(lower + int(rng.choice([0, 1, 2, 4])))
    if kind == "until":
        return f"({sub()}) until[{lower}, {upper}] ({sub()})"
    return f"{kind}[{lower}, {upper}] ({sub()})"


def random_spec(rng) -> s.Spec:
    lines = [f"plan length = {int(rng.integers(1, 5))}, interval = 1"]
    names = []
    for i in range(3):
        cx, cy = (float(rng.integers(0, 9)) / 2 for _ in range(2))
        if rng.random() < 0.6:
            w, h = (float(rng.integers(1, 5)) / 2 for _ in range(2))
            lines.append(f"region R{i} = box(center=({cx!r}, {cy!r}), size=({w!r}, {h!r}))")
        else:
            r = float(rng.integers(1, 5)) / 2
            lines.append(f"region R{i} = diamond(center=({cx!r}, {cy!r}), radius={r!r})")
        names.append(f"R{i}")
    lines.append(f"spec = {random_formula(rng, int(rng.integers(1, 4)), names)}")
    return parse_spec("\n".join(lines) + "\n")


@pytest.mark.slow
def test_rho_is_the_exact_robustness_on_random_formulas(x64):
    rng = np.random.default_rng(20240617)
    kinds = {"finite": 0, "+inf": 0, "-inf": 0}
    for case in range(60):
        spec = random_spec(rng)
        margin = float(rng.choice([0.0, 0.25]))
        start = rng.uniform(0.0, 4.0, size=2)
        best = MilpConfig(margin=margin, rho_min=-1e6, time_limit_s=5.0)
        solution = solve_agent(spec, start, best)
        label = f"case {case}: {spec.source}start {start.tolist()}, margin {margin}"
        exact = exact_robustness(spec, solution.waypoints)
        if exact == -math.inf:
            kinds["-inf"] += 1
            assert solution.status == "infeasible", label
            continue
        assert solution.status == "optimal", label
        assert_follows_dynamics(solution, start, best.max_step)
        if exact == math.inf:
            kinds["+inf"] += 1
            assert solution.rho == math.inf, label
            continue
        kinds["finite"] += 1
        assert abs(solution.rho - exact) <= TOLERANCE, f"{label}\n{solution.rho} vs {exact}"
        # asking for a little more than the best rho is infeasible, a little less is not
        # (the margin adds to rho_min)
        above = solve_agent(spec, start, dataclasses.replace(
            best, rho_min=solution.rho + 0.01 - margin))
        assert above.status == "infeasible", label
        below = solve_agent(spec, start, dataclasses.replace(
            best, rho_min=solution.rho - 0.01 - margin))
        assert below.status == "optimal", label
        assert below.rho == pytest.approx(solution.rho, abs=1e-5), label
    print(f"\nrandom MILP formulas: {kinds}")
    assert kinds["finite"] >= 30 and kinds["-inf"] >= 1 and kinds["+inf"] >= 1


# ---------------------------------------------------------------------------------------------
# Team plans
# ---------------------------------------------------------------------------------------------
def test_plan_milp_solves_each_agent_from_its_own_start(x64):
    spec = load_spec(SPEC_DIR / "seq.stl")
    starts = np.array([[0.5, 3.5], [3.5, 0.5], [2.0, 2.0]])
    plan = plan_milp(spec, starts, PATIENT)
    assert plan.waypoints.shape == (3, 16, 2)
    assert plan.status == ("optimal",) * 3
    assert len(plan.solve_times_s) == 3
    assert plan.planning_time_s == pytest.approx(sum(plan.solve_times_s))
    for start, waypoints, rho in zip(starts, plan.waypoints, plan.rho):
        solo = solve_agent(spec, start, PATIENT)
        np.testing.assert_allclose(waypoints, solo.waypoints, atol=1e-9)
        assert rho == pytest.approx(exact_robustness(spec, waypoints), abs=TOLERANCE)
    assert not np.allclose(plan.waypoints[0], plan.waypoints[1])


def test_plan_milp_shared_plans_once_from_the_first_named_region():
    # B is named first; A, declared first, is not named at all
    spec = spec_of("eventually[0, 4] in(B) and eventually[0, 4] in(D)")
    plan = plan_milp_shared(spec, 4, QUICK)
    assert plan.waypoints.shape == (4, 5, 2)
    assert len(plan.solve_times_s) == 1 and plan.planning_time_s == plan.solve_times_s[0]
    assert plan.status == ("optimal",) * 4
    for waypoints in plan.waypoints[1:]:
        np.testing.assert_array_equal(waypoints, plan.waypoints[0])
    # rho 0.5 (B's half side, D's radius) puts waypoints on the centres; from
    # B's centre (3, 3) the cheapest plan stays there, then goes to D's centre (2, 1): L1
    # length 3 (from D's centre, or from A's, it would be longer)
    assert plan.rho[0] == pytest.approx(0.5, abs=1e-6)
    path = np.vstack([(3.0, 3.0), plan.waypoints[0]])
    assert np.abs(np.diff(path, axis=0)).sum() == pytest.approx(3.0, abs=1e-6)


# ---------------------------------------------------------------------------------------------
# stlpy's own robustness, where its semantics match ours
# ---------------------------------------------------------------------------------------------
def to_stlpy(formula: s.Formula, negated: bool = False):
    """The formula as stlpy's STLFormula. stlpy knows negation of predicates only and does not
    cut windows at the end of the signal; its until keeps the left side from t + lower, not
    from t. The shipped specs need none of that: every window ends by T, until starts at 0."""
    from stlpy.STL import LinearPredicate

    def both(parts, conjunction: bool):
        out = parts[0]
        for part in parts[1:]:
            out = out & part if conjunction else out | part
        return out

    match formula:
        case s.InRegion(region=s.Box(center=(cx, cy), size=(w, h))):
            # a^T y - b >= 0 for each side; a negated box is the disjunction of the negations
            sides = [LinearPredicate([1, 0], cx - w / 2), LinearPredicate([-1, 0], -cx - w / 2),
                     LinearPredicate([0, 1], cy - h / 2), LinearPredicate([0, -1], -cy - h / 2)]
            if negated:
                return both([side.negation() for side in sides], conjunction=False)
            return both(sides, conjunction=True)
        case s.Not(operand=operand):
            return to_stlpy(operand, not negated)
        case s.And(operands=operands) | s.Or(operands=operands):
            conjunction = isinstance(formula, s.And) != negated
            return both([to_stlpy(op, negated) for op in operands], conjunction)
        case s.Eventually(lower=lower, upper=upper, operand=operand) if not negated:
            return to_stlpy(operand).eventually(lower, upper)
        case s.Always(lower=lower, upper=upper, operand=operand) if not negated:
            return to_stlpy(operand).always(lower, upper)
        case s.Until(lower=0, upper=upper, left=left, right=right) if not negated:
            return to_stlpy(left).until(to_stlpy(right), 0, upper)
    # the shipped specs use only the constructs above; a new one must extend this translation
    pytest.fail(f"the stlpy cross-check cannot translate {formula!r}")


@pytest.mark.parametrize("path", SPECS, ids=[p.stem for p in SPECS])
def test_stlpy_robustness_agrees_on_the_shipped_specs(path, spec_plans, x64):
    pytest.importorskip("stlpy")
    spec, _, (solution, _) = spec_plans(path)
    theirs = to_stlpy(spec.formula).robustness(solution.waypoints.T.copy(), 0)
    theirs = float(np.asarray(theirs).reshape(-1)[0])
    assert theirs == pytest.approx(solution.rho, abs=TOLERANCE)
    # and on a trajectory that satisfies nothing in particular: the two semantics agree
    wander = np.random.default_rng(3).uniform(-1.0, 5.0, size=solution.waypoints.shape)
    theirs = float(np.asarray(to_stlpy(spec.formula).robustness(wander.T.copy(), 0))
                   .reshape(-1)[0])
    assert theirs == pytest.approx(float(compile_spec(spec).robustness(wander)), abs=1e-9)


def test_milp_solves_bound_what_plan_cell_solves():
    from mastl_cli.planning.evaluate import milp_solves

    assert milp_solves("milp", 8, 30) == 240  # one program per agent and episode
    assert milp_solves("milp-shared", 32, 30) == 1  # one plan, whatever the starts
    assert milp_solves("gnn-ode", 32, 30) == 0
