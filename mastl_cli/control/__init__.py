"""Controllers: hashable callables (weights, state, params) -> actions.

Kinds: nominal (each env's u_ref, blind to others), cbf-qp (hand-designed pairwise CBF-QP),
gcbf+ (learned; weights from a checkpoint directory), gcbf+qp (the same weights, the policy's
action filtered at run time by the learned CBF's own condition), gcbf+shield (gcbf+qp's
action, or the nominal one where it stalls, through cbf-qp's filter: control.shield). The safe
kinds can be wrapped
in `Detouring` (control.detour): it turns a stalled agent whose straight path is blocked by an
obstacle along the obstacle's boundary. By default every env is: the car cannot sidestep,
and the detour lifted its goal-reaching success from 0.89 to 0.93 (GCBF+, N = 8, seeds
100-199); the single integrator's GCBF+ stalls at obstacles (N = 8, 100 seeds: 0.949 to
0.978; N = 128: 0.752 to 0.866; N = 512: 0.660 to 0.791); the double integrator's GCBF+ for
crowds stalls at obstacles too (the paper's DoubleIntegrator table with 8 obstacles, gcbf+qp,
10 seeds: mean success 0.782 to 0.824, no cell lower; goal-reaching, N = 8 and 32, 50 seeds:
success the same, deadlocks 0.14-0.17 to 0.02-0.05; bench/notes/2026-12-24-di-detour.md).
Its first GCBF+ had slid past obstacles by itself and lost with the detour (0.93 to 0.89).
For the learned kinds the detour also treats other agents as blockers (`detour_agents`): a
learned CBF keeps a stalled agent about four radii from its neighbours, and in the crowd test
(goals in the paper's regions) that deadlock is most of what GCBF+ loses (bench/notes). The
single integrator has no velocity in its state, so for the turns that agents cause the
detour reads the one its controller's action gives: without it every agent whose path was
blocked counted as stalled, and agents waiting behind a crowd at their waypoint were turned
away from it for good (bench/notes/2026-12-18-si-controller.md); with it, si's Obs Y loop
N = 32 went 0.747 -> 0.909, where whole crowds had jammed against obstacles. Obstacles still
turn a single integrator whenever they block it: gating those turns too cost it at scale
(bench/notes/2026-12-24-si-crowd-jams.md).
"""

from pathlib import Path

from mastl_cli.control.detour import DetourConfig, Detouring, for_rollouts
from mastl_cli.control.nominal import NominalController
from mastl_cli.envs import Env
from mastl_cli.envs.world import DETOUR_AGENT_CLEARANCE
from mastl_cli.errors import MastlError

CONTROLLERS = ("nominal", "cbf-qp", "gcbf+", "gcbf+qp", "gcbf+shield")
LEARNED = ("gcbf+", "gcbf+qp", "gcbf+shield")
# the default: the GCBF+ policy filtered by its own learned CBF (gcbf+qp), the nominal action
# standing in wherever the learned one stalls, every action through cbf-qp's barrier filter
# (control.shield). Under it the paper's DoubleIntegrator table with 8 obstacles rose from 82.4
# to 94.3 % (GNN-ODE, 10 seeds), the car's from 95.2 to 97.3 %, and on three held-out specs with
# 8 obstacles (N = 8 / 32) di 75.8 / 59.7 -> 84.6 / 73.5 %, the car 91.3 / 73.3 -> 94.6 / 86.2,
# si 74.6 / 66.2 -> 77.5 / 70.9 (si's appendix tables did not move: 91.0 % with obstacles either
# way); safety >= 98.8 % in every cell (bench/notes/2026-12-24-gcbf-shield.md). gcbf+ (the
# paper's) and gcbf+qp stay a --controller away
DEFAULT_LEARNED = "gcbf+shield"
DETOUR_BY_DEFAULT = frozenset({"dubins", "si", "di"})


def detour_default(env: Env) -> bool:
    return env.name in DETOUR_BY_DEFAULT


# DetourConfig.agent_clearance of the learned kinds; the neighbour search's cells are sized
# for it (WorldParams.search_cell_radius)
AGENT_CLEARANCE = DETOUR_AGENT_CLEARANCE


