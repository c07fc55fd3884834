name: efficient_homothetic
description: "Efficient homothetic tube (thesis sec. 2.8 as reconstructed in spec C.4): free centre and dilation, split inclusion without X0 vertices"
horizon: 20
Q: null            # null: the plant's cost weights
R: null
lam: auto          # contraction rate of X0 over Theta_0; auto: the rate (0.5..0.95) with the smallest stationary tube relative to the terminal set (0.6, the flight code's value, for the altitude loop)
sdp_rate: 0.57     # SDP (2.19) plus A_cl'P A_cl <= rate^2 P so a lam-contractive X0 exists (lam=auto uses 0.95 lam); null: plain (2.19)
rho_mode: min      # not used by the homothetic tube (exact inclusion instead of a contraction rate)
rowwise: false     # not used by the homothetic tube
adapt: true
carry_over: true
max_facets: 200
design: auto       # K, P, X0: sdp (SDP 2.19 + the joint recursion) | block (per decoupled block of the plant, product X0) | auto: block where the plant declares blocks (the 12-state quadrotor)
block_pole: 0.7    # block design: closed-loop poles 0.7 * (1 .. 0.8) per block
block_shares: null # block design: each block's share of every input margin; null: the plant's (quadrotor: z 0.4, roll 0.25, pitch 0.25, yaw 0.1)
solver:
  eps: 1.0e-08
  max_iter: 200
hover_input: rigorous   # the homothetic tubes support the rigorous form only
qp_form: auto          # used by lambda_tube / robust_tube only
beta: online           # online: max over the vertices of Theta_k of the X0 contraction (default) | offline: lambda_i over Theta_0
form: vertex           # used by homothetic_tube only
cost: quadratic        # minmax is for flexible_tube only
reading: split         # split (the thesis sec. 2.8 reconstruction: free centre, split inclusion) | nominal_centre (the code-flown reading: theta_bar-nominal centre, lambda constant)
