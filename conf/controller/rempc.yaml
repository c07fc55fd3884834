name: rempc
description: "Ch. 3 comparator: raempc without adaptation (theta_hat = prior centre, Omega = Omega_0 throughout)"
horizon: 15
period: 5
adapt: false
switch_test: true
terminal: tightened  # tightened (X_bar^f = X_bar_j, V^f = 0) | none
oracle: false       # rempc only: the true periodic theta with z = 0 (a reference)
carry_over: true
solver:
  eps: 1.0e-10
  max_iter: 200
