"""Exact robustness (mastl_cli.stl) against rtamt, a brute-force reference, and JAX transforms."""

from __future__ import annotations

import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import rtamt

from mastl_cli.dsl import parse_spec
from mastl_cli.dsl import spec as s
from mastl_cli.dsl.spec import format_formula
from mastl_cli.stl import compile_spec
from mastl_cli.stl import robustness as robustness_module
from tests.conftest import PAPER_SPEC_PATHS

SPECS = PAPER_SPEC_PATHS

# Few distinct window shapes and trace lengths: eager JAX compiles every primitive once per
# shape, so this is what keeps the differential's eager formulas fast. Between them they
# still cover empty windows (lower 36), windows longer than the trace (width 35), every lower
# bound against short traces, and many residues of the trace length modulo the window width.
# The lower bounds are chosen so that until's prefix window [0, lower - 1] reuses a width
# from WIDTHS.
LOWERS = (0, 0, 0, 1, 2, 3, 36)
WIDTHS = (0, 1, 2, 4, 7, 35)
LENGTHS = (2, 5, 11, 25)
BATCH = (3, 4)  # every eager call evaluates a batch of 12 trajectories of one length
# random formulas checked against rtamt (about 65 ms each on two cores: rtamt and eager JAX)
DIFFERENTIAL_CASES = 600


# ---------------------------------------------------------------------------------------------
# Brute-force reference: the textbook discrete-time semantics with plain loops.
# ---------------------------------------------------------------------------------------------
def _region(region: s.Region, x: float, y: float) -> float:
    cx, cy = region.center
    if isinstance(region, s.Box):
        w, h = region.size
        return min(w / 2 - abs(x - cx), h / 2 - abs(y - cy))
    if isinstance(region, s.Ball):
        return region.radius - math.sqrt((x - cx) ** 2 + (y - cy) ** 2)
    if isinstance(region, s.Diamond):
        return region.radius - (abs(x - cx) + abs(y - cy))
    raise TypeError(region)


def _window(t: int, lower: int, upper: int | None, n: int) -> range:
    last = n - 1 if upper is None else min(t + upper, n - 1)
    return range(t + lower, last + 1)  # empty when t + lower is past the end


def reference_trace(formula: s.Formula, traj: np.ndarray) -> np.ndarray:
    """Robustness at every t of one trajectory [T, 2], by definition."""
    n = traj.shape[0]
    memo: dict[tuple[int, int], float] = {}

    def rho(f: s.Formula, t: int) -> float:
        key = (id(f), t)
        if key not in memo:
            memo[key] = evaluate(f, t)
        return memo[key]

    def evaluate(f: s.Formula, t: int) -> float:
        match f:
            case s.Constant(value=value):
                return math.inf if value else -math.inf
            case s.InRegion(region=region):
                return _region(region, traj[t, 0], traj[t, 1])
            case s.Comparison(left=left, op=op, right=right):
                value = lambda term: (term.coeff_x * traj[t, 0] + term.coeff_y * traj[t, 1]
                                      + term.offset)
                a, b = value(left), value(right)
                return a - b if op in (">", ">=") else b - a
            case s.Not(operand=operand):
                return -rho(operand, t)
            case s.And(operands=operands):
                return min(rho(op, t) for op in operands)
            case s.Or(operands=operands):
                return max(rho(op, t) for op in operands)
            case s.Implies(left=left, right=right):
                return max(-rho(left, t), rho(right, t))
            case s.Eventually(lower=lower, upper=upper, operand=operand):
                return max((rho(operand, u) for u in _window(t, lower, upper, n)),
                           default=-math.inf)
            case s.Always(lower=lower, upper=upper, operand=operand):
                return min((rho(operand, u) for u in _window(t, lower, upper, n)),
                           default=math.inf)
            case s.Until(lower=lower, upper=upper, left=left, right=right):
                best = -math.inf
                for u in _window(t, lower, upper, n):
                    held = min((rho(left, v) for v in range(t, u)), default=math.inf)
                    best = max(best, min(rho(right, u), held))
                return best
        raise TypeError(f)

    return np.array([rho(formula, t) for t in range(n)], dtype=np.float64)


