about: >-
  As loop, and every agent ends in D: where each parks is kept off the others' way.
  The recipe of the DubinsCar planners shipped for specs/signal.stl (issue D, chosen on held-out seeds:
  bench/notes/2026-12-15-planner-recipes.md); what it leaves out keeps the configs' defaults.
network: {step_scale: 1.0}
training: {steps: 3000, separation_ramp: [0.5, 0.8], separation_distance: 0.3, parking_distance: 0.4}
