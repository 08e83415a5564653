"""Free waypoints optimised directly on a spec's smooth robustness: a check that the smooth
semantics and its gradients can reach a satisfying plan at all, independent of any planner.

    .venv/bin/python bench/waypoints_direct.py loop [TAU] [OPERATOR]

16 random starts in [-1, 3]^2, every waypoint initialised there, Adam 0.05 for 3000 steps on
-min(robustness, 0.45); prints the mean smooth and each start's exact robustness.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mastl_cli.dsl import load_spec
from mastl_cli.stl import compile_spec


def main() -> None:
    name = sys.argv[1]
    temperature = float(sys.argv[2]) if len(sys.argv) > 2 else 20.0
    operator = sys.argv[3] if len(sys.argv) > 3 else "logsumexp"
    spec = load_spec(f"specs/{name}.stl")
    compiled = compile_spec(spec)
    starts = jax.random.uniform(jax.random.PRNGKey(0), (16, 1, 2), minval=-1.0, maxval=3.0)
    waypoints = jnp.repeat(starts, spec.plan.length + 1, axis=1)
    optimizer = optax.adam(0.05)
    opt_state = optimizer.init(waypoints)

    def loss(w):
        return -jnp.mean(jnp.minimum(compiled.robustness(w, temperature, operator), 0.45))

    @jax.jit
    def step(w, opt_state):
        value, grad = jax.value_and_grad(loss)(w)
        updates, opt_state = optimizer.update(grad, opt_state)
        return optax.apply_updates(w, updates), opt_state, value

    for i in range(3001):
        waypoints, opt_state, value = step(waypoints, opt_state)
        if i % 1000 == 0:
            exact = np.asarray(compiled.robustness(waypoints))
            print(f"step {i}: smooth {-float(value):.3f}, exact {np.round(exact, 2)}")


if __name__ == "__main__":
    main()
