# @package _global_
# The tube comparison with a speed limit (issue 26 item 7, second principle; docs/design-notes.md, "The speed-limit
# tube comparison"): the shelf shuttle of tube_comparison (0.30 <-> 1.28 m) under a vertical speed limit of 0.6 m/s,
# well below the 1.41 m/s the unconstrained plan flies there, so every plan rides its tightened speed bound
# |z_dot| <= 0.6 (1 - s) from its second step on, for most of every transit, and the closed loop's speed is set by
# the tube one step ahead. The prediction was committed before the first closed-loop run of this flight. Measured
# (docs/design-notes.md, "The speed-limit tube comparison"): no tube method has a first plan at the prior (steps 0-5
# on the fallback, which breaks the limit); after 0.6 s the learning tubes ride the bound with no violation and cost
# FT = HT = EHT < LC (0.43 %); the robust tube is infeasible at every transit. No setting was changed.
defaults:
  - override /plant: quadrotor_altitude
  - override /controller: lambda_tube
  - override /scenario: mass_drop
experiment:
  name: tube_comparison_speed
  version: 1
  description: "Shelf shuttle 0.30 <-> 1.28 m every 3 s under a 0.6 m/s vertical speed limit, 15 s"
plant:
  x0: [0.30, 0.0]
  vz_max: 0.6
  reference: [[0.0, 1.28], [3.0, 0.30], [6.0, 1.28], [9.0, 0.30], [12.0, 1.28]]
scenario:
  at: null
runner:
  iterations: 1
  steps: 150
