"""`mastl eval-controller`: the GCBF+ paper's goal-reaching test of a controller."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from mastl_cli.cli.options import controller_option, detour_agents_option, detour_option
from mastl_cli.cli.progress import progress_bar
from mastl_cli.cli.render import print_json, stdout_console
from mastl_cli.errors import MastlError


def eval_controller_command(
    env_name: str = typer.Option(..., "--env", metavar="ENV", help="si, di or dubins."),
    n_agents: int = typer.Option(8, "--n", metavar="N", help="Agents per episode."),
    obstacles: Optional[int] = typer.Option(
        None, "--obstacles", metavar="M",
        help="Obstacles per episode (default 8, scaled with the area beyond N = 8)."),
    area: Optional[float] = typer.Option(
        None, "--area", metavar="L",
        help="Side of the area (default 4, scaled as 4 sqrt(N/8) beyond N = 8 to keep the "
             "density)."),
    seeds: int = typer.Option(20, "--seeds", metavar="S", help="Episodes (seeds 0..S-1)."),
    goals: str = typer.Option(
        "random", "--goals", metavar="MODE",
        help="random (uniform over the area, GCBF+'s test) or regions (each goal uniform in "
             "one of the paper's four 1 m boxes centred at (0, 0), (2, 2), (2, 0) and (0, 2), "
             "the box drawn uniformly: a crowd test). Goals stay 4 radii apart either way."),
    max_steps: Optional[int] = typer.Option(
        None, "--max-steps", metavar="STEPS",
        help="Steps per episode (default: 1024, or twice the steps needed to cross the "
             "diagonal of the box holding every start and goal at the env's speed limit, "
             "whichever is more)."),
    controller: Optional[str] = controller_option("goals"),
    checkpoint: Optional[Path] = typer.Option(None, "--controller-checkpoint", metavar="DIR",
                                              help="A GCBF+ checkpoint directory."),
    detour: Optional[bool] = detour_option(),
    detour_agents: Optional[bool] = detour_agents_option(),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
):
    """Random starts and goals, a fixed number of steps: print safety_rate (never closer than
    2r to an agent or r to an obstacle), finish_rate (within 2r of the goal at the end),
    success_rate (both) and finish_ever_rate (within 2r of the goal at some step, as the GCBF+
    code counts it), over (episode, agent) pairs; deadlock_rate (of the agent-steps away from
    the goal, the share moving slower than 1 % of the speed limit) and min_distance_p5 (5th
    percentile of each agent's closest approach to another agent, in metres; null if most
    never come within the sensing radius). Agents at their goal stay under the controller.
    """
    from mastl_cli.control import resolve_controller
    from mastl_cli.control.detour import Detouring
    from mastl_cli.envs import GOAL_MODES, get_env
    from mastl_cli.sim.goal_reaching import (
        GoalReachingConfig,
        default_max_steps,
        goal_reaching,
    )

    env = get_env(env_name)
    if goals not in GOAL_MODES:
        raise MastlError(f"--goals must be one of {', '.join(GOAL_MODES)}, got {goals!r}")
    if n_agents < 1 or seeds < 1 or (max_steps is not None and max_steps < 1):
        raise MastlError("--n, --seeds and --max-steps must be at least 1")
    scale = math.sqrt(max(n_agents, 8) / 8)
    area = 4.0 * scale if area is None else area
    obstacles = round(8 * scale**2) if obstacles is None else obstacles
    params = dataclasses.replace(env.params, area_size=area, n_obstacles=obstacles)
    max_steps = default_max_steps(params, goals) if max_steps is None else max_steps
    policy, weights, kind = resolve_controller(controller, env, checkpoint, detour,
                                               detour_agents)
    with progress_bar(f"{kind}: {seeds} episodes of {n_agents} agents, steps",
                      total=max_steps) as on_progress:
        result = goal_reaching(env, params, n_agents, list(range(seeds)), policy, weights,
                               GoalReachingConfig(max_steps=max_steps, goals=goals),
                               on_progress)
    rates = result.rates()
    settings = {"env": env.name, "controller": kind, "n": n_agents, "area": area,
                "obstacles": obstacles, "seeds": seeds, "max_steps": max_steps, "goals": goals,
                "detour": isinstance(policy, Detouring),
                "detour_agents": isinstance(policy, Detouring)
                and policy.config.agent_clearance is not None}
    if as_json:
        print_json({**rates, **settings})
        return
    table = Table(title=f"{kind} on {env.name}: N={n_agents}, area {area:g}, {obstacles} "
                        f"obstacles, {goals} goals, {seeds} seeds, {max_steps} steps")
    columns = ("safety_rate", "finish_rate", "success_rate", "finish_ever_rate",
               "deadlock_rate", "min_distance_p5")
    for column in columns:
        table.add_column(column, justify="right")
    table.add_row(*("-" if rates[k] is None else f"{rates[k]:.3f}" for k in columns))
    stdout_console().print(table)
