name: power_loss
description: "All rotors drop to `efficiency` at `at` s (power delivery); theta = eps/m"
efficiency: 0.7
at: 20.0               # [s]; null: never
eps_prior_min: 0.6     # prior eps in [0.6, 1]: theta = eps/m in [0.6/m_max, 1/m_min]
mass_known: true       # prior on the efficiency only (the mass is the plant's); false: also the mass prior
