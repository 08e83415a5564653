about: >-
  GCBF+ for crowds (issue I), as for dubins: 8 agents per episode and, in 8 of the 16
  episodes, goals in the paper's four 1 m regions; a neighbour counts as closing in (unsafe)
  within 3 agent radii; states that held an unsafe agent are replayed (512 kept, 16 in every
  minibatch), as GCBF+'s code keeps its unsafe buffer, since after about 500 iterations the
  rollouts hold none; a state is labelled safe if nothing unsafe follows within 16 steps, not
  32, which lets agents wait 0.13 m apart instead of 0.19 m, closer than the crowd's goals
  (0.2 m). Everything else is the env's default (mastl_cli/control/gcbf.py: default_config).
env: di
network: {cone_reach: 3.0, label_horizon: 16}
training: {n_agents: 8, crowded_envs: 8, iterations: 6000, unsafe_replay: 512, unsafe_batch: 16}
