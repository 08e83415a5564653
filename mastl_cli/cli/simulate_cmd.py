"""`mastl simulate`: run a plan in closed loop and report the paper's metrics."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from mastl_cli.cli.options import controller_option, detour_agents_option, detour_option
from mastl_cli.cli.progress import progress_bar
from mastl_cli.cli.render import print_json, stdout_console
from mastl_cli.dsl.serialize import json_number


def simulate_command(
    plan_path: Path = typer.Argument(..., metavar="PLAN.json", help="A plan file (see "
                                     "mastl-plan(5)), e.g. from mastl plan."),
    controller: Optional[str] = controller_option("waypoints"),
    checkpoint: Optional[Path] = typer.Option(None, "--controller-checkpoint", metavar="DIR",
                                              help="A GCBF+ checkpoint directory."),
    detour: Optional[bool] = detour_option(),
    detour_agents: Optional[bool] = detour_agents_option(),
    mcap: Optional[Path] = typer.Option(None, "--mcap", metavar="RUN.mcap",
                                        help="Write the run as MCAP for Foxglove."),
    csv: Optional[Path] = typer.Option(None, "--csv", metavar="RUN.csv",
                                       help="Write the run as CSV: one row per (step, agent)."),
    as_json: bool = typer.Option(False, "--json", help="Print the metrics as one JSON object."),
    goal_radius: float = typer.Option(0.3, "--goal-radius", metavar="R",
                                      help="Distance at which a waypoint counts as reached."),
    horizon_factor: int = typer.Option(5, "--horizon-factor", metavar="F",
                                       help="Horizon T_h = F * k * T env steps."),
    every: int = typer.Option(1, "--every", metavar="S",
                              help="Write every S-th step to the MCAP file."),
    finished_agents: str = typer.Option(
        "yield", "--finished-agents", metavar="MODE",
        help="What an agent does once it has finished its plan: yield (the default, as the "
             "paper's code does: the controller holds it at its last waypoint, so it gives "
             "way to the others) or stop (it stands where it is)."),
):
    """Run a plan with a controller in closed loop and print finish, safety and success rates
    and time-to-reach (ttr), as the paper defines them.

    Agents follow their waypoints asynchronously: an agent moves on from waypoint t' once it
    is within the goal radius of it at a step >= k (t'+1); after its last waypoint it keeps
    station there and gives way, as the paper's code does (or, with --finished-agents stop,
    stands where it is).
    """
    from mastl_cli.cli.outputs import check_writable
    from mastl_cli.errors import MastlError

    if not goal_radius > 0 or horizon_factor < 1 or every < 1:
        raise MastlError("--goal-radius must be > 0, and --horizon-factor and --every >= 1")
    from mastl_cli.sim import FollowConfig

    config = FollowConfig(goal_radius=goal_radius, horizon_factor=horizon_factor,
                          finished_agents=finished_agents)
    for path in (mcap, csv):
        if path is not None:
            check_writable(path)

    import jax
    import numpy as np

    from mastl_cli import __version__
    from mastl_cli.control import resolve_controller
    from mastl_cli.dsl.team import subteams
    from mastl_cli.io.mcap_log import write_run_mcap
    from mastl_cli.io.plan_json import plan_spec, read_plan
    from mastl_cli.io.run_csv import write_run_csv
    from mastl_cli.io.scene import Obstacles, RunLog
    from mastl_cli.sim import agent_outcomes, simulate, summarize
    from mastl_cli.sim.episode import plan_episode
    from mastl_cli.stl import compile_agents

    plan = read_plan(plan_path)
    spec = plan_spec(plan)
    episode = plan_episode(plan)
    policy, weights, controller = resolve_controller(controller, episode.env, checkpoint,
                                                     detour, detour_agents)
    batch = jax.tree.map(lambda a: a[None], (episode.start, episode.waypoints))
    with progress_bar(f"simulating {plan.n_agents} agents") as on_progress:
        rollout = simulate(episode.env, episode.params, batch[0], batch[1], plan.interval,
                           policy, weights, config, record=mcap is not None or csv is not None,
                           on_progress=on_progress)
    outcome = jax.tree.map(lambda a: a[0], agent_outcomes(
        rollout.final, compile_agents(spec, plan.agent_specs)))
    teams = subteams(plan.agent_specs, plan.n_agents)
    by_team = {name: summarize(jax.tree.map(lambda a, agents=agents: a[np.asarray(agents)],
                                            outcome))
               for name, agents in teams.items()}
    summary = by_team["all"]
    if rollout.records is not None:
        records = jax.tree.map(lambda a: np.asarray(a[0]), rollout.records)
        if csv is not None:
            write_run_csv(csv, records.agents, episode.env.state_names, episode.params.dt,
                          records.target, plan.agent_specs)
        if mcap is not None:
            finished = records.target > plan.length
            log = RunLog(
                env=plan.env, dt=episode.params.dt, agent_radius=episode.params.agent_radius,
                area_size=plan.area_size, state_names=episode.env.state_names,
                states=records.agents, waypoint_index=records.target,
                waypoints=plan.waypoints, regions=spec.regions,
                obstacles=Obstacles.of(plan.obstacle_centers, plan.obstacle_half_sizes,
                                       plan.obstacle_angles),
                metrics={"min_agent_distance": records.agent_distance.min(axis=1),
                         "finished_fraction": finished.mean(axis=1),
                         "waypoints_reached": records.target.mean(axis=1)},
                metadata={"spec": plan.spec_path, "spec_sha256": plan.spec_sha256,
                          "env": plan.env, "seed": str(plan.seed), "planner": plan.planner,
                          "controller": controller, "finished_agents": finished_agents,
                          "mastl_version": __version__,
                          **({} if plan.agent_specs is None else
                             {"agent_specs": ",".join(plan.agent_specs)})},
                agent_specs=plan.agent_specs)
            write_run_mcap(mcap, log, every=every)
    if as_json:
        team_fields = {} if plan.agent_specs is None else {
            "subteams": {name: team.as_dict() for name, team in by_team.items()}}
        print_json({**summary.as_dict(), **team_fields, "agents": [
            {"agent": i, "finished": bool(outcome.finished[i]), "safe": bool(outcome.safe[i]),
             "success": bool(outcome.success[i]),
             "reach_step": int(outcome.reach_step[i]),
             "robustness": json_number(float(outcome.robustness[i])),
             **({} if plan.agent_specs is None else {"spec": plan.agent_specs[i]})}
            for i in range(plan.n_agents)]})
        return
    table = Table(title=f"{plan.planner} plan, {plan.n_agents} agents, env {plan.env}, "
                        f"seed {plan.seed}, controller {controller}")
    shown = by_team if plan.agent_specs is not None else {"all": summary}
    if plan.agent_specs is not None:
        table.add_column("subteam")
    for column in ("agents", "finish rate", "safety rate", "success rate", "ttr (steps)"):
        table.add_column(column, justify="right")
    for name, team in shown.items():
        table.add_row(*([name] if plan.agent_specs is not None else []), str(team.pairs),
                      f"{team.finish_rate:.3f}", f"{team.safety_rate:.3f}",
                      f"{team.success_rate:.3f}", "-" if team.ttr is None else f"{team.ttr:.1f}")
    stdout_console().print(table)
