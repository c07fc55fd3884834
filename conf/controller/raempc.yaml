name: raempc
description: "Ch. 3 Algorithm 3: robust adaptive economic MPC, lifted bilinear QP every P steps, model switch test"
horizon: 15
period: 5
adapt: true
switch_test: true
terminal: tightened  # tightened (X_bar^f = X_bar_j, V^f = 0) | none
carry_over: true
solver:
  eps: 1.0e-10
  max_iter: 200
