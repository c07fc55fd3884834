# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=flexible_tube --cfg job
name: flexible_tube
description: "Flexible tube RAMPC (Lu & Cannon): per-facet tube offsets with offline multipliers H(theta), H_c; quadratic or min-max cost"
