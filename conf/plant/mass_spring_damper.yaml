name: mass_spring_damper
description: "Ch. 2 mass-spring-damper: true plant (2.36), user model (2.37), input [force, sample period tau]"
n_samples: 80        # samples per trial (the lifted x has 2 n entries)
u_max: 40.0          # |u_k| <= 40 (2.40)
tau_max: 1.0         # 0 <= tau_k <= 1
waypoints: [[40, 1.0], [80, 0.0]]   # |y_40 - 1| <= band, |y_80| <= band (2.39; y_k = C z_k, counting y_0)
band: 0.2
T0: 1.0              # the first trial: u = 0, tau_k = T0 / n
