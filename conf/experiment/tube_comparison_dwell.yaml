# @package _global_
# The speed-limit tube comparison with a hover start (issue 26 item 7, third flight; docs/design-notes.md, "The
# speed-limit flight from hover"): tube_comparison_speed's 0.6 m/s limit and 0.30 <-> 1.28 m shuttle, but the
# vehicle starts at rest on the low shelf's set-point (a plan exists for every method: x0 = x_ref is in every
# terminal set) and the first climb comes after a 3 s hover, in which Theta_k narrows. The prediction was committed
# before the first closed-loop run of this flight. Measured (5 seeds x 6 methods): every learning tube plans every
# step with no violation; costs FT = HT = EHT < LC (0.54 %, paired interval excludes 0); the robust tube has no plan
# at any transit. No setting was changed.
defaults:
  - override /plant: quadrotor_altitude
  - override /controller: lambda_tube
  - override /scenario: mass_drop
experiment:
  name: tube_comparison_dwell
  version: 1
  description: "Hover 3 s on the 0.30 m shelf, then the 0.30 <-> 1.28 m shuttle every 3 s under a 0.6 m/s limit, 15 s"
plant:
  x0: [0.30, 0.0]
  vz_max: 0.6
  reference: [[0.0, 0.30], [3.0, 1.28], [6.0, 0.30], [9.0, 1.28], [12.0, 0.30]]
scenario:
  at: null
runner:
  iterations: 1
  steps: 150
