"""`mastl train-controller`: train a GCBF+ controller on this CPU, with checkpoints."""

from __future__ import annotations

import dataclasses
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
    n_agents: int = typer.Option(8, "--n", metavar="N", help="Agents per training episode."),
    obstacles: int = typer.Option(8, "--obstacles", metavar="M", help="Obstacles per episode."),
    iterations: Optional[int] = typer.Option(
        None, "--steps", metavar="STEPS",
        help="Training iterations (each: a rollout and a few Adam steps); default 2000."),
    out: Optional[Path] = typer.Option(None, "--out", metavar="DIR",
                                       help="Checkpoint directory (default "
                                            "checkpoints/controller/ENV)."),
    resume: Optional[Path] = typer.Option(None, "--resume", metavar="DIR",
                                          help="Continue bit-for-bit from this checkpoint."),
    seed: int = typer.Option(0, "--seed", help="Seed of weights and episodes."),
    checkpoint_every: int = typer.Option(100, "--checkpoint-every", metavar="K",
                                         help="Save every K iterations."),
    width: int = typer.Option(64, "--width", metavar="W", help="Width of the networks."),
):
    """Train the GCBF+ safe controller (CBF and policy graph networks) for one env.

    Shows losses and the rollout safety rate on stderr; saves the checkpoint atomically every
    --checkpoint-every iterations, at the end, and on Ctrl-C or SIGTERM. --resume DIR
    continues from DIR with the settings it was started with.
    """
    from mastl_cli.cli.progress import progress_bar
    from mastl_cli.control.checkpoints import KIND, config_from_metadata, shipped_controller_dir
    from mastl_cli.control.gcbf import default_config
    from mastl_cli.control.train_gcbf import TrainConfig, run_training
    from mastl_cli.envs import get_env
    from mastl_cli.nn.gnn import GnnConfig

    env = get_env(env_name)
    if n_agents < 1 or obstacles < 0 or checkpoint_every < 1 or width < 1:
        raise MastlError("--n, --checkpoint-every and --width must be >= 1 and --obstacles >= 0")
    if resume is not None:
        recorded, config = resumed_settings(resume, out, kind=KIND, noun="GCBF+ controller",
                                            command="mastl train-controller",
                                            config_class=TrainConfig,
                                            steps_field="iterations", steps=iterations)
        gcbf = config_from_metadata(recorded["network"])
        out = resume
    else:
        gcbf = default_config(env.name)
        gcbf = dataclasses.replace(gcbf, gnn=GnnConfig(width=width, layers=gcbf.gnn.layers),
                                   head_width=width)
        config = TrainConfig(n_agents=n_agents, n_obstacles=obstacles, seed=seed,
                             **({} if iterations is None else {"iterations": iterations}))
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
