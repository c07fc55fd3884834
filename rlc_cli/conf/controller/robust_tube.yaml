name: robust_tube
description: "Robust tube MPC: the lambda-contractive tube with learning off (Theta_k = Theta_0, theta_hat fixed)"
horizon: 20
Q: null            # null: the plant's cost weights
R: null
lam: 0.6           # contraction rate of X0 over Theta_0 (auto: pick the rate with the smallest stationary tube)
sdp_rate: 0.57     # ellipsoidal contraction imposed in SDP (2.19) so that a lam-contractive X0 exists; null: plain (2.19)
rho_mode: min      # min(lambda, rho(theta_bar)+eta L_B) | lambda | kohler
rowwise: false     # row-wise rho_i, w_i (less conservative, more rows)
adapt: false
carry_over: true
max_facets: 200
solver:
  eps: 1.0e-08
  max_iter: 200
