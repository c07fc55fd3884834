# @package _global_
# Dissertation ch. 2 (sec. 2.5): SQP-ILC learns the time-optimal motion of the mass-spring-damper over 100
# iterations (one Algorithm-1 iteration per runner iteration; restoration trials are extra trials within it).
defaults:
  - override /plant: mass_spring_damper
  - override /uncertainty: none
  - override /controller: sqp_ilc
  - override /scenario: none
experiment:
  name: sqp_ilc_msd
  version: 1
  description: "Ch. 2: SQP-ILC, 80 free sample periods, waypoints y_40 in [0.8, 1.2], y_80 in [-0.2, 0.2], 100 iterations"
runner:
  iterations: 100
  steps: 80
  reset: reset
