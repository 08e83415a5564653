about: >-
  Score the spec also where the followers reach the waypoints (the reach trace), with short steps.
  The recipe of the DubinsCar planners shipped for specs/branch.stl (issue D, chosen on held-out seeds:
  bench/notes/2026-12-15-planner-recipes.md); what it leaves out keeps the configs' defaults.
network: {step_scale: 1.0}
training: {steps: 1500, robustness_trace: reach, robustness_target: 0.15, lambda_stl: 2.0}
