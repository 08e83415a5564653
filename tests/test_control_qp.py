"""The small QPs against scipy's SLSQP on the explicit slack formulation, over random problems
with and without feasible constraints, active and inactive boxes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from mastl_cli.control.qp import project_one_halfspace, solve_box_qp

MAX_ROWS = 12
SLACK_WEIGHTS = (1.0, 10.0, 100.0, 1e3, 1e4)


def scipy_slack_qp(u_ref, G, b, lower, upper, slack_weight):
    """min ||u - u_ref||^2 + w ||s||^2 s.t. G u + b >= -s, s >= 0, lower <= u <= upper, in the
    variables (u, sigma = sqrt(w) s), which keeps SLSQP well scaled for large w."""
    n_u, n_rows, root_w = len(u_ref), len(b), np.sqrt(slack_weight)

    def cost(x):
        return np.sum((x[:n_u] - u_ref) ** 2) + np.sum(x[n_u:] ** 2)

    def cost_gradient(x):
        return np.concatenate([2 * (x[:n_u] - u_ref), 2 * x[n_u:]])

    constraint = {"type": "ineq", "fun": lambda x: G @ x[:n_u] + b + x[n_u:] / root_w,
                  "jac": lambda x: np.hstack([G, np.eye(n_rows) / root_w])}
    u_start = np.clip(u_ref, lower, upper)
    start = np.concatenate([u_start, np.maximum(0.0, -(G @ u_start + b)) * root_w])
    bounds = list(zip(lower, upper)) + [(0.0, None)] * n_rows
    result = scipy.optimize.minimize(cost, start, jac=cost_gradient, constraints=[constraint],
                                     bounds=bounds, method="SLSQP",
                                     options={"ftol": 1e-12, "maxiter": 1000})
    # status 8 (no descent found by the line search) is roundoff at the optimum here: such
    # results agree with L-BFGS-B on the slack-free form; a real miss fails the comparisons
    assert result.status in (0, 8), result.message
    return result.x[:n_u], result.x[n_u:] / root_w


def objective(u, u_ref, G, b, slack_weight):
    """The slack QP's cost at u with the best slack, max(0, -(G u + b))."""
    return np.sum((u - u_ref) ** 2) + slack_weight * np.sum(np.maximum(0.0, -(G @ u + b)) ** 2)


def random_problems(seed, count, max_rows=MAX_ROWS):
    """Padded problems (u_ref, G, b, mask, lower, upper, w): row scales, offsets and box sizes
    vary so that some need slack, some have u_ref feasible, and some boxes bind."""
    rng = np.random.default_rng(seed)
    problems = []
    for index in range(count):
        n_rows = rng.integers(1, max_rows + 1)
        G = np.zeros((max_rows, 2))
        b = np.zeros(max_rows)
        mask = np.zeros(max_rows, bool)
        G[:n_rows] = rng.normal(size=(n_rows, 2)) * rng.choice([0.3, 1.0, 5.0])
        b[:n_rows] = rng.normal(size=n_rows) * rng.choice([0.3, 1.0, 3.0])
        mask[:n_rows] = rng.random(n_rows) < 0.85
        half_width = rng.uniform(0.2, 3.0)
        lower = -half_width + rng.uniform(-0.2, 0.2, 2)
        upper = np.full(2, half_width)
        u_ref = rng.normal(size=2) * 1.5
        problems.append((u_ref, G, b, mask, lower, upper, SLACK_WEIGHTS[index % 5]))
    return problems


def solve_all(problems, **kwargs):
    columns = [np.stack(column) for column in zip(*problems)]
    as_f32 = [jnp.asarray(c, jnp.float32) if c.dtype != bool else jnp.asarray(c)
              for c in columns]
    solve = jax.jit(jax.vmap(lambda *args: solve_box_qp(*args, **kwargs)))
    return np.asarray(solve(*as_f32), dtype=np.float64)


def assert_matches_slsqp(problems):
    """Checks solve_box_qp's objective on each problem against SLSQP's; returns how many
    problems need slack and how many have the box binding at the optimum."""
    needs_slack = box_binds = 0
    for u, (u_ref, G, b, mask, lower, upper, w) in zip(solve_all(problems), problems):
        u_scipy, slack = scipy_slack_qp(u_ref, G[mask], b[mask], lower, upper, w)
        assert np.all((u >= lower - 1e-6) & (u <= upper + 1e-6))
        ours = objective(u, u_ref, G[mask], b[mask], w)
        reference = objective(u_scipy, u_ref, G[mask], b[mask], w)
        assert ours == pytest.approx(reference, rel=1e-4, abs=1e-6)
        needs_slack += bool(np.any(slack > 1e-6))
        box_binds += bool(np.any(np.isclose(u_scipy, lower) | np.isclose(u_scipy, upper)))
    return needs_slack, box_binds


def test_solve_box_qp_matches_slsqp_on_random_problems():
    count = 250
    needs_slack, box_binds = assert_matches_slsqp(random_problems(0, count))
    # both kinds of problem and both states of the box are well represented
    assert 0.1 * count < needs_slack < 0.9 * count
    assert 0.1 * count < box_binds < 0.9 * count


def test_solve_box_qp_matches_slsqp_with_fifty_rows():
    assert_matches_slsqp(random_problems(1, 30, max_rows=50))


