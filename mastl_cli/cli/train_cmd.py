"""`mastl train`: train a learned planner (GNN-ODE or ODE) on one spec, with checkpoints."""

from __future__ import annotations

import dataclasses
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
    planner: Optional[str] = typer.Option(
        None, "--planner", metavar="KIND",
        help="gnn-ode (the paper's; the default recipe's) or ode (its ablation); "
             "network.kind."),
    recipe_file: Optional[Path] = typer.Option(
        None, "--recipe", metavar="FILE.yaml",
        help="Settings with the checkpoint metadata's keys (network: ..., training: ...); "
             "any planner's metadata.json is one. Default: recipes/planner/default.yaml, "
             "the one recipe meant for any spec. The options below override it."),
    settings: Optional[list[str]] = typer.Option(
        None, "--set", metavar="KEY=VALUE",
        help="Override one setting of the recipe (repeatable): training.NAME, network.NAME, "
             "network.gnn.NAME, or a bare NAME, e.g. --set lambda_length=0.1 --set "
             "network.gnn.width=32: the keys of a checkpoint's metadata.json (a wrong one is "
             "refused with the list of known ones)."),
    n_agents: Optional[int] = typer.Option(
        None, "--n", metavar="N", help="Agents per training episode (training.n_agents)."),
    steps: Optional[int] = typer.Option(None, "--steps", metavar="STEPS",
                                        help="Adam steps (training.steps)."),
    step_scale: Optional[float] = typer.Option(
        None, "--step-scale", metavar="S",
        help="Largest move between waypoints per axis, s in g_{t+1} = g_t + s tanh(...) "
             "(network.step_scale; the paper: 10)."),
    separation_ramp: Optional[Tuple[float, float]] = typer.Option(
        None, "--separation-ramp", metavar="START END",
        help="Ramp the separation and parking weights from 0 to theirs between these "
             "fractions of the steps (training.separation_ramp; 0 0: full from the start)."),
    controller_checkpoint: Optional[Path] = typer.Option(
        None, "--controller-checkpoint", metavar="DIR",
        help="GCBF+ controller to plan for (default: the one shipped for ENV)."),
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR",
                                       help="Checkpoint directory (default "
                                            "checkpoints/planner/SPEC/ENV/PLANNER)."),
    resume: Optional[Path] = typer.Option(None, "--resume", metavar="DIR",
                                          help="Continue bit-for-bit from this checkpoint."),
    seed: Optional[int] = typer.Option(None, "--seed",
                                       help="Seed of weights and episodes (training.seed)."),
    spec_name: Optional[str] = typer.Option(
        None, "--spec-name", metavar="NAME",
        help="For a file with named specs: train a planner of that one spec alone, for every "
             "agent (default out: PLANNER-NAME beside the team's; mastl plan and mastl eval "
             "use such planners with --separate-planners). Without it, a team file trains "
             "one planner for the whole team, told each agent's spec."),
    checkpoint_every: int = typer.Option(100, "--checkpoint-every", metavar="K",
                                         help="Save every K steps."),
):
    """Train a planner that writes every agent a waypoint sequence satisfying SPEC, through
    the frozen GCBF+ controller, with a recipe (the default one unless --recipe) and --set.

    Shows the loss and the plans' smooth and exact robustness on stderr; saves the checkpoint
    atomically every --checkpoint-every steps, at the end and on Ctrl-C or SIGTERM. The
    checkpoint records the spec's text hash (it plans for that spec only) and every setting,
    so its metadata.json is a recipe that trains it again.
    """
    from mastl_cli.cli.progress import progress_bar
    from mastl_cli.control import resolve_controller
    from mastl_cli.dsl import load_spec
    from mastl_cli.envs import get_env
    from mastl_cli.planning.checkpoints import KIND, config_from_metadata, shipped_planner_dir
    from mastl_cli.planning.train_planner import (
        PlannerTrainConfig,
        recipe_configs,
        run_planner_training,
    )

    spec = load_spec(spec_path)
    if spec_name is not None:
        spec = spec.member(spec_name)
    env = get_env(env_name)
    if checkpoint_every < 1 or (n_agents is not None and n_agents < 1):
        raise MastlError("--n and --checkpoint-every must be >= 1")
    if resume is not None:
        if recipe_file is not None or settings:
            raise MastlError("--resume continues with the settings it was started with; leave "
                             "out --recipe and --set")
        recorded, config = resumed_settings(resume, out, kind=KIND, noun="planner",
                                            command="mastl train",
                                            config_class=PlannerTrainConfig,
                                            steps_field="steps", steps=steps)
        planner_config = config_from_metadata(recorded["network"])
        out = resume
    else:
        given = {("network", "kind"): planner, ("training", "n_agents"): n_agents,
                 ("training", "steps"): steps, ("network", "step_scale"): step_scale,
                 ("training", "separation_ramp"): separation_ramp, ("training", "seed"): seed}
        planner_config, config = recipe_configs(
            env, recipe_file, {k: v for k, v in given.items() if v is not None},
            list(settings or []))
        # a team file's planner is told each agent's spec among the file's names
        planner_config = dataclasses.replace(planner_config, spec_names=spec.names)
        if out is None:
            out = shipped_planner_dir(spec, env.name, planner_config.kind)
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
                             f"{metrics['separation']:.4f}, length {metrics['length']:.2f}, "
                             f"workspace {metrics['workspace']:.4f}"
                             + (f", held-out plans satisfied (best) "
                                f"{metrics['held_out_satisfied']:.2f}"
                                if config.validate_every else "") + "\n")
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
