"""Test-time refinement: a few Adam steps on one episode's waypoints, all agents jointly.

The network plans every agent in one forward pass; it is a good first guess, not an optimum.
Refinement starts from its plan and descends the planner's own training loss (the terms of
mastl_cli.planning.losses with the checkpoint's weights) with respect to the waypoints
themselves. The terms that roll out through the safe controller (achievability) are left
out: each Adam step would cost a closed-loop rollout. Each agent keeps its best waypoints
along the way by exact robustness up to the robustness target, beyond it the shortest path
that stays that robust, and the network's plan where refinement did not improve its exact
robustness (bench/notes/2026-12-24-refine-length.md). With obstacles, a path that comes
nearer one than the obstacle clearance, and any plan with a waypoint outside the workspace,
counts as robust only by up to the target less the shortfall (plan_quality). The separation
term compares the paths between the waypoints too (REFINE_SEPARATION_SAMPLES). Waypoints left
past the workspace's edge at the end are clipped onto it where that costs nothing
(nearest_other).

Descent cannot reorder an agent's visits: from a first guess that visits the regions in an
order the spec rejects it stops on a saddle (bench/notes/2026-12-18-until-saddle.md). So an
agent still unsatisfied after the first descent restarts from a copy of the satisfied plan of
the agent that starts nearest it (any satisfying plan satisfies every agent of the same spec:
the exact robustness reads the waypoints only), moved a little towards its own start so that
the separation term can pull the copies apart, and the team descends once more.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import Array

from mastl_cli.envs import EnvState
from mastl_cli.planning.losses import (
    ROLLOUT_TERMS,
    LossContext,
    inside_limits,
    path_clearance,
    path_lengths,
    plan_overshoot,
    planner_loss,
)
from mastl_cli.stl.robustness import CompiledTeam

DEFAULT_REFINE_STEPS = 50  # `mastl plan` and `mastl eval` for the learned planners (issue H)
# m per step at most, about; 0.05 and 0.2 measured against it on 13 specs
# (bench/notes/2026-12-17-ce-and-refine-rate.md)
REFINE_LEARNING_RATE = 0.1
# Refinement runs all its steps and straightens the paths, and without the rollout terms
# nothing but the separation tells it that straight paths between the same regions converge:
# so it compares the paths at this many points per segment (losses.separation_term), not
# the waypoints alone, whatever the checkpoint trained with. On the 30-seed DubinsCar table
# that is +2.2 points of success, +6-7 at N = 32 on seq and signal, at the same path lengths
# (bench/notes/2026-12-24-refine-path-separation.md).
REFINE_SEPARATION_SAMPLES = 2


class Refinement(NamedTuple):
    waypoints: Array  # [N, T+1, 2]
    steps: Array  # the Adam steps taken (int32)


def plan_quality(robustness: Array, clearance: Array, overshoot: Array, config) -> Array:
    """[N]: what refinement maximises per agent, from its plan's exact robustness [N], path
    clearance [N] (losses.path_clearance) and overshoot [N] (losses.plan_overshoot). A path
    clear by config.obstacle_clearance whose waypoints stay inside scores its robustness; one
    nearer an obstacle, or with a waypoint outside, scores at most the robustness target (0
    without one) less the shortfall and the overshoot, so a plan is not kept for being robust
    when its agent cannot drive it or it leaves the workspace, nor shortened past the point
    where it would. Each part counts only with its term on
    (lambda_obstacle, lambda_workspace), the term that refinement moves it by."""
    deficit = jnp.zeros_like(robustness)
    if config.lambda_obstacle > 0:
        deficit = deficit + jax.nn.relu(config.obstacle_clearance - clearance)
    if config.lambda_workspace > 0:
        deficit = deficit + overshoot
    capped = jnp.minimum(robustness, config.robustness_target or 0.0) - deficit
    return jnp.where(deficit > 0, capped, robustness)


def refinement_config(config):
    """The loss weights refinement descends: the checkpoint's (a PlannerTrainConfig), with
    the separation compared at REFINE_SEPARATION_SAMPLES points per path segment at least."""
    return dataclasses.replace(config, separation_samples=max(config.separation_samples,
                                                              REFINE_SEPARATION_SAMPLES))


def refine_waypoints(waypoints: Array, start: EnvState, context: LossContext, config,
                     steps: int, learning_rate: float = REFINE_LEARNING_RATE) -> Refinement:
    """The refined waypoints [N, T+1, 2] of one episode (`start` its state at t = 0) after at
    most `steps` Adam steps on planner_loss without the rollout terms, then, if some agent's
    plan still fails the spec while another's satisfies it, at most `steps` more from the
    restart described above (restart_plan); `config` holds the loss weights (a
    PlannerTrainConfig). Per agent, each step's plan replaces the best so far if it is more
    robust (plan_quality) while the best is short of config.robustness_target (0 without
    one), and, once the best is that robust, if it stays robust by the target, is more robust
    than the network's plan and is shorter (path_lengths): the STL term's hinge stops pushing
    at the target, and the rest of the descent is the length and separation terms
    straightening the path. So the first descent runs all its steps, and the plan returned is
    the network's wherever no step was more robust than it. The restart stops once every
    agent's plan satisfies the spec (quality > 0): it is there for the plans that fail, and
    the others have had their descent. Waypoints are not
    clipped into the workspace: where a plan spreads its agents beyond it, clipping piles
    them on its edge (bench/notes/2026-12-17-refine-default.md). steps = 0 returns the
    waypoints unchanged."""
    if steps == 0:
        return Refinement(waypoints, jnp.zeros((), jnp.int32))
    optimizer = optax.adam(learning_rate)
    batch_start = jax.tree.map(lambda a: a[None], start)
    enough = config.robustness_target or 0.0
    loss_config = refinement_config(config)

    def loss(plan):
        return planner_loss(plan[None], batch_start, context, loss_config,
                            leave_out=ROLLOUT_TERMS).total

    def quality(plan):
        return plan_quality(context.spec.robustness(plan),
                            path_clearance(start.agents[:, :2], plan, start.obstacles),
                            plan_overshoot(plan, context), config)

    def length(plan):
        return path_lengths(start.agents[:, :2], plan)

    def descend(plan, best, best_quality, limit, satisfied_is_enough):
        def unfinished(carry):
            done, _, _, _, best_quality = carry
            short = jnp.where(satisfied_is_enough, best_quality <= 0, best_quality < enough)
            return (done < limit) & (jnp.any(short) | ~satisfied_is_enough)

        def step(carry):
            done, plan, opt_state, best, best_quality = carry
            updates, opt_state = optimizer.update(jax.grad(loss)(plan), opt_state, plan)
            plan = optax.apply_updates(plan, updates)
            score = quality(plan)
            better = jnp.where(best_quality < enough, score > best_quality,
                               (score >= enough) & (score > network_quality)
                               & (length(plan) < length(best)))
            best = jnp.where(better[:, None, None], plan, best)
            return done + 1, plan, opt_state, best, jnp.where(better, score, best_quality)

        done, _, _, best, best_quality = jax.lax.while_loop(
            unfinished, step, (jnp.zeros((), jnp.int32), plan, optimizer.init(plan), best,
                               best_quality))
        return done, best, best_quality

    groups = agent_groups(context.spec, len(waypoints))
    network_quality = quality(waypoints)

    def phase(index, carry):  # 0: from the network's plan; 1: the restart
        done, best, best_quality = carry
        restarted, can_restart = restart_plan(best, best_quality, start.agents[:, :2], groups)
        first = index == 0
        more, best, best_quality = descend(
            jnp.where(first, waypoints, restarted), best, best_quality,
            jnp.where(first | can_restart, steps, 0), ~first)
        return done + more, best, best_quality

    # a loop, not two calls, so that the descent is traced and compiled once
    done, best, best_quality = jax.lax.fori_loop(0, 2, phase, (jnp.zeros((), jnp.int32),
                                                               waypoints, network_quality))
    if config.lambda_workspace > 0:
        # the workspace term is soft, and a kept plan may still reach a few cm past the edge
        # (bench/notes/2026-12-24-workspace-clip.md): pulled onto it where that costs the agent
        # no quality and brings it no nearer the others than the separation distance
        low, high = inside_limits(context, best.dtype)
        inside = jnp.clip(best, low, high)
        spread = jnp.minimum(nearest_other(best), config.separation_distance)
        keep = (quality(inside) >= best_quality) & (nearest_other(inside) >= spread)
        best = jnp.where(keep[:, None, None], inside, best)
    return Refinement(best, done)


def nearest_other(plan: Array) -> Array:
    """[N]: how near (m) each agent's waypoints [N, T+1, 2] come to another's at the same
    plan time (inf for one agent)."""
    gaps = jnp.sqrt(jnp.sum((plan[:, None] - plan[None, :]) ** 2, axis=-1))  # [N, N, T+1]
    others = ~jnp.eye(plan.shape[0], dtype=bool)[:, :, None]
    return jnp.min(jnp.where(others, gaps, jnp.inf), axis=(1, 2))


RESTART_SHIFT = 0.1  # m: a copy's move towards its agent's start


def agent_groups(spec, n_agents: int) -> Array:
    """[N] int: which spec each agent plans for (all 0 for a file's one spec)."""
    if not isinstance(spec, CompiledTeam):
        return jnp.zeros((n_agents,), jnp.int32)
    return jnp.broadcast_to(jnp.asarray(spec.assignment, jnp.int32), (n_agents,))


def restart_plan(best: Array, best_quality: Array, start_positions: Array,
                 groups: Array) -> tuple[Array, Array]:
    """(plans [N, T+1, 2], whether any agent restarts): each agent whose best plan fails
    (quality <= 0) takes the best plan of the satisfied agent (quality > 0) of its own group
    whose start is nearest its own, moved RESTART_SHIFT towards its start; the others keep
    theirs. An agent with no satisfied agent in its group keeps its own."""
    satisfied = best_quality > 0
    same_group = groups[:, None] == groups[None, :]
    gaps = jnp.linalg.norm(start_positions[:, None] - start_positions[None, :], axis=-1)
    donor_gaps = jnp.where(same_group & satisfied[None, :], gaps, jnp.inf)
    donor = jnp.argmin(donor_gaps, axis=1)
    restarts = ~satisfied & jnp.isfinite(donor_gaps[jnp.arange(len(best)), donor])
    towards = start_positions - start_positions[donor]
    shift = RESTART_SHIFT * towards / jnp.maximum(
        jnp.linalg.norm(towards, axis=-1, keepdims=True), 1e-6)
    copies = best[donor] + shift[:, None, :]
    return jnp.where(restarts[:, None, None], copies, best), jnp.any(restarts)


__all__ = ["DEFAULT_REFINE_STEPS", "REFINE_LEARNING_RATE", "REFINE_SEPARATION_SAMPLES",
           "RESTART_SHIFT", "Refinement",
           "agent_groups", "plan_quality", "refine_waypoints", "refinement_config",
           "restart_plan"]
