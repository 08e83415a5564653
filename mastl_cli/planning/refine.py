"""Test-time refinement: a few Adam steps on one episode's waypoints, all agents jointly.

The network plans every agent in one forward pass; it is a good first guess, not an optimum.
Refinement starts from its plan and descends the planner's own training loss (the terms of
mastl_cli.planning.losses with the checkpoint's weights) with respect to the waypoints
themselves. The terms that roll out through the safe controller (achievability) are left
out: each Adam step would cost a closed-loop rollout. Each agent keeps its best waypoints
along the way by exact robustness, and the network's where refinement did not improve it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from jax import Array

from mastl_cli.envs import EnvState
from mastl_cli.planning.losses import ROLLOUT_TERMS, LossContext, planner_loss

REFINE_LEARNING_RATE = 0.05  # m per step at most, about: Adam's steps are near the rate


def refine_waypoints(waypoints: Array, start: EnvState, context: LossContext, config,
                     steps: int, learning_rate: float = REFINE_LEARNING_RATE) -> Array:
    """Refined waypoints [N, T+1, 2] of one episode (`start` its state at t = 0) after
    `steps` Adam steps on planner_loss without the rollout terms; `config` holds the loss
    weights (a PlannerTrainConfig). steps = 0 returns the waypoints unchanged."""
    if steps == 0:
        return waypoints
    optimizer = optax.adam(learning_rate)
    batch_start = jax.tree.map(lambda a: a[None], start)

    def loss(plan):
        return planner_loss(plan[None], batch_start, context, config,
                            leave_out=ROLLOUT_TERMS).total

    def exact(plan):
        return context.spec.robustness(plan)  # [N]

    def step(carry, _):
        plan, opt_state, best, best_robustness = carry
        updates, opt_state = optimizer.update(jax.grad(loss)(plan), opt_state, plan)
        plan = optax.apply_updates(plan, updates)
        robustness = exact(plan)
        better = robustness > best_robustness
        best = jnp.where(better[:, None, None], plan, best)
        return (plan, opt_state, best, jnp.maximum(robustness, best_robustness)), None

    initial = (waypoints, optimizer.init(waypoints), waypoints, exact(waypoints))
    (_, _, best, _), _ = jax.lax.scan(step, initial, None, length=steps)
    return best


__all__ = ["REFINE_LEARNING_RATE", "refine_waypoints"]
