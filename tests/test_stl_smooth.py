"""Smooth robustness (mastl_cli.stl): error bound, convergence, gradients, finiteness.

Everything runs eagerly on a few fixed batch shapes ([3, 4, T, 2] with T from a short list):
eager JAX compiles each primitive once per shape, and compiling whole formulas (jit, above all
of their gradients) would cost seconds per formula on a CPU.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mastl_cli.dsl import parse_spec
from mastl_cli.stl import BIG, compile_spec, smooth_error_bound
from tests.conftest import PAPER_SPEC_PATHS
from tests.xla_flags import SUITE_XLA_FLAGS

SPECS = PAPER_SPEC_PATHS
OPERATORS = ("logsumexp", "softmax")
TEMPERATURES = (1.0, 10.0, 100.0, 1000.0)
# the window shapes of tests/test_stl_robustness.py, so that a joint run shares compilations
LOWERS = (0, 0, 0, 1, 2, 3, 36)
WIDTHS = (0, 1, 2, 4, 7, 35)
LENGTHS = (5, 11)
BATCH = (3, 4)


def random_batch(gen, length: int, regions=()) -> np.ndarray:
    return np.stack([gen.trace(length, regions) for _ in range(math.prod(BATCH))]).reshape(
        BATCH + (length, 2))


def over_temperatures(function, temperatures, dtype=jnp.float64):
    """function(tau) for each tau, jitted and vmapped over the taus: one compilation per
    formula. Eagerly, every call compiles the until's loops again (their bodies are new
    closures each time), which made this the suite's slowest test but one."""
    return np.asarray(jax.jit(jax.vmap(function))(jnp.asarray(temperatures, dtype)))


# ---------------------------------------------------------------------------------------------
# 4. logsumexp stays within smooth_error_bound / tau; softmax converges
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_logsumexp_within_error_bound(x64, formula_generator):
    gen = formula_generator(seed=404, unbounded=False, lowers=LOWERS, widths=WIDTHS)
    worst = np.zeros(len(TEMPERATURES))  # max |smooth - exact| per temperature
    worst_ratio = np.zeros(len(TEMPERATURES))  # ... as a fraction of bound / tau
    checked = 0
    for index in range(12):
        case = gen.case()
        formula = parse_spec(case.spec_text).formula
        compiled = compile_spec(formula)
        bound = smooth_error_bound(formula)
        assert math.isfinite(bound) and bound >= 0
        batch = jnp.asarray(random_batch(gen, LENGTHS[0], case.regions))
        exact = np.asarray(jax.jit(compiled.trace)(batch))
        smooth = np.asarray(over_temperatures(lambda tau: compiled.trace(batch, tau),
                                              TEMPERATURES))
        if index < 2:  # eager agrees with jit in smooth mode too
            np.testing.assert_allclose(np.asarray(compiled.trace(batch, 10.0)), smooth[1],
                                       rtol=1e-10, atol=1e-10)
        finite = np.isfinite(exact)
        checked += int(finite.sum())
        assert np.isfinite(smooth).all()
        for k, tau in enumerate(TEMPERATURES):
            error = np.where(finite, np.abs(smooth[k] - np.where(finite, exact, 0.0)), 0.0)
            limit = bound / tau
            assert error.max() <= limit + 1e-9, (
                f"case {index}, tau {tau}: error {error.max()} > bound {limit}\n"
                f"{case.spec_text}trajectories={np.asarray(batch).tolist()}")
            worst[k] = max(worst[k], error.max())
            if bound > 0:
                worst_ratio[k] = max(worst_ratio[k], error.max() / limit)
        # the error never grows with the temperature on any trajectory and step
        error_first = np.where(finite, np.abs(smooth[0] - np.where(finite, exact, 0.0)), 0.0)
        error_last = np.where(finite, np.abs(smooth[-1] - np.where(finite, exact, 0.0)), 0.0)
        assert (error_last <= error_first + 1e-9).all(), case.spec_text
    print("\nlogsumexp max |smooth - exact| at tau " + ", ".join(
        f"{tau:g}: {err:.3g} ({ratio:.0%} of bound)" for tau, err, ratio in
        zip(TEMPERATURES, worst, worst_ratio)) + f" over {checked} finite values")
    assert checked > 300
    assert all(worst[k + 1] < worst[k] for k in range(len(worst) - 1)), worst
    assert worst[-1] < 0.1 * worst[0]


