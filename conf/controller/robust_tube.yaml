name: robust_tube
description: "Robust tube MPC: the lambda-contractive tube with learning off (Theta_k = Theta_0, theta_hat fixed)"
horizon: 20
Q: null            # null: the plant's cost weights
R: null
lam: auto          # contraction rate of X0 over Theta_0; auto: the rate (0.5..0.95) with the smallest stationary tube relative to the terminal set (0.6, the flight code's value, for the altitude loop)
sdp_rate: 0.57     # SDP (2.19) plus A_cl'P A_cl <= rate^2 P so a lam-contractive X0 exists (lam=auto uses 0.95 lam); null: plain (2.19)
rho_mode: min      # min(lambda, rho(theta_bar)+eta L_B) | lambda | kohler
rowwise: false     # row-wise rho_i, w_i (less conservative, more rows)
adapt: false
carry_over: true
max_facets: 200
design: auto       # K, P, X0: sdp (SDP 2.19 + the joint recursion) | block (per decoupled block of the plant, product X0) | auto: block where the plant declares blocks (the 12-state quadrotor)
block_pole: 0.7    # block design: closed-loop poles 0.7 * (1 .. 0.8) per block
block_shares: null # block design: each block's share of every input margin; null: the plant's (quadrotor: z 0.4, roll 0.25, pitch 0.25, yaw 0.1)
solver:
  eps: 1.0e-08
  max_iter: 200
hover_input: rigorous   # rigorous (absolute thrust in the tube, thesis sec. 2.10, Fix 1) | relinearised (the flight code's Fix 2: deviation from u_ss(theta_bar); the hover-thrust uncertainty is in no set, no guarantee)
qp_form: auto          # sparse (x_hat, x_bar, v, s; PIQP) | condensed (v, s; DAQP on a working set of rows, exact) | auto: condensed for n >= 8 (the 12-state quadrotor)
beta: online           # used by efficient_homothetic only
form: vertex           # used by homothetic_tube only
cost: quadratic        # minmax is for flexible_tube only
reading: split         # used by efficient_homothetic only
