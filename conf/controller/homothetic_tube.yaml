# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=homothetic_tube --cfg job
name: homothetic_tube
description: "Homothetic tube RAMPC (Lorenzen, Cannon, Allgower): exact tube inclusion at the vertices of Theta_k and X0; learns Theta_k and theta_hat"
