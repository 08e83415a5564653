"""Plan files: the waypoints a planner wrote for every agent of one episode, as JSON.

Schema (format "mastl-plan", version 1; documented in man/mastl-plan.5):
  spec          {path, sha256, text}: the spec the plan is for (its text, so a plan file is
                self-contained; sha256 is of that text)
  env, n, seed  the environment name, number of agents, episode seed
  T, k          plan length (waypoints 0..T) and env steps between waypoints
  planner       name of the planner that wrote it
  area_size     side of the square area [0, area_size]^2
  obstacles     {centers [M][2], half_sizes [M][2], angles [M]} (rectangles; M may be 0)
  start_states  [n][state_dim]: each agent's state at step 0
  waypoints     [n][T+1][2]: spec time t = waypoint t, for every planner
  planning_time_s   seconds the planner took (warm, for learned planners)
  agent_status  optional [n] strings: what happened per agent ("ok" for a learned plan, a
                MILP's solver status)
  plan_robustness   optional [n] floats: the exact robustness of each agent's waypoints on the
                spec's own regions (> 0: the waypoints satisfy it); a spec that holds or fails
                whatever the waypoints is written as +-ROBUSTNESS_BOUND
  plan_length_m     optional [n] floats: each agent's waypoint path length
  refine        optional int: Adam steps of test-time refinement the learned plan had (0: the
                network's plan as it is; absent in older files, read as 0)
  agent_specs   optional [n] strings: for a spec file with named specs (a team with
                different tasks), the named spec each agent plans for and is scored on
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mastl_cli.dsl import Spec, parse_spec
from mastl_cli.errors import MastlError, read_user_file

FORMAT = "mastl-plan"
VERSION = 1
ROBUSTNESS_BOUND = 1e6  # JSON has no infinity


class PlanError(MastlError):
    """A plan file that cannot be used: not JSON, wrong format, inconsistent shapes."""


@dataclass(frozen=True, eq=False)
class Plan:
    spec_path: str
    spec_text: str
    env: str
    seed: int
    interval: int  # k
    planner: str
    area_size: float
    obstacle_centers: np.ndarray  # [M, 2]
    obstacle_half_sizes: np.ndarray  # [M, 2]
    obstacle_angles: np.ndarray  # [M]
    start_states: np.ndarray  # [n, state_dim]
    waypoints: np.ndarray  # [n, T+1, 2]
    planning_time_s: float
    agent_status: tuple[str, ...] | None = None
    spec_sha256: str = field(default="")
    plan_robustness: tuple[float, ...] | None = None
    plan_length_m: tuple[float, ...] | None = None
    refine: int = 0  # test-time refinement steps (mastl_cli.planning.refine; 0: none)
    agent_specs: tuple[str, ...] | None = None  # [n]: each agent's named spec (a team file)

    def __post_init__(self):
        if not self.spec_sha256:
            object.__setattr__(self, "spec_sha256", text_sha256(self.spec_text))

    @property
    def n_agents(self) -> int:
        return self.waypoints.shape[0]

    @property
    def length(self) -> int:
        """T: the plan has waypoints 0..T."""
        return self.waypoints.shape[1] - 1


def text_sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def plan_to_dict(plan: Plan) -> dict:
    data = {
        "format": FORMAT,
        "version": VERSION,
        "spec": {"path": plan.spec_path, "sha256": plan.spec_sha256, "text": plan.spec_text},
        "env": plan.env,
        "n": plan.n_agents,
        "seed": plan.seed,
        "T": plan.length,
        "k": plan.interval,
        "planner": plan.planner,
        "area_size": plan.area_size,
        "obstacles": {"centers": plan.obstacle_centers.tolist(),
                      "half_sizes": plan.obstacle_half_sizes.tolist(),
                      "angles": plan.obstacle_angles.tolist()},
        "start_states": plan.start_states.tolist(),
        "waypoints": plan.waypoints.tolist(),
        "planning_time_s": plan.planning_time_s,
        "refine": plan.refine,
    }
    if plan.agent_status is not None:
        data["agent_status"] = list(plan.agent_status)
    if plan.plan_robustness is not None:
        data["plan_robustness"] = [float(np.clip(value, -ROBUSTNESS_BOUND, ROBUSTNESS_BOUND))
                                   for value in plan.plan_robustness]
    if plan.plan_length_m is not None:
        data["plan_length_m"] = [float(value) for value in plan.plan_length_m]
    if plan.agent_specs is not None:
        data["agent_specs"] = list(plan.agent_specs)
    return data


def plan_to_json(plan: Plan) -> str:
    return json.dumps(plan_to_dict(plan), indent=1, allow_nan=False) + "\n"


def _array(data: dict, key: str, shape: tuple, where: str) -> np.ndarray:
    """data[key] as a float array of `shape` (None entries match any length)."""
    try:
        array = np.asarray(data[key], dtype=np.float64)
    except KeyError:
        raise PlanError(f"{where} has no '{key}'") from None
    except (TypeError, ValueError):
        raise PlanError(f"{where}: '{key}' must be a rectangular array of numbers") from None
    if array.size == 0 and len(shape) > 1 and shape[0] in (0, None):
        array = array.reshape((0,) + tuple(s or 0 for s in shape[1:]))
    if array.ndim != len(shape) or any(want is not None and got != want
                                       for got, want in zip(array.shape, shape)):
        wanted = "[" + "][".join("?" if s is None else str(s) for s in shape) + "]"
        raise PlanError(f"{where}: '{key}' must have shape {wanted}, got "
                        f"{list(array.shape)}")
    if not np.all(np.isfinite(array)):
        raise PlanError(f"{where}: '{key}' holds a number that is not finite")
    return array


def _field(data: dict, key: str, kind, where: str):
    if key not in data:
        raise PlanError(f"{where} has no '{key}'")
    value = data[key]
    if kind is int and isinstance(value, float) and value.is_integer():
        value = int(value)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise PlanError(f"{where}: '{key}' must be {kind.__name__}, got {value!r}")
    if kind is float and not math.isfinite(value):
        raise PlanError(f"{where}: '{key}' must be finite")
    return value


def plan_from_dict(data, where: str = "the plan") -> Plan:
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise PlanError(f"{where} is not a mastl plan (it needs \"format\": \"{FORMAT}\")")
    if data.get("version") != VERSION:
        raise PlanError(f"{where} has plan format version {data.get('version')!r}; this "
                        f"mastl reads version {VERSION}")
    spec = data.get("spec")
    if not isinstance(spec, dict) or not isinstance(spec.get("text"), str):
        raise PlanError(f"{where} has no spec text ('spec': {{'path', 'sha256', 'text'}})")
    n = _field(data, "n", int, where)
    length = _field(data, "T", int, where)
    if n < 1 or length < 0:
        raise PlanError(f"{where}: n must be >= 1 and T >= 0")
    waypoints = _array(data, "waypoints", (n, length + 1, 2), where)
    starts = _array(data, "start_states", (n, None), where)
    if starts.shape[1] < 2:
        raise PlanError(f"{where}: 'start_states' rows must start with x, y")
    obstacles = data.get("obstacles", {"centers": [], "half_sizes": [], "angles": []})
    if not isinstance(obstacles, dict):
        raise PlanError(f"{where}: 'obstacles' must be an object with centers, half_sizes, "
                        "angles")
    centers = _array(obstacles, "centers", (None, 2), f"{where}'s obstacles")
    m = centers.shape[0]
    half_sizes = _array(obstacles, "half_sizes", (m, 2), f"{where}'s obstacles")
    angles = _array(obstacles, "angles", (m,), f"{where}'s obstacles")
    status = data.get("agent_status")
    if status is not None and (not isinstance(status, list) or len(status) != n
                               or not all(isinstance(s, str) for s in status)):
        raise PlanError(f"{where}: 'agent_status' must be a list of {n} strings")
    measures = {key: tuple(_array(data, key, (n,), where).tolist()) if key in data else None
                for key in ("plan_robustness", "plan_length_m")}
    names = data.get("agent_specs")
    if names is not None and (not isinstance(names, list) or len(names) != n
                              or not all(isinstance(name, str) for name in names)):
        raise PlanError(f"{where}: 'agent_specs' must be a list of {n} spec names")
    plan = Plan(
        spec_path=str(spec.get("path", "")), spec_text=spec["text"],
        env=_field(data, "env", str, where), seed=_field(data, "seed", int, where),
        interval=_field(data, "k", int, where), planner=_field(data, "planner", str, where),
        area_size=_field(data, "area_size", float, where), obstacle_centers=centers,
        obstacle_half_sizes=half_sizes, obstacle_angles=angles, start_states=starts,
        waypoints=waypoints, planning_time_s=_field(data, "planning_time_s", float, where),
        agent_status=None if status is None else tuple(status), **measures,
        refine=_field(data, "refine", int, where) if "refine" in data else 0,
        agent_specs=None if names is None else tuple(names))
    if plan.refine < 0:
        raise PlanError(f"{where}: 'refine' must be at least 0")
    recorded = spec.get("sha256")
    if recorded is not None and recorded != plan.spec_sha256:
        raise PlanError(f"{where}: its spec text does not match its spec sha256; the file was "
                        "edited by hand")
    if plan.interval < 1:
        raise PlanError(f"{where}: 'k' must be at least 1")
    return plan


def plan_spec(plan: Plan) -> Spec:
    """The checked spec a plan is for (from its own text), with its agent_specs checked
    against the spec's names: a plan for a file with named specs names each agent's."""
    spec = parse_spec(plan.spec_text, plan.spec_path or "<plan spec>")
    where = plan.spec_path or "the plan's spec"
    if spec.is_team and plan.agent_specs is None:
        raise PlanError(f"{where} holds named specs ({', '.join(spec.names)}) but the plan has "
                        "no agent_specs saying whose is whose; plan it again with mastl plan")
    if not spec.is_team and plan.agent_specs is not None:
        raise PlanError(f"the plan has agent_specs but {where} has one spec for every agent")
    unknown = sorted(set(plan.agent_specs or ()) - set(spec.names))
    if unknown:
        raise PlanError(f"the plan's agent_specs name '{unknown[0]}', which {where} does not "
                        f"define (its named specs: {', '.join(spec.names)})")
    return spec


def read_plan(path: str | Path) -> Plan:
    text = read_user_file(path, "plan file")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise PlanError(f"{path} is not JSON (line {error.lineno}, column {error.colno}: "
                        f"{error.msg})") from None
    return plan_from_dict(data, str(path))
