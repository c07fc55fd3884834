# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run plant=brake --cfg job
name: brake
description: "Bilinear brake of ch. 3 (eq. 3.54 read as x+ = 0.85 x - 0.01 x u1 + 0.05 u2 + 0.3 theta^{k mod 5} + v)"
