"""Saving and loading trained controllers (checkpoints/controller/{env}/ by default)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax

from mastl_cli.control.gcbf import GcbfConfig, GcbfController, GcbfQpController, init_weights
from mastl_cli.envs import Env
from mastl_cli.io.checkpoint import load_checkpoint, read_metadata
from mastl_cli.nn.gnn import GnnConfig

KIND = "controller/gcbf+"
SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "controller"


def shipped_controller_dir(env_name: str) -> Path:
    return SHIPPED / env_name


def training_finished(directory: Path) -> bool:
    """Whether `directory` holds a GCBF+ checkpoint whose training ran to its end (a run that
    is still going, or was stopped, leaves iterations_done short of the planned iterations)."""
    if not (directory / "metadata.json").is_file():
        return False
    metadata = read_metadata(directory)
    return metadata.get("kind") == KIND and metadata.get("iterations_done", 0) >= metadata.get(
        "training", {}).get("iterations", float("inf"))


def network_metadata(config: GcbfConfig) -> dict:
    return dataclasses.asdict(config)


def config_from_metadata(network: dict) -> GcbfConfig:
    return GcbfConfig(**{**network, "gnn": GnnConfig(**network["gnn"])})


def load_gcbf(directory: str | Path, env: Env, with_qp: bool = False
              ) -> tuple[GcbfController | GcbfQpController, dict, dict]:
    """(controller, weights, metadata) of a GCBF+ checkpoint trained for `env`; with_qp: the
    policy filtered by its learned CBF (GcbfQpController), with the checkpoint's alpha."""
    recorded = read_metadata(directory)
    # the template needs the network sizes; a checkpoint of another kind is refused below
    template = None
    if recorded["kind"] == KIND and isinstance(recorded.get("network"), dict):
        template = init_weights(jax.random.PRNGKey(0), env,
                                config_from_metadata(recorded["network"]))
    weights, metadata = load_checkpoint(directory, kind=KIND, expect={"env": env.name},
                                        template=template, option="--controller-checkpoint")
    if with_qp:
        config = config_from_metadata(metadata["network"])
        return GcbfQpController(env, config.alpha, config.qp_slack_weight), weights, metadata
    return GcbfController(env), weights, metadata
