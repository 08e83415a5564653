about: >-
  Separation fights the spec while the plans still learn to loop: it is ramped in late (seed-sensitive: with seeds 1 or 2 it trained far worse).
  The recipe of the DubinsCar planners shipped for specs/loop.stl (issue D, chosen on held-out seeds:
  bench/notes/2026-12-15-planner-recipes.md); what it leaves out keeps the configs' defaults.
network: {step_scale: 10.0}
training: {steps: 3000, separation_ramp: [0.5, 0.8], separation_distance: 0.3}
