"""The environments by name: each bundles its default params with its pure functions."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from jax import Array

from mastl_cli.envs import double_integrator, dubins_car, single_integrator
from mastl_cli.envs.graph import Graph, build_graph
from mastl_cli.envs.obstacles import Obstacles
from mastl_cli.envs.world import EnvConfigError, EnvState, WorldParams, sample_env_state


@dataclass(frozen=True)
class Env:
    """An environment. Methods are pure and jit/vmap-able; `params` may differ from the defaults
    (e.g. `dataclasses.replace(env.params, n_obstacles=8)`) and is static under jit."""

    name: str
    params: WorldParams
    state_names: tuple[str, ...]  # columns of an agent's state; x and y first
    action_dim: int
    dynamics: Callable[[Array, Array, WorldParams], Array]  # agents [N, D], actions [N, A]
    clip_action: Callable[[Array, WorldParams], Array]
    action_limit: Callable[[WorldParams], float]  # components of an action lie in [-l, l]
    reference_controller: Callable[[Array, Array, WorldParams], Array]  # agents, goals [N, 2]
    edge_embedding: Callable[[Array], Array]  # agents [N, D] -> [N, E]

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    def reset(self, key: Array, params: WorldParams, n_agents: int,
              obstacles: Obstacles | None = None, goals: str = "random") -> EnvState:
        """`n_agents` and `goals` (world.GOAL_MODES) are static; obstacles are sampled from
        `params` unless given."""
        return sample_env_state(key, params, n_agents, self.state_dim, obstacles, goals)

    def step(self, state: EnvState, action: Array, params: WorldParams) -> EnvState:
        """Advance all agents by dt; actions are clipped to the env's limits first."""
        return state._replace(agents=self.dynamics(state.agents, action, params))

    def u_ref(self, state: EnvState, params: WorldParams) -> Array:
        """Nominal goal-reaching actions [N, A], within the action limits."""
        return self.reference_controller(state.agents, state.goals, params)

    def graph(self, state: EnvState, params: WorldParams,
              frozen_neighbours: bool = False) -> Graph:
        return build_graph(state, params, self.edge_embedding, frozen_neighbours)


def _env(name: str, module, params: WorldParams) -> Env:
    return Env(name=name, params=params, state_names=module.STATE_NAMES,
               action_dim=module.ACTION_DIM, dynamics=module.dynamics,
               clip_action=module.clip_action, action_limit=module.action_limit,
               reference_controller=module.reference_control,
               edge_embedding=module.edge_embedding)


ENVS: dict[str, Env] = {
    "si": _env("si", single_integrator, single_integrator.SingleIntegratorParams()),
    "di": _env("di", double_integrator, double_integrator.DoubleIntegratorParams()),
    "dubins": _env("dubins", dubins_car, dubins_car.DubinsCarParams()),
}


def get_env(name: str) -> Env:
    try:
        return ENVS[name]
    except KeyError:
        raise EnvConfigError(
            f"unknown env '{name}'; choose one of {', '.join(ENVS)}") from None
