name: raeilc
description: "Ch. 4 Algorithm 4: shrinking-horizon tube NLP (CasADi/IPOPT), partitioned learning, q-tube prefix, benchmark"
rho: 0.9
lmi_region: [0.15, 0.5]   # |phi|, |phi_dot| of the LMI design region (calibrated; the full X is [0.52, 1.57])
lmi_input_weight: 0.0
input_headroom: 100.0     # |u_k| + h s_k <= 5: 100 calibrated, 0 = untightened (H2), literal = kappa_max (H1)
q_tube: true
q_prefix_max: 5
q_constants: corrected    # corrected (sqrt(lambda_max(P)) M_d, G^P_max) | literal (sigma_max(P) M_d, Euclidean G_max)
benchmark_gamma: 1.0e-3
soft_fallback: 1000.0    # L1 weight of the phase-1 (soft state constraints) re-solve on a failed solve; 0: none
cold_retry: false        # re-solve a failed step cold before the phase-1 re-solve
solver:
  tol: 1.0e-7
  max_iter: 100
  interp: lookup          # lookup (CasADi parametric interpolant) | hat (SX hat basis, expanded)
