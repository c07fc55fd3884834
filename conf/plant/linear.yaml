# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run plant=linear --cfg job
name: linear
description: "Your own affine-in-theta plant x+ = A(th)x + B(th)u + E(th) + w from matrices (YAML or command line)"
dt: 0.1
# x+ = (A0 + sum_i th_i A[i]) x + (B0 + sum_i th_i B[i]) u + (E0 + sum_i th_i E[i]) + w
A0: [[1.0, 0.1], [0.0, 1.0]]
B0: [[0.0], [0.1]]
B: [[[0.0], [0.05]]]
theta_true: [0.8]
prior_lower: [0.2]     # Theta_0 (a box); uncertainty.prior.lower/upper or H/h override it
prior_upper: [1.4]
w_max: [0.01, 0.01]    # W as a box |w_i| <= w_max_i ...
x_max: [5.0, 2.0]
u_max: [1.0]
x0: [0.5, 0.0]
cost:
  Q: [1.0, 1.0]
  R: [1.0]
