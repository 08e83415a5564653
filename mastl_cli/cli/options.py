"""Options that several commands share, defined once so their help cannot drift apart."""

from __future__ import annotations

import typer


def refine_option():
    """--refine STEPS of `mastl plan` and `mastl eval` (mastl_cli.planning.refine)."""
    return typer.Option(
        0, "--refine", metavar="STEPS",
        help="Learned planners: refine the network's plan by STEPS Adam steps on all agents' "
             "waypoints jointly, on the planner's training loss without the controller "
             "rollout; an agent keeps the network's waypoints unless refining raised their "
             "exact robustness. planning_time_s includes it. 0: off.")


def max_rows_option():
    """--max-rows ROWS of `mastl plan` and `mastl eval` (MilpConfig.max_rows)."""
    return typer.Option(
        200_000, "--max-rows", metavar="ROWS",
        help="MILP: refuse a spec whose program is estimated above ROWS constraint rows, "
             "before building it (a long plan length makes one that takes minutes to build "
             "and cannot be solved in the time limit).")
