name: set_membership
description: "Fixed-complexity set-membership identification (hypercube, nested) + projected LMS point estimate"
shape: auto        # hypercube (Koehler, the flight code: one width) | box (one width per parameter) | auto: hypercube if the prior widths are equal, else box
prior:            # in theta units; null: the plant's prior (mass_prior)
  lower: null
  upper: null
  H: null         # or Theta_0 = {theta : H theta <= h}
  h: null
lms:
  mu: null        # null: 0.9 / sup ||D||^2 (Lemma-4 bound with margin)
  policy: enforce # enforce (error if mu breaks the bound) | warn
on_breach: reinflate  # the data falsify Theta_k (a parameter jump): reinflate to Theta_0 ∩ newest data | keep the set
breach_window: 1      # newest transitions intersected with Theta_0 on a reinflation (> 1 may keep stale pre-jump data)
