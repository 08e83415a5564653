"""Small QPs with the fixed cost ||u - u_ref||^2 + slack penalty, solved in closed form or by a
fixed number of vectorised steps: jit/vmap-able with fixed shapes, no general solver per sample.

Both solve  min_u,s ||u - u_ref||^2 + slack_weight * ||s||^2  s.t.  G u + b >= -s,  s >= 0
(and lower <= u <= upper). For a given u the best slack is s = max(0, -(G u + b)), so the problem
is the box-constrained minimum of the strongly convex, piecewise quadratic

    f(u) = ||u - u_ref||^2 + slack_weight * ||max(0, -(G u + b))||^2,

which `solve_box_qp` minimises by projected Newton steps. `slack_weight` must be positive and
finite; larger values make the constraints harder (a feasible problem with one active row g
violates it by ||u - u_ref|| / (slack_weight ||g||)).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

# Against SLSQP, in float32, A = 2, C = 1..50: on 1000 random problems (row scales up to 5,
# slack weights 1..1e4) 10 steps match its objective to 4e-7 relative; on 1000 harder ones (row
# scales up to 20, slack weights up to 1e5, a third with nearly parallel rows as from LiDAR
# hits on a wall) 15 steps match it to 1.2e-6, where 12 still left one problem 6 % off.
DEFAULT_ITERATIONS = 20
# Step lengths tried along each direction: 1, 1/2, ..., 1/2^(n - 1). Short steps matter where a
# row with G u + b just above 0 and a large slack weight makes f curve far more than the
# Newton model (which leaves that row out) predicts.
_LINE_SEARCH_STEPS = 24


def project_one_halfspace(u_ref: Array, g: Array, b: Array, slack_weight: float, lower, upper
                          ) -> Array:
    """The minimiser over u in R^A of ||u - u_ref||^2 + slack_weight * s^2 s.t. g.u + b >= -s,
    s >= 0, then clipped to the box [lower, upper].

    u_ref, g: [..., A]; b: [...]; lower / upper broadcast against u_ref. Without the box this is
    exact: u_ref where g.u_ref + b >= 0, else u_ref + lam g with
    lam = -(g.u_ref + b) / (||g||^2 + 1 / slack_weight). Clipping afterwards is only an
    approximation of the boxed problem when the box is active (the clipped point may violate
    the constraint more than the boxed optimum would). Values and gradients are finite
    everywhere, g = 0 included (then u = clip(u_ref)).
    """
    violation = jnp.maximum(-(jnp.sum(g * u_ref, axis=-1) + b), 0.0)
    multiplier = violation / (jnp.sum(g**2, axis=-1) + 1.0 / slack_weight)
    return jnp.clip(u_ref + multiplier[..., None] * g, lower, upper)


def solve_box_qp(u_ref: Array, G: Array, b: Array, mask: Array, lower, upper,
                 slack_weight: float, iterations: int = DEFAULT_ITERATIONS) -> Array:
    """The minimiser u [..., A] of ||u - u_ref||^2 + slack_weight * ||s||^2 s.t. G u + b >= -s,
    s >= 0, lower <= u <= upper, ignoring the constraint rows where `mask` is False.

    u_ref [..., A], G [..., C, A], b and mask [..., C]; lower / upper broadcast against u_ref
    (lower <= upper). Meant for a few variables (A x A solves) and tens of constraints.

    Each of up to `iterations` steps is a projected Newton step on f (module docstring): the
    variables at a bound whose gradient pushes outward stay fixed, the others take the Newton
    step of the quadratic piece of f at u (the rows with G u + b < 0). Points along it and
    along the steepest-descent direction, at halving lengths and projected onto the box, are
    compared with u, and the lowest f wins: f never increases, the steepest-descent candidates
    keep it decreasing where the projected Newton arc does not, and once the violated rows and
    the bound variables are those of the optimum the full Newton step lands on it exactly.
    The steps stop early once one moves no problem's u. Not differentiable (a while loop):
    for run-time filters.
    """
    G = jnp.where(mask[..., None], G, 0.0)
    b = jnp.where(mask, b, 0.0)
    lower = jnp.broadcast_to(jnp.asarray(lower, u_ref.dtype), u_ref.shape)
    upper = jnp.broadcast_to(jnp.asarray(upper, u_ref.dtype), u_ref.shape)
    identity = jnp.eye(u_ref.shape[-1], dtype=u_ref.dtype)
    step_lengths = 0.5 ** jnp.arange(_LINE_SEARCH_STEPS, dtype=u_ref.dtype)

    def shortfall(points: Array) -> Array:
        """max(0, -(G u + b)) [..., P, C] for points u [..., P, A]."""
        return jnp.maximum(-(jnp.einsum("...ca,...pa->...pc", G, points) + b[..., None, :]),
                           0.0)

    def objective(points: Array) -> Array:
        return (jnp.sum((points - u_ref[..., None, :]) ** 2, axis=-1)
                + slack_weight * jnp.sum(shortfall(points) ** 2, axis=-1))

    def newton_step(u: Array) -> Array:
        short = shortfall(u[..., None, :])[..., 0, :]
        gradient = 2 * (u - u_ref) - 2 * slack_weight * jnp.einsum("...ca,...c->...a", G, short)
        violated = (short > 0).astype(u.dtype)
        hessian = 2 * identity + 2 * slack_weight * jnp.einsum("...ca,...c,...cd->...ad", G,
                                                               violated, G)
        held = ((u <= lower) & (gradient > 0)) | ((u >= upper) & (gradient < 0))
        free_pair = ~held[..., :, None] & ~held[..., None, :]
        newton = -jnp.linalg.solve(jnp.where(free_pair, hessian, identity),
                                   jnp.where(held, 0.0, gradient)[..., None])[..., 0]
        steepest = -gradient / jnp.trace(hessian, axis1=-2, axis2=-1)[..., None]
        directions = jnp.stack([newton, steepest], axis=-2)  # [..., 2, A]
        moves = (step_lengths[:, None, None] * directions[..., None, :, :]).reshape(
            u.shape[:-1] + (-1, u.shape[-1]))
        # The current point is a candidate too, so f never increases.
        candidates = jnp.concatenate(
            [u[..., None, :], jnp.clip(u[..., None, :] + moves, lower[..., None, :],
                                       upper[..., None, :])], axis=-2)
        best = jnp.argmin(objective(candidates), axis=-1)
        return jnp.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]

    # A step that moves no variable of any problem leaves every u at a fixed point of the
    # deterministic step, so stopping there returns what all `iterations` steps would; in the
    # closed loop most agents' rows are slack and the batch settles in a few steps.
    def unsettled(carry) -> Array:
        step, _, moved = carry
        return (step < iterations) & moved

    def advance(carry):
        step, u, _ = carry
        updated = newton_step(u)
        return step + 1, updated, jnp.any(updated != u)

    start = jnp.clip(u_ref, lower, upper)
    _, u, _ = jax.lax.while_loop(unsettled, advance, (0, start, jnp.asarray(True)))
    return u
