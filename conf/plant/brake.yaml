name: brake
description: "Bilinear brake of ch. 3 (eq. 3.54 read as x+ = 0.85 x - 0.01 x u1 + 0.05 u2 + 0.3 theta^{k mod 5} + v)"
dt: 1.0
theta: [1.0, 3.9, 2.8, -0.8, -1.9]   # the 5-periodic true parameter
decay: 0.15          # a: x+ = (1 - a) x ...
brake_gain: 0.01     # b: - b x u1
engine_gain: 0.05    # c: + c u2
theta_gain: 0.3      # g: + g theta
v_max: 0.1
noise: sign          # sign (+-v_max, random sign: the calibrated law) | uniform | worst | none
x_min: -10.0
x_max: 10.0
brake_max: 30.0
engine_max: 10.0
x0: 0.0
x_ref: 6.154         # a constant, or one value per phase (the text leaves x_ref unspecified; 6.154 calibrated)
fuel_weight: 0.1     # as printed in sec. 3.6; 0.05 reproduces the reported costs (docs/design-notes.md, ch. 3)
rate_weight: 1.5
prior_centre: 0.9    # Theta^i_0 = B(0.9, 3.5) for every phase
prior_radius: 3.5
