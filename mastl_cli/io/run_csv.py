"""A closed-loop run as CSV: one row per (step, agent)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from mastl_cli.io.atomic import atomic_output


def write_run_csv(path: str | Path, states: np.ndarray, state_names: tuple[str, ...],
                  dt: float, waypoint_index: np.ndarray,
                  agent_specs: tuple[str, ...] | None = None) -> None:
    """states [S, N, D] at steps 0..S-1; columns step, time, agent, the state, waypoint
    (the index of the waypoint the agent is heading to; T+1 once finished), and for a team
    with named specs (agent_specs [N]) a last column spec with the agent's."""
    steps, n_agents, _ = states.shape
    names = [] if agent_specs is None else ["spec"]
    with atomic_output(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["step", "time", "agent", *state_names, "waypoint", *names])
        for step in range(steps):
            time = f"{step * dt:.6g}"
            for agent in range(n_agents):
                writer.writerow([step, time, agent,
                                 *(f"{v:.9g}" for v in states[step, agent]),
                                 int(waypoint_index[step, agent]),
                                 *([] if agent_specs is None else [agent_specs[agent]])])