def reference_batch(formula: s.Formula, traj: np.ndarray) -> np.ndarray:
    flat = traj.reshape((-1,) + traj.shape[-2:])
    return np.stack([reference_trace(formula, one) for one in flat]).reshape(traj.shape[:-1])


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------
def rtamt_trace(text: str, traj: np.ndarray) -> np.ndarray:
    spec = rtamt.StlDiscreteTimeSpecification()
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = text
    spec.parse()
    out = spec.evaluate({"time": list(range(len(traj))), "x": [float(v) for v in traj[:, 0]],
                         "y": [float(v) for v in traj[:, 1]]})
    assert [t for t, _ in out] == list(range(len(traj)))
    return np.array([v for _, v in out], dtype=np.float64)


def max_difference(expected: np.ndarray, got: np.ndarray) -> float:
    """Largest |expected - got|, equal infinities counting as equal (inf where they differ)."""
    expected, got = np.asarray(expected, np.float64), np.asarray(got, np.float64)
    assert expected.shape == got.shape, (expected.shape, got.shape)
    same = expected == got  # catches equal infinities
    if np.isnan(got).any():
        return math.inf
    with np.errstate(invalid="ignore"):
        diff = np.where(same, 0.0, np.abs(expected - got))
    return float(np.max(diff, initial=0.0))


def describe(case_text: str, traj: np.ndarray, expected, got) -> str:
    return (f"\n{case_text}trajectory={np.asarray(traj).tolist()}\nexpected={list(expected)}"
            f"\ngot={list(np.asarray(got))}")


# ---------------------------------------------------------------------------------------------
# 1. Differential test against rtamt, and the printer's round trip
# ---------------------------------------------------------------------------------------------
def random_batch(gen, length: int, regions) -> np.ndarray:
    """BATCH + [length, 2]: trajectories of every kind the generator makes, ties included."""
    return np.stack([gen.trace(length, regions) for _ in range(math.prod(BATCH))]).reshape(
        BATCH + (length, 2))


@pytest.mark.slow
def test_exact_robustness_matches_rtamt(x64, formula_generator):
    gen = formula_generator(seed=20240617, lowers=LOWERS, widths=WIDTHS)
    worst_rtamt = worst_reference = 0.0
    kinds = {"constant": 0, "unbounded": 0, "infinite values": 0, "batch checks": 0}
    start = time.perf_counter()
    for index in range(DIFFERENTIAL_CASES):
        case = gen.case()
        kinds["constant"] += case.has_constant
        kinds["unbounded"] += case.has_unbounded
        batch = random_batch(gen, int(gen.rng.choice(LENGTHS)), case.regions)
        traj = batch[0, 0]
        formula = parse_spec(case.spec_text).formula
        got_batch = np.asarray(compile_spec(formula).trace(jnp.asarray(batch)))
        assert got_batch.dtype == np.float64 and got_batch.shape == batch.shape[:-1]
        got = got_batch[0, 0]
        expected = rtamt_trace(case.rtamt_text, traj)
        kinds["infinite values"] += bool(np.isinf(expected).any())
        diff = max_difference(expected, got)
        assert diff <= 1e-5, f"case {index}: rtamt differs by {diff}" + describe(
            case.spec_text + f"rtamt: {case.rtamt_text}\n", traj, expected, got)
        # the loop reference agrees with rtamt too, which vouches for it in the tests below
        brute = reference_trace(formula, traj)
        ref_diff = max_difference(expected, brute)
        assert ref_diff <= 1e-9, f"case {index}: reference differs" + describe(
            case.spec_text, traj, expected, brute)
        if index % 10 == 0:  # the other 11 trajectories of the batch, by the reference
            kinds["batch checks"] += 1
            brute_batch = reference_batch(formula, batch)
            assert max_difference(brute_batch, got_batch) <= 1e-9, describe(
                case.spec_text, batch, brute_batch.ravel(), got_batch.ravel())
        worst_rtamt = max(worst_rtamt, diff)
        worst_reference = max(worst_reference, ref_diff)
    elapsed = time.perf_counter() - start
    print(f"\nrtamt differential: {DIFFERENTIAL_CASES} formulas, max |mastl - rtamt| = "
          f"{worst_rtamt:.3g}, max |reference - rtamt| = {worst_reference:.3g}; "
          + ", ".join(f"{v} {k}" for k, v in kinds.items()) + f"; {elapsed:.1f} s")
    assert kinds["constant"] >= 50 and kinds["unbounded"] >= 60
    assert kinds["infinite values"] >= 50


