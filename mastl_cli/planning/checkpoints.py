"""Saving and loading learned planners: checkpoints/planner/{spec}/{env}/{planner}/ by default.

A planner is trained for one spec: its metadata records the spec's text hash, and loading for
a spec with another text is refused (the weights encode where that spec's regions are).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mastl_cli.dsl.spec import Spec
from mastl_cli.envs import Env, WorldParams
from mastl_cli.errors import MastlError
from mastl_cli.io.checkpoint import CheckpointError, load_checkpoint, read_metadata
from mastl_cli.nn.gnn import GnnConfig
from mastl_cli.planning.losses import LossContext, workspace_bounds
from mastl_cli.planning.planner import PlannerConfig, init_planner, plan_waypoints
from mastl_cli.planning.refine import refine_waypoints
from mastl_cli.planning.train_config import PlannerTrainConfig
from mastl_cli.stl import compile_agents

KIND = "planner"
SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "planner"


def spec_name(spec: Spec) -> str:
    """The name shipped checkpoints are filed under: the spec file's stem."""
    return Path(spec.filename).stem


def planner_dir(root: Path, spec: Spec, env_name: str, planner: str) -> Path:
    """ROOT/SPEC/ENV/PLANNER, the layout of shipped planners (and of --planner-root); a
    planner of one named spec of a team file (mastl train FILE --spec-name NAME) is
    PLANNER-NAME beside the team's."""
    kind = planner if spec.member_name is None else f"{planner}-{spec.member_name}"
    return root / spec_name(spec) / env_name / kind


def shipped_planner_dir(spec: Spec, env_name: str, planner: str) -> Path:
    return planner_dir(SHIPPED, spec, env_name, planner)


def network_metadata(config: PlannerConfig) -> dict:
    return dataclasses.asdict(config)


def config_from_metadata(network: dict) -> PlannerConfig:
    return PlannerConfig(**{**network, "gnn": GnnConfig(**network["gnn"]),
                            "ode_hidden": tuple(network["ode_hidden"]),
                            "spec_names": tuple(network.get("spec_names", ()))})


def spec_metadata(spec: Spec) -> dict:
    member = {} if spec.member_name is None else {"member": spec.member_name}
    return {"name": spec_name(spec), "path": spec.filename, "sha256": spec.sha256, **member}


def load_planner(directory: str | Path, spec: Spec, env: Env,
                 option: str = "--checkpoint") -> tuple[PlannerConfig, dict, dict]:
    """(config, weights, metadata) of a planner checkpoint trained for this spec and env."""
    directory = Path(directory)
    recorded = read_metadata(directory)
    if recorded["kind"] != KIND:
        raise CheckpointError(f"checkpoint {directory} holds a {recorded['kind']}, not a "
                              f"planner; pass {option} with a directory made by mastl train")
    trained_for = recorded.get("spec", {})
    if trained_for.get("sha256") != spec.sha256:
        raise CheckpointError(
            f"checkpoint {directory} was trained for spec {trained_for.get('path', '?')} "
            f"(sha256 {str(trained_for.get('sha256'))[:12]}...), not for {spec.filename} "
            f"(sha256 {spec.sha256[:12]}...); train one with mastl train {spec.filename} "
            f"--env {env.name}")
    if trained_for.get("member") != spec.member_name:
        trained = ("the whole file" if trained_for.get("member") is None
                   else f"its spec {trained_for['member']}")
        wanted = ("the whole file" if spec.member_name is None
                  else f"its spec {spec.member_name}")
        raise CheckpointError(f"checkpoint {directory} plans {trained} of {spec.filename}, "
                              f"not {wanted}; pass another checkpoint")
    config = config_from_metadata(recorded["network"])
    template = init_planner(jax.random.PRNGKey(0), env, config)
    weights, metadata = load_checkpoint(directory, kind=KIND, expect={"env": env.name},
                                        template=template, option=option)
    return config, weights, metadata


