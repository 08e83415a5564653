about: >-
  GCBF+ for crowds (issue I): 8 agents per episode and, in 8 of the 16 episodes, goals in the
  paper's four 1 m regions, so that agents meet in crowds and those at their goals give way;
  a neighbour counts as closing in (unsafe) within 3 agent radii, as in GCBF+'s code, not 4;
  states that held an unsafe agent are replayed (512 kept, 16 in every minibatch), as GCBF+'s
  code keeps its unsafe buffer, since after about 1000 iterations the rollouts hold none;
  the QP imitation weighed 1e-4, as for the other envs, not the car's default 1e-5 (DubinsCar
  table, 10 seeds, mean GNN-ODE success at N = 8 / 32: 0.970 / 0.847 -> 0.985 / 0.901; with 8
  obstacles 0.922 / 0.770 -> 0.966 / 0.858; bench/notes/2026-12-24-dubins-controller.md).
  Everything else is the env's default (mastl_cli/control/gcbf.py: default_config).
env: dubins
network: {cone_reach: 3.0, coef_action: 1.0e-4}
training: {n_agents: 8, crowded_envs: 8, iterations: 6000, unsafe_replay: 512, unsafe_batch: 16}