def _operators(formula: s.Formula, found: set) -> set:
    found.add(type(formula).__name__)
    match formula:
        case s.InRegion(region=region):
            found.add(type(region).__name__)
        case s.Comparison(op=op):
            found.add(op)
        case s.Constant(value=value):
            found.add(str(value))
        case s.Eventually() | s.Always() | s.Until():
            kind = type(formula).__name__
            if formula.upper is None:
                found.add(f"{kind} unbounded")
            found.add(f"{kind} lower {'0' if formula.lower == 0 else '>0'}")
    for child in ("operand", "left", "right"):
        if isinstance(getattr(formula, child, None), s.Formula):
            _operators(getattr(formula, child), found)
    for child in getattr(formula, "operands", ()):
        _operators(child, found)
    return found


@pytest.mark.slow
def test_format_formula_round_trips_and_generator_covers_every_operator(formula_generator):
    """format_formula prints the checked formula back to spec text that parses to it; the
    same formulas as the rtamt test use every operator, bound and region kind."""
    gen = formula_generator(seed=20240617, lowers=LOWERS, widths=WIDTHS)
    found: set = set()
    for _ in range(DIFFERENTIAL_CASES):
        case = gen.case()
        formula = parse_spec(case.spec_text).formula
        _operators(formula, found)
        printed = format_formula(formula)
        again = parse_spec(case.header + f"spec = {printed}\n").formula
        assert again == formula, f"{case.spec_text}printed: {printed}"
        assert format_formula(again) == printed
    wanted = {"Constant", "True", "False", "InRegion", "Box", "Ball", "Diamond", "Comparison",
              ">", ">=", "<", "<=", "Not", "And", "Or", "Implies"}
    for kind in ("Eventually", "Always", "Until"):
        wanted |= {kind, f"{kind} unbounded", f"{kind} lower 0", f"{kind} lower >0"}
    assert wanted <= found, wanted - found


# ---------------------------------------------------------------------------------------------
# 2. Brute-force reference where rtamt cannot go: length-1 traces and batch shapes
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_length_one_traces_match_reference(x64, formula_generator):
    gen = formula_generator(seed=7, lowers=LOWERS, widths=WIDTHS)
    for index in range(15):
        case = gen.case()
        formula = parse_spec(case.spec_text).formula
        batch = random_batch(gen, 1, case.regions)
        compiled = compile_spec(formula)
        got = np.asarray(compiled.trace(jnp.asarray(batch)))
        assert got.shape == BATCH + (1,)
        expected = reference_batch(formula, batch)
        assert max_difference(expected, got) <= 1e-9, describe(case.spec_text, batch,
                                                                expected.ravel(), got.ravel())
        single = np.asarray(compiled.robustness(jnp.asarray(batch[0, 0])))
        assert single.shape == () and max_difference(expected[0, 0, 0], single) <= 1e-9


