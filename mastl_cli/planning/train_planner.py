"""Training a learned planner on one spec: make_train returns pure, jitted pieces.

One step samples `batch_size` fresh episodes (random starts, and obstacles if asked), plans
them all in one vmapped forward pass, and takes one Adam step on the planner loss
(mastl_cli.planning.losses) through the frozen GCBF+ controller. With lambda_crowd, every
crowd_every steps a few crowd episodes are also followed in closed loop, and the crowding of
their plans (losses.crowding, at the steps the rollout reached each waypoint) joins the loss
until the next rollout. The TrainState is a pytree, so a checkpoint of it resumes
bit-for-bit.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import Array

from mastl_cli.dsl.spec import Spec
from mastl_cli.envs import Env, EnvState, WorldParams, attach_obstacle_grid
from mastl_cli.errors import MastlError
from mastl_cli.io.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_train_state,
    save_checkpoint,
)
from mastl_cli.io.recipe import (
    RecipeError,
    apply_setting,
    check_fields,
    load_checked_recipe,
    optional_fields,
    parse_setting,
)
from mastl_cli.io.training_loop import run_resumable
from mastl_cli.planning.checkpoints import (
    KIND,
    config_from_metadata,
    network_metadata,
    spec_metadata,
)
from mastl_cli.planning.losses import (
    LossContext,
    crowding,
    planner_loss,
    ramp_scale,
    realized_times,
    workspace_bounds,
)
from mastl_cli.planning.planner import PlannerConfig, init_planner, plan_waypoints
from mastl_cli.planning.train_config import PlannerTrainConfig
from mastl_cli.sim import follow_batch, start_following
from mastl_cli.stl import CompiledTeam, compile_spec

# `mastl train`'s recipe when none is given: the one recipe meant to plan any spec well
DEFAULT_RECIPE = Path(__file__).resolve().parents[2] / "recipes" / "planner" / "default.yaml"


def recipe_configs(env: Env, recipe_file: Path | None, given: dict[tuple[str, ...], object],
                   settings: list[str]) -> tuple[PlannerConfig, PlannerTrainConfig]:
    """The network and training configs of a new run: PlannerConfig's and
    PlannerTrainConfig's defaults, then the recipe's settings (DEFAULT_RECIPE when none is
    given; mastl_cli.io.recipe), then the command's options in `given` ((section, name...) ->
    value), then the --set KEY=VALUE `settings`, each checked against the known settings."""
    network_defaults = network_metadata(PlannerConfig())
    training_defaults = dataclasses.asdict(PlannerTrainConfig())
    path = DEFAULT_RECIPE if recipe_file is None else recipe_file
    known = {"network": network_defaults, "training": training_defaults}
    optional = {"network": optional_fields(PlannerConfig),
                "training": optional_fields(PlannerTrainConfig)}
    recipe = load_checked_recipe(path, env.name, known, optional)
    for parts, value in given.items():
        apply_setting(recipe, parts, value)
    for text in settings:
        parts, value = parse_setting(text, known)
        fields = {parts[-1]: value}
        check_fields("--set", ".".join(parts[:-1]), fields,
                     _group(known, parts[:-1]), optional[parts[0]] if len(parts) == 2
                     else frozenset())
        apply_setting(recipe, parts, value)
    network = {**network_defaults, **recipe["network"],
               "gnn": {**network_defaults["gnn"], **recipe["network"].get("gnn", {})}}
    try:
        return (config_from_metadata(network),
                PlannerTrainConfig(**{**training_defaults, **recipe["training"]}))
    except TypeError as error:  # a value of the right type that the config cannot take
        raise RecipeError(f"recipe {path}: {error}") from None


def _group(known: dict, parts: tuple[str, ...]) -> dict:
    for name in parts:
        known = known[name]
    return known


class PlannerTrainState(NamedTuple):
    weights: dict
    opt_state: optax.OptState
    key: Array
    iteration: Array  # int scalar
    # with validate_every: the weights that planned the held-out episodes best so far, the
    # share of those plans that satisfy the spec (-1 before the first validation), and when
    best_weights: dict
    best_satisfied: Array
    best_iteration: Array
    # with lambda_crowd: the crowd episodes last rolled out and when each of their waypoints
    # was reached (None when off, so the state of a run without it is unchanged)
    crowd_starts: EnvState | tuple[EnvState, Array] | None = None  # a team's: with its mix
    crowd_times: Array | None = None


class PlannerTrainer(NamedTuple):
    init: Callable[[], PlannerTrainState]
    iterate: Callable[[PlannerTrainState], tuple[PlannerTrainState, dict]]  # jitted
    params: WorldParams


def training_params(env: Env, config: PlannerTrainConfig) -> WorldParams:
    return dataclasses.replace(env.params, n_obstacles=config.n_obstacles,
                               area_size=config.area_size)


def held_out_episodes(env: Env, params: WorldParams, config: PlannerTrainConfig) -> EnvState:
    """The validation episodes [validation_episodes, ...]: a seed stream training never draws
    (its keys come from splitting PRNGKey(seed); these from folding a constant into it)."""
    key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 0x5EED)
    return jax.vmap(lambda k: env.reset(k, params, config.n_agents))(
        jax.random.split(key, config.validation_episodes))


def random_spec_ids(key: Array, spec: Spec, shape: tuple[int, ...]) -> Array | None:
    """Each agent's named spec [*shape] (indices into spec.names), uniform and independent:
    random team mixes, so a team planner learns every composition. None for one spec."""
    if not spec.is_team:
        return None
    return jax.random.randint(key, shape, 0, len(spec.names))


def make_train(env: Env, spec: Spec, planner: PlannerConfig, config: PlannerTrainConfig,
               controller: Callable, controller_weights) -> PlannerTrainer:
    """For a spec file with named specs, every episode mixes the team at random
    (random_spec_ids), the planner is told each agent's spec and each agent is scored on its
    own (planner.spec_names must be spec.names)."""
    if planner.spec_names != spec.names:
        raise MastlError(f"the planner is for the named specs {list(planner.spec_names)}, but "
                         f"{spec.filename} has {list(spec.names)}")
    params = training_params(env, config)
    length = spec.plan.length
    members = tuple(compile_spec(spec.member(name)) for name in spec.names)
    base_context = LossContext(compile_spec(spec) if not spec.is_team else None, env, params,
                               controller, controller_weights, spec.plan.interval,
                               workspace_bounds(spec, config.area_size,
                                                config.workspace_inset))

    def scorer(spec_ids: Array | None):
        """What scores a batch's agents: the spec, or each agent's own member."""
        return base_context.spec if spec_ids is None else CompiledTeam(members, spec_ids)

    def context_for(spec_ids: Array | None) -> LossContext:
        return base_context._replace(spec=scorer(spec_ids))
    schedule = optax.cosine_decay_schedule(config.learning_rate, config.steps,
                                           config.final_learning_rate / config.learning_rate)
    optimizer = optax.chain(optax.clip_by_global_norm(config.grad_clip),
                            optax.adamw(schedule, weight_decay=1e-4))
    optimizer = optax.apply_if_finite(optimizer, max_consecutive_errors=1_000_000)
    agent_counts = (config.n_agents, *config.also_n_agents)
    batch_sizes = [max(1, round(config.batch_size * config.n_agents / n)) for n in agent_counts]
    plan = jax.vmap(lambda weights, state, spec_ids: plan_waypoints(
        weights, state, env, params, planner, length, spec_ids), in_axes=(None, 0, 0))
    crowd = config.lambda_crowd > 0

    def crowd_rollout(key: Array, weights: dict) -> tuple[EnvState, Array]:
        """Fresh crowd episodes, planned by `weights` and followed in closed loop: (starts,
        realized_times of their waypoints)."""
        reset_key, team_key = jax.random.split(key)
        starts = jax.vmap(lambda k: env.reset(k, params, config.crowd_agents))(
            jax.random.split(reset_key if spec.is_team else key, config.crowd_episodes))
        spec_ids = random_spec_ids(team_key, spec, (config.crowd_episodes,
                                                    config.crowd_agents))
        waypoints = jax.lax.stop_gradient(plan(weights, starts, spec_ids))
        # steps 0..T_h as simulate runs them, T_h = crowd_horizon k T
        horizon = math.ceil(config.crowd_horizon * spec.plan.interval * length)
        following = jax.vmap(start_following)(attach_obstacle_grid(starts, params), waypoints)
        final, _ = follow_batch(following, waypoints, controller_weights, env=env,
                                params=params, controller=controller,
                                interval=spec.plan.interval, horizon=horizon,
                                goal_radius=config.goal_radius, finished_agents="yield",
                                steps=horizon + 1, record=False)
        # a team's crowd episodes keep their mix; one spec's keep the state of before teams
        crowd = starts if spec_ids is None else (starts, spec_ids)
        return crowd, realized_times(final.reach_step, spec.plan.interval)

    def crowd_key(key: Array) -> Array:
        # its own stream, so that runs without the term draw exactly what they drew before
        return jax.random.fold_in(key, 0xC20D)

    def init() -> PlannerTrainState:
        weight_key, key = jax.random.split(jax.random.PRNGKey(config.seed))
        weights = init_planner(weight_key, env, planner)
        crowd_state = (jax.eval_shape(crowd_rollout, crowd_key(key), weights) if crowd
                       else (None, None))
        crowd_state = jax.tree.map(lambda leaf: jnp.zeros(leaf.shape, leaf.dtype),
                                   crowd_state)  # rolled out at the first step
        return PlannerTrainState(weights, optimizer.init(weights), key,
                                 jnp.zeros((), jnp.int32), weights, jnp.asarray(-1.0),
                                 jnp.zeros((), jnp.int32), *crowd_state)

    held_out = held_out_episodes(env, params, config) if config.validate_every else None
    held_out_ids = None if held_out is None else random_spec_ids(
        jax.random.fold_in(jax.random.PRNGKey(config.seed), 0x7EA4), spec,
        held_out.agents.shape[:2])

    def validated(state: PlannerTrainState, weights: dict, iteration: Array):
        """(best_weights, best_satisfied, best_iteration) after `iteration`'s weights."""
        if not config.validate_every:
            return state.best_weights, state.best_satisfied, state.best_iteration
        satisfied = jax.lax.cond(
            iteration % config.validate_every == 0,
            lambda: jnp.mean(scorer(held_out_ids).robustness(
                plan(weights, held_out, held_out_ids)) > 0),
            lambda: jnp.asarray(-1.0))
        better = satisfied > state.best_satisfied  # ties keep the earlier weights
        return (jax.tree.map(lambda new, old: jnp.where(better, new, old), weights,
                             state.best_weights),
                jnp.maximum(satisfied, state.best_satisfied),
                jnp.where(better, iteration, state.best_iteration))

    def loss_fn(weights, batch, progress):
        starts, spec_ids = batch
        waypoints = plan(weights, starts, spec_ids)
        loss = planner_loss(waypoints, starts, context_for(spec_ids), config, progress)
        return loss.total, (loss, waypoints)

    def crowd_loss(weights, crowd_state, progress):
        crowd_episodes, times = crowd_state
        starts, spec_ids = crowd_episodes if spec.is_team else (crowd_episodes, None)
        value = jnp.mean(jax.vmap(lambda plan_, times_: crowding(
            plan_, times_, config.crowd_distance, config.crowd_window * spec.plan.interval))(
                plan(weights, starts, spec_ids), times))
        return config.lambda_crowd * ramp_scale(config.crowd_ramp, progress) * value, value

    def combined_loss(weights, batches, crowd_state, progress):
        """Mean of the losses over the agent counts, plus the crowding of the crowd episodes;
        aux: the main (first) count's loss and plans, and the crowding."""
        losses = [loss_fn(weights, batch, progress) for batch in batches]
        total = sum(total for total, _ in losses) / len(losses)
        crowding_value = jnp.zeros((), total.dtype)
        if crowd:
            weighted, crowding_value = crowd_loss(weights, crowd_state, progress)
            total = total + weighted
        return total, (*losses[0][1], crowding_value)

    def iterate(state: PlannerTrainState) -> tuple[PlannerTrainState, dict]:
        key, *episode_keys = jax.random.split(state.key, 1 + len(agent_counts))
        batches = [(jax.vmap(lambda k, n=n: env.reset(k, params, n))(jax.random.split(ek, b)),
                    random_spec_ids(jax.random.fold_in(ek, 0x7EA4), spec, (b, n)))
                   for n, b, ek in zip(agent_counts, batch_sizes, episode_keys)]
        crowd_state = (state.crowd_starts, state.crowd_times)
        if crowd:
            # no rollout while the term's ramp holds its weight at 0 until the next one
            upcoming = ramp_scale(config.crowd_ramp,
                                  (state.iteration + config.crowd_every) / config.steps)
            crowd_state = jax.lax.cond(
                (state.iteration % config.crowd_every == 0) & (upcoming > 0),
                lambda: crowd_rollout(crowd_key(state.key), state.weights),
                lambda: crowd_state)
        (total, (loss, waypoints, crowding_value)), grads = jax.value_and_grad(
            combined_loss, has_aux=True)(state.weights, batches, crowd_state,
                                         state.iteration / config.steps)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.weights)
        exact = scorer(batches[0][1]).robustness(waypoints)
        zero = jnp.zeros((), total.dtype)
        metrics = {"loss": total, "robustness_smooth": -loss.terms.get("stl", zero),
                   "robustness_exact": jnp.mean(exact), "satisfied": jnp.mean(exact >= 0),
                   **{name: loss.terms.get(name, zero) for name in
                      ("achievability", "separation", "parking", "workspace", "length")},
                   "crowding": crowding_value}
        weights = optax.apply_updates(state.weights, updates)
        best = validated(state, weights, state.iteration + 1)
        metrics["held_out_satisfied"] = best[1]
        return PlannerTrainState(weights, opt_state, key, state.iteration + 1, *best,
                                 *crowd_state), metrics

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
        validated = config.validate_every and float(state.best_satisfied) >= 0
        extra = ({"validation": {"best_iteration": int(state.best_iteration),
                                 "held_out_satisfied": float(state.best_satisfied)}}
                 if validated else {})
        save_checkpoint(out_dir, state.best_weights if validated else state.weights, {
            "kind": KIND, "env": env.name, "spec": spec_metadata(spec),
            "network": network_metadata(planner), "training": dataclasses.asdict(config),
            "controller": controller_record, "iterations_done": int(state.iteration),
            "training_time_s": round(seconds, 1), "command": command, **extra},
            train_state=state)

    return run_resumable(trainer.iterate, state, total=config.steps,
                         iteration_of=lambda s: int(s.iteration), save=save,
                         seconds_before=seconds, checkpoint_every=checkpoint_every,
                         on_progress=on_progress, should_stop=should_stop)
