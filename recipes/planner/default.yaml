about: >-
  The one recipe `mastl train SPEC --env ENV` uses when no --recipe is given (issue H). Its
  settings are the checkpoint metadata's keys; what it leaves out keeps the configs' defaults
  (mastl_cli/planning/planner.py: PlannerConfig, mastl_cli/planning/train_config.py:
  PlannerTrainConfig).
network: {kind: gnn-ode, step_scale: 2.5}
training:
  steps: 1500
  robustness_trace: reach
  robustness_target: 0.15
  lambda_stl: 2.0
  lambda_workspace: 10.0
  lambda_length: 0.05
  length_ramp: [0.3, 0.6]
