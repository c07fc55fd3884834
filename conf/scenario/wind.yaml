name: wind
description: "Constant wind force from `at` s: unknown parameters (mode=parameter; altitude loops theta = (eps_bar/m, a_wz), direct (1/m, a_wx, a_wy)) or a bounded gust (disturbance)"
mode: parameter        # parameter (learned: see description) | disturbance (gust bound added to W)
force: null            # world-frame force [N]; null: (0.01, 0.005) N horizontal + the plant's vertical default (-0.01 N downdraft on the altitude loops in mode=parameter, learned as a_wz; 0 on the direct plant)
at: 0.0                # onset [s]
accel_prior: 0.5       # mode=parameter: prior |a_w| <= 0.5 m/s^2 per axis
gust: 0.5              # mode=disturbance: |a| <= gust [m/s^2] added to W (and drawn in the truth)