# ---------------------------------------------------------------------------------------------
# 5. Gradients against central finite differences
# ---------------------------------------------------------------------------------------------
EPS = 1e-6


def directional_check(compiled, bases, directions, tau: float, operator: str,
                      jit: bool = True):
    """Relative errors of grad . v against (f(x + eps v) - f(x - eps v)) / 2 eps.

    bases, directions: [4, T, 2]. One batch [3, 4, T, 2] holds x + eps v, x - eps v and x; its
    reverse-mode gradient at the third row is the gradient at x (trajectories are independent).
    """
    batch = jnp.asarray(np.stack([bases + EPS * directions, bases - EPS * directions, bases]))

    def values_and_gradient(b, tau):
        values, back = jax.vjp(lambda b: compiled.robustness(b, tau, operator), b)
        return values, back(jnp.ones_like(values))[0]

    if jit:  # one XLA compilation beats hundreds of eager ones for a reverse pass
        values_and_gradient = jax.jit(values_and_gradient)
    values, grad = values_and_gradient(batch, jnp.asarray(tau))
    grad, values = np.asarray(grad)[2], np.asarray(values)
    assert np.isfinite(grad).all() and np.isfinite(values).all()
    finite_difference = (values[0] - values[1]) / (2 * EPS)
    analytic = np.sum(grad * directions, axis=(-2, -1))
    usable = np.abs(values[2]) < 1e4  # near +-BIG the differences drown in rounding
    return analytic, finite_difference, usable


def _directions(rng, length: int) -> np.ndarray:
    """Two random unit directions and two single coordinates."""
    dense = rng.normal(size=(2, length, 2))
    dense /= np.linalg.norm(dense, axis=(1, 2), keepdims=True)
    single = np.zeros((2, length, 2))
    for k in range(2):
        single[k, rng.integers(length), rng.integers(2)] = 1.0
    return np.concatenate([dense, single])


def _assert_gradients(label: str, analytic, fd, usable, report: list):
    analytic, fd = analytic[usable], fd[usable]
    np.testing.assert_allclose(analytic, fd, rtol=1e-4, atol=1e-7, err_msg=label)
    big = np.abs(fd) > 1e-3
    if big.any():
        report.append(float(np.max(np.abs(analytic[big] - fd[big]) / np.abs(fd[big]))))
    return int(usable.sum())


@pytest.mark.parametrize("operator", OPERATORS)
@pytest.mark.slow
def test_gradients_match_finite_differences_random(x64, formula_generator, operator):
    gen = formula_generator(seed=505, constants=False, lowers=LOWERS, widths=WIDTHS)
    rng = np.random.default_rng(506)
    report: list = []
    checked = nonzero = 0
    for index in range(3):
        case = gen.case()
        compiled = compile_spec(parse_spec(case.spec_text))
        length = LENGTHS[0]
        bases = rng.uniform(-1.5, 3.5, size=(4, length, 2))  # continuous: no ties, no kinks
        tau = float(rng.choice([2.0, 5.0]))
        analytic, fd, usable = directional_check(compiled, bases, _directions(rng, length),
                                                 tau, operator)
        checked += _assert_gradients(f"case {index}: {case.spec_text}", analytic, fd, usable,
                                     report)
        nonzero += int((np.abs(fd[usable]) > 1e-3).sum())
    print(f"\nrandom formulas, {operator}: {checked} directional derivatives (reverse mode), "
          f"max rel error {max(report, default=0.0):.2g}")
    assert checked >= 10 and nonzero >= 5


