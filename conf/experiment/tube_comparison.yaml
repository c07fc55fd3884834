# @package _global_
# The tube comparison (issue 26 item 7): a shuttle between a low and a high shelf, each set-point at the limit the
# terminal set admits next to the floor and the ceiling (x_ref + a_f X0 touching z_min / z_max, rounded inward to
# the cm). Every 0.98 m climb and descent asks for more than the whole thrust range. The prediction, committed before
# the first closed-loop run, was that the tightened thrust bounds (T <= T_max - c s, T >= c s) would bind on every
# transition. Measured (docs/design-notes.md, "The tube comparison experiment"): the tubes order FT < HT < EHT < LC
# < robust, but only the untightened first input of each switch saturates, so the learning tubes tie in cost and
# the robust tube is 0.2 % cheaper. Sweep: rlc run -m +experiment=tube_comparison controller=flexible_tube,...
defaults:
  - override /plant: quadrotor_altitude
  - override /controller: lambda_tube
  - override /scenario: mass_drop
experiment:
  name: tube_comparison
  version: 1
  description: "Shelf shuttle 0.30 <-> 1.28 m every 2 s (set-points at the terminal-set limit next to floor and ceiling), 15 s"
plant:
  x0: [0.30, 0.0]
  reference: [[0.0, 1.28], [2.0, 0.30], [4.0, 1.28], [6.0, 0.30], [8.0, 1.28], [10.0, 0.30], [12.0, 1.28], [14.0, 0.30]]
scenario:
  at: null
runner:
  iterations: 1
  steps: 150
