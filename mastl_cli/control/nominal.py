"""The nominal controller: each env's goal-reaching u_ref, blind to other agents."""

from __future__ import annotations

from dataclasses import dataclass

from jax import Array

from mastl_cli.envs import Env, EnvState, WorldParams


@dataclass(frozen=True)
class NominalController:
    """A controller is a hashable callable (weights, state, params) -> actions [N, A].

    `state.goals` holds the waypoint each agent is heading to; `weights` is the pytree of
    learned parameters (None here), passed apart so that jitted rollouts do not recompile
    when weights change.
    """

    env: Env
    name: str = "nominal"

    def __call__(self, weights, state: EnvState, params: WorldParams) -> Array:
        return self.env.u_ref(state, params)
