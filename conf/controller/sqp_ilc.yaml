# Only what differs from the defaults of the class's pydantic Config; every key and its default:
#   rlc run controller=sqp_ilc --cfg job
name: sqp_ilc
description: "Ch. 2 Algorithm 1: trust-region SQP filter ILC (measured constraints, model gradients)"
