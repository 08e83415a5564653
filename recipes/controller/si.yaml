about: >-
  GCBF+ for crowds (issue I), as for dubins and di: 8 agents per episode and, in 8 of the 16
  episodes, goals in the paper's four 1 m regions, so that agents meet in crowds and those at
  their goals give way; a neighbour counts as closing in (unsafe) within 3 agent radii, as in
  GCBF+'s code, not 4; states that held an unsafe agent are replayed (512 kept, 16 in every
  minibatch). The single integrator keeps its default label horizon (1 step: no velocity, so
  no look-ahead). Everything else is the env's default (mastl_cli/control/gcbf.py:
  default_config). Shipped 2026-12-18 (3299 s on this CPU, shared;
  bench/notes/2026-12-18-si-controller.md).
env: si
network: {cone_reach: 3.0}
training: {n_agents: 8, crowded_envs: 8, iterations: 6000, unsafe_replay: 512, unsafe_batch: 16}
