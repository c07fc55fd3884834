# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run uncertainty=periodic --cfg job
name: periodic
description: "Ch. 3 Algorithm 2: one ball B(c^i, z^i) per intra-cycle index, filtered-regressor update"
