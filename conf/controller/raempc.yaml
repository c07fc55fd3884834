# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=raempc --cfg job
name: raempc
description: "Ch. 3 Algorithm 3: robust adaptive economic MPC, lifted bilinear QP every P steps, model switch test"
