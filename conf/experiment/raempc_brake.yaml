# @package _global_
# Dissertation ch. 3 (sec. 3.6): RAEMPC vs REMPC on the bilinear brake, in the calibrated reading
# (docs/design-notes.md, "Dissertation ch. 3"): fuel weight 0.05 instead of the printed 0.1, x_ref = 6.154,
# noise +-0.1 with a random sign, Algorithm 2 decoupled. `+experiment=raempc_brake_printed` keeps 0.1.
defaults:
  - override /plant: brake
  - override /uncertainty: periodic
  - override /controller: raempc
  - override /scenario: none
experiment:
  name: raempc_brake
  version: 1
  description: "Ch. 3 brake, calibrated: fuel weight 0.05 (printed 0.1), x_ref 6.154, +-v_max noise, 40 cycles"
plant:
  fuel_weight: 0.05
runner:
  iterations: 40
  steps: 5
  reset: continuous
