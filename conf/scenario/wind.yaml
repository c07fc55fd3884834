name: wind
description: "Constant wind force from `at` s: unknown parameters (mode=parameter) or a bounded gust (disturbance)"
mode: parameter        # parameter (direct: theta = (1/m, a_wx, a_wy)) | disturbance (gust bound added to W)
force: [0.01, 0.005, 0.0]  # world-frame force [N] (PROPOSED 0.01 N horizontal)
at: 0.0                # onset [s]
accel_prior: 0.5       # mode=parameter: prior |a_w| <= 0.5 m/s^2 per axis
gust: 0.5              # mode=disturbance: |a| <= gust [m/s^2] added to W (and drawn in the truth)