def test_batched_traces_match_reference(x64, formula_generator):
    gen = formula_generator(seed=11, lowers=LOWERS, widths=WIDTHS)
    for index in range(20):
        case = gen.case()
        formula = parse_spec(case.spec_text).formula
        length = int(gen.rng.choice(LENGTHS))
        batch = random_batch(gen, length, case.regions)
        compiled = compile_spec(formula)
        got = np.asarray(compiled.trace(jnp.asarray(batch)))
        expected = reference_batch(formula, batch)
        assert got.shape == BATCH + (length,)
        assert max_difference(expected, got) <= 1e-9, describe(case.spec_text, batch,
                                                                expected.ravel(), got.ravel())
        at_zero = np.asarray(compiled.robustness(jnp.asarray(batch)))
        assert at_zero.shape == BATCH
        assert max_difference(expected[..., 0], at_zero) <= 1e-9


@pytest.mark.parametrize("path", SPECS, ids=lambda p: p.stem)
def test_paper_specs_match_reference(x64, path):
    spec = parse_spec(path.read_text(), str(path))
    rng = np.random.default_rng(3)
    traj = rng.uniform(-0.8, 2.8, size=(2, spec.plan.length + 1, 2))
    traj[1, :: 3] = (2.0, 2.0)  # exactly at region B's centre: ties in the window maxima
    got = np.asarray(jax.jit(compile_spec(spec).trace)(jnp.asarray(traj)))
    expected = reference_batch(spec.formula, traj)
    assert max_difference(expected, got) <= 1e-9, describe(path.name + "\n", traj, expected, got)


# ---------------------------------------------------------------------------------------------
# 3. jit, vmap, grad and compilation caching
# ---------------------------------------------------------------------------------------------
HEADER = ("plan length = 10, interval = 1\nregion A = box(center=(0, 0), size=(1, 0.5))\n"
          "region B = ball(center=(2, 1), radius=1)\nregion C = diamond(center=(1, 2), "
          "radius=0.75)\n")
TRANSFORM_FORMULAS = (
    "eventually[1, 3] in(A) and x - 2*y >= 0.5",
    "(not in(C)) until[2, 6] (in(B) or always[0, 2] y < 1)",
    "always (in(A) -> eventually[0, 4] in(B)) and x > -1 until[0, 4] y > 0",
    "eventually[3, inf] (in(C) or x + y <= 1) and always[36, 43] in(A)",
    "in(A) until in(B)",
)


def _compiled(text: str):
    return compile_spec(parse_spec(HEADER + f"spec = {text}\n"))


@pytest.mark.parametrize("text", TRANSFORM_FORMULAS[1:3])
@pytest.mark.slow
def test_jit_and_vmap_match_eager(x64, text):
    compiled = _compiled(text)
    rng = np.random.default_rng(5)
    batch = jnp.asarray(rng.uniform(-1.5, 3.5, size=BATCH + (11, 2)))
    eager = np.asarray(compiled.trace(batch))
    np.testing.assert_allclose(eager, reference_batch(compiled.formula, np.asarray(batch)),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.jit(compiled.robustness)(batch)), eager[..., 0],
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(jax.vmap(compiled.trace)(batch)), eager,
                               rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_windows_wider_than_short_window_match_reference(x64, monkeypatch):
    """Windows beyond SHORT_WINDOW take the blocks' associative scans, the others (and every
    window of the rtamt tests' short traces) the shifted copies: the blocks against brute
    force (exact), and the smooth values and gradients of one path against the other's."""
    compiled = _compiled("eventually[0, 40] in(A) and always[3, 38] x > -1")
    assert 38 - 3 + 1 > robustness_module.SHORT_WINDOW
    batch = jnp.asarray(np.random.default_rng(17).uniform(-1.5, 3.5, size=(2, 60, 2)))
    np.testing.assert_allclose(np.asarray(jax.jit(compiled.trace)(batch)),
                               reference_batch(compiled.formula, np.asarray(batch)),
                               rtol=1e-12, atol=1e-12)

    def smooth():  # the compilations dominate this test's time: one operator, jitted
        value = lambda b: compiled.robustness(b, 5.0)
        return jax.jit(value)(batch), jax.jit(jax.grad(lambda b: value(b).sum()))(batch)

    blocks = smooth()
    monkeypatch.setattr(robustness_module, "SHORT_WINDOW", 1000)
    for short, block in zip(smooth(), blocks):
        np.testing.assert_allclose(np.asarray(short), np.asarray(block), rtol=1e-9, atol=1e-9)


