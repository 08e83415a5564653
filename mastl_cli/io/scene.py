"""Plain NumPy records of a scene and of a closed-loop run, shared by the log and picture writers.

They hold no JAX arrays, so the io layer stays independent of the simulator that fills them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import matplotlib
import numpy as np

from mastl_cli.dsl.spec import Region

# Columns of `RunLog.metrics` would shadow these fields of a /metrics message.
RESERVED_METRIC_NAMES = ("timestamp", "step")


class Obstacles(NamedTuple):
    """M rectangles; the first local axis of rectangle m points at `angles[m]` from +x.

    The same layout as mastl_cli.envs.obstacles.Obstacles, so `Obstacles.of(*env_obstacles)`
    converts the simulator's arrays.
    """

    centers: np.ndarray  # [M, 2]
    half_sizes: np.ndarray  # [M, 2] half side lengths along the rectangle's own axes
    angles: np.ndarray  # [M] radians

    @classmethod
    def of(cls, centers, half_sizes, angles) -> Obstacles:
        obstacles = cls(np.asarray(centers, dtype=np.float64).reshape(-1, 2),
                        np.asarray(half_sizes, dtype=np.float64).reshape(-1, 2),
                        np.asarray(angles, dtype=np.float64).reshape(-1))
        if not len(obstacles.centers) == len(obstacles.half_sizes) == len(obstacles.angles):
            raise ValueError("obstacle centers, half_sizes and angles differ in length")
        return obstacles

    @classmethod
    def none(cls) -> Obstacles:
        return cls.of(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))

    def corners(self) -> np.ndarray:
        """[M, 4, 2] corners of each rectangle, counter-clockwise."""
        signs = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
        local = signs[None, :, :] * self.half_sizes[:, None, :]
        cos, sin = np.cos(self.angles)[:, None], np.sin(self.angles)[:, None]
        return np.stack([cos * local[..., 0] - sin * local[..., 1],
                         sin * local[..., 0] + cos * local[..., 1]], axis=-1) \
            + self.centers[:, None, :]


@dataclass(frozen=True, eq=False)
class RunLog:
    """A closed-loop run: every agent's state at each logged step, and the scene it ran in.

    Arrays are converted on construction; shapes that do not fit together raise ValueError
    (a bug in the caller, not something a user can cause).
    """

    env: str  # "si" | "di" | "dubins"
    dt: float
    agent_radius: float
    area_size: float
    state_names: tuple[str, ...]  # columns of a state; 0 and 1 are x and y
    states: np.ndarray  # [S, N, D]
    waypoint_index: np.ndarray  # [S, N] the waypoint each agent heads to; T + 1 once finished
    waypoints: np.ndarray  # [N, T + 1, 2]
    regions: tuple[Region, ...] = ()
    obstacles: Obstacles = field(default_factory=Obstacles.none)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)  # name -> [S]
    metadata: dict[str, str] = field(default_factory=dict)
    steps: np.ndarray | None = None  # [S] simulation step of each row; None: 0 .. S - 1
    agent_specs: tuple[str, ...] | None = None  # [N]: each agent's named spec (a team)

    def __post_init__(self):
        states = np.asarray(self.states, dtype=np.float64)
        if states.ndim != 3 or states.shape[0] == 0 or states.shape[2] != len(self.state_names):
            raise ValueError(f"states must be [S >= 1, N, {len(self.state_names)}], "
                             f"got shape {states.shape}")
        if not np.isfinite(states).all():
            raise ValueError("states must be finite")
        n_rows, n_agents, _ = states.shape
        waypoint_index = np.asarray(self.waypoint_index, dtype=np.int64)
        if waypoint_index.shape != (n_rows, n_agents):
            raise ValueError(f"waypoint_index must be [{n_rows}, {n_agents}], "
                             f"got shape {waypoint_index.shape}")
        waypoints = np.asarray(self.waypoints, dtype=np.float64)
        if waypoints.ndim != 3 or waypoints.shape[0] != n_agents or waypoints.shape[2] != 2:
            raise ValueError(f"waypoints must be [{n_agents}, T + 1, 2], got shape "
                             f"{waypoints.shape}")
        if self.agent_specs is not None and len(self.agent_specs) != n_agents:
            raise ValueError(f"agent_specs must name {n_agents} specs, got "
                             f"{len(self.agent_specs)}")
        steps = np.arange(n_rows) if self.steps is None else np.asarray(self.steps)
        steps = steps.astype(np.int64)
        if steps.shape != (n_rows,) or (np.diff(steps) <= 0).any() or (steps < 0).any():
            raise ValueError("steps must be S increasing non-negative integers")
        metrics = {str(name): np.asarray(series, dtype=np.float64)
                   for name, series in self.metrics.items()}
        for name, series in metrics.items():
            if series.shape != (n_rows,):
                raise ValueError(f"metric {name} must be [{n_rows}], got shape {series.shape}")
            if name in RESERVED_METRIC_NAMES:
                raise ValueError(f"a metric cannot be called {name}")
        obstacles = Obstacles.of(*self.obstacles)
        for name, value in (("states", states), ("waypoint_index", waypoint_index),
                            ("waypoints", waypoints), ("steps", steps), ("metrics", metrics),
                            ("obstacles", obstacles), ("regions", tuple(self.regions)),
                            ("state_names", tuple(map(str, self.state_names))),
                            ("metadata", {str(k): str(v) for k, v in self.metadata.items()}),
                            ("dt", float(self.dt)), ("agent_radius", float(self.agent_radius)),
                            ("area_size", float(self.area_size))):
            object.__setattr__(self, name, value)

    @property
    def n_agents(self) -> int:
        return self.states.shape[1]

    @property
    def positions(self) -> np.ndarray:
        """[S, N, 2] x, y of every agent at every row."""
        return self.states[:, :, :2]

    @property
    def finished(self) -> np.ndarray:
        """[S, N] whether an agent has passed its last waypoint."""
        return self.waypoint_index >= self.waypoints.shape[1]


def agent_colors(n_agents: int, agent_specs: tuple[str, ...] | None = None) -> np.ndarray:
    """[N, 3] RGB in [0, 1]: tab10 while it has enough colours, evenly spaced hues beyond;
    for a team with named specs (agent_specs [N]), one colour per spec, so sub-teams show."""
    if agent_specs is not None:
        names = list(dict.fromkeys(agent_specs))
        palette = agent_colors(len(names))
        return palette[[names.index(name) for name in agent_specs]]
    if n_agents <= 10:
        return np.asarray(matplotlib.colormaps["tab10"].colors[:n_agents]).reshape(-1, 3)
    hues = matplotlib.colormaps["hsv"](np.arange(n_agents) / n_agents)
    return hues[:, :3]
