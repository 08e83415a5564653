"""`mastl train-controller`: train a GCBF+ controller on this CPU, with checkpoints."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from mastl_cli.cli.interrupts import stop_on_signals
from mastl_cli.cli.render import stdout_console
from mastl_cli.cli.resume import command_line, resumed_settings
from mastl_cli.errors import MastlError


def train_controller_command(
    ctx: typer.Context,
    env_name: str = typer.Option(..., "--env", metavar="ENV", help="si, di or dubins."),
    n_agents: Optional[int] = typer.Option(None, "--n", metavar="N",
                                           help="Agents per training episode (default 8)."),
    obstacles: Optional[int] = typer.Option(None, "--obstacles", metavar="M",
                                            help="Obstacles per episode (default 8)."),
    iterations: Optional[int] = typer.Option(
        None, "--steps", metavar="STEPS",
        help="Training iterations (each: a rollout and a few Adam steps); default 2000."),
    recipe_file: Optional[Path] = typer.Option(
        None, "--recipe", metavar="FILE.yaml",
        help="Settings with the checkpoint metadata's keys (network: ..., training: ...), "
             "e.g. recipes/controller/ENV.yaml, the shipped checkpoint's; the options above "
             "and below override it."),
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR",
                                       help="Checkpoint directory (default "
                                            "checkpoints/controller/ENV)."),
    resume: Optional[Path] = typer.Option(None, "--resume", metavar="DIR",
                                          help="Continue bit-for-bit from this checkpoint."),
    seed: Optional[int] = typer.Option(None, "--seed",
                                       help="Seed of weights and episodes (default 0)."),
    checkpoint_every: int = typer.Option(100, "--checkpoint-every", metavar="K",
                                         help="Save every K iterations."),
    width: Optional[int] = typer.Option(None, "--width", metavar="W",
                                        help="Width of the networks (default 64)."),
):
    """Train the GCBF+ safe controller (CBF and policy graph networks) for one env.

    Shows losses and the rollout safety rate on stderr; saves the checkpoint atomically every
    --checkpoint-every iterations, at the end, and on Ctrl-C or SIGTERM. --resume DIR
    continues from DIR with the settings it was started with.
    """
    from mastl_cli.cli.progress import progress_bar
    from mastl_cli.control.checkpoints import KIND, config_from_metadata, shipped_controller_dir
    from mastl_cli.control.train_gcbf import TrainConfig, recipe_configs, run_training
    from mastl_cli.envs import get_env

    env = get_env(env_name)
    given = {"n_agents": n_agents, "n_obstacles": obstacles, "iterations": iterations,
             "seed": seed}
    if any(value is not None and value < (0 if name == "n_obstacles" else 1)
           for name, value in given.items()) or checkpoint_every < 1 or (
            width is not None and width < 1):
        raise MastlError("--n, --steps, --checkpoint-every and --width must be >= 1, --seed "
                         "and --obstacles >= 0")
    if resume is not None:
        if recipe_file is not None:
            raise MastlError("--resume continues with the settings it was started with; leave "
                             "out --recipe")
        recorded, config = resumed_settings(resume, out, kind=KIND, noun="GCBF+ controller",
                                            command="mastl train-controller",
                                            config_class=TrainConfig,
                                            steps_field="iterations", steps=iterations)
        gcbf = config_from_metadata(recorded["network"])
        out = resume
    else:
        gcbf, config = recipe_configs(env, recipe_file, width,
                                      {k: v for k, v in given.items() if v is not None})
        if out is None:
            out = shipped_controller_dir(env.name)
            out.parent.mkdir(parents=True, exist_ok=True)
    if not out.parent.is_dir():  # found out now, not at the first checkpoint
        raise MastlError(f"cannot write checkpoint {out}: folder {out.parent} does not exist")
    command = command_line(ctx)
    stderr = typer.get_text_stream("stderr")

    with stop_on_signals() as stop_requested, progress_bar(
            f"training gcbf+ ({env.name})", start=None) as on_progress:
        def report(done: int, total: int, metrics: dict) -> None:
            on_progress(done, total)
            if done % 20 == 0 or done == total:
                stderr.write(f"iteration {done}/{total}: loss {metrics['loss']:.4f} "
                             f"(unsafe {metrics['loss_unsafe']:.4f}, safe "
                             f"{metrics['loss_safe']:.4f}, h_dot {metrics['loss_h_dot']:.4f}, "
                             f"action {metrics['loss_action']:.4f}) accuracy unsafe/safe/h_dot "
                             f"{metrics['acc_unsafe']:.2f}/{metrics['acc_safe']:.2f}/"
                             f"{metrics['acc_h_dot']:.2f}, rollout safety "
                             f"{metrics['safety_rate']:.3f}\n")
                stderr.flush()

        state = run_training(env, gcbf, config, out, resume=resume is not None,
                             checkpoint_every=checkpoint_every, command=command,
                             on_progress=report, should_stop=stop_requested)
    done = int(state.iteration)
    status = "finished" if done >= config.iterations else "stopped (continue with --resume)"
    stdout_console().print(f"{status} at iteration {done}/{config.iterations}; "
                           f"checkpoint in {out}")
