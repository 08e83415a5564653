about: >-
  Score the spec also where the followers reach the waypoints (the reach trace).
  The recipe of the DubinsCar planners shipped for specs/cover.stl (issue D, chosen on held-out seeds:
  bench/notes/2026-12-15-planner-recipes.md); what it leaves out keeps the configs' defaults.
network: {step_scale: 2.5}
training: {steps: 1500, robustness_trace: reach, robustness_target: 0.15, lambda_stl: 2.0}
