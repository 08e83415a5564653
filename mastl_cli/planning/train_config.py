"""The planner's training settings: a checkpoint's `training` block and a recipe's."""

from __future__ import annotations

from dataclasses import dataclass

from mastl_cli.errors import MastlError
from mastl_cli.planning.losses import ACHIEVABILITY, ROBUSTNESS_TRACES, TERMS
from mastl_cli.sim import FollowConfig
from mastl_cli.stl import SMOOTH_OPERATORS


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
    # ... and also at plan times up to this many waypoints apart (losses.separation)
    separation_window: int = 0
    # ... and also at this many points along each segment of the path, start included (0:
    # the waypoints only): a plan whose agents all jump through one place between two
    # waypoints crowds there although its waypoints are apart (losses.separation)
    separation_samples: int = 0
    # lambda_sep and lambda_park ramp linearly from 0 to full between these fractions of the
    # steps (both 0: full from the start); a plan that first learns the spec is then spread
    separation_ramp: tuple[float, float] = (0.0, 0.0)
    # the last waypoint (where a finished agent parks) at least this far from every waypoint
    # of the others (0: off)
    parking_distance: float = 0.0
    lambda_park: float = 10.0
    # waypoints outside the area grown to hold the spec's regions (losses.workspace_term),
    # that bound kept this far (m) inside the edge where plans count as outside
    # (losses.workspace_bounds)
    lambda_workspace: float = 0.0
    workspace_inset: float = 0.0
    # the path each agent drives, start through its waypoints (losses.length_term), ramped in
    # between these fractions of the steps like the separation
    lambda_length: float = 0.0
    length_ramp: tuple[float, float] = (0.0, 0.0)
    # each agent's path (start through its waypoints) kept this far (m) from every obstacle
    # (losses.obstacle_term; nothing without obstacles): the learned controllers stop about
    # 0.22 m short of an obstacle ahead (control.detour)
    lambda_obstacle: float = 10.0
    obstacle_clearance: float = 0.2
    # crowding as the closed loop meets the plans (losses.crowding; 0: off): every
    # crowd_every steps, crowd_episodes episodes of crowd_agents agents are planned and
    # rolled out through the controller for crowd_horizon k T steps (simulate's
    # horizon_factor); until the next rollout, waypoints of theirs that were reached within
    # crowd_window intervals (k steps) of each other are kept crowd_distance apart
    lambda_crowd: float = 0.0
    crowd_distance: float = 0.5
    crowd_window: float = 1.0
    crowd_every: int = 10
    crowd_agents: int = 32
    crowd_episodes: int = 4
    crowd_horizon: float = 2.0
    crowd_ramp: tuple[float, float] = (0.0, 0.0)
    robustness_target: float | None = 0.45  # robustness counts up to this (a hinge)
    # the plan's own robustness also counts, up to this second hinge (None: off); see
    # losses.planner_loss
    plan_robustness_target: float | None = None
    # what the STL term scores: the waypoints ("plan") or also where a follower reaches them
    # ("reach", see losses.trace_robustness)
    robustness_trace: str = "plan"
    goal_radius: float = FollowConfig.goal_radius  # the follower's r_goal, for "reach"
    # every this many steps, plan held-out episodes (validation_episodes of n_agents, drawn
    # from their own seed stream) and keep the weights whose plans satisfy the spec most
    # often: the checkpoint's weights.npz holds those (0: off, the last weights)
    validate_every: int = 0
    validation_episodes: int = 16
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
        object.__setattr__(self, "crowd_ramp", tuple(self.crowd_ramp))
        object.__setattr__(self, "also_n_agents", tuple(self.also_n_agents))
        if self.separation_window < 0:
            raise MastlError(f"separation_window must be >= 0, got {self.separation_window}")
        if self.separation_samples < 0:
            raise MastlError(f"separation_samples must be >= 0, got {self.separation_samples}")
        if self.workspace_inset < 0:
            raise MastlError(f"workspace_inset must be >= 0 (m), got {self.workspace_inset}")
        if self.validate_every < 0 or self.validation_episodes < 1:
            raise MastlError("validate_every must be >= 0 and validation_episodes >= 1")
        if any(n < 1 for n in (self.n_agents, *self.also_n_agents)):
            raise MastlError("every agent count to train on must be >= 1")
        if self.plan_robustness_target is not None and not self.plan_robustness_target > 0:
            raise MastlError(f"the plan robustness target must be positive, got "
                             f"{self.plan_robustness_target}")
        if min(self.crowd_every, self.crowd_agents, self.crowd_episodes) < 1 or not (
                self.crowd_window >= 0 and self.crowd_horizon > 0):
            raise MastlError("crowd_every, crowd_agents and crowd_episodes must be >= 1, "
                             "crowd_window >= 0 and crowd_horizon > 0")
        for name in ("separation_ramp", "length_ramp", "crowd_ramp"):
            start, end = getattr(self, name)
            if not 0 <= start <= end <= 1:
                raise MastlError(f"{name} must satisfy 0 <= start <= end <= 1, got {start} "
                                 f"and {end}")
        weights = {term.weight for term in TERMS.values()} | {"lambda_crowd"}
        negative = sorted(name for name in weights if getattr(self, name) < 0)
        if negative:
            raise MastlError(f"loss weights must be >= 0; {negative[0]} is "
                             f"{getattr(self, negative[0])}")


__all__ = ["PlannerTrainConfig"]
