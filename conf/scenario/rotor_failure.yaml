name: rotor_failure
description: "Rotor `rotor` (1..4) drops to `efficiency` at `at` s; theta = eps_r (direct) or eps_bar/m (decoupled)"
rotor: 2               # M1 front-right, M2 back-right, M3 back-left, M4 front-left
efficiency: 0.7
at: 10.0               # [s]; null: never
eps_prior_min: 0.6     # prior eps in [0.6, 1]
mass_known: true       # prior on the efficiency only (the mass is the plant's); false: also the mass prior
