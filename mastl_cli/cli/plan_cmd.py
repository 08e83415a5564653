"""`mastl plan`: waypoints for every agent of one episode, as a plan JSON (mastl-plan(5))."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from mastl_cli.cli.options import (
    max_rows_option,
    refine_option,
    refine_steps,
    separate_planners_option,
    team_option,
)
from mastl_cli.errors import MastlError

LEARNED = ("gnn-ode", "ode")
MILP = ("milp", "milp-shared")
CE = "ce"


def plan_command(
    spec_path: Path = typer.Argument(..., metavar="SPEC", help="The .stl spec to plan for."),
    env_name: str = typer.Option(..., "--env", metavar="ENV", help="si, di or dubins."),
    n_agents: int = typer.Option(..., "--n", metavar="N", help="Number of agents."),
    seed: int = typer.Option(0, "--seed", metavar="S",
                             help="Episode seed: the same seed gives the same starts for "
                                  "every planner."),
    planner: str = typer.Option("gnn-ode", "--planner", metavar="KIND",
                                help="gnn-ode, ode (learned), milp, milp-shared or ce."),
    checkpoint: Optional[Path] = typer.Option(
        None, "--checkpoint", metavar="DIR",
        help="Planner checkpoint (default: the one shipped for the spec's stem and ENV)."),
    obstacles: int = typer.Option(0, "--obstacles", metavar="M", help="Obstacles."),
    area: float = typer.Option(4.0, "--area", metavar="L",
                               help="Side of the square area agents start in."),
    output: Optional[Path] = typer.Option(None, "-o", "--output", metavar="PLAN.json",
                                          help="Write the plan here instead of stdout."),
    repeats: int = typer.Option(20, "--repeats", metavar="R",
                                help="Warm planning runs averaged for planning_time_s "
                                     "(learned planners)."),
    time_limit: float = typer.Option(10.0, "--time-limit", metavar="SECONDS",
                                     help="MILP: solver time limit per agent."),
    threads: int = typer.Option(1, "--threads", metavar="T", help="MILP: solver threads."),
    region_scale: float = typer.Option(
        0.3, "--region-scale", metavar="F",
        help="MILP: plan as if the smallest region were F times its size (the paper's code: "
             "0.3), i.e. with a margin of (1 - F) times its half side or radius; see "
             "--margin."),
    margin: Optional[float] = typer.Option(
        None, "--margin", metavar="M",
        help="MILP: the robustness the plan must have beyond 0.1 on the spec's own regions "
             "(overrides --region-scale): regions the spec asks to be in are entered by at "
             "least M, regions it asks to avoid are kept M away, linear predicates hold by "
             "M."),
    max_rows: int = max_rows_option(),
    refine: Optional[int] = refine_option(),
    team: Optional[str] = team_option(),
    separate: bool = separate_planners_option(),
    planner_root: Optional[Path] = typer.Option(
        None, "--planner-root", metavar="DIR",
        help="With --separate-planners: the planners from DIR/SPEC/ENV/PLANNER-NAME (default: "
             "the shipped checkpoints/planner)."),
):
    """Plan waypoints for N agents from the episode's random starts and print the plan JSON
    (or write it with -o).

    planning_time_s is the warm mean over --repeats runs (block_until_ready) for the learned
    planners, and the sum of the cold per-agent solves for milp (one MILP per agent from its
    own start, STLPY) and milp-shared (one plan from the first region's centre for all agents,
    STLPY(S)); agent_status then holds each solve's status ("ok" for a learned plan). ce is
    the paper's centralized counterexample-guided planner (Dawson and Fan 2022: every agent's
    waypoints optimised on the smooth robustness, robust to start offsets, no collision
    terms); its time is one warm run, and agent_status is "ok", or "counterexample" where its
    adversary still found a start that breaks the spec.
    plan_robustness is each agent's exact robustness on the spec's own regions and
    plan_length_m its waypoint path length; stderr shows plan_satisfied_rate (the share with
    robustness > 0) and outside_rate (the share of waypoints beyond the area grown by 0.5 m).
    The same seed gives bit-identical waypoints. The JSON records refine (the steps).

    For a file with named specs (spec NAME = ..., a team with different tasks), --team says
    how many agents plan for each (default: --n split evenly in the file's order, the
    remainder to the first names); agents take the specs in order of their index, the JSON
    records each agent's in agent_specs, and every measure scores an agent on its own spec.
    A learned planner of the file (mastl train FILE) is told each agent's spec; milp solves
    each agent for its own, milp-shared shares one plan per spec, ce plans the team jointly.
    """
    from mastl_cli.cli.outputs import check_writable

    if n_agents < 1 or repeats < 1 or obstacles < 0 or not area > 0 or threads < 1 \
            or (refine or 0) < 0:
        raise MastlError("--n, --repeats and --threads must be >= 1, --obstacles and --refine "
                         ">= 0 and --area > 0")
    if not time_limit > 0 or not 0 < region_scale <= 1 or max_rows < 1 or \
            (margin is not None and not margin >= 0):
        raise MastlError("--time-limit must be > 0, --region-scale in (0, 1], --margin >= 0 "
                         "and --max-rows >= 1")
    if planner not in LEARNED + MILP + (CE,):
        raise MastlError(f"unknown planner '{planner}'; choose one of "
                         f"{', '.join(LEARNED + MILP + (CE,))}")
    if (checkpoint is not None or refine) and planner not in LEARNED:
        raise MastlError(f"--checkpoint and --refine are for the learned planners, not "
                         f"{planner}")
    if separate and (planner not in LEARNED or checkpoint is not None):
        raise MastlError("--separate-planners takes the learned planners (gnn-ode, ode) from "
                         "--planner-root or the shipped ones, not --checkpoint")
    if planner_root is not None and not separate:
        raise MastlError("--planner-root is for --separate-planners; pass --checkpoint DIR")
    refine = refine_steps(refine, planner)
    if output is not None:
        check_writable(output)

    import numpy as np

    from mastl_cli.dsl import load_spec
    from mastl_cli.dsl.team import agent_specs as team_composition
    from mastl_cli.envs import get_env
    from mastl_cli.io.atomic import atomic_write_text
    from mastl_cli.io.plan_json import Plan, plan_to_json
    from mastl_cli.planning.episodes import planning_episode, planning_params
    from mastl_cli.planning.measures import plan_measures

    spec = load_spec(spec_path)
    agent_specs = team_composition(spec, n_agents, team)
    if separate and agent_specs is None:
        raise MastlError(f"--separate-planners is for a file with named specs; {spec_path} "
                         "has one spec for every agent")
    env = get_env(env_name)
    params = planning_params(env, obstacles, area)
    episode = planning_episode(env, params, n_agents, seed)
    if planner in MILP:
        from mastl_cli.planning.milp import MilpConfig, plan_milp, plan_milp_shared, plan_milp_team

        config = MilpConfig(time_limit_s=time_limit, threads=threads,
                            region_scale=region_scale, margin=margin, area_size=area,
                            max_rows=max_rows)
        starts = np.asarray(episode.agents[:, :2], np.float64)
        if agent_specs is not None:
            solved = plan_milp_team(spec, starts, agent_specs, planner == "milp-shared", config)
        elif planner == "milp-shared":
            solved = plan_milp_shared(spec, n_agents, config)
        else:
            solved = plan_milp(spec, starts, config)
        waypoints, seconds, status = solved.waypoints, solved.planning_time_s, solved.status
    elif planner == CE:
        from mastl_cli.planning.ce import ce_status
        from mastl_cli.planning.evaluate import ce_planner
        from mastl_cli.planning.timing import time_warm

        timed = time_warm(ce_planner(spec, agent_specs=agent_specs), episode, repeats=1)
        waypoints, seconds, status = timed.result.waypoints, timed.mean_s, ce_status(
            timed.result)
    else:
        waypoints, seconds, status = _learned_plan(spec, env, params, episode, planner,
                                                   checkpoint, repeats, refine, agent_specs,
                                                   separate, planner_root)
        status = ("ok",) * n_agents
    measures = plan_measures(spec, waypoints, area, agent_specs)
    plan = Plan(spec_path=str(spec_path), spec_text=spec.source, env=env.name, seed=seed,
                interval=spec.plan.interval, planner=planner, area_size=area,
                obstacle_centers=np.asarray(episode.obstacles.centers, np.float64),
                obstacle_half_sizes=np.asarray(episode.obstacles.half_sizes, np.float64),
                obstacle_angles=np.asarray(episode.obstacles.angles, np.float64),
                start_states=np.asarray(episode.agents, np.float64),
                waypoints=np.asarray(waypoints, np.float64), planning_time_s=seconds,
                agent_status=status, plan_robustness=tuple(measures.robustness.tolist()),
                plan_length_m=tuple(measures.length_m.tolist()), refine=refine,
                agent_specs=agent_specs)
    text = plan_to_json(plan)
    typer.echo(f"plan_satisfied_rate {float(measures.satisfied_rate):.3f} "
               f"({int(np.sum(measures.robustness > 0))} of {n_agents} agents' waypoints satisfy "
               f"the spec), mean plan_length_m {float(np.mean(measures.length_m)):.2f}, "
               f"outside_rate {float(measures.outside_rate):.3f}", err=True)
    if output is None:
        typer.echo(text, nl=False)
    else:
        atomic_write_text(output, text)


def _learned_plan(spec, env, params, episode, planner, checkpoint, repeats, refine,
                  agent_specs, separate, planner_root):
    from mastl_cli.planning.checkpoints import load_learned_planner, load_separate_planners
    from mastl_cli.planning.timing import time_warm

    if separate:
        plan, weights = load_separate_planners(spec, env, params, planner, agent_specs,
                                               planner_root, refine)
    else:
        plan, weights = load_learned_planner(spec, env, params, planner, checkpoint, refine,
                                             agent_specs)
    timed = time_warm(plan, weights, episode, repeats=repeats)
    return timed.result, timed.mean_s, None
