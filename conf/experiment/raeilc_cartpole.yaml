# @package _global_
# Dissertation ch. 4 (sec. 4.5): RAEILC learns the state-dependent cart drag over 10 iterations of 8 s
# (n_t = 201), in the calibrated configuration of docs/design-notes.md, "Dissertation ch. 4" (metric on
# (phi, phi_dot, p_dot), LMI region |phi| <= 0.15, |phi_dot| <= 0.5, input headroom 100, regularised sets).
# `controller=adaptive_mpc_shrinking` runs the single-partition comparator on the same noise.
defaults:
  - override /plant: cart_pendulum
  - override /uncertainty: partitioned
  - override /controller: raeilc
  - override /scenario: none
experiment:
  name: raeilc_cartpole
  version: 1
  description: "Ch. 4 cart-pendulum: RAEILC vs the shrinking-horizon comparator, 10 iterations x 200 inputs"
runner:
  iterations: 10
  steps: 200
  reset: reset