def _detour_choice(env: Env, kind: str, detour: bool | None, detour_agents: bool | None
                   ) -> tuple[bool, bool]:
    """(detour, detour_agents) as asked, None meaning the default: the env's for the detour;
    for the agents, on for the learned kinds where the detour is on."""
    wanted = detour_default(env) if detour is None else detour
    agents_default = wanted and kind in LEARNED
    return wanted, agents_default if detour_agents is None else detour_agents


def detour_words(env: Env, kind: str, detour: bool | None, detour_agents: bool | None) -> str:
    """What the agents of a run detour round, whatever the defaults: 'off', 'obstacles' or
    'obstacles+agents' (the nominal controller is never detoured)."""
    wanted, agents = _detour_choice(env, kind, detour, detour_agents)
    if not wanted or kind == "nominal":
        return "off"
    return "obstacles+agents" if agents else "obstacles"


def _with_detour(controller, env: Env, detour: bool | None, detour_agents: bool | None = None):
    """`controller` wrapped in Detouring if asked, or by the env's default when detour is None;
    detour_agents (None: on for the learned kinds) makes other agents blockers too."""
    wanted, agents = _detour_choice(env, getattr(controller, "name", ""), detour,
                                    detour_agents)
    if agents and not wanted:
        raise MastlError("--detour-agents needs the detour; leave out --no-detour")
    if not wanted:
        return controller
    return Detouring(controller, DetourConfig(
        agent_clearance=AGENT_CLEARANCE if agents else None))


def get_controller(name: str, env: Env, detour: bool | None = None,
                   detour_agents: bool | None = None):
    """The controller called `name` for `env`, and its weights (kinds without a checkpoint);
    detour None: the env's default."""
    if name == "nominal":
        return NominalController(env), None
    if name == "cbf-qp":
        from mastl_cli.control.cbf_qp import CbfQpController

        return _with_detour(CbfQpController(env), env, detour, detour_agents), None
    raise MastlError(f"unknown controller '{name}'; choose one of {', '.join(CONTROLLERS)}")


def resolve_controller(kind: str | None, env: Env, checkpoint: Path | None = None,
                       detour: bool | None = None, detour_agents: bool | None = None):
    """(controller, weights, kind) for a CLI's --controller, --controller-checkpoint and
    --detour/--no-detour and --detour-agents/--no-detour-agents.

    No kind: DEFAULT_LEARNED where a checkpoint is given or a
    finished one is shipped for the env, else nominal. detour None: the env's default
    (detour_default). The nominal controller is never detoured: it is the baseline blind to
    everything.
    """
    from mastl_cli.control.checkpoints import load_gcbf, shipped_controller_dir, training_finished

    shipped = shipped_controller_dir(env.name)
    if kind is None:
        kind = (DEFAULT_LEARNED if checkpoint is not None or training_finished(shipped)
                else "nominal")
    if kind not in LEARNED:
        if checkpoint is not None:
            raise MastlError(f"--controller-checkpoint is for {' and '.join(LEARNED)}, not "
                             f"{kind}")
        return (*get_controller(kind, env, detour, detour_agents), kind)
    directory = checkpoint or shipped
    if checkpoint is None and not (shipped / "metadata.json").is_file():
        raise MastlError(f"no GCBF+ controller is shipped for env '{env.name}' (looked in "
                         f"{shipped}); train one with mastl train-controller --env {env.name} "
                         "or pass --controller-checkpoint DIR")
    controller, weights, _ = load_gcbf(directory, env, with_qp=kind != "gcbf+")
    if kind == "gcbf+shield":
        from mastl_cli.control.cbf_qp import CbfQpController
        from mastl_cli.control.shield import ShieldedController

        controller = ShieldedController(controller, CbfQpController(env))
    return _with_detour(controller, env, detour, detour_agents), weights, kind


__all__ = ["AGENT_CLEARANCE", "CONTROLLERS", "DEFAULT_LEARNED", "NominalController",
           "detour_default", "detour_words", "for_rollouts", "get_controller",
           "resolve_controller"]
