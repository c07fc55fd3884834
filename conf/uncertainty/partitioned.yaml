name: partitioned
description: "Ch. 4 sec. 4.4: 100 cells along p_dot, per-cell estimator, Lipschitz propagation, interpolation"
n_cells: 100
K_omega: 0.95
beta: 0.01
L_theta: null              # null: the plant's theta Lipschitz constant (0.3170; assumed known, Assumption 15)
interpolation: regularised  # regularised (docs/design-notes.md, ch. 4) | printed (midpoint + edge knots; collapses)
centre_mode: const          # const (c = prior centre) | smooth (5-edge moving average)
propagate: true