def test_exact_gradient_picks_the_maximising_step(x64):
    compiled = _compiled("eventually[1, 4] x - 2*y >= 0.5")
    traj = jnp.asarray([[0.0, 0.0], [1.0, 0.5], [3.0, 0.25], [2.0, 1.0], [0.5, 0.0], [9.0, 0]])
    grad = np.asarray(jax.jit(jax.grad(compiled.robustness))(traj))
    expected = np.zeros((6, 2))
    expected[2] = (1.0, -2.0)  # step 2 maximises x - 2y within [1, 4]; step 5 lies outside
    np.testing.assert_array_equal(grad, expected)
    assert float(compiled.robustness(traj)) == 3.0 - 0.5 - 0.5


@pytest.mark.slow
def test_jit_vmap_grad_and_no_recompilation(x64):
    compiled = _compiled(TRANSFORM_FORMULAS[2])  # until with a lower bound, always, implies
    traces = {"exact": 0, "smooth": 0}

    def exact(traj):
        traces["exact"] += 1  # runs only while jax traces the function
        return compiled.robustness(traj)

    def smooth(traj, tau):
        traces["smooth"] += 1
        return compiled.robustness(traj, tau)

    exact_jit, smooth_jit = jax.jit(exact), jax.jit(smooth)
    grad_jit = jax.jit(jax.grad(lambda traj, tau: compiled.robustness(traj, tau).sum()))
    rng = np.random.default_rng(0)
    close = lambda a, b, tol=1e-10: np.testing.assert_allclose(np.asarray(a), np.asarray(b),
                                                               rtol=tol, atol=tol)
    for round_ in range(3):
        batch = jnp.asarray(rng.uniform(-1.5, 3.5, size=BATCH + (11, 2)))
        close(exact_jit(batch), compiled.robustness(batch))
        for tau in (1.0, 10.0, 1000.0):
            tau = jnp.asarray(tau)
            close(smooth_jit(batch, tau), compiled.robustness(batch, tau))
        if round_ == 0:
            close(jax.vmap(compiled.robustness)(batch), compiled.robustness(batch))
            close(jax.vmap(compiled.robustness, in_axes=(0, None))(batch, tau),
                  compiled.robustness(batch, tau))
    # the jitted gradient (of the batch sum: trajectories are independent) against central
    # differences of the jitted function, which the same shapes do not recompile
    tau = jnp.asarray(10.0)
    grad = np.asarray(grad_jit(batch, tau))
    assert np.isfinite(grad).all() and np.abs(grad).sum() > 0
    eps = 1e-6
    for index in [(0, 0, 0, 0), (1, 2, 3, 1), (2, 3, 5, 0), (0, 1, 7, 1), (2, 0, 10, 1)]:
        step = np.zeros(batch.shape)
        step[index] = eps
        difference = (smooth_jit(batch + step, tau) - smooth_jit(batch - step, tau)) / (2 * eps)
        close(difference[index[:2]], grad[index], 1e-5)
    assert traces == {"exact": 1, "smooth": 1}
    if hasattr(smooth_jit, "_cache_size"):
        assert smooth_jit._cache_size() == 1 and exact_jit._cache_size() == 1
    # a Python float temperature is a traced argument too: changing it does not retrace
    smooth_jit(batch, 2.0)
    before = traces["smooth"]
    smooth_jit(batch, 3.0)
    assert traces["smooth"] == before
    exact_jit(jnp.zeros((4, 12, 2)))  # a new shape does trace again: the counter works
    assert traces["exact"] == 2
