name: nominal_mpc
description: "Certainty-equivalence MPC on the nominal model (no tube, no learning); oracle=true uses the true theta"
horizon: 20
Q: null
R: null
theta: null        # null: the prior centre
oracle: false
carry_over: true
solver:
  eps: 1.0e-08
  max_iter: 200
