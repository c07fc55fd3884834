# @package _global_
# Thesis sec. 3.2 with the package released mid-flight: a parameter jump the set-membership audit must report.
defaults:
  - override /plant: quadrotor_altitude
  - override /controller: lambda_tube
  - override /scenario: mass_drop
experiment:
  name: thesis_mass_drop
  version: 1
  description: "Package (5 g) released at t = 15 s; theta* leaves Theta_k, which the audit reports"
plant:
  disturbance: acceleration
scenario:
  at: 15.0
  package_mass: 0.005
runner:
  iterations: 1
  steps: 300
