"""Test-time refinement: a few Adam steps on one episode's waypoints, all agents jointly.

The network plans every agent in one forward pass; it is a good first guess, not an optimum.
Refinement starts from its plan and descends the planner's own training loss (the terms of
mastl_cli.planning.losses with the checkpoint's weights) with respect to the waypoints
themselves. The terms that roll out through the safe controller (achievability) are left
out: each Adam step would cost a closed-loop rollout. Each agent keeps its best waypoints
along the way by exact robustness, and the network's where refinement did not improve it;
with obstacles, a path that comes nearer one than the obstacle clearance counts as robust
only by up to the target less the shortfall (plan_quality).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import Array

from mastl_cli.envs import EnvState
from mastl_cli.planning.losses import ROLLOUT_TERMS, LossContext, path_clearance, planner_loss

DEFAULT_REFINE_STEPS = 50  # `mastl plan` and `mastl eval` for the learned planners (issue H)
# m per step at most, about; 0.05 and 0.2 measured against it on 13 specs
# (bench/notes/2026-12-17-ce-and-refine-rate.md)
REFINE_LEARNING_RATE = 0.1


class Refinement(NamedTuple):
    waypoints: Array  # [N, T+1, 2]
    steps: Array  # the Adam steps taken (int32)


def plan_quality(robustness: Array, clearance: Array, config) -> Array:
    """[N]: what refinement maximises per agent, from its plan's exact robustness [N] and
    path clearance [N] (losses.path_clearance). A path clear by config.obstacle_clearance
    scores its robustness; a path nearer an obstacle scores at most the robustness target
    (0 without one) less its shortfall, so a plan is not kept for being robust when its
    agent cannot drive it, and refinement stops only once every path is clear too. With the
    obstacle term off (lambda_obstacle 0), the robustness alone."""
    if not config.lambda_obstacle > 0:
        return robustness
    shortfall = clearance - config.obstacle_clearance
    capped = jnp.minimum(robustness, config.robustness_target or 0.0) + shortfall
    return jnp.where(shortfall >= 0, robustness, capped)


def refine_waypoints(waypoints: Array, start: EnvState, context: LossContext, config,
                     steps: int, learning_rate: float = REFINE_LEARNING_RATE) -> Refinement:
    """The refined waypoints [N, T+1, 2] of one episode (`start` its state at t = 0) after at
    most `steps` Adam steps on planner_loss without the rollout terms; `config` holds the loss
    weights (a PlannerTrainConfig). It stops early once every agent's best waypoints are
    robust by config.robustness_target (plan_quality; 0 without a target): the STL term's
    hinge stops pushing there, and most plans of a trained planner get there in a few steps.
    Waypoints are not clipped into the workspace: where a plan spreads its agents beyond it,
    clipping piles them on its edge (bench/notes/2026-12-17-refine-default.md). steps = 0
    returns the waypoints unchanged."""
    if steps == 0:
        return Refinement(waypoints, jnp.zeros((), jnp.int32))
    optimizer = optax.adam(learning_rate)
    batch_start = jax.tree.map(lambda a: a[None], start)
    enough = config.robustness_target or 0.0

    def loss(plan):
        return planner_loss(plan[None], batch_start, context, config,
                            leave_out=ROLLOUT_TERMS).total

    def quality(plan):
        return plan_quality(context.spec.robustness(plan),
                            path_clearance(start.agents[:, :2], plan, start.obstacles), config)

    def unfinished(carry):
        done, _, _, _, best_quality = carry
        return (done < steps) & jnp.any(best_quality < enough)

    def step(carry):
        done, plan, opt_state, best, best_quality = carry
        updates, opt_state = optimizer.update(jax.grad(loss)(plan), opt_state, plan)
        plan = optax.apply_updates(plan, updates)
        score = quality(plan)
        better = score > best_quality
        best = jnp.where(better[:, None, None], plan, best)
        return done + 1, plan, opt_state, best, jnp.maximum(score, best_quality)

    initial = (jnp.zeros((), jnp.int32), waypoints, optimizer.init(waypoints), waypoints,
               quality(waypoints))
    done, _, _, best, _ = jax.lax.while_loop(unfinished, step, initial)
    return Refinement(best, done)


__all__ = ["DEFAULT_REFINE_STEPS", "REFINE_LEARNING_RATE", "Refinement", "plan_quality",
           "refine_waypoints"]
