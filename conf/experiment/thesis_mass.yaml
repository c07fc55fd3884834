# @package _global_
# Thesis sec. 3.2 (unknown package mass), decoupled altitude loop, lambda-contractive RAMPC (the flown variant).
defaults:
  - override /plant: quadrotor_altitude
  - override /controller: lambda_tube
  - override /scenario: mass_drop
experiment:
  name: thesis_mass
  version: 1
  description: "Unknown package mass (32 g in [27, 37] g), no release; 30 s of flight, acceleration disturbance"
plant:
  disturbance: acceleration
scenario:
  at: null
runner:
  iterations: 1
  steps: 300
