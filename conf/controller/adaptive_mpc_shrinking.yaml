name: adaptive_mpc_shrinking
description: "Ch. 4 comparator (variant of [78]): the same shrinking-horizon tube NLP, one partition, no q-tube, no benchmark"
rho: 0.9
lmi_region: [0.15, 0.5]   # |phi|, |phi_dot| of the LMI design region (calibrated; the full X is [0.52, 1.57])
lmi_input_weight: 0.0
input_headroom: 0.0       # the comparator's calibrated configuration: untightened inputs (H2); 100 as RAEILC
q_tube: false
q_prefix_max: 5
q_constants: corrected    # corrected (sqrt(lambda_max(P)) M_d, G^P_max) | literal (sigma_max(P) M_d, Euclidean G_max)
benchmark_gamma: 1.0e-3
soft_fallback: 1000.0    # L1 weight of the phase-1 (soft state constraints) re-solve on a failed solve; 0: none
cold_retry: false        # re-solve a failed step cold before the phase-1 re-solve
solver:
  tol: 1.0e-7
  max_iter: 100
  interp: lookup          # lookup (CasADi parametric interpolant) | hat (SX hat basis, expanded)
