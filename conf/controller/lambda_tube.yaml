# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=lambda_tube --cfg job
name: lambda_tube
description: "Lambda-contractive tube RAMPC (Koehler et al.), the variant flown in the thesis code; learns Theta_k and theta_hat"
