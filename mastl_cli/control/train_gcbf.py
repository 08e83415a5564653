"""Training GCBF+ on the CPU: make_train returns pure, jitted pieces (as in purejaxrl).

One iteration: roll the current policy out in `n_envs` episodes for `rollout_steps` steps
(a lax.scan), label every visited state (unsafe now; safe if nothing unsafe follows within the
label horizon), then take `updates_per_iteration` Adam steps on minibatches of those states,
and move the target CBF a little toward the CBF. Episodes restart with fresh random starts,
goals and obstacles every `episode_steps` steps; in `crowded_envs` of them the goals lie in the
four goal regions (envs.world.GOAL_REGION_CENTRES), so that agents meet in crowds and those
at their goals must give way, as in a spec's regions. Once the policy is safe, a rollout holds
few unsafe states and the CBF's negative side would be fitted on nothing: with
`unsafe_replay` > 0, states that held an unsafe agent are kept in a ring buffer and
`unsafe_batch` of them join every minibatch, as GCBF+'s code keeps its unsafe buffer. The whole
TrainState is a pytree, so a checkpoint of it resumes bit-for-bit.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import Array

from mastl_cli.control.checkpoints import KIND, config_from_metadata, network_metadata
from mastl_cli.control.gcbf import (
    GcbfConfig,
    default_config,
    gcbf_actions,
    gcbf_loss,
    init_weights,
    safe_labels,
    unsafe_agents,
)
from mastl_cli.envs import Env, EnvState, WorldParams
from mastl_cli.errors import MastlError
from mastl_cli.io.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_train_state,
    save_checkpoint,
)
from mastl_cli.io.recipe import load_checked_recipe
from mastl_cli.io.training_loop import run_resumable


@dataclass(frozen=True)
class TrainConfig:
    n_agents: int = 8
    n_obstacles: int = 8
    area_size: float = 4.0
    n_envs: int = 16
    crowded_envs: int = 0  # episodes of the n_envs whose goals lie in the goal regions
    rollout_steps: int = 32
    episode_steps: int = 256
    updates_per_iteration: int = 2
    batch_size: int = 64  # states per minibatch (each has n_agents agents)
    learning_rate: float = 1e-3
    final_learning_rate: float = 1e-4
    iterations: int = 2000
    grad_clip: float = 2.0
    target_rate: float = 0.05  # polyak step of the target CBF per iteration
    exploration_noise: float = 0.1  # std of action noise while collecting, in action limits
    unsafe_replay: int = 0  # states with an unsafe agent kept from past rollouts (0: none)
    unsafe_batch: int = 16  # of them in every minibatch, beside batch_size fresh states
    seed: int = 0

    def __post_init__(self):
        if not 0 <= self.crowded_envs <= self.n_envs:
            raise MastlError(f"crowded_envs must be between 0 and n_envs ({self.n_envs}), "
                             f"got {self.crowded_envs}")
        if self.unsafe_replay < 0 or (self.unsafe_replay and self.unsafe_batch < 1):
            raise MastlError("unsafe_replay must be >= 0, and unsafe_batch >= 1 where it is on")


class UnsafeReplay(NamedTuple):
    """A ring buffer of labelled states [capacity, ...]; `filled` marks the written slots."""

    states: EnvState
    safe: Array  # [capacity, N] bool
    unsafe: Array  # [capacity, N] bool
    filled: Array  # [capacity] bool
    cursor: Array  # int scalar: the next slot to write


def empty_replay(example: EnvState, n_agents: int, capacity: int) -> UnsafeReplay:
    """Slots hold copies of a real state (never zeros, which would put agents on top of each
    other), unlabelled, so that a draw before anything is written is harmless."""
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (capacity,) + x.shape), example)
    no = jnp.zeros((capacity, n_agents), bool)
    return UnsafeReplay(states, no, no, jnp.zeros(capacity, bool), jnp.zeros((), jnp.int32))


def push_unsafe(replay: UnsafeReplay, states: EnvState, safe: Array, unsafe: Array,
                key: Array, most: int) -> UnsafeReplay:
    """Write up to `most` of `states` [P, ...] that hold an unsafe agent (a random choice
    among them) at the cursor, overwriting the oldest slots."""
    capacity = replay.filled.shape[0]
    holds_unsafe = jnp.any(unsafe, axis=-1)
    # unsafe states score in [1, 1.5), the others in [0, 0.5): top_k takes unsafe ones first
    scores = holds_unsafe + 0.5 * jax.random.uniform(key, holds_unsafe.shape)
    _, picked = jax.lax.top_k(scores, min(most, capacity, holds_unsafe.shape[0]))
    write = holds_unsafe[picked]
    slots = (replay.cursor + jnp.arange(picked.shape[0])) % capacity

    def put(buffer, new):
        keep = write.reshape(write.shape + (1,) * (new.ndim - 1))
        return buffer.at[slots].set(jnp.where(keep, new[picked], buffer[slots]))

    return UnsafeReplay(jax.tree.map(put, replay.states, states), put(replay.safe, safe),
                        put(replay.unsafe, unsafe), put(replay.filled, holds_unsafe),
                        (replay.cursor + jnp.sum(write)) % capacity)


def draw_replay(replay: UnsafeReplay, key: Array, count: int
                ) -> tuple[EnvState, Array, Array]:
    """`count` states drawn with replacement from the filled slots (from all, unlabelled
    copies, while none is filled)."""
    weights = replay.filled + 1e-9
    picked = jax.random.choice(key, weights.shape[0], (count,), p=weights / jnp.sum(weights))
    return (jax.tree.map(lambda x: x[picked], replay.states), replay.safe[picked],
            replay.unsafe[picked])


class TrainState(NamedTuple):
    weights: dict
    target_cbf: dict
    opt_state: optax.OptState
    episodes: EnvState  # [n_envs, ...]
    episode_step: Array  # int scalar: steps since the episodes started
    key: Array
    iteration: Array  # int scalar
    replay: UnsafeReplay | None  # None with unsafe_replay 0


class Trainer(NamedTuple):
    init: Callable[[], TrainState]
    iterate: Callable[[TrainState], tuple[TrainState, dict]]  # jitted
    params: WorldParams


def world_params(env: Env, config: TrainConfig) -> WorldParams:
    return dataclasses.replace(env.params, n_obstacles=config.n_obstacles,
                               area_size=config.area_size)


# memoised: a resumed or repeated run in the same process (a notebook, the tests) reuses the
# compiled iteration instead of tracing and compiling it again
@functools.lru_cache(maxsize=8)
def make_train(env: Env, gcbf: GcbfConfig, config: TrainConfig) -> Trainer:
    params = world_params(env, config)
    steps = config.iterations * config.updates_per_iteration
    schedule = optax.cosine_decay_schedule(config.learning_rate, steps,
                                           config.final_learning_rate / config.learning_rate)
    optimizer = optax.chain(optax.clip_by_global_norm(config.grad_clip),
                            optax.adamw(schedule, weight_decay=1e-4))
    # a non-finite gradient skips the update instead of poisoning the weights
    optimizer = optax.apply_if_finite(optimizer, max_consecutive_errors=1_000_000)
    spread = config.n_envs - config.crowded_envs

    def reset(keys: Array) -> EnvState:
        episodes = [jax.vmap(lambda key, goals=goals: env.reset(key, params, config.n_agents,
                                                                goals=goals))(part)
                    for goals, part in (("random", keys[:spread]), ("regions", keys[spread:]))
                    if part.shape[0]]
        return jax.tree.map(lambda *parts: jnp.concatenate(parts), *episodes)

    limit = env.action_limit(params)

    def init() -> TrainState:
        key = jax.random.PRNGKey(config.seed)
        weight_key, episode_key, key = jax.random.split(key, 3)
        weights = init_weights(weight_key, env, gcbf)
        episodes = reset(jax.random.split(episode_key, config.n_envs))
        replay = None
        if config.unsafe_replay:
            replay = empty_replay(jax.tree.map(lambda x: x[0], episodes), config.n_agents,
                                  config.unsafe_replay)
        return TrainState(weights, weights["cbf"], optimizer.init(weights), episodes,
                          jnp.zeros((), jnp.int32), key, jnp.zeros((), jnp.int32), replay)

    def rollout(weights, episodes: EnvState, key: Array):
        def one_step(carry, step_key):
            def one_env(state, noise_key):
                graph = env.graph(state, params)
                unsafe = unsafe_agents(state, graph, env, params, gcbf)
                actions = gcbf_actions(weights, state, graph, env, params)
                noise = config.exploration_noise * limit * jax.random.normal(
                    noise_key, actions.shape)
                moved = env.step(state, env.clip_action(actions + noise, params), params)
                return moved, (state, unsafe)

            moved, visited = jax.vmap(one_env)(carry, jax.random.split(step_key,
                                                                        config.n_envs))
            return moved, visited

        return jax.lax.scan(one_step, episodes, jax.random.split(key, config.rollout_steps))

    def loss_fn(weights, target_cbf, states, safe, unsafe):
        return gcbf_loss(weights, target_cbf, states, safe, unsafe, env, params, gcbf)

    def iterate(state: TrainState) -> tuple[TrainState, dict]:
        key, rollout_key, batch_key, reset_key = jax.random.split(state.key, 4)
        episodes, (visited, unsafe) = rollout(state.weights, state.episodes, rollout_key)
        safe = safe_labels(unsafe, gcbf.label_horizon)
        # explicit sizes: -1 cannot be inferred for the empty obstacle arrays of --obstacles 0
        flat = lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:])
        pool = jax.tree.map(flat, visited)
        pool_safe, pool_unsafe = flat(safe), flat(unsafe)
        n_pool = pool_safe.shape[0]
        replay = state.replay
        if replay is not None:
            # fold_in, not another split: runs without the replay keep their random stream
            replay = push_unsafe(replay, pool, pool_safe, pool_unsafe,
                                 jax.random.fold_in(reset_key, 1),
                                 config.unsafe_batch * config.updates_per_iteration)

        def update(carry, update_key):
            weights, opt_state = carry
            pick = jax.random.choice(update_key, n_pool, (config.batch_size,), replace=False)
            batch = (jax.tree.map(lambda x: x[pick], pool), pool_safe[pick], pool_unsafe[pick])
            if replay is not None:
                kept = draw_replay(replay, jax.random.fold_in(update_key, 1),
                                   config.unsafe_batch)
                batch = jax.tree.map(lambda *parts: jnp.concatenate(parts), batch, kept)
            (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(
                weights, state.target_cbf, *batch)
            updates, opt_state = optimizer.update(grads, opt_state, weights)
            return (optax.apply_updates(weights, updates), opt_state), {**metrics, "loss": loss}

        (weights, opt_state), metrics = jax.lax.scan(
            update, (state.weights, state.opt_state),
            jax.random.split(batch_key, config.updates_per_iteration))
        target = optax.incremental_update(weights["cbf"], state.target_cbf, config.target_rate)
        episode_step = state.episode_step + config.rollout_steps
        restart = episode_step >= config.episode_steps
        fresh = reset(jax.random.split(reset_key, config.n_envs))
        episodes = jax.tree.map(lambda new, old: jnp.where(restart, new, old), fresh, episodes)
        metrics = jax.tree.map(jnp.mean, metrics)
        metrics["safety_rate"] = 1.0 - jnp.mean(jnp.any(unsafe, axis=0))
        if replay is not None:
            metrics["replay_filled"] = jnp.mean(replay.filled)
        new_state = TrainState(weights, target, opt_state, episodes,
                               jnp.where(restart, 0, episode_step), key, state.iteration + 1,
                               replay)
        return new_state, metrics

    return Trainer(init, jax.jit(iterate), params)


def recipe_configs(env: Env, recipe_file: Path | None, width: int | None,
                   training: dict) -> tuple[GcbfConfig, TrainConfig]:
    """The network and training configs of a new run: the env's defaults, then the recipe's
    settings (mastl_cli.io.recipe), then `width` (of every network) and `training` (the
    command's options) where given."""
    network = network_metadata(default_config(env.name))
    recipe = {"network": {}, "training": {}}
    if recipe_file is not None:
        recipe = load_checked_recipe(recipe_file, env.name, {
            "network": network, "training": dataclasses.asdict(TrainConfig())})
    network.update({k: v for k, v in recipe["network"].items() if k != "gnn"})
    network["gnn"] = {**network["gnn"], **recipe["network"].get("gnn", {})}
    if width is not None:
        network["head_width"] = network["gnn"]["width"] = width
    return (config_from_metadata(network),
            TrainConfig(**{**recipe["training"], **training}))


def hardware_description() -> str:
    """What trained a checkpoint, for its metadata: the training time depends on it."""
    device = jax.devices()[0]
    return (f"{os.cpu_count()} CPU cores ({platform.machine()}), jax {jax.__version__} on "
            f"{device.platform}" + ("" if device.platform == "cpu" else f" ({device.device_kind})"))


def _metadata(env: Env, gcbf: GcbfConfig, config: TrainConfig, seconds: float,
              iteration: int, command: str) -> dict:
    return {"kind": KIND, "env": env.name, "network": network_metadata(gcbf),
            "training": dataclasses.asdict(config), "iterations_done": iteration,
            "training_time_s": round(seconds, 1), "command": command,
            "hardware": hardware_description()}


def run_training(env: Env, gcbf: GcbfConfig, config: TrainConfig, out_dir, *,
                 resume: bool = False, checkpoint_every: int = 100, command: str = "",
                 on_progress: Callable[[int, int, dict], None] | None = None,
                 should_stop: Callable[[], bool] = lambda: False) -> TrainState:
    """Train to config.iterations, saving a checkpoint every `checkpoint_every` iterations, at
    the end, and when `should_stop()` turns true (Ctrl-C, SIGTERM). With `resume`, continue
    bit-for-bit from the checkpoint in out_dir, which must have been made with the same
    configs."""
    trainer = make_train(env, gcbf, config)
    state = trainer.init()
    seconds = 0.0
    if resume:
        _, metadata = load_checkpoint(out_dir, kind=KIND, option="--resume", expect={
            "env": env.name, "network": network_metadata(gcbf),
            "training": dataclasses.asdict(config)})
        state = load_train_state(out_dir, state)
        if state is None:
            raise CheckpointError(f"checkpoint {out_dir} has no training state to resume")
        seconds = float(metadata.get("training_time_s", 0.0))

    def save(state: TrainState, seconds: float) -> None:
        save_checkpoint(out_dir, state.weights,
                        _metadata(env, gcbf, config, seconds, int(state.iteration), command),
                        train_state=state)

    return run_resumable(trainer.iterate, state, total=config.iterations,
                         iteration_of=lambda s: int(s.iteration), save=save,
                         seconds_before=seconds, checkpoint_every=checkpoint_every,
                         on_progress=on_progress, should_stop=should_stop)
