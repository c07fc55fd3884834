# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run scenario=wind --cfg job
name: wind
description: "Constant wind force from `at` s: unknown parameters (mode=parameter; altitude loops theta = (eps_bar/m, a_wz), direct (1/m, a_wx, a_wy)) or a bounded gust (disturbance)"
