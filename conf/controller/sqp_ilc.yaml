name: sqp_ilc
description: "Ch. 2 Algorithm 1: trust-region SQP filter ILC (measured constraints, model gradients)"
# Table 2.1
gamma0: 0.1
gamma1: 0.5
gamma2: 2.0
eta1: 0.01
eta2: 0.9            # appears only in the proofs
gamma_theta: 1.0e-4
kappa_delta: 0.7
kappa_mu: 5.0
mu: 0.01
kappa_theta: 1.0e-4
kappa_tmd: 0.01
psi: 2.0
delta0: 6.0
# resolutions of what the text leaves open (docs/design-notes.md, "Dissertation ch. 2")
tr_norm: "2"         # "2": l2 trust region (SOCP, Clarabel) | "inf": l-inf (QP, PIQP)
expand: keep         # f-type step: keep Delta | double it (gamma2)
shrink_factor: null  # rejection: Delta <- shrink_factor Delta (null: gamma1)
clamp_delta_min: true
on_deadlock: log     # a clamped rejection that changes nothing: log | unclamp
theta_target: 0.01   # restoration: "satisfactorily small" violation (xi)
restoration_grid: 50 # line-search points alpha = 1/50 .. 1
tie_break_eps: 0.0   # eps ||t_u||^2 against the u-degeneracy of the tangent step
chi_tol: 0.0
debug: false         # raise on a violated theory property instead of recording a flag