@pytest.mark.parametrize("text,count", [
    ("eventually[0, 4] x >= 0", 5),  # at t = 0 the window holds all 5 (equal) values
    ("always[1, 3] y <= 0", 3),
    ("x >= 0 or y >= 0 or x + y >= 0", 3),
    ("in(A)", 2),  # at the box's centre both axes tie
])
def test_logsumexp_bound_is_attained_on_ties(x64, text, count):
    """Where every value ties, logsumexp of n values is off by exactly log(n) / tau: the
    bound is tight there, so a bound that is too small (or too large) shows."""
    compiled = compile_spec(parse_spec("plan length = 4, interval = 1\n"
                                       "region A = box(center=(0, 0), size=1)\n"
                                       f"spec = {text}\n"))
    bound = smooth_error_bound(compiled.formula)
    assert bound == pytest.approx(math.log(count), abs=1e-12)
    batch = jnp.zeros(BATCH + (LENGTHS[0], 2))
    exact = np.asarray(compiled.robustness(batch))
    for tau in (1.0, 10.0):
        error = np.abs(np.asarray(compiled.robustness(batch, jnp.asarray(tau))) - exact)
        np.testing.assert_allclose(error, bound / tau, rtol=1e-9)


@pytest.mark.parametrize("path", SPECS, ids=lambda p: p.stem)
@pytest.mark.slow
def test_paper_specs_converge_and_match_finite_differences(x64, path):
    """One jitted function per spec gives, at a traced temperature, the exact robustness, both
    smooth robustnesses and the logsumexp directional derivative (forward mode): convergence on
    random traces of length plan.length + 1, and derivatives against central differences.

    Softmax derivatives and reverse mode (logsumexp) are checked on seq.stl only: compiling
    those for every spec takes over a minute on a 2-core CPU. The random formulas above check
    reverse mode on every operator with both smooth operators.
    """
    spec = parse_spec(path.read_text(), str(path))
    compiled = compile_spec(spec)
    rng = np.random.default_rng(606)
    length = spec.plan.length + 1
    batch = rng.uniform(-0.8, 2.8, size=BATCH + (length, 2))
    bases = rng.uniform(-0.8, 2.8, size=(4, length, 2))
    directions = _directions(rng, length)
    fd_batch = np.stack([bases + EPS * directions, bases - EPS * directions, bases])
    tangent = np.stack([np.zeros_like(bases), np.zeros_like(bases), directions])
    # one batch: 12 random trajectories, then x + eps v, x - eps v and x (rows 3, 4, 5)
    both = jnp.asarray(np.concatenate([batch, fd_batch]))
    both_tangent = jnp.asarray(np.concatenate([np.zeros_like(batch), tangent]))

    softmax_derivative = path.stem == "seq"  # the cheapest to compile

    @jax.jit
    def evaluate(b, t, tau):
        lse, lse_derivative = jax.jvp(lambda b: compiled.robustness(b, tau, "logsumexp"),
                                      (b,), (t,))
        if softmax_derivative:
            softmax, softmax_dot = jax.jvp(
                lambda b: compiled.robustness(b, tau, "softmax"), (b,), (t,))
        else:
            softmax = compiled.robustness(b, tau, "softmax")
            softmax_dot = jnp.zeros_like(softmax)
        return compiled.robustness(b), lse, softmax, lse_derivative, softmax_dot

    exact = None
    smooth = {operator: [] for operator in OPERATORS}
    derivative = {}
    for tau in TEMPERATURES + (5.0,):
        exact, lse, softmax, derivative["logsumexp"], derivative["softmax"] = (
            np.asarray(v) for v in evaluate(both, both_tangent, jnp.asarray(tau)))
        smooth["logsumexp"].append(lse)
        smooth["softmax"].append(softmax)
    assert np.isfinite(exact).all()
    bound = smooth_error_bound(spec.formula)
    for operator in OPERATORS:
        values = np.stack(smooth[operator])
        assert np.isfinite(values).all()
        error = np.abs(values[:len(TEMPERATURES), :3] - exact[:3]).max(axis=(1, 2))
        print(f"\n{path.stem} {operator}: max error at tau "
              + ", ".join(f"{t:g}: {e:.2g}" for t, e in zip(TEMPERATURES, error)), end="")
        assert error[-1] < 1e-2, (operator, error)
        assert error[-1] < error[1] < error[0], (operator, error)
        if operator == "logsumexp":
            assert (error <= bound / np.asarray(TEMPERATURES) + 1e-9).all(), (error, bound)
    # derivatives at tau = 5, the last call
    report: list = []
    for operator in OPERATORS[:2 if softmax_derivative else 1]:
        values = smooth[operator][-1]
        fd = (values[3] - values[4]) / (2 * EPS)
        _assert_gradients(f"{path.name} {operator} forward mode", derivative[operator][5], fd,
                          np.abs(values[5]) < 1e4, report)
        assert (np.abs(fd) > 1e-6).sum() >= 2  # the dense directions see a gradient
    if path.stem == "seq":
        analytic, fd, usable = directional_check(compiled, bases, directions, 5.0, "logsumexp")
        _assert_gradients(f"{path.name} logsumexp reverse mode", analytic, fd, usable, report)
    print(f"; max rel error of derivatives {max(report, default=0.0):.2g}", end="")


