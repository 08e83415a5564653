"""Training a learned planner on one spec: make_train returns pure, jitted pieces.

One step samples `batch_size` fresh episodes (random starts, and obstacles if asked), plans
them all in one vmapped forward pass, and takes one Adam step on the planner loss
(mastl_cli.planning.losses) through the frozen GCBF+ controller. The TrainState is a pytree,
so a checkpoint of it resumes bit-for-bit.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import Array

from mastl_cli.dsl.spec import Spec
from mastl_cli.envs import Env, WorldParams
from mastl_cli.errors import MastlError
from mastl_cli.io.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_train_state,
    save_checkpoint,
)
from mastl_cli.io.training_loop import run_resumable
from mastl_cli.planning.checkpoints import KIND, network_metadata, spec_metadata
from mastl_cli.planning.losses import (
    ACHIEVABILITY,
    ROBUSTNESS_TRACES,
    TERMS,
    LossContext,
    planner_loss,
    workspace_bounds,
)
from mastl_cli.planning.planner import PlannerConfig, init_planner, plan_waypoints
from mastl_cli.sim import FollowConfig
from mastl_cli.stl import SMOOTH_OPERATORS, compile_spec


@dataclass(frozen=True)
class PlannerTrainConfig:
    n_agents: int = 8
    # each Adam step also trains on episodes of these agent counts, with as many agents in all
    # as the main batch (batch_size * n_agents / n episodes, at least 1): the GNN then sees the
    # crowds it will plan for, not only 8-agent graphs
    also_n_agents: tuple[int, ...] = ()
    n_obstacles: int = 0
    area_size: float = 4.0
    batch_size: int = 16  # episodes per Adam step
    steps: int = 1500
    learning_rate: float = 1e-3
    final_learning_rate: float = 1e-4
    grad_clip: float = 1.0
    achievability: str = "code"
    lambda_stl: float = 0.5
    lambda_ach: float = 10.0
    lambda_sep: float = 10.0
    separation_distance: float = 0.5  # waypoints of two agents at one plan time, at least
    # lambda_sep and lambda_park ramp linearly from 0 to full between these fractions of the
    # steps (both 0: full from the start); a plan that first learns the spec is then spread
    separation_ramp: tuple[float, float] = (0.0, 0.0)
    # the last waypoint (where a finished agent parks) at least this far from every waypoint
    # of the others (0: off)
    parking_distance: float = 0.0
    lambda_park: float = 10.0
    # waypoints outside the area grown to hold the spec's regions (losses.workspace_term)
    lambda_workspace: float = 0.0
    # the path each agent drives, start through its waypoints (losses.length_term), ramped in
    # between these fractions of the steps like the separation
    lambda_length: float = 0.0
    length_ramp: tuple[float, float] = (0.0, 0.0)
    robustness_target: float | None = 0.45  # robustness counts up to this (a hinge)
    # the plan's own robustness also counts, up to this second hinge (None: off); see
    # losses.planner_loss
    plan_robustness_target: float | None = None
    # what the STL term scores: the waypoints ("plan") or also where a follower reaches them
    # ("reach", see losses.trace_robustness)
    robustness_trace: str = "plan"
    goal_radius: float = FollowConfig.goal_radius  # the follower's r_goal, for "reach"
    temperature: float = 20.0  # hardness of the smooth max/min
    operator: str = "logsumexp"
    seed: int = 0

    def __post_init__(self):
        if self.achievability not in ACHIEVABILITY:
            raise MastlError(f"unknown achievability loss '{self.achievability}'; choose one "
                             f"of {', '.join(ACHIEVABILITY)}")
        if self.robustness_trace not in ROBUSTNESS_TRACES:
            raise MastlError(f"unknown robustness trace '{self.robustness_trace}'; choose one "
                             f"of {', '.join(ROBUSTNESS_TRACES)}")
        if self.operator not in SMOOTH_OPERATORS:
            raise MastlError(f"unknown smooth operator '{self.operator}'; choose one of "
                             f"{', '.join(SMOOTH_OPERATORS)}")
        object.__setattr__(self, "separation_ramp", tuple(self.separation_ramp))  # from JSON
        object.__setattr__(self, "length_ramp", tuple(self.length_ramp))
        object.__setattr__(self, "also_n_agents", tuple(self.also_n_agents))
        if any(n < 1 for n in (self.n_agents, *self.also_n_agents)):
            raise MastlError("every agent count to train on must be >= 1")
        if self.plan_robustness_target is not None and not self.plan_robustness_target > 0:
            raise MastlError(f"the plan robustness target must be positive, got "
                             f"{self.plan_robustness_target}")
        for name in ("separation_ramp", "length_ramp"):
            start, end = getattr(self, name)
            if not 0 <= start <= end <= 1:
                raise MastlError(f"{name} must satisfy 0 <= start <= end <= 1, got {start} "
                                 f"and {end}")
        weights = {term.weight for term in TERMS.values()}
        negative = sorted(name for name in weights if getattr(self, name) < 0)
        if negative:
            raise MastlError(f"loss weights must be >= 0; {negative[0]} is "
                             f"{getattr(self, negative[0])}")


class PlannerTrainState(NamedTuple):
    weights: dict
    opt_state: optax.OptState
    key: Array
    iteration: Array  # int scalar


class PlannerTrainer(NamedTuple):
    init: Callable[[], PlannerTrainState]
    iterate: Callable[[PlannerTrainState], tuple[PlannerTrainState, dict]]  # jitted
    params: WorldParams


def training_params(env: Env, config: PlannerTrainConfig) -> WorldParams:
    return dataclasses.replace(env.params, n_obstacles=config.n_obstacles,
                               area_size=config.area_size)


def make_train(env: Env, spec: Spec, planner: PlannerConfig, config: PlannerTrainConfig,
               controller: Callable, controller_weights) -> PlannerTrainer:
    params = training_params(env, config)
    length = spec.plan.length
    compiled = compile_spec(spec)
    context = LossContext(compiled, env, params, controller, controller_weights,
                          spec.plan.interval, workspace_bounds(spec, config.area_size))
    schedule = optax.cosine_decay_schedule(config.learning_rate, config.steps,
                                           config.final_learning_rate / config.learning_rate)
    optimizer = optax.chain(optax.clip_by_global_norm(config.grad_clip),
                            optax.adamw(schedule, weight_decay=1e-4))
    optimizer = optax.apply_if_finite(optimizer, max_consecutive_errors=1_000_000)
    agent_counts = (config.n_agents, *config.also_n_agents)
    batch_sizes = [max(1, round(config.batch_size * config.n_agents / n)) for n in agent_counts]
    plan = jax.vmap(lambda weights, state: plan_waypoints(weights, state, env, params, planner,
                                                          length), in_axes=(None, 0))

    def init() -> PlannerTrainState:
        weight_key, key = jax.random.split(jax.random.PRNGKey(config.seed))
        weights = init_planner(weight_key, env, planner)
        return PlannerTrainState(weights, optimizer.init(weights), key,
                                 jnp.zeros((), jnp.int32))

    def loss_fn(weights, starts, progress):
        waypoints = plan(weights, starts)
        loss = planner_loss(waypoints, starts, context, config, progress)
        return loss.total, (loss, waypoints)

    def combined_loss(weights, batches, progress):
        """Mean of the losses over the agent counts; aux: the main (first) count's."""
        losses = [loss_fn(weights, starts, progress) for starts in batches]
        return sum(total for total, _ in losses) / len(losses), losses[0][1]

    def iterate(state: PlannerTrainState) -> tuple[PlannerTrainState, dict]:
        key, *episode_keys = jax.random.split(state.key, 1 + len(agent_counts))
        batches = [jax.vmap(lambda k, n=n: env.reset(k, params, n))(jax.random.split(ek, b))
                   for n, b, ek in zip(agent_counts, batch_sizes, episode_keys)]
        (total, (loss, waypoints)), grads = jax.value_and_grad(combined_loss, has_aux=True)(
            state.weights, batches, state.iteration / config.steps)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.weights)
        exact = compiled.robustness(waypoints)
        zero = jnp.zeros((), total.dtype)
        metrics = {"loss": total, "robustness_smooth": -loss.terms.get("stl", zero),
                   "robustness_exact": jnp.mean(exact), "satisfied": jnp.mean(exact >= 0),
                   **{name: loss.terms.get(name, zero) for name in
                      ("achievability", "separation", "parking", "workspace", "length")}}
        return PlannerTrainState(optax.apply_updates(state.weights, updates), opt_state, key,
                                 state.iteration + 1), metrics

    return PlannerTrainer(init, jax.jit(iterate), params)


