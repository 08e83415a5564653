"""Multi-agent environments (SingleIntegrator, DoubleIntegrator, DubinsCar) as pure JAX functions.

    env = get_env("si")
    state = env.reset(key, env.params, n_agents=8)
    state = env.step(state, env.u_ref(state, env.params), env.params)
"""

from mastl_cli.envs.double_integrator import DoubleIntegratorParams
from mastl_cli.envs.dubins_car import DubinsCarParams
from mastl_cli.envs.graph import AGENT, GOAL, LIDAR_HIT, N_NODE_TYPES, Graph, build_graph
from mastl_cli.envs.lidar import LidarScan, lidar_scan
from mastl_cli.envs.neighbours import Neighbours, nearest_neighbours
from mastl_cli.envs.obstacle_grid import ObstacleGrid, attach_obstacle_grid
from mastl_cli.envs.obstacles import Obstacles, sample_obstacles, signed_distance_to_obstacles
from mastl_cli.envs.registry import ENVS, Env, get_env
from mastl_cli.envs.safety import is_unsafe, min_agent_distance, min_obstacle_distance
from mastl_cli.envs.single_integrator import SingleIntegratorParams
from mastl_cli.envs.world import (
    GOAL_MODES,
    GOAL_REGION_CENTRES,
    GOAL_REGION_SIDE,
    EnvConfigError,
    EnvState,
    WorldParams,
)

__all__ = [
    "AGENT", "ENVS", "GOAL", "GOAL_MODES", "GOAL_REGION_CENTRES", "GOAL_REGION_SIDE",
    "LIDAR_HIT", "N_NODE_TYPES", "DoubleIntegratorParams",
    "DubinsCarParams", "Env", "EnvConfigError", "EnvState", "Graph", "LidarScan", "Neighbours",
    "ObstacleGrid", "Obstacles", "SingleIntegratorParams", "WorldParams", "attach_obstacle_grid",
    "build_graph", "get_env", "is_unsafe",
    "lidar_scan", "min_agent_distance", "min_obstacle_distance", "nearest_neighbours",
    "sample_obstacles", "signed_distance_to_obstacles",
]