# ---------------------------------------------------------------------------------------------
# 6. No NaN or inf in smooth values and gradients on edge cases
# ---------------------------------------------------------------------------------------------
EDGE_HEADER = ("plan length = 5, interval = 1\n"
               "region A = box(center=(0, 0), size=1)\n"
               "region B = ball(center=(2, 2), radius=0.5)\n"
               "region C = diamond(center=(1, -1), radius=0.75)\n")
EDGE_FORMULAS = (  # few and short windows: compiling reverse mode of window scans is slow
    "true or false", "not true",
    "in(A) and in(B) or in(C)",  # the trajectories sit at the centres and on the edges
    "x >= 0 and x <= 0",
    "eventually[36, 36] x > 0 or always[36, 36] false",  # empty windows at every length
    "eventually[0, 2] y >= 0",  # cut at the end of the trace; only t at length 1
    "always[1, inf] x <= 1",
    "x > 0 until y < 1",
    "(x > 0 or false) until[2, 3] (y > 1 and true)",
    "false until[0, 1] true",
)
EDGE_TEMPERATURES = (1e-2, 1.0, 1e4)


def edge_trajectories(length: int) -> np.ndarray:
    rng = np.random.default_rng(length)
    centres = np.array([(0.0, 0.0), (2.0, 2.0), (1.0, -1.0)])
    kinds = [
        rng.uniform(-1.5, 3.5, size=(length, 2)),
        np.zeros((length, 2)),  # at A's centre throughout: ties everywhere
        np.tile(centres[1], (length, 1)),  # at B's centre: the ball's norm at 0
        np.tile(centres[2], (length, 1)),  # at C's centre: the diamond's kink
        centres[np.arange(length) % 3],  # hopping between the centres
        np.tile((0.5, 0.0), (length, 1)),  # on A's edge
        np.tile((2.5, 2.0), (length, 1)),  # on B's edge
        np.tile((1.75, -1.0), (length, 1)),  # on C's edge
        np.tile(rng.uniform(-1, 3, size=(1, 2)), (length, 1)),  # constant
        np.round(rng.uniform(-1, 3, size=(length, 2))),  # integer grid: ties
        np.full((length, 2), 1e3),  # far away
        np.tile((0.0, 2.0), (length, 1)),
    ]
    return np.stack(kinds).reshape(BATCH + (length, 2))


