"""Training probe: train a planner in memory with config overrides and print the training
metrics every 100 steps (no evaluation), to see whether a loss term lets the plans learn a spec.

    .venv/bin/python bench/planner_probe.py loop ode 600 \
        '{"achievability": "none", "lambda_sep": 0.0}'

Arguments: spec name (specs/NAME.stl), planner kind, steps, PlannerTrainConfig overrides as
JSON, and optionally PlannerConfig overrides as a second JSON. DubinsCar, shipped GCBF+.
"""

from __future__ import annotations

import json
import sys
import time

from mastl_cli.control import resolve_controller
from mastl_cli.dsl import load_spec
from mastl_cli.envs import get_env
from mastl_cli.planning.planner import PlannerConfig
from mastl_cli.planning.train_planner import PlannerTrainConfig, make_train


def main() -> None:
    spec_name, kind, steps = sys.argv[1:4]
    overrides = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
    planner_overrides = json.loads(sys.argv[5]) if len(sys.argv) > 5 else {}
    env = get_env("dubins")
    controller, controller_weights, _ = resolve_controller("gcbf+", env)
    spec = load_spec(f"specs/{spec_name}.stl")
    planner = PlannerConfig(kind=kind, **planner_overrides)
    config = PlannerTrainConfig(**{**overrides, "steps": int(steps)})
    trainer = make_train(env, spec, planner, config, controller, controller_weights)
    state = trainer.init()
    started = time.perf_counter()
    for step in range(config.steps):
        state, metrics = trainer.iterate(state)
        if step % 100 == 0 or step == config.steps - 1:
            shown = ", ".join(f"{k} {float(v):.3f}" for k, v in sorted(metrics.items()))
            print(f"step {step}: {time.perf_counter() - started:.0f} s, {shown}", flush=True)


if __name__ == "__main__":
    main()
