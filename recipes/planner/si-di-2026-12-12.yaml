about: >-
  The recipe of the si and di planners shipped for specs/seq.stl and specs/cover.stl: the
  configs' defaults (the paper's code's settings) with 1500 steps.
training: {steps: 1500}
