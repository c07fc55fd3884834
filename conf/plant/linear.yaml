name: linear
description: "Your own affine-in-theta plant x+ = A(th)x + B(th)u + E(th) + w from matrices (YAML or command line)"
dt: 0.1
# x+ = (A0 + sum_i th_i A[i]) x + (B0 + sum_i th_i B[i]) u + (E0 + sum_i th_i E[i]) + w
A0: [[1.0, 0.1], [0.0, 1.0]]
A: []
B0: [[0.0], [0.1]]
B: [[[0.0], [0.05]]]
E0: null
E: []
theta_true: [0.8]
prior_lower: [0.2]     # Theta_0 (a box); uncertainty.prior.lower/upper or H/h override it
prior_upper: [1.4]
w_max: [0.01, 0.01]    # W as a box |w_i| <= w_max_i ...
W_H: null              # ... or as W_H w <= W_h
W_h: null
x_min: null            # null: -x_max
x_max: [5.0, 2.0]
u_min: null            # null: -u_max
u_max: [1.0]
F: null                # extra rows F x + G u <= 1
G: null
x0: [0.5, 0.0]
x_ref: null            # null: the origin
state_names: null
input_names: null
param_names: null
disturbance: uniform   # uniform | vertex | none
cost:
  Q: [1.0, 1.0]
  R: [1.0]