@pytest.mark.parametrize("dtype,length", [("float64", 1), ("float32", 5)])
@pytest.mark.slow
def test_smooth_values_and_gradients_are_finite(dtype, length):
    formulas = [compile_spec(parse_spec(EDGE_HEADER + f"spec = {text}\n"))
                for text in EDGE_FORMULAS]
    with jax.enable_x64(dtype == "float64"):
        batch = jnp.asarray(edge_trajectories(length), dtype)

        @jax.jit  # one compilation for all formulas and both operators; tau is traced
        def values_and_gradients(b, tau):
            out = {}
            for operator in OPERATORS:
                traces, back = jax.vjp(
                    lambda b: [c.trace(b, tau, operator) for c in formulas], b)
                # every formula's gradient at every step, summed: a NaN anywhere shows
                out[operator] = traces, back([jnp.ones_like(t) for t in traces])[0]
            return out

        for tau in EDGE_TEMPERATURES:
            result = values_and_gradients(batch, jnp.asarray(tau, dtype))
            for operator, (traces, grad) in result.items():
                assert grad.dtype == jnp.dtype(dtype)
                for text, trace in zip(EDGE_FORMULAS, traces):
                    trace = np.asarray(trace)
                    assert trace.dtype == np.dtype(dtype)
                    assert np.isfinite(trace).all(), (text, operator, tau, trace)
                    assert (np.abs(trace) <= 2 * BIG).all(), (text, operator, tau)
                bad = ~np.isfinite(np.asarray(grad))
                assert not bad.any(), (operator, tau, np.argwhere(bad)[:5])
            # true sits at +BIG (less a log term), false at -BIG: beyond any reachable value
            assert (np.asarray(result["logsumexp"][0][0]) > BIG / 2).all()


BATCH_AXES_SPEC = ("plan length = 4, interval = 1\n"
                   "region A = box(center=(0, 0), size=1.0)\n"
                   "spec = eventually[0, 2] (x >= 1 and y >= 0) and eventually[2, 4] in(A)\n")
BATCH_SHAPES = ((2, 4, 5, 2), (3, 2, 4, 5, 2), (5, 2))


def batch_axes_gradients(operator: str, jit: bool) -> list[np.ndarray]:
    """The gradient of a loss of BATCH_AXES_SPEC's robustness on random trajectories of each
    of BATCH_SHAPES (float64)."""
    compiled = compile_spec(parse_spec(BATCH_AXES_SPEC))
    rng = np.random.default_rng(0)

    def loss(p):
        return jnp.sum(jnp.sin(compiled.robustness(p, temperature=3.0, operator=operator)))

    grad = jax.jit(jax.grad(loss)) if jit else jax.grad(loss)
    return [np.asarray(grad(jnp.asarray(rng.uniform(-1.0, 3.0, shape))))
            for shape in BATCH_SHAPES]


