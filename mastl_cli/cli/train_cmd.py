"""`mastl train`: train a learned planner (GNN-ODE or ODE) on one spec, with checkpoints."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Tuple

import typer

from mastl_cli.cli.interrupts import stop_on_signals
from mastl_cli.cli.render import stdout_console
from mastl_cli.cli.resume import command_line, resumed_settings
from mastl_cli.errors import MastlError


def train_command(
    ctx: typer.Context,
    spec_path: Path = typer.Argument(..., metavar="SPEC", help="The .stl spec to plan for."),
    env_name: str = typer.Option(..., "--env", metavar="ENV", help="si, di or dubins."),
    planner: str = typer.Option("gnn-ode", "--planner", metavar="KIND",
                                help="gnn-ode (the paper's) or ode (its ablation)."),
    n_agents: int = typer.Option(8, "--n", metavar="N", help="Agents per training episode."),
    also_n: Optional[list[int]] = typer.Option(
        None, "--also-n", metavar="N",
        help="Also train each step on episodes of N agents, as many agents in all as the "
             "--n batch (repeatable): a curriculum of crowds for the GNN."),
    obstacles: int = typer.Option(0, "--obstacles", metavar="M",
                                  help="Obstacles per training episode."),
    steps: Optional[int] = typer.Option(None, "--steps", metavar="STEPS",
                                        help="Adam steps (default 1500)."),
    achievability: str = typer.Option(
        "code", "--achievability", metavar="FORM",
        help="Achievability loss: code (k steps toward the first waypoint, the paper's "
             "code), paper (the whole plan followed in closed loop) or none."),
    stl_weight: float = typer.Option(
        0.5, "--stl-weight", metavar="W",
        help="Weight of the STL robustness term (lambda_stl; the paper's code: 0.5)."),
    separation: float = typer.Option(
        10.0, "--separation-weight", metavar="W",
        help="Weight of the loss that keeps agents' waypoints apart at equal plan times."),
    separation_distance: float = typer.Option(
        0.5, "--separation-distance", metavar="D",
        help="Distance the separation loss keeps between agents' waypoints."),
    separation_ramp: Tuple[float, float] = typer.Option(
        (0.0, 0.0), "--separation-ramp", metavar="START END",
        help="Ramp the separation and parking weights from 0 to theirs between these "
             "fractions of the steps (0 0: full from the start); the plans first learn the "
             "spec, then spread out."),
    parking_distance: float = typer.Option(
        0.0, "--parking-distance", metavar="D",
        help="Keep each agent's last waypoint, where it parks when finished, D from every "
             "waypoint of the others (0: off)."),
    parking_weight: float = typer.Option(10.0, "--parking-weight", metavar="W",
                                         help="Weight of the parking loss."),
    robustness_target: float = typer.Option(
        0.45, "--robustness-target", metavar="R",
        help="Plan robustness counts up to R (a hinge); above the goal radius 0.3, so that "
             "the followed trajectory satisfies the spec too. inf: no cap."),
    robustness_trace: str = typer.Option(
        "plan", "--robustness-trace", metavar="TRACE",
        help="What the STL term scores: plan (the waypoints, the paper's) or reach (also "
             "where a follower first comes within the goal radius of each waypoint, the "
             "positions mastl eval scores the spec on)."),
    plan_robustness_target: Optional[float] = typer.Option(
        None, "--plan-robustness-target", metavar="R",
        help="The plan's own robustness also counts, up to R (a second hinge, off by "
             "default); with R above the goal radius, a waypoint reached from any side, as "
             "when an agent swerves round another, still satisfies the spec."),
    reach_radius: float = typer.Option(
        0.3, "--reach-radius", metavar="R",
        help="Radius the reach trace's follower reaches a waypoint within (the follower's "
             "r_goal is 0.3; more leaves a margin for turns)."),
    temperature: float = typer.Option(20.0, "--temperature", metavar="TAU",
                                      help="Hardness of the smooth robustness."),
    operator: str = typer.Option("logsumexp", "--operator", metavar="OP",
                                 help="Smooth max/min: logsumexp or softmax (the paper's "
                                      "code: softmax at 3)."),
    controller_checkpoint: Optional[Path] = typer.Option(
        None, "--controller-checkpoint", metavar="DIR",
        help="GCBF+ controller to plan for (default: the one shipped for ENV)."),
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR",
                                       help="Checkpoint directory (default "
                                            "checkpoints/planner/SPEC/ENV/PLANNER)."),
    resume: Optional[Path] = typer.Option(None, "--resume", metavar="DIR",
                                          help="Continue bit-for-bit from this checkpoint."),
    seed: int = typer.Option(0, "--seed", help="Seed of weights and episodes."),
    checkpoint_every: int = typer.Option(100, "--checkpoint-every", metavar="K",
                                         help="Save every K steps."),
    width: int = typer.Option(64, "--width", metavar="W",
                              help="Width of the GNN layers (gnn-ode)."),
    graph_radius: Optional[float] = typer.Option(
        None, "--graph-radius", metavar="R",
        help="Radius of the planning graph that the GNN reads at t = 0 (gnn-ode; default: the "
             "controller's sensing radius, 0.5)."),
    step_scale: float = typer.Option(
        10.0, "--step-scale", metavar="S",
        help="Largest move between waypoints per axis, s in g_{t+1} = g_t + s tanh(...) "
             "(the paper: 10)."),
):
    """Train a planner that writes every agent a waypoint sequence satisfying SPEC, through
    the frozen GCBF+ controller.

    Shows the loss and the plans' smooth and exact robustness on stderr; saves the checkpoint
    atomically every --checkpoint-every steps, at the end and on Ctrl-C or SIGTERM. The
    checkpoint records the spec's text hash: it plans for that spec only.
    """
    from mastl_cli.cli.progress import progress_bar
    from mastl_cli.control import resolve_controller
    from mastl_cli.dsl import load_spec
    from mastl_cli.envs import get_env
    from mastl_cli.nn.gnn import GnnConfig
    from mastl_cli.planning.checkpoints import KIND, config_from_metadata, shipped_planner_dir
    from mastl_cli.planning.planner import PlannerConfig
    from mastl_cli.planning.train_planner import PlannerTrainConfig, run_planner_training

    spec = load_spec(spec_path)
    env = get_env(env_name)
    if min([n_agents, *(also_n or [])]) < 1 or checkpoint_every < 1 or width < 1 \
            or min(obstacles, separation, parking_distance, parking_weight) < 0 \
            or not min(stl_weight, temperature, step_scale, reach_radius) > 0:
        raise MastlError("--n, --also-n, --checkpoint-every and --width must be >= 1, "
                         "--obstacles, --separation-weight and the --parking options >= 0, and "
                         "--stl-weight, --temperature, --step-scale and --reach-radius > 0")
    if resume is not None:
        recorded, config = resumed_settings(resume, out, kind=KIND, noun="planner",
                                            command="mastl train",
                                            config_class=PlannerTrainConfig,
                                            steps_field="steps", steps=steps)
        planner_config = config_from_metadata(recorded["network"])
        out = resume
    else:
        planner_config = PlannerConfig(kind=planner, gnn=GnnConfig(width=width, layers=2),
                                       step_scale=step_scale, graph_radius=graph_radius)
        config = PlannerTrainConfig(
            n_agents=n_agents, also_n_agents=tuple(also_n or ()), n_obstacles=obstacles,
            achievability=achievability, lambda_stl=stl_weight,
            lambda_sep=separation, separation_distance=separation_distance,
            separation_ramp=separation_ramp, parking_distance=parking_distance,
            lambda_park=parking_weight,
            robustness_target=None if robustness_target == float("inf") else robustness_target,
            robustness_trace=robustness_trace, goal_radius=reach_radius,
            plan_robustness_target=plan_robustness_target,
            temperature=temperature, operator=operator, seed=seed,
            **({} if steps is None else {"steps": steps}))
        if out is None:
            out = shipped_planner_dir(spec, env.name, planner)
            out.mkdir(parents=True, exist_ok=True)
    if not out.parent.is_dir():
        raise MastlError(f"cannot write checkpoint {out}: folder {out.parent} does not exist")
    policy, weights, kind = resolve_controller("gcbf+", env, controller_checkpoint)
    controller_record = _controller_record(controller_checkpoint, env.name)
    stderr = typer.get_text_stream("stderr")
    with stop_on_signals() as stop_requested, progress_bar(
            f"training {planner_config.kind} on {spec_path.name} ({env.name})",
            start=None) as on_progress:
        def report(done: int, total: int, metrics: dict) -> None:
            on_progress(done, total)
            if done % 50 == 0 or done == total:
                stderr.write(f"step {done}/{total}: loss {metrics['loss']:.4f}, robustness "
                             f"smooth {metrics['robustness_smooth']:.3f} exact "
                             f"{metrics['robustness_exact']:.3f}, plans satisfied "
                             f"{metrics['satisfied']:.2f}, achievability "
                             f"{metrics['achievability']:.4f}, separation "
                             f"{metrics['separation']:.4f}\n")
                stderr.flush()

        state = run_planner_training(env, spec, planner_config, config, policy, weights,
                                     controller_record, out, resume=resume is not None,
                                     checkpoint_every=checkpoint_every,
                                     command=command_line(ctx), on_progress=report,
                                     should_stop=stop_requested)
    done = int(state.iteration)
    status = "finished" if done >= config.steps else "stopped (continue with --resume)"
    stdout_console().print(f"{status} at step {done}/{config.steps}; checkpoint in {out}")


def _controller_record(checkpoint: Path | None, env_name: str) -> dict:
    """Which controller the planner was trained through (its directory and weights hash)."""
    from mastl_cli.control.checkpoints import shipped_controller_dir
    from mastl_cli.io.checkpoint import read_metadata

    directory = checkpoint or shipped_controller_dir(env_name)
    recorded = read_metadata(directory)
    shown = Path(directory).resolve()
    if shown.is_relative_to(Path.cwd()):  # a path that means the same on another clone
        shown = shown.relative_to(Path.cwd())
    return {"directory": str(shown), "weights_sha256":
            recorded.get("files", {}).get("weights.npz", {}).get("sha256")}
