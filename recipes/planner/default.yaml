about: >-
  The one recipe `mastl train SPEC --env ENV` uses when no --recipe is given (issue H). Its
  settings are the checkpoint metadata's keys; what it leaves out keeps the configs' defaults
  (mastl_cli/planning/planner.py: PlannerConfig, mastl_cli/planning/train_config.py:
  PlannerTrainConfig). also_n_agents [32]: the GNN also trains on 32-agent episodes, so its
  plans spread a crowd (13 specs, seeds 0-9: N = 32 success 0.560 -> 0.680;
  bench/notes/2026-12-17-n32-training.md).
network: {kind: gnn-ode, step_scale: 2.5}
training:
  steps: 1500
  also_n_agents: [32]
  robustness_trace: reach
  robustness_target: 0.15
  lambda_stl: 2.0
  lambda_workspace: 10.0
  lambda_length: 0.05
  length_ramp: [0.3, 0.6]