@pytest.mark.parametrize("operator", OPERATORS)
@pytest.mark.slow
def test_jitted_gradients_equal_eager_ones_with_several_batch_axes(x64, operator, tmp_path):
    """Training jits the gradient of trajectories [episodes, agents, T + 1, 2]. jaxlib 0.10.2's
    optimising CPU backend got softmax's wrong on such shapes (by 30 % here) until the
    robustness went through one batch axis (bench/notes/2026-12-16-xla-softmax-gradient.md).
    The bug lived in the backend's optimisation, which the suite turns off (conftest), so
    softmax's jitted gradients come from a process with it on, as `mastl train` runs. (Since
    the windows are computed in blocks, the gradients agree here with the fold removed too.)"""
    if operator == "softmax":
        flags = " ".join(flag for flag in os.environ.get("XLA_FLAGS", "").split()
                         if flag not in SUITE_XLA_FLAGS)
        out = tmp_path / "jitted.npz"
        script = ("import jax, numpy as np; jax.config.update('jax_enable_x64', True)\n"
                  "from tests.test_stl_smooth import batch_axes_gradients\n"
                  f"np.savez({str(out)!r}, *batch_axes_gradients({operator!r}, jit=True))\n")
        subprocess.run([sys.executable, "-c", script], check=True,
                       cwd=Path(__file__).parents[1], env={**os.environ, "XLA_FLAGS": flags})
        with np.load(out) as jitted_file:
            jitted = [jitted_file[f"arr_{i}"] for i in range(len(BATCH_SHAPES))]
    else:
        jitted = batch_axes_gradients(operator, jit=True)
    for shape, eager, optimised in zip(BATCH_SHAPES, batch_axes_gradients(operator, jit=False),
                                       jitted):
        assert optimised.shape == shape
        np.testing.assert_allclose(optimised, eager, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("operator", OPERATORS)
def test_robustness_at_start_equals_the_trace_at_zero(x64, formula_generator, operator):
    """`robustness` computes t = 0 alone, and each operand only on the first times its parent
    reads (until's recurrence along one window); it must give the whole trace's value at
    t = 0, and the same gradient, in exact and smooth mode, on random formulas (until with
    lower bounds, windows past the end, unbounded ones, operators nested under temporal ones)
    and on traces shorter and longer than their windows."""
    gen = formula_generator(seed=606, lowers=LOWERS, widths=WIDTHS)
    rng = np.random.default_rng(607)
    header = ("plan length = 10, interval = 1\nregion A = box(center=(0, 1), size=2)\n"
              "region B = ball(center=(2, 1), radius=1.5)\n")
    texts = [header + f"spec = {formula}\n" for formula in (
        "in(A) until[0, 3] in(B)",  # the window ends inside the trace
        "(not in(B)) until[0, 20] in(A) and eventually in(B)",  # ... past its end
        "x > 0 until[2, 4] (y < 1 or in(A))",
        "not (in(A) until[1, 2] x > 1) or in(A) until in(B)",
        # operators under temporal ones, evaluated on the first times their parent reads
        "eventually[0, 2] (in(A) until[1, 3] in(B)) and always[1, 2] (x > 0 until[0, 200] y < 1)",
        "always[0, 3] eventually[0, 35] in(A) or eventually[1, 2] always in(B)",
        "eventually[0, 1] (in(A) until in(B)) and always[0, 2] eventually[2, 3] not in(A)")]
    texts += [gen.case().spec_text for _ in range(6)]
    compared = 0
    for index, text in enumerate(texts):
        compiled = compile_spec(parse_spec(text))
        length = LENGTHS[index % 2]
        batch = jnp.asarray(rng.uniform(-1.5, 3.5, size=BATCH + (length, 2)))

        def both(batch, tau):
            at_start = lambda b: compiled.robustness(b, tau, operator)
            at_zero = lambda b: compiled.trace(b, tau, operator)[..., 0]
            values = (at_start(batch), at_zero(batch), compiled.robustness(batch),
                      compiled.trace(batch)[..., 0])
            grads = [jax.grad(lambda b, f=f: jnp.sum(jnp.clip(f(b), -1e3, 1e3)))(batch)
                     for f in (at_start, at_zero)]
            return values, grads

        (smooth, smooth_ref, exact, exact_ref), (grad, grad_ref) = jax.jit(both)(
            batch, jnp.asarray(float(rng.choice([2.0, 10.0]))))
        label = f"case {index}: {text}"
        # stand-ins for infinity (empty windows) differ by log(count) / tau from BIG, as
        # many fill values as the trace's window held: compared by sign only
        finite = np.abs(smooth_ref) < BIG / 2
        compared += int(finite.sum())
        np.testing.assert_allclose(smooth[finite], smooth_ref[finite], rtol=1e-9, atol=1e-9,
                                   err_msg=label)
        np.testing.assert_array_equal(np.sign(smooth[~finite]), np.sign(smooth_ref[~finite]))
        assert (np.abs(smooth[~finite]) >= BIG / 2).all(), label
        np.testing.assert_array_equal(exact, exact_ref, err_msg=label)
        np.testing.assert_allclose(grad, grad_ref, rtol=1e-7, atol=1e-9, err_msg=label)
    assert compared >= 60