def resolve_planner_checkpoint(spec: Spec, env: Env, planner: str,
                               checkpoint: Path | None) -> Path:
    """The directory to load: the given one, or the one shipped for this spec, env, planner."""
    if checkpoint is not None:
        return checkpoint
    shipped = shipped_planner_dir(spec, env.name, planner)
    if not (shipped / "metadata.json").is_file():
        raise CheckpointError(
            f"no {planner} planner is shipped for spec '{spec_name(spec)}' on env "
            f"'{env.name}' (looked in {shipped}); train one with mastl train {spec.filename} "
            f"--env {env.name} --planner {planner}"
            + ("" if spec.member_name is None else f" --spec-name {spec.member_name}")
            + ", or pass --checkpoint DIR")
    return shipped


def load_learned_planner(spec: Spec, env: Env, params: WorldParams, planner: str,
                         checkpoint: Path | None = None, refine: int = 0,
                         agent_specs: tuple[str, ...] | None = None):
    """(plan, weights) for a learned planner of kind `planner`: plan(weights, state) is the
    jitted waypoints [N, T+1, 2] of one episode; the checkpoint is the given or shipped one.
    With `refine` > 0, the network's plan is refined by that many Adam steps on the
    checkpoint's own training loss (mastl_cli.planning.refine). For a spec file with named
    specs, `agent_specs` [N] names each agent's: the planner is told it, and refinement
    scores each agent on its own."""
    if refine < 0:
        raise MastlError(f"refinement steps must be >= 0, got {refine}")
    directory = resolve_planner_checkpoint(spec, env, planner, checkpoint)
    config, weights, metadata = load_planner(directory, spec, env)
    if config.kind != planner:
        raise MastlError(f"checkpoint {directory} is a {config.kind} planner, not {planner}; "
                         f"pass --planner {config.kind} or another checkpoint")
    spec_ids = None if agent_specs is None else jnp.asarray(
        [spec.names.index(name) for name in agent_specs], jnp.int32)
    loss_config = _training_config(directory, metadata) if refine else None
    inset = 0.0 if loss_config is None else loss_config.workspace_inset
    context = LossContext(compile_agents(spec, agent_specs), env, params, None, None,
                          spec.plan.interval, workspace_bounds(spec, params.area_size, inset))

    def plan(weights, state):
        waypoints = plan_waypoints(weights, state, env, params, config, spec.plan.length,
                                   spec_ids)
        return refine_waypoints(waypoints, state, context, loss_config, refine).waypoints

    return jax.jit(plan), weights


def load_separate_planners(spec: Spec, env: Env, params: WorldParams, planner: str,
                           agent_specs: tuple[str, ...], root: Path | None = None,
                           refine: int = 0):
    """(plan, weights) for a team planned by one planner per named spec, each trained on its
    spec alone (mastl train FILE --spec-name NAME) and found by planner_dir under `root`
    (default: the shipped planners): each plans its own agents only, blind to the others,
    as two separately planned crews would be. plan(weights, state) is jitted."""
    names = np.asarray(agent_specs)
    parts = []
    for name in dict.fromkeys(agent_specs):
        member = spec.member(name)
        directory = None if root is None else planner_dir(root, member, env.name, planner)
        if directory is not None and not (directory / "metadata.json").is_file():
            raise CheckpointError(
                f"no {planner} planner of spec {name} in {directory}; train one with mastl "
                f"train {spec.filename} --spec-name {name} --env {env.name} --planner "
                f"{planner} --out {directory}")
        plan_member, weights = load_learned_planner(member, env, params, planner, directory,
                                                    refine)
        parts.append((np.flatnonzero(names == name), plan_member, weights))

    def plan(weights, state):
        waypoints = jnp.zeros((len(names), spec.plan.length + 1, 2), state.agents.dtype)
        for (agents, plan_member, _), member_weights in zip(parts, weights):
            own = state._replace(agents=state.agents[agents], goals=state.goals[agents])
            waypoints = waypoints.at[agents].set(plan_member(member_weights, own))
        return waypoints

    return jax.jit(plan), [weights for _, _, weights in parts]


def _training_config(directory: Path, metadata: dict) -> PlannerTrainConfig:
    try:
        return PlannerTrainConfig(**metadata.get("training", {}))
    except TypeError:
        raise CheckpointError(f"checkpoint {directory} records training settings this mastl "
                              "does not know, so it cannot refine its plans; plan without "
                              "--refine or retrain it") from None