def run_planner_training(env: Env, spec: Spec, planner: PlannerConfig,
                         config: PlannerTrainConfig, controller: Callable, controller_weights,
                         controller_record: dict, out_dir, *, resume: bool = False,
                         checkpoint_every: int = 100, command: str = "",
                         on_progress: Callable[[int, int, dict], None] | None = None,
                         should_stop: Callable[[], bool] = lambda: False) -> PlannerTrainState:
    """Train to config.steps with periodic atomic checkpoints (and one on should_stop()); with
    `resume`, continue bit-for-bit from out_dir, which must hold the same spec and configs."""
    trainer = make_train(env, spec, planner, config, controller, controller_weights)
    state = trainer.init()
    seconds = 0.0
    if resume:
        _, metadata = load_checkpoint(out_dir, kind=KIND, option="--resume", expect={
            "env": env.name, "spec": {"sha256": spec.sha256},
            "network": network_metadata(planner), "training": dataclasses.asdict(config)})
        state = load_train_state(out_dir, state)
        if state is None:
            raise CheckpointError(f"checkpoint {out_dir} has no training state to resume")
        seconds = float(metadata.get("training_time_s", 0.0))

    def save(state: PlannerTrainState, seconds: float) -> None:
        save_checkpoint(out_dir, state.weights, {
            "kind": KIND, "env": env.name, "spec": spec_metadata(spec),
            "network": network_metadata(planner), "training": dataclasses.asdict(config),
            "controller": controller_record, "iterations_done": int(state.iteration),
            "training_time_s": round(seconds, 1), "command": command}, train_state=state)

    return run_resumable(trainer.iterate, state, total=config.steps,
                         iteration_of=lambda s: int(s.iteration), save=save,
                         seconds_before=seconds, checkpoint_every=checkpoint_every,
                         on_progress=on_progress, should_stop=should_stop)
