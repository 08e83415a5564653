"""`mastl render`: a picture or animation of a run (MCAP) or of a plan (JSON)."""

from __future__ import annotations

from pathlib import Path

import typer


def render_command(
    source: Path = typer.Argument(..., metavar="RUN.mcap|PLAN.json",
                                  help="A run written by mastl simulate --mcap, or a plan."),
    out: Path = typer.Option(..., "--out", "-o", metavar="FIG.png|ANIM.gif",
                             help="Output picture (.png, .svg, .pdf) or animation (.gif)."),
):
    """Draw regions, obstacles, waypoints and trajectories: a still picture, or with .gif an
    animation of the agents (from a run; a plan has no trajectories to animate)."""
    from mastl_cli.cli.outputs import check_writable
    from mastl_cli.dsl import parse_spec
    from mastl_cli.io.mcap_log import read_run_mcap
    from mastl_cli.io.plan_json import read_plan
    from mastl_cli.io.render import render_run_log, render_scene
    from mastl_cli.io.scene import Obstacles

    check_writable(out)
    if source.suffix.lower() == ".json":
        plan = read_plan(source)
        spec = parse_spec(plan.spec_text, plan.spec_path or "<plan spec>")
        render_scene(out, regions=spec.regions,
                     obstacles=Obstacles.of(plan.obstacle_centers, plan.obstacle_half_sizes,
                                            plan.obstacle_angles),
                     waypoints=plan.waypoints, starts=plan.start_states[:, :2],
                     area_size=plan.area_size,
                     title=f"{plan.planner} plan, {plan.n_agents} agents, {plan.env}")
        return
    log = read_run_mcap(source)
    render_run_log(out, log, title=f"{log.metadata.get('planner', 'run')}, "
                                   f"{log.n_agents} agents, {log.env}")
