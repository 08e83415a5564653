"""Options that several commands share, defined once so their help cannot drift apart."""

from __future__ import annotations

import typer


def refine_option():
    """--refine STEPS of `mastl plan` and `mastl eval` (mastl_cli.planning.refine); None when
    not given: resolve it with refine_steps."""
    return typer.Option(
        None, "--refine", metavar="STEPS",
        help="Learned planners: refine the network's plan by STEPS Adam steps on all "
             "agents' waypoints jointly, on the planner's training loss without the "
             "controller rollout (its separation also between waypoints); an agent keeps "
             "the network's waypoints unless refining raised their exact robustness, and "
             "of the steps robust by the recipe's target (waypoints outside the area grown "
             "by 0.5 m count against it) the shortest path. Agents whose plans still fail "
             "the spec then restart from the satisfied plan of the agent starting nearest "
             "them, for at most STEPS more. planning_time_s includes it. Default 50; 0: off.")


def team_option():
    """--team of `mastl plan` and `mastl eval` (mastl_cli.dsl.team)."""
    return typer.Option(
        None, "--team", metavar="NAME=COUNT[,NAME=COUNT...]",
        help="For a spec file with named specs: how many agents plan for each (the counts add "
             "up to --n; agents take the specs in order of their index). Default: --n split "
             "evenly in the file's order, the remainder to the first names.")


def separate_planners_option():
    """--separate-planners of `mastl plan` and `mastl eval`
    (mastl_cli.planning.checkpoints.load_separate_planners)."""
    return typer.Option(
        False, "--separate-planners",
        help="For a spec file with named specs and a learned planner: plan each spec's agents "
             "with a planner trained on that spec alone (mastl train FILE --spec-name NAME, "
             "in SPEC/ENV/PLANNER-NAME of the planner root), blind to the other agents, "
             "instead of the team's one planner.")


def controller_option(followed: str):
    """--controller of the closed-loop commands (None: control.DEFAULT_LEARNED where a GCBF+
    checkpoint exists)."""
    return typer.Option(
        None, "--controller", metavar="KIND",
        help=f"Controller that follows the {followed}: gcbf+shield (gcbf+qp's action, or the "
             "nominal one where the policy's is shorter, through cbf-qp's barrier filter; the "
             "default), gcbf+qp (the GCBF+ policy filtered by its learned CBF), gcbf+ (the "
             "paper's: the policy alone), cbf-qp or nominal.")


def detour_option():
    """--detour/--no-detour of the closed-loop commands (None: the env's default)."""
    return typer.Option(
        None, "--detour/--no-detour",
        help="Turn stalled gcbf+ and cbf-qp agents whose straight path to the goal is blocked "
             "by an obstacle along its boundary (mastl_cli/control/detour.py; default: on).")


def detour_agents_option():
    """--detour-agents/--no-detour-agents of the closed-loop commands (None: on for the
    learned controllers where the detour is on)."""
    return typer.Option(
        None, "--detour-agents/--no-detour-agents",
        help="With the detour, treat other agents as blockers too, so that a stalled agent "
             "turns past a neighbour in its way instead of waiting (default: on for the "
             "learned kinds, gcbf+, gcbf+qp and gcbf+shield).")


def refine_steps(refine: int | None, planner: str) -> int:
    """The refinement steps for this planner: 0 for all but the learned ones, the default
    where not given."""
    from mastl_cli.planning.planner import PLANNERS
    from mastl_cli.planning.refine import DEFAULT_REFINE_STEPS

    if planner not in PLANNERS:
        return 0
    return DEFAULT_REFINE_STEPS if refine is None else refine


def max_rows_option():
    """--max-rows ROWS of `mastl plan` and `mastl eval` (MilpConfig.max_rows)."""
    return typer.Option(
        200_000, "--max-rows", metavar="ROWS",
        help="MILP: refuse a spec whose program is estimated above ROWS constraint rows, "
             "before building it (a long plan length makes one that takes minutes to build "
             "and cannot be solved in the time limit).")