def test_solve_box_qp_ignores_masked_rows_and_takes_leading_batch_axes():
    problems = [problem[:6] + (100.0,) for problem in random_problems(2, 6)]
    u_ref, G, b, mask, lower, upper, _ = (np.stack(column) for column in zip(*problems))
    # masked rows that would dominate the solution if they counted
    G = np.where(mask[..., None], G, 50.0)
    b = np.where(mask, b, -100.0)
    batched = solve_box_qp(*(jnp.asarray(x.reshape((2, 3) + x.shape[1:]))
                             for x in (u_ref.astype(np.float32), G.astype(np.float32),
                                       b.astype(np.float32), mask, lower.astype(np.float32),
                                       upper.astype(np.float32))), 100.0)
    assert batched.shape == (2, 3, 2)
    np.testing.assert_allclose(np.asarray(batched).reshape(6, 2), solve_all(problems),
                               atol=1e-5)


def solve_batched(problems, iterations=20):
    """The problems as one call's leading batch axis (as the closed loop calls it, [N, A]);
    they share the slack weight of the first."""
    u_ref, G, b, mask, lower, upper, weights = (np.stack(column) for column in zip(*problems))
    as_f32 = [jnp.asarray(x, jnp.float32) for x in (u_ref, G, b)]
    return np.asarray(jax.jit(solve_box_qp, static_argnums=(6, 7))(
        *as_f32, jnp.asarray(mask), jnp.asarray(lower, jnp.float32),
        jnp.asarray(upper, jnp.float32), float(weights[0]), iterations))


def test_a_batch_stops_only_when_every_problem_has_settled():
    # the loop ends at the batch's first step that moves nothing: problems that settle at once
    # (u_ref feasible) beside ones that need many steps must each get what they get alone
    hard = [problem[:6] + (1e4,) for problem in random_problems(3, 8)]
    easy = [(np.zeros(2), np.zeros((MAX_ROWS, 2)), np.ones(MAX_ROWS), np.ones(MAX_ROWS, bool),
             -np.ones(2), np.ones(2), 1e4)] * 8
    mixed = solve_batched([problem for pair in zip(easy, hard) for problem in pair])
    alone = np.concatenate([solve_batched([problem]) for problem in hard])
    # (to float32 roundoff: XLA vectorises a batch of one differently)
    np.testing.assert_allclose(mixed[1::2], alone, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(mixed[0::2], 0.0)
    # and stopping early returns what the full budget of steps returns
    np.testing.assert_array_equal(solve_batched(hard, 20), solve_batched(hard, 60))


def test_solve_box_qp_returns_u_ref_when_it_is_feasible_and_inside_the_box():
    u_ref = jnp.array([0.3, -0.2])
    G = jnp.array([[1.0, 0.0], [0.0, 1.0]])
    b = jnp.array([0.0, 0.5])
    u = solve_box_qp(u_ref, G, b, jnp.array([True, True]), -1.0, 1.0, 1e3)
    np.testing.assert_array_equal(np.asarray(u), np.asarray(u_ref))


def test_project_one_halfspace_is_exact_without_the_box():
    rng = np.random.default_rng(3)
    unbounded = np.full(2, 1e3)
    checked = violated = 0
    for index in range(200):
        u_ref = rng.normal(size=2) * 1.5
        g = rng.normal(size=2) * rng.choice([0.0, 0.3, 1.0, 5.0])
        b = rng.normal() * 2
        w = SLACK_WEIGHTS[index % 5]
        u = np.asarray(project_one_halfspace(jnp.float32(u_ref), jnp.float32(g), jnp.float32(b),
                                             w, -1e3, 1e3), dtype=np.float64)
        u_scipy, _ = scipy_slack_qp(u_ref, g[None], np.array([b]), -unbounded, unbounded, w)
        np.testing.assert_allclose(u, u_scipy, atol=1e-4 * (1 + np.abs(u_scipy).max()))
        assert objective(u, u_ref, g[None], np.array([b]), w) == pytest.approx(
            objective(u_scipy, u_ref, g[None], np.array([b]), w), rel=1e-5, abs=1e-7)
        checked += 1
        violated += g @ u_ref + b < 0
    assert 50 < violated < checked - 50


def test_project_one_halfspace_with_active_box_stays_inside_and_is_no_better_than_the_qp():
    problems = [(u_ref, G[:1], b[:1], np.ones(1, bool), lower, upper, w)
                for u_ref, G, b, _, lower, upper, w in random_problems(4, 100)]
    exact = solve_all(problems)
    for u_exact, (u_ref, G, b, _, lower, upper, w) in zip(exact, problems):
        u = np.asarray(project_one_halfspace(jnp.float32(u_ref), jnp.float32(G[0]),
                                             jnp.float32(b[0]), w, jnp.float32(lower),
                                             jnp.float32(upper)), dtype=np.float64)
        assert np.all((u >= lower - 1e-6) & (u <= upper + 1e-6))
        assert objective(u, u_ref, G, b, w) >= objective(u_exact, u_ref, G, b, w) * (1 - 1e-5)


@pytest.mark.parametrize("b", [-1.0, 0.0, 1.0])
def test_project_one_halfspace_gradients_are_finite_at_zero_gain(b):
    def total(u_ref, g, offset):
        return jnp.sum(project_one_halfspace(u_ref, g, offset, 1e3, -1.0, 1.0))

    gradients = jax.grad(total, argnums=(0, 1, 2))(jnp.array([0.2, -0.4]), jnp.zeros(2),
                                                  jnp.float32(b))
    for gradient in gradients:
        assert np.all(np.isfinite(np.asarray(gradient)))
    value = project_one_halfspace(jnp.array([0.2, -0.4]), jnp.zeros(2), b, 1e3, -1.0, 1.0)
    np.testing.assert_allclose(np.asarray(value), [0.2, -0.4])
